"""Figures of an analysis, drawn from the ``result.json`` document (no maths here beyond plotting).

Units are converted at this edge: range residuals in mm, angle residuals in arcseconds.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure

from ..io.atomic import atomic_write

__all__ = [
    "FIGURES",
    "FigureJob",
    "calibration_figure",
    "make_figures",
    "preview_figure",
    "save_figure",
    "start_figures",
]

from ..observations import CHANNELS

LABEL = {"r": "range r", "phi": "vertical angle phi", "lam": "horizontal angle lam"}
EDGE_UNIT = {
    "r": ("mm", 1e3),
    "phi": ("arcsec", 180 / math.pi * 3600),
    "lam": ("arcsec", 180 / math.pi * 3600),
}

FIGURES = {
    "scene": "The scan with its planar patches numbered (largest first): the ones analyze --scene "
    "chose in red, the others dashed grey; their cells outlined in white",
    "psd": "Power spectral density of the residuals with the pooled white + fGn fit (log-log)",
    "series": "Residual series of the first lines",
    "along_scan": "R_FN/tot and cut-off frequency along the scan",
    "identifiability": "Share of each noise source in each residual channel",
    "crosscov": "Normalised phi/lam cross-covariance and its AR(1) fit",
}


def _figure(**kw: Any) -> Figure:
    """A new figure.  Matplotlib is imported here, not with the module: the report draws in forked
    processes, and each imports it on its own core while the parent goes on."""
    from matplotlib.figure import Figure

    return Figure(**kw)


def save_figure(fig: Figure, path: str | Path, fmt: str, tight: bool = True) -> None:
    """Save ``fig`` as ``fmt`` (png or svg) to ``path``, atomically and reproducibly (no date).
    ``tight=False`` for a figure that sets its own margins (a tight bounding box draws it twice)."""
    kw: dict[str, Any] = (
        {"metadata": {"Date": None}} if fmt == "svg" else {"pil_kwargs": {"compress_level": 1}}
    )
    with atomic_write(path, "wb") as fh:
        fig.savefig(fh, format=fmt, dpi=110, bbox_inches="tight" if tight else None, **kw)


FIXED_LAYOUT = {"psd", "series"}  # figures that set their margins (drawn once when saved)


def _save(fig: Figure, out: Path, name: str, formats: tuple[str, ...]) -> dict[str, str]:
    paths = {}
    for ext in formats:
        p = out / f"{name}.{ext}"
        save_figure(fig, p, ext, tight=name not in FIXED_LAYOUT)
        paths[ext] = str(p)
    return paths


def _psd(doc: dict[str, Any]) -> Figure:
    """Per channel the mean periodogram of the residual lines with the pooled white + fGn fit: its
    white level, its flicker part and their sum; the corner where the two parts are equal, and the
    paper's Butterworth cut-off as its own line.  Frequency in rad/sample (bottom) and Hz (top, with
    f_laser); density in mm^2 or arcsec^2 per Hz (per rad/sample without f_laser), two-sided."""
    from matplotlib import ticker

    f_laser = (doc.get("scan") or {}).get("f_laser_hz")
    fig = _figure(figsize=(13, 4.4))
    axes = fig.subplots(1, 3)
    for ax, c in zip(axes, CHANNELS, strict=True):
        unit, k = EDGE_UNIT[c]
        sp = doc["plots"]["spectra"][c]
        w = np.asarray(sp["w_rad_per_sample"], float)
        I = np.asarray(sp["mean_periodogram"], float)
        # per rad/sample -> per Hz: dw = 2 pi df / f_laser
        dens = k * k * (2 * math.pi / f_laser if f_laser else 1.0)
        ok = (w > 0) & (I > 0)
        ax.loglog(w[ok], I[ok] * dens, "o", ms=3, color="0.2", label="mean periodogram of the lines")
        m = sp.get("model") or {}
        if m:
            white = np.full(w.size, m["white"])
            flick = np.asarray(m["flicker"], float)
            ax.loglog(w, white * dens, "r--", lw=1, label="fit: white part")
            ax.loglog(w, flick * dens, "b--", lw=1, label=f"fit: flicker part (H {m['H']:.2f})")
            ax.loglog(w, (white + flick) * dens, "k-", lw=1.2, label=f"fit: sum (R {100 * m['R']:.0f} %)")
            if m.get("corner_w_rad_per_sample"):
                ax.axvline(m["corner_w_rad_per_sample"], color="m", lw=1, label="corner of the fit")
        fc = doc["summary"][c]["fc_cycles_per_sample"]["mean"]
        if fc:
            ax.axvline(2 * math.pi * fc, color="g", lw=1, ls=":", label="paper's cut-off (mean fc)")
        ax.set_title(f"{LABEL[c]}: R_FN/tot {_fmt(doc['summary'][c]['R_fn_tot']['mean'])} %", fontsize=10)
        ax.set_xlabel("frequency [rad/sample]")
        ax.set_ylabel(f"PSD [{unit}^2/Hz]" if f_laser else f"PSD [{unit}^2/(rad/sample)]")
        if f_laser:
            top = ax.secondary_xaxis(
                "top",
                functions=(
                    lambda x, f=f_laser: x * f / (2 * math.pi),
                    lambda x, f=f_laser: x * 2 * math.pi / f,
                ),
            )
            top.set_xlabel("frequency [Hz]")
        ax.legend(fontsize=6.5, loc="lower left")
        # plain "1e-07" tick labels, no minor ticks: mathtext labels were most of this figure's time
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(ticker.LogFormatter())
            axis.set_minor_locator(ticker.NullLocator())
            axis.set_minor_formatter(ticker.NullFormatter())
        if f_laser:
            top.xaxis.set_major_formatter(ticker.LogFormatter())
            top.xaxis.set_minor_locator(ticker.NullLocator())
    fig.text(
        0.5,
        0.015,
        "The corner of the fit is where its white and flicker parts are equal; the paper's cut-off is "
        "where a Butterworth low-pass best separates the slopes of the periodogram (Eq. 4): the two "
        "need not coincide.",
        ha="center",
        fontsize=8,
    )
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.17, top=0.8, wspace=0.32)
    return fig


def _fmt(v: float | None, spec: str = ".1f") -> str:
    return "-" if v is None else format(v, spec)


def _series(doc: dict[str, Any]) -> Figure:
    ex = doc["plots"]["examples"]
    fig = _figure(figsize=(12, 7))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, c in zip(axes, CHANNELS, strict=True):
        unit, k = EDGE_UNIT[c]
        for e in ex:
            ax.plot(e["rows"], np.asarray(e[c], float) * k, lw=0.6, label=f"line {e['column']}")
        ax.set_ylabel(f"v_{c} [{unit}]")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("row (time index within the line)")
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.08, top=0.98, hspace=0.08)
    return fig


def _along_data(doc: dict[str, Any]) -> dict[str, Any]:
    """Per-line values for the along-scan figure: ``plots.along_scan`` (from tlsnoise 0.1.1 on), or
    the per-line records of older result files."""
    if "along_scan" in doc["plots"]:
        return doc["plots"]["along_scan"]
    lines = doc["lines"]
    out: dict[str, Any] = {"column": [ln["column"] for ln in lines]}
    for c in CHANNELS:
        p = [ln["channels"][c]["paper"] for ln in lines]
        out[c] = {
            "R_fn_tot": [q["R_fn_tot"] for q in p],
            "fc_hz": [q["fc_hz"] for q in p],
            "fc_cycles_per_sample": [q["fc_cycles_per_sample"] for q in p],
            "R_joint": [ln["channels"][c]["joint_wn_fgn"]["R_fn_tot"] for ln in lines],
        }
    return out


def _arr(v: list[Any]) -> np.ndarray:
    return np.array([_nan(x) for x in v], float)


def _along(doc: dict[str, Any]) -> Figure:
    data = _along_data(doc)
    col = np.array(data["column"], float)
    fig = _figure(figsize=(12, 6))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for c in CHANNELS:
        d = data[c]
        ax1.plot(col, _arr(d["R_fn_tot"]), ".", ms=3, label=f"{c}: paper R_FN/tot")
        ax1.plot(col, _arr(d["R_joint"]), "x", ms=3, label=f"{c}: joint WN+fGn R")
        fc = _arr(d["fc_hz"])
        if np.isfinite(fc).any():
            ax2.plot(col, fc / 1e3, ".", ms=3, label=c)
            ax2.set_ylabel("cut-off fc [kHz]")
        else:
            fcs = _arr(d["fc_cycles_per_sample"])
            ax2.plot(col, fcs, ".", ms=3, label=c)
            ax2.set_ylabel("cut-off fc [cycles/sample]")
    ax1.set_ylabel("flicker share [%]")
    ax1.legend(fontsize=7, ncol=3)
    ax2.legend(fontsize=7)
    ax2.set_xlabel("column (scanning line)")
    return fig


def _nan(v: float | None) -> float:
    return np.nan if v is None else float(v)


def _ident(doc: dict[str, Any]) -> Figure:
    idf = doc["identifiability"]
    fig = _figure(figsize=(8, 4))
    ax = fig.subplots()
    x = np.arange(3)
    for i, s in enumerate(CHANNELS):
        vals = [max(idf[c][s], 1e-12) for c in CHANNELS]
        ax.bar(x + (i - 1) * 0.27, vals, width=0.27, label=f"source: {s}")
    ax.set_yscale("log")
    ax.set_ylim(1e-8, 2)
    # plain "1e-08" labels and no minor ticks: mathtext tick labels were two thirds of this figure's time
    from matplotlib import ticker

    ax.yaxis.set_major_formatter(ticker.LogFormatter())
    ax.yaxis.set_minor_locator(ticker.NullLocator())
    ax.set_xticks(x, [f"residual {c}" for c in CHANNELS])
    ax.set_ylabel("share of the channel's variance")
    ax.legend(fontsize=8)
    return fig


def _cross(doc: dict[str, Any]) -> Figure:
    cc = doc["plots"]["cross_correlation"]
    tau = np.asarray(cc["lags"], float)
    rho = np.array([_nan(v) for v in cc["rho_mean"]])
    fig = _figure(figsize=(7, 4))
    ax = fig.subplots()
    ax.plot(tau, rho, "o", ms=3, color="0.2", label="mean rho(tau) over lines")
    rc = doc["summary"].get("r_c", {}).get("mean")
    if rc is not None:
        ax.plot(tau, rc**tau, "r-", label=f"AR(1): r_c^tau, r_c = {rc:.3f}")
    ax.set_xlabel("lag tau [samples]")
    ax.set_ylabel("c(tau) / c(0)")
    ax.legend(fontsize=8)
    return fig


MAKERS = {
    "psd": _psd,
    "series": _series,
    "along_scan": _along,
    "identifiability": _ident,
    "crosscov": _cross,
}
_JOB: dict[str, Any] = {}  # the document and folder of the figures being drawn (read by forked workers)


def figure_names(doc: dict[str, Any]) -> list[str]:
    """The figures of a document: every one of ``FIGURES``, the phi/lam cross-covariance only where
    the source model identifies the cross term (elsewhere the residual cross-covariance is the
    range noise seen through both angle channels)."""
    cross = (doc.get("sources") or {}).get("cross") or {}
    ident = bool((cross.get("identified") or {}).get("rho"))
    return [n for n in MAKERS if n != "crosscov" or ident]


def _draw(name: str) -> tuple[str, dict[str, str]]:
    doc, out, formats = _JOB["doc"], _JOB["out"], _JOB["formats"]
    return name, _save(MAKERS[name](doc), out, name, formats)


class FigureJob:
    """Figures being drawn (see :func:`start_figures`); :meth:`wait` returns their paths."""

    def __init__(self, doc: dict[str, Any], out: Path, formats: tuple[str, ...], workers: int) -> None:
        self._pool = None
        self._async = None
        self._job = {"doc": doc, "out": out, "formats": formats}
        self._names = figure_names(doc)
        if workers > 1:
            import multiprocessing

            from ..signals import ignore_sigint

            _JOB.update(self._job)  # what the forked workers see
            try:
                self._pool = multiprocessing.get_context("fork").Pool(workers, initializer=ignore_sigint)
                self._async = self._pool.map_async(_draw, self._names, chunksize=1)
            finally:
                _JOB.clear()

    def wait(self) -> dict[str, dict[str, str]]:
        """Wait for the figures being written and raise what their writer raised."""
        try:
            if self._async is not None:
                done = dict(self._async.get())
            else:
                _JOB.update(self._job)
                done = dict(map(_draw, self._names))
        finally:
            _JOB.clear()
            self.close()
        return {name: done[name] for name in self._names}

    def close(self) -> None:
        """Stop the workers (after :meth:`wait`, or when the caller gives up on the figures)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


