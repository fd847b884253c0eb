"""The per-scan pipeline: plane, residual series per line, noise characterisation, aggregation.

``scan -> region -> LMedS -> Gauss-Helmert -> polar residuals -> series per line (r, phi, lam) ->
paper's method + joint estimators per line and channel -> r_c per line -> aggregation``.
The per-line work is one batched call per channel (:func:`tlsnoise.noise.characterize.characterize`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import stdtrit

from .._version import __version__
from ..errors import TlsnoiseError
from ..extraction.residuals import CHANNELS, LineSeries
from ..extraction.roi import Region, region_mask
from ..extraction.target import PlaneAnalysis, Points, PolarPrior, fit_points
from ..noise.adequacy import channel_adequacy
from ..noise.characterize import Characterization, characterize
from ..scan import Scan, ScanMeta, summarize

__all__ = [
    "AnalysisResult",
    "TargetSpec",
    "aggregate",
    "analyze_file",
    "analyze_points",
    "analyze_scan",
    "analyze_targets",
    "check_not_rounding",
    "coordinate_step",
    "estimate_model",
]


ALONG_MAX = 5000  # lines drawn in the along-scan figure


def aggregate(values: np.ndarray, weights: np.ndarray | None = None) -> dict[str, Any]:
    """Per-scan statistics of per-line values: mean (the paper's figure), median, std,
    length-weighted mean, the 95 % confidence interval of the mean (Student t) and the central 95 %
    of the lines; NaN values (undefined estimates) are left out and counted."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    k = int(ok.sum())
    out: dict[str, Any] = {"n": k, "n_undefined": int(v.size - k)}
    if k == 0:
        return {
            **out,
            "mean": None,
            "median": None,
            "std": None,
            "weighted_mean": None,
            "ci95": [None, None],
            "range95": [None, None],
        }
    x = v[ok]
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if k > 1 else 0.0
    half = float(stdtrit(k - 1, 0.975) * std / np.sqrt(k)) if k > 1 else float("nan")
    wm = mean
    if weights is not None:
        w = np.asarray(weights, float)[ok]
        wm = float(np.sum(w * x) / np.sum(w))
    return {
        **out,
        "mean": mean,
        "median": float(np.median(x)),
        "std": std,
        "weighted_mean": wm,
        "ci95": [mean - half, mean + half],
        "range95": [float(np.quantile(x, 0.025)), float(np.quantile(x, 0.975))],
    }


def _model_spectrum(fit: Any, w: np.ndarray) -> dict[str, Any]:
    """The pooled white + fGn fit at the frequencies ``w`` [rad/sample], in the periodogram's units
    (two-sided, per rad/sample): the white level, the flicker part, and the corner where they are
    equal (searched on 400 log-spaced frequencies; None when they do not cross)."""
    from ..noise.spectra import fgn_basis, fgn_sd_and_dH

    U = 1.0 / (2.0 * np.pi)
    sig2, rho, H = float(fit["sigma2"][0]), float(fit["rho"][0]), float(fit["H"][0])
    if not all(np.isfinite(v) for v in (sig2, rho, H)) or w.size == 0:
        return {}
    fine = np.geomspace(float(w.min()), np.pi, 400)
    grid = np.concatenate([w, fine])
    g = fgn_sd_and_dH(grid, np.array([[H]]), fgn_basis(grid))[0][0]
    white = sig2 * (1.0 - rho) * U
    flick = sig2 * rho * g
    d = np.sign(flick[w.size :] - white)
    cross = np.flatnonzero(d[:-1] * d[1:] < 0)
    corner = None
    if cross.size and white > 0:
        k = int(cross[0])
        a, b = np.log(fine[k]), np.log(fine[k + 1])
        fa, fb = np.log(flick[w.size + k] / white), np.log(flick[w.size + k + 1] / white)
        corner = float(np.exp(a + (b - a) * fa / (fa - fb)))
    return {
        "white": white,
        "flicker": flick[: w.size].tolist(),
        "corner_w_rad_per_sample": corner,
        "R": rho,
        "H": H,
    }


def aggregate_bounded(
    values: np.ndarray, flags: np.ndarray, weights: np.ndarray | None = None
) -> dict[str, Any]:
    """:func:`aggregate` of a shape parameter over the lines where it is estimated: lines whose
    estimate sits at a bound of the box (``at_upper_bound``, ``at_lower_bound`` flags) are counted in
    ``n_at_upper_bound`` / ``n_at_lower_bound`` and left out of the statistics (an estimate at the
    bound is the box, not the data).  The mean of the others is biased towards the inside of the box;
    the pooled fit of ``model.json`` is the channel's estimate.  ``median_all`` is the median of every
    line with those at a bound counted beyond it (a censored median: None when half the lines or more
    sit at a bound)."""
    from ..noise.estimators.results import Flag

    f = np.asarray(flags, np.int64)
    hi = (f & int(Flag.AT_UPPER)) != 0
    lo = (f & int(Flag.AT_LOWER)) != 0
    v = np.where(hi | lo, np.nan, np.asarray(values, float))
    out = aggregate(v, weights)
    out["n_undefined"] -= int(np.sum(hi | lo))
    out["n_at_upper_bound"] = int(hi.sum())
    out["n_at_lower_bound"] = int(lo.sum())
    # the median of every line, those at a bound counted as lying beyond it (censored): defined while
    # fewer than half the lines sit at either bound
    allv = np.asarray(values, float)
    fin = np.isfinite(allv)
    k = int(fin.sum())
    if k and 2 * int(hi.sum()) < k and 2 * int(lo.sum()) < k:
        out["median_all"] = float(np.median(allv[fin]))
    else:
        out["median_all"] = None
    out["n_all"] = k
    return out


def _flag_counts(ch: Any) -> dict[str, dict[str, int]]:
    """How many lines carry each flag, per estimator (flags reach result.json, the CLI and the report)."""
    from ..noise.estimators.results import flag_names

    out: dict[str, dict[str, int]] = {}
    sources = {
        "paper": ch.paper.flags,
        "joint_wn_fgn": ch.models.fits["wn+fgn"].flags,
        "joint_wn_powerlaw": ch.models.fits["wn+powerlaw"].flags,
    }
    for name, flags in sources.items():
        counts: dict[str, int] = {}
        for f in np.unique(flags):
            for nm in flag_names(int(f)):
                counts[nm] = counts.get(nm, 0) + int(np.sum(flags == f))
        out[name] = counts
    return out


@dataclass(frozen=True)
class AnalysisResult:
    """Everything ``analyze`` computes for one scan."""

    scan_info: dict[str, Any]
    plane: PlaneAnalysis
    series: LineSeries
    noise: Characterization
    f_laser: float | None
    options: dict[str, Any]
    sources: Any = None  # SourceFit of the instrument's noise (tlsnoise.noise.sources), or None
    source_error: str | None = None  # why there is no source fit
    targets: tuple[dict[str, Any], ...] = ()  # every target of the source fit (this one first)
    pooled: dict[str, Any] | None = None  # per channel the pooled residual fit (pooled_fits)
    plots: dict[str, Any] | None = None  # the figures' data (plot_data), computed by the analysis

    def line_bias(self, channel: str) -> Any:
        """The bias of the per-line ``R`` at the pooled model (:class:`tlsnoise.noise.bias.LineBias`),
        or ``None``."""
        if self.pooled is None:
            return None
        return self.pooled[channel].options.get("line_bias")

    def corrected_R(self, channel: str) -> np.ndarray | None:
        """Per line the bias-corrected ``R`` of the white + fGn model (0..1), or ``None``."""
        lb = self.line_bias(channel)
        if lb is None:
            return None
        R = self.noise.channels[channel].models.fits["wn+fgn"]["R_model"]
        return lb.correct(self.series.lengths, R)

    def lines(self) -> list[dict[str, Any]]:
        out = []
        rc = {c: self.corrected_R(c) for c in CHANNELS}
        for i, seg in enumerate(self.series.segments):
            row = {
                "column": seg.column,
                "segment": seg.segment,
                "row_start": seg.row_start,
                "row_stop": seg.row_stop,
                "n": seg.n,
                "channels": {c: self.noise.channel_json(c, i) for c in CHANNELS},
            }
            for c in CHANNELS:
                v = rc[c][i] if rc[c] is not None else math.nan
                row["channels"][c]["joint_wn_fgn"]["R_model_corrected"] = (
                    100 * float(v) if math.isfinite(v) else None
                )
            cross = self.noise.cross_json(i).get("phi,lam", {})
            row["r_c"] = cross.get("r_c")
            row["cross"] = cross
            out.append(row)
        return out

    def summary(self) -> dict[str, Any]:
        lens = self.series.lengths
        out: dict[str, Any] = {}
        for c in CHANNELS:
            ch = self.noise.channels[c]
            jf = ch.models.fits["wn+fgn"]
            jp = ch.models.fits["wn+powerlaw"]
            out[c] = {
                "R_fn_tot": aggregate(ch.paper.R_fn_tot, lens),
                "fc_hz": aggregate(ch.paper.fc_hz, lens),
                "fc_cycles_per_sample": aggregate(ch.paper.fc_cycles_per_sample, lens),
                "H": aggregate_bounded(jf["H"], jf.flags, lens),
                "R_joint": aggregate(100 * jf["R"], lens),
                "R_model_joint": aggregate(100 * jf["R_model"], lens),
                "R_model_joint_corrected": (
                    aggregate(100 * rc, lens) if (rc := self.corrected_R(c)) is not None else None
                ),
                "line_bias": lb.to_dict() if (lb := self.line_bias(c)) is not None else None,
                "R_joint_powerlaw": aggregate(100 * jp["R"], lens),
                "d_joint_powerlaw": aggregate(jp["d"], lens),
                "sigma": aggregate(np.sqrt(jf["sigma2_wn"] + jf["sigma2_fn"]), lens),
                "flag_counts": _flag_counts(ch),
                "adequacy": channel_adequacy(jf, ch.models.fits["wn"]),
                "best_model_counts": {
                    m: int(np.sum(ch.models.best_bic == m))
                    for m in ("wn", "fgn", "powerlaw", "wn+fgn", "wn+powerlaw")
                },
            }
        cr = self.noise.cross.get("phi,lam")
        if cr is not None:
            out["r_c"] = aggregate(cr.r_c, lens)
            out["sigma2_phi_lam"] = aggregate(cr.sigma2, lens)
            out["corr0_phi_lam"] = aggregate(cr.corr0, lens)
        return out

    def to_targets(self, summary: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        """Every target of the source fit (:meth:`target_summary` of this one alone; ``summary``:
        this target's :meth:`summary` when already computed)."""
        return list(self.targets) or [self.target_summary(summary=summary)]

    def target_summary(
        self, name: str | None = None, summary: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """This target in ``result.json``'s ``targets`` list: file, region, plane and the residual
        statistics (the paper's Table 2 view) of its lines."""
        f = self.plane.fit
        summ = summary if summary is not None else self.summary()
        return {
            "name": name or str(self.scan_info.get("source") or ""),
            "file": self.scan_info.get("source"),
            "region": self.options.get("region"),
            "plane": {
                "normal": f.normal.tolist(),
                "d": f.d,
                "sigma0": f.sigma0,
                "n_points": self.plane.n_points,
                "n_outliers": self.plane.n_outliers,
            },
            "n_series": len(self.series.segments),
            "residual_statistics": {
                c: {
                    k: summ[c][k]["mean"]
                    for k in ("R_fn_tot", "fc_hz", "fc_cycles_per_sample", "H", "R_joint", "sigma")
                }
                for c in CHANNELS
            },
            "residual_r_c": summ["r_c"]["mean"] if "r_c" in summ else None,
            "identifiability": self.plane.identifiability.to_dict(),
        }

    def plot_data(self, n_examples: int = 3, max_samples: int = 1000) -> dict[str, Any]:
        """Compact data the figures are drawn from (so that ``tlsnoise report`` needs only result.json)."""
        from ..noise.crosscorr import mean_cross_correlation
        from ..noise.spectra import binned_periodogram

        spectra = {}
        for c in CHANNELS:
            w, I, cnt = binned_periodogram(self.series.channel(c))
            spectra[c] = {
                "w_rad_per_sample": w.tolist(),
                "mean_periodogram": I.tolist(),
                "count": cnt.tolist(),
            }
            if self.pooled is not None:
                spectra[c]["model"] = _model_spectrum(self.pooled[c], w)
        lags, rho = mean_cross_correlation(self.series.channel("phi"), self.series.channel("lam"))
        examples = []
        for seg in self.series.segments[:n_examples]:
            examples.append(
                {
                    "column": seg.column,
                    "segment": seg.segment,
                    "rows": seg.rows[:max_samples].tolist(),
                    **{c: seg.values[c][:max_samples].tolist() for c in CHANNELS},
                }
            )
        # along the scan: per line, at most ALONG_MAX lines evenly spaced (a figure, not a table)
        m = len(self.series.segments)
        pick = np.unique(np.linspace(0, m - 1, min(m, ALONG_MAX)).round().astype(int)) if m else []
        along: dict[str, Any] = {"column": [self.series.segments[i].column for i in pick]}
        for c in CHANNELS:
            ch = self.noise.channels[c]
            along[c] = {
                "R_fn_tot": ch.paper.R_fn_tot[pick].tolist(),
                "fc_hz": ch.paper.fc_hz[pick].tolist(),
                "fc_cycles_per_sample": ch.paper.fc_cycles_per_sample[pick].tolist(),
                "R_joint": (100 * ch.models.fits["wn+fgn"]["R"][pick]).tolist(),
            }
        ident = self.plane.identifiability
        k = ident.columns.size
        cpick = np.unique(np.linspace(0, k - 1, min(k, ALONG_MAX)).round().astype(int)) if k else []
        per_line = {
            "columns": ident.columns[cpick].tolist(),
            **{c: {s: v[cpick].tolist() for s, v in ident.per_line[c].items()} for c in CHANNELS},
        }
        return {
            "spectra": spectra,
            "cross_correlation": {"lags": lags.tolist(), "rho_mean": rho.tolist()},
            "examples": examples,
            "along_scan": along,
            "identifiability_per_line": per_line,
        }

    def to_dict(self, per_line: bool = True) -> dict[str, Any]:
        """The ``result.json`` document; ``per_line=False`` leaves the per-line records out (they
        are in ``lines.csv``: for scans of very many lines)."""
        f = self.plane.fit
        summ = self.summary()
        return {
            "schema": "tlsnoise.result/1",
            "tlsnoise_version": __version__,
            "options": self.options,
            "scan": self.scan_info,
            "plane": {
                "normal": f.normal.tolist(),
                "d": f.d,
                "sigma0": f.sigma0,
                "sigma0_2": f.sigma0_2,
                "prior_check": self.plane.prior_check(),
                "cov": f.cov_aposteriori.tolist(),
                "cov_apriori": f.cov_apriori.tolist(),
                "n_points": self.plane.n_points,
                "n_outliers": self.plane.n_outliers,
                "n_roi": self.plane.n_roi,
                "iterations": f.iterations,
                "converged": f.converged,
                "observations": self.plane.observations,
                "prior": self.plane.prior.to_dict(),
            },
            "identifiability": self.plane.identifiability.to_dict(),
            "sources": self.sources.to_dict() if self.sources is not None else {"error": self.source_error},
            "targets": self.to_targets(summ),
            "series": self.series.summary(),
            "lines": self.lines() if per_line else [],
            "summary": summ,
            "plots": self.plots if self.plots is not None else self.plot_data(),
        }


def analyze_scan(
    scan: Scan,
    *,
    region: Region | None = None,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    **kw: Any,
) -> AnalysisResult:
    """Run the pipeline on one scan in memory (see the module docstring and :func:`analyze_points`)."""
    if scan.meta.line_structure == "lost":
        raise TlsnoiseError(
            "the file has no scan-line structure (no rowIndex/columnIndex grid); the noise analysis needs "
            "the points of each line in time order: export a structured scan (PTX, structured E57)",
            path=scan.meta.source,
            field="rowIndex",
        )
    (progress or (lambda _m: None))("plane")
    roi = region_mask(scan, region, seed)
    points = Points.from_mask(scan, roi)
    return analyze_points(
        points, summarize(scan), scan.meta, region=region, seed=seed, progress=progress, roi=roi, **kw
    )


def analyze_file(
    path: str | Path,
    scan_index: int = 0,
    *,
    region: Region | None = None,
    stream: bool | None = None,
    origin: Any = None,
    progress: Callable[[str], None] | None = None,
    **kw: Any,
) -> AnalysisResult:
    """Read a scan file and run the pipeline.

    A PTX file is streamed in blocks of columns (only the region's points are kept, see
    :mod:`tlsnoise.pipeline.stream`) unless ``stream=False``, the region is the automatic largest plane or an
    ``origin`` (scanner position in the file's coordinates) is given; other formats are read whole.
    The numbers are the same either way.
    """
    from ..io import check_file, detect_format, read_scan

    say = progress or (lambda _m: None)
    say("read")
    check_file(path)
    auto = region is not None and region.auto_plane
    if stream is None:
        stream = detect_format(path) == "ptx" and not auto and origin is None
    if stream:
        from .stream import stream_points

        points, info, meta = stream_points(path, scan_index, region)
        return analyze_points(points, info, meta, region=region, progress=progress, **kw)
    return analyze_scan(read_scan(path, scan_index, origin=origin), region=region, progress=progress, **kw)


def analyze_points(
    points: Points,
    info: dict[str, Any],
    meta: ScanMeta,
    *,
    region: Region | None = None,
    prior: PolarPrior | None = None,
    f_laser: float | None = None,
    gaps: str = "split",
    min_length: int = 128,
    detrend: str = "constant",
    observations: str = "polar",
    seed: int = 0,
    paper_method: str = "time",
    zero_phase: bool = False,
    debiased: bool = False,
    executor: str = "auto",
    scheduler: str | None = None,
    chunk_lines: int | None = None,
    progress: Callable[[str], None] | None = None,
    roi: np.ndarray | None = None,
    sources: bool = True,
    range_model: str = "auto",
    rescale_prior: bool = False,
) -> AnalysisResult:
    """The pipeline from the region's points on: plane, series, noise, aggregation.

    ``info`` and ``meta`` are the scan's summary (:func:`tlsnoise.scan.summarize`) and metadata; every
    option is documented in the CLI.  ``executor`` (``auto``, ``serial``, ``processes``, ``dask``;
    ``scheduler`` for an existing Dask cluster) runs the per-line noise characterisation in chunks of
    ``chunk_lines`` lines (default: about a million samples per chunk; ``serial`` too, so that memory
    stays bounded on large scans); the numbers are the same whichever executor and chunk size.
    ``sources``: also estimate the noise of the observations from this target's misclosures
    (:func:`tlsnoise.noise.sources.fit_sources`; ``range_model`` its candidates).
    ``rescale_prior``: estimate the prior's scale (one variance component: ``sigma0^2`` of the first
    plane fit) and refit with every prior standard deviation times ``sigma0``; the factor and both
    priors are recorded in ``options["prior_rescale"]``.  The plane itself does not change (its weights
    are relative); what uses the prior's absolute scale does: the sources the geometry does not
    identify hold it, and ``sigma0`` then tests the rest of the stochastic model.
    """
    say = progress or (lambda _msg: None)
    f_laser = f_laser if f_laser is not None else meta.f_laser_hz
    say("plane")
    plane = fit_points(points, prior, observations, seed=seed, roi=roi)
    check_not_rounding(points.xyz, plane.fit.normal, plane.fit.d, meta.source)
    rescale = None
    if rescale_prior:
        given = prior or PolarPrior()
        factor = float(plane.fit.sigma0)
        if not (np.isfinite(factor) and factor > 0):
            raise TlsnoiseError(f"cannot rescale the prior by sigma0 = {factor}", field="rescale_prior")
        prior = given.scaled(factor)
        say("plane (rescaled prior)")
        plane = fit_points(points, prior, observations, seed=seed, roi=roi)
        rescale = {
            "factor": factor,
            "method": "one variance component: every prior standard deviation times sigma0 of the "
            "first fit, then the plane refitted",
            "prior_given": given.to_dict(),
            "prior_used": prior.to_dict(),
            "sigma0_after": float(plane.fit.sigma0),
        }
    del points
    say("series")
    series = plane.series(gaps, min_length, detrend)
    if not series.segments:
        sk = series.skipped
        raise TlsnoiseError(
            f"no residual series of at least {min_length} samples (lines with inliers: {series.n_lines}, "
            f"short runs: {sk.get('short_runs', 0)}, short lines: {sk.get('short_lines', 0)}); "
            "lower --min-length, use --gaps concat or enlarge the region",
            field="min_length",
        )
    # the source model (one fit over the misclosures) and the pooled residual fits of model.json run
    # beside the per-line work (a forked process where there are several CPUs)
    from .executors import SideJob

    calls = [(pooled_fits, (series,), {"debiased_lines": debiased})]
    if sources:
        calls.append((source_fit, ([plane], prior or PolarPrior(), range_model), {}))
    executor = resolve_executor(executor, int(series.lengths.sum()), scheduler, len(series.segments))
    say("noise")
    side = SideJob(calls)
    try:
        noise = characterize_lines(
            series,
            f_laser,
            executor,
            scheduler,
            chunk_lines,
            paper_method=paper_method,
            zero_phase=zero_phase,
            debiased=debiased,
        )
    except BaseException:
        side.close()
        raise
    info = dict(info)
    info["f_laser_hz"] = f_laser
    options = {
        "region": (region or Region()).to_dict(),
        "gaps": gaps,
        "min_length": min_length,
        "detrend": detrend,
        "observations": observations,
        "seed": seed,
        "paper_method": paper_method,
        "zero_phase": zero_phase,
        "debiased": debiased,
        "executor": executor,
        "range_model": range_model,
        "prior_rescale": rescale,
    }
    say("sources")
    pooled, *rest = side.results()
    fit, err = rest[0] if rest else (None, None)
    res = AnalysisResult(info, plane, series, noise, f_laser, options, fit, err, pooled=pooled)
    # the figures' data too, so that the writers only serialise
    return replace(res, plots=res.plot_data())


def estimate_model(scan: Scan, source: str = "", **kw: Any) -> Any:
    """The stochastic model of one scan as a :class:`~tlsnoise.model.stochastic.StochasticModel`,
    without writing files: :func:`analyze_scan` (``kw`` its options), then the model document
    ``analyze`` writes to ``model.json`` (:func:`tlsnoise.model.schema.build_model`; ``source`` its file
    name).  What ``deform`` uses for the models of its epochs."""
    from ..model.schema import build_model
    from ..model.stochastic import StochasticModel

    return StochasticModel.from_dict(build_model(analyze_scan(scan, **kw), source))


def pooled_fits(series: LineSeries, debiased_lines: bool = False) -> dict[str, Any]:
    """Per channel one joint white + fGn debiased Whittle fit pooled over all lines
    (:func:`tlsnoise.noise.estimators.fit_pooled`): the residual statistics of ``model.json``.

    ``options["line_bias"]`` of each fit holds the bias of the per-line estimate of ``R`` at the
    pooled model (:func:`tlsnoise.noise.bias.line_bias`; ``debiased_lines``: the per-line fits use
    the debiased Whittle likelihood), or ``None`` where the pooled fit has no finite estimate or
    detects no flicker."""
    from threadpoolctl import threadpool_limits

    from ..noise.bias import line_bias
    from ..noise.estimators import fit_pooled
    from ..noise.estimators.results import Flag
    from ..noise.intervals import edge_bounds

    out = {}
    with threadpool_limits(1, user_api="blas"):
        for c in CHANNELS:
            x = series.channel(c)
            # debiased Whittle: the standard one overstates R and H on short lines with H near 1
            # (R 0.5, H 0.95 at n = 128: 0.69 against 0.56 debiased; docs/method.md, step 8)
            fit = fit_pooled(x, "wn+fgn", debiased=True)
            # where the pooled estimate sits at a bound (no flicker detected, or H at its upper
            # bound): the one-sided profile bound (tlsnoise.noise.intervals)
            used = x[:: fit.options["pooled_stride"]]
            lr = 2.0 * (fit.options["white_neg_loglik"] - float(fit.neg_loglik[0]))
            at_upper = bool(int(fit.flags[0]) & int(Flag.AT_UPPER))
            fit.options["flicker_lr"] = lr
            fit.options["edge_bounds"] = edge_bounds(
                used, float(fit["rho"][0]), float(fit["H"][0]), at_upper, lr, debiased=True
            )
            w, f, H = (float(fit[k][0]) for k in ("sigma2_wn", "sigma2_fn", "H"))
            # where no flicker is detected the lines' R is not identified (at H = 0.5 fGn is white
            # noise: any R fits), so there is no bias of it to correct
            ok = all(math.isfinite(v) for v in (w, f, H)) and w + f > 0
            ok = ok and "R_upper" not in fit.options["edge_bounds"]
            fit.options["line_bias"] = (
                line_bias(w, f, H, series.lengths, series.detrend, debiased_lines, seed=CHANNELS.index(c))
                if ok
                else None
            )
            out[c] = fit
    return out


def source_fit(
    planes: list[PlaneAnalysis], prior: PolarPrior, range_model: str = "auto", names: list[str] | None = None
) -> tuple[Any, str | None]:
    """The source model of one or several targets (:mod:`tlsnoise.noise.sources`): ``(fit, None)``
    or ``(None, reason)`` when the targets hold no usable segment."""
    from threadpoolctl import threadpool_limits

    from ..noise.sources import combine, fit_sources, plane_source_data

    names = names or [str(i) for i in range(len(planes))]
    try:
        data = combine([plane_source_data(p, name=nm) for p, nm in zip(planes, names, strict=True)])
        pr = {"r": prior.range_a, "phi": prior.phi, "lam": prior.lam}
        # BLAS on one thread: its threads would busy-wait against the per-line work beside this fit
        with threadpool_limits(1, user_api="blas"):
            return fit_sources(data, prior=pr, range_models=range_model), None
    except TlsnoiseError as exc:
        return None, str(exc)


@dataclass(frozen=True)
class TargetSpec:
    """One target of a multi-target analysis: a scan file, its scan index and region."""

    path: str
    region: Region | None = None
    scan_index: int = 0
    name: str | None = None


def analyze_targets(
    targets: list[TargetSpec],
    *,
    origin: Any = None,
    progress: Callable[[str], None] | None = None,
    range_model: str = "auto",
    **kw: Any,
) -> AnalysisResult:
    """One plane per target, one instrument noise model for all of them (docs/method.md, step 9).

    Each target is analysed as by :func:`analyze_file` (its residual statistics are kept in
    ``targets``); the source model is fitted to the misclosures of all targets jointly.  The
    targets must share the laser measuring frequency (``f_laser`` given, or the same in every
    file).  The result is the first target's analysis with ``sources`` and ``targets`` of all.
    """
    if not targets:
        raise TlsnoiseError("no target given", field="targets")
    results = []
    for t in targets:
        results.append(
            analyze_file(
                t.path, t.scan_index, region=t.region, origin=origin, progress=progress, sources=False, **kw
            )
        )
    fl = [r.f_laser for r in results]
    steps = [r.scan_info.get("vertical_step_rad") for r in results]
    known = [a for a in fl if a is not None]
    differ = any(abs(a - known[0]) > 1e-6 * abs(known[0]) for a in known)
    st = [v for v in steps if v is not None and np.isfinite(v)]
    differ = differ or (len(st) > 1 and (max(st) - min(st)) > 0.02 * min(st))
    if kw.get("f_laser") is None and differ:
        listing = "; ".join(
            f"{Path(t.path).name}: "
            + (f"{a:.0f} Hz" if a is not None else f"likely {r.scan_info.get('likely_preset')}")
            + f", step {v:.3g} rad"
            for t, a, v, r in zip(targets, fl, steps, results, strict=True)
        )
        raise TlsnoiseError(
            f"the targets were scanned at different laser measuring frequencies ({listing}): one "
            "instrument model needs one setting; give --f-laser if they share one, else analyse each "
            "setting on its own (tlsnoise calibrate compares them)",
            field="f_laser",
        )
    names = [t.name or f"{Path(t.path).name}#{i}" for i, t in enumerate(targets)]
    (progress or (lambda _m: None))("sources")
    prior = kw.get("prior") or PolarPrior()
    if kw.get("rescale_prior"):
        # one scale for all targets: the points-weighted mean of their sigma0^2
        f2 = [r.options["prior_rescale"]["factor"] ** 2 for r in results]
        n = [r.plane.n_points for r in results]
        prior = prior.scaled(float(np.sqrt(np.average(f2, weights=n))))
    fit, err = source_fit([r.plane for r in results], prior, range_model, names)
    summaries = tuple(r.target_summary(nm) for r, nm in zip(results, names, strict=True))
    first = results[0]
    options = dict(
        first.options,
        range_model=range_model,
        targets=[
            {
                "file": t.path,
                "scan_index": t.scan_index,
                "region": (t.region or Region()).to_dict(),
                "name": nm,
            }
            for t, nm in zip(targets, names, strict=True)
        ],
    )

    return replace(first, options=options, sources=fit, source_error=err, targets=summaries)


def coordinate_step(xyz: np.ndarray, sample: int = 200_000) -> float:
    """The finest step of the coordinates [m]: the smallest positive difference between sorted
    distinct values of each coordinate in a sample of the points (the file's quantisation, e.g.
    1e-6 m for six decimals), and at least 4 float64 epsilons of the largest coordinate."""
    pts = np.asarray(xyz, float)[:sample]
    steps = []
    for k in range(pts.shape[1] if pts.ndim == 2 else 0):
        d = np.diff(np.unique(pts[:, k]))
        if d.size:
            steps.append(float(d.min()))
    floor = 4 * np.finfo(float).eps * float(np.abs(pts).max(initial=1.0))
    return max(min(steps, default=floor), floor)


def check_not_rounding(xyz: np.ndarray, normal: np.ndarray, d: float, source: str | None = None) -> None:
    """Refuse a target whose residuals are at the rounding level of its coordinates.

    A scan of an exactly planar target (a synthetic file, coordinates projected onto the plane) has
    orthogonal residuals of the order of the coordinates' quantisation ``q`` (uniform rounding:
    ``q / sqrt(12)``); its "noise" is rounding, and every estimate would describe the file format.
    The robust scale ``1.4826 med|e|`` of the orthogonal residuals must exceed ``3 q / sqrt(12)``.
    """
    e = np.asarray(xyz, float) @ np.asarray(normal, float) - float(d)
    scale = 1.4826 * float(np.median(np.abs(e))) if e.size else 0.0
    q = coordinate_step(xyz)
    if scale <= 3 * q / np.sqrt(12):
        raise TlsnoiseError(
            f"the residuals of the plane are at the rounding level of the coordinates (robust scale "
            f"{scale:.2g} m against a coordinate step of {q:.2g} m): the target carries no measurement "
            "noise to characterise (an exactly planar or synthetic scan?)",
            path=source,
        )


def _characterize_chunk(
    args: tuple[dict[str, list[np.ndarray]], float | None, dict[str, Any]],
) -> Characterization:
    series, f_laser, kw = args
    return characterize(series, f_laser, **kw)


CHUNK_SERIES_MAX = 25_000  # series per chunk: many short lines still make several chunks


def line_chunks(lengths: np.ndarray, chunk_lines: int | None, chunk_samples: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of consecutive chunks of series: ``chunk_lines`` series each when given, else
    as many series as fill about ``chunk_samples`` samples, at most :data:`CHUNK_SERIES_MAX`
    (batches large enough to amortise the
    per-batch work, small enough to bound memory)."""
    n = int(lengths.size)
    if chunk_lines is not None:
        if chunk_lines < 1:
            raise TlsnoiseError(f"chunk_lines must be >= 1, got {chunk_lines}", field="chunk_lines")
        return [(a, min(n, a + chunk_lines)) for a in range(0, n, chunk_lines)]
    if chunk_samples < 1:
        raise TlsnoiseError(f"chunk_samples must be >= 1, got {chunk_samples}", field="chunk_samples")
    out = []
    a = 0
    cum = np.cumsum(lengths)
    while a < n:
        base = cum[a - 1] if a else 0
        b = int(np.searchsorted(cum, base + chunk_samples, side="right"))
        b = min(max(b, a + 1), a + CHUNK_SERIES_MAX)
        out.append((a, min(b, n)))
        a = b
    return out


AUTO_PROCESSES_SAMPLES = 2_000_000
AUTO_PROCESSES_SERIES = 20_000  # many short series: the per-series work pays for a pool too


def resolve_executor(executor: str, n_samples: int, scheduler: str | None = None, n_series: int = 0) -> str:
    """``"auto"``: Dask when a ``scheduler`` is named; else local processes when there are several
    CPUs and more than :data:`AUTO_PROCESSES_SAMPLES` samples or :data:`AUTO_PROCESSES_SERIES`
    series (where a pool pays off), else serial.
    A ``scheduler`` with another executor is an error."""
    from .executors import EXECUTORS

    if executor not in EXECUTORS:
        raise TlsnoiseError(f"executor must be one of {EXECUTORS}, got {executor!r}", field="executor")
    if scheduler and executor not in ("auto", "dask"):
        raise TlsnoiseError(
            f"a Dask scheduler address needs --executor dask (got {executor!r})", field="scheduler"
        )
    if executor != "auto":
        return executor
    if scheduler:
        return "dask"
    cpus = os.cpu_count() or 1
    big = n_samples > AUTO_PROCESSES_SAMPLES or n_series > AUTO_PROCESSES_SERIES
    return "processes" if cpus > 1 and big else "serial"


def characterize_lines(
    series: LineSeries,
    f_laser: float | None,
    executor: str = "auto",
    scheduler: str | None = None,
    chunk_lines: int | None = None,
    chunk_samples: int = 1_000_000,
    **kw: Any,
) -> Characterization:
    """Noise characterisation of every line, in chunks (:func:`line_chunks`), on an executor.

    The numbers do not depend on the executor or the chunks (every estimator treats each series on
    its own; see :func:`tlsnoise.noise.estimators.batching.bucket_width`).
    """
    from .executors import concat_results, run_chunks

    data = {c: series.channel(c) for c in CHANNELS}
    executor = resolve_executor(executor, int(series.lengths.sum()), scheduler, len(series.segments))
    if executor != "serial":
        kw.setdefault("threads", 1)  # one thread per worker: the workers are the parallelism
    from ..progress import reporter

    bounds = line_chunks(series.lengths, chunk_lines, chunk_samples)
    reporter().start("noise", total=len(bounds), unit="chunks")
    if len(bounds) == 1 and executor != "dask":  # a named Dask cluster is used even for one chunk
        out = characterize(data, f_laser, **kw)
        reporter().advance(1)
        return out
    chunks = [({c: v[a:b] for c, v in data.items()}, f_laser, kw) for a, b in bounds]
    parts = run_chunks(_characterize_chunk, chunks, executor, scheduler)
    return concat_results(parts)