def start_figures(
    doc: dict[str, Any], out: str | Path, svg: bool = False, workers: int | None = None
) -> FigureJob:
    """Start drawing every figure of ``FIGURES`` into ``out`` as PNG (and SVG with ``svg``: drawing
    an SVG costs as much as the PNG, and the report embeds the PNG).

    Drawing is most of the report's time and each figure is independent, so on several CPUs the
    figures are drawn in ``workers`` forked processes (default: up to 2 where ``fork`` exists) while
    the caller goes on (``analyze`` fits the model file meanwhile); the files are the same bytes
    either way (tested).  With one worker the figures are drawn by :meth:`FigureJob.wait`.
    """
    import multiprocessing
    import os

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    formats = ("png", "svg") if svg else ("png",)
    if workers is None:
        fork = "fork" in multiprocessing.get_all_start_methods()
        daemon = multiprocessing.current_process().daemon  # a pool worker cannot start its own
        workers = min(2, os.cpu_count() or 1) if fork and not daemon else 1
    return FigureJob(doc, out, formats, workers)


def make_figures(
    doc: dict[str, Any], out: str | Path, svg: bool = False, workers: int | None = None
) -> dict[str, dict[str, str]]:
    """Draw every figure into ``out`` and return their paths (:func:`start_figures`, then wait)."""
    return start_figures(doc, out, svg, workers).wait()


def _band(x: np.ndarray, y: np.ndarray, ln: dict[str, Any], xs: np.ndarray) -> np.ndarray | None:
    """Half-width of the 95 % confidence band of a least-squares line at ``xs`` (Student t with
    n - 2 degrees of freedom; the residual scale from the slope's SE, ``s = se_b sqrt(Sxx)``)."""
    ok = np.isfinite(x) & np.isfinite(y)
    n = int(ok.sum())
    if ln.get("slope_se") is None or n < 3:
        return None
    from scipy.special import stdtrit

    xo = x[ok]
    sxx = float(np.sum((xo - xo.mean()) ** 2))
    return stdtrit(n - 2, 0.975) * ln["slope_se"] * np.sqrt(sxx / n + (xs - xo.mean()) ** 2)


def calibration_figure(cal: dict[str, Any]) -> Figure:
    """The paper's Fig. 5 right: cut-off [kHz] (left axis) and r_c (right axis) against f_laser, with
    the least-squares lines and their 95 % confidence bands."""
    st = cal["settings"]
    f = np.array([s["f_laser_hz"] for s in st], float)
    fig = _figure(figsize=(7, 4.5))
    ax = fig.subplots()
    xs = np.linspace(0, f.max() * 1.05, 50)
    for c, mk in (("phi", "o"), ("lam", "s")):
        y = np.array([_nan(s[c]["fc_hz"]) for s in st])
        ax.plot(f / 1e3, y / 1e3, mk, color="k", label=f"fc {c}")
        ln = cal["channels"][c]["fc_hz"]
        if ln["slope"] is not None:
            fit = ln["intercept"] + ln["slope"] * xs
            ax.plot(xs / 1e3, fit / 1e3, "k-", lw=0.8)
            hw = _band(f, y, ln, xs)
            if hw is not None:
                ax.fill_between(xs / 1e3, (fit - hw) / 1e3, (fit + hw) / 1e3, color="k", alpha=0.1, lw=0)
    ax.set_xlabel("laser measuring frequency [kHz]")
    ax.set_ylabel("Butterworth cut-off [kHz]")
    ax2 = ax.twinx()
    rc = np.array([_nan(s["r_c"]) for s in st])
    ax2.plot(f / 1e3, rc, "^", color="r", label="r_c")
    ln = cal["r_c"]
    if ln["slope"] is not None:
        fit = ln["intercept"] + ln["slope"] * xs
        ax2.plot(xs / 1e3, fit, "r-", lw=0.8)
        hw = _band(f, rc, ln, xs)
        if hw is not None:
            ax2.fill_between(xs / 1e3, fit - hw, fit + hw, color="r", alpha=0.1, lw=0)
    ax2.set_ylabel("r_c [1]", color="r")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("lines with 95 % confidence bands", fontsize=9)
    return fig


PREVIEW_PIXELS = 2_000_000  # cells drawn at most in a scan's picture


def preview_figure(
    ov: Any, title: str = "", labels: list[str] | None = None, chosen: list[bool] | None = None
) -> Figure:
    """The grid of a scan as an image (columns across, rows along the line), up in the image up in
    the scene (the rows nearest the zenith at the top, whichever way the file orders them), the
    region outlined in white and the candidate planes numbered, with angle ticks in degrees on the
    top (lam of each column) and right (phi of each row) axes; from a
    :class:`~tlsnoise.extraction.roi.RegionOverview`.  ``labels``: the candidates' numbers (default
    1, 2, ...); ``chosen``: per candidate, drawn in red where true, dashed grey where not (the patches
    ``analyze --scene`` used and left out)."""
    n_cols, n_rows = ov.image.shape
    fig = _figure(figsize=(11, 7))
    ax = fig.subplots()
    # a grid of more cells than PREVIEW_PIXELS is drawn on every s-th column and row (the figure
    # has fewer pixels than that; the axes stay in the full grid's columns and rows)
    s = max(1, math.ceil(math.sqrt(ov.image.size / PREVIEW_PIXELS)))
    img = ov.image[::s, ::s]
    vals = img[np.isfinite(img)]
    lo, hi = np.quantile(vals, [0.02, 0.98]) if vals.size else (0.0, 1.0)
    im = ax.imshow(
        img.T,
        origin="upper",
        aspect="auto",
        cmap="viridis",
        vmin=lo,
        vmax=hi,
        interpolation="nearest",
        extent=(-0.5, s * img.shape[0] - 0.5, s * img.shape[1] - 0.5, -0.5),
    )
    fig.colorbar(im, ax=ax, pad=0.13, label="range [m]" if ov.quantity == "range" else "intensity")
    if ov.region is not None and ov.region.any():
        reg = ov.region[::s, ::s]
        x, y = s * np.arange(reg.shape[0]), s * np.arange(reg.shape[1])
        ax.contour(x, y, reg.T.astype(float), levels=[0.5], colors="white", linewidths=1.2)
    for i, c in enumerate(ov.candidates):
        (c0, c1), (r0, r1) = c.cols, c.rows
        used = chosen is None or chosen[i]
        color = "red" if used else "0.55"
        ax.add_patch(_rectangle((c0 - 0.5, r0 - 0.5), c1 - c0, r1 - r0, color, "-" if used else "--"))
        label = labels[i] if labels is not None else str(i + 1)
        ax.text(c0, r0, f" {label}", color=color, fontsize=14, fontweight="bold", va="top")
    phi = np.asarray(ov.phi_of_row, float)
    ok = np.flatnonzero(np.isfinite(phi))
    if ok.size >= 2 and phi[ok[-1]] < phi[ok[0]]:  # row 0 farthest from the zenith: draw it at the bottom
        ax.set_ylim(-0.5, n_rows - 0.5)
    ax.set_xlabel("column (scanning line)")
    ax.set_ylabel("row (time index within the line)")
    ax.set_title(title or "candidate planes numbered; region outlined in white", fontsize=10)

    def angle_axis(secondary, values, n):  # ticks at evenly spaced indices, labelled with angles
        idx = np.linspace(0, n - 1, min(n, 7)).round().astype(int)
        ok = np.isfinite(values[idx])
        secondary.set_ticks(idx[ok], labels=[f"{math.degrees(v):.2f}" for v in values[idx][ok]])

    top = ax.secondary_xaxis("top")
    angle_axis(top, ov.lam_of_col, n_cols)
    top.set_xlabel("horizontal angle lam [deg]")
    right = ax.secondary_yaxis("right")
    angle_axis(right, ov.phi_of_row, n_rows)
    right.set_ylabel("vertical angle phi from the zenith [deg]")
    return fig


def scene_figures(pictures: list[Any], out: str | Path) -> dict[str, dict[str, str]]:
    """The picture of each scan's planar patches (a :class:`~tlsnoise.pipeline.targets.ScenePicture`
    each) as ``out/scene.png`` (``scene-2.png`` ... for further scans): the figures entry of the
    report."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = {}
    for i, pic in enumerate(pictures):
        name = "scene" if i == 0 else f"scene-{i + 1}"
        chosen = [lab for lab, c in zip(pic.labels, pic.chosen, strict=True) if c]
        title = f"{Path(pic.path).name}: planar patches, chosen " + (", ".join(chosen) or "none")
        fig = preview_figure(pic.overview, title, pic.labels, pic.chosen)
        save_figure(fig, out / f"{name}.png", "png")
        figs[name] = {"png": str(out / f"{name}.png")}
    return figs


def _rectangle(xy: tuple[float, float], w: float, h: float, color: str = "red", style: str = "-") -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle(xy, w, h, fill=False, edgecolor=color, linewidth=1.5, linestyle=style)
