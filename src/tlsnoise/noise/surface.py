"""A repeatable surface term, separated from the noise by repeated scans of one unmoved target.

A real target is not a plane: its unevenness (roughness, warping, a floor's undulation) moves every
point along the normal by ``h(x)``, the same in every scan of the unmoved target from the unmoved
scanner, where the same grid cells see the same spots.  On one scan ``h`` and noise that runs on in
time both correlate the misclosures across lines, and cannot be told apart.  With ``K`` repeats on
the same cells, ``w_k(c) = h(c) + e_k(c)`` with ``e_k`` independent between scans:

- the Helmert contrasts ``z_k = (w_1 + ... + w_k - k w_(k+1)) / sqrt(k (k + 1))``, ``k = 1 .. K - 1``,
  are free of ``h`` and independent, each with the noise covariance of one scan: the source fit
  runs on them (each contrast a scan of its own);
- the products of two different repeats estimate the surface's covariance alone:
  ``C_h(delta) = E[w_k(c) w_l(c + delta)]``, ``k != l`` (the noise cancels in expectation), averaged
  over the pairs and the cells by one two-dimensional FFT over (line, row);
- a Gaussian-process surface ``C_h(d) = sigma_h^2 exp(-d^2 / (2 l^2))`` (``d`` the distance on the
  target between the two cells, from the grid's mean steps) is fitted to it by weighted least
  squares (the weights the pairs' counts), ``sigma_h``'s standard error by a jackknife over ten
  blocks of lines.

Each repeat's plane is fitted to its own points, so the plane's share of the surface is out of
``w_k``: the surface term describes the target's departure from its best plane.  A surface common
to two epochs cancels in the deformation test's difference where both see it on the same cells.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["MIN_SHARED", "Repeats", "SurfaceTerm", "attribution", "common_cells", "fit_surface", "helmert"]

MIN_SHARED = 0.5  # repeats must share at least this share of each one's cells
JACKKNIFE_BLOCKS = 10
DETECT_Z = 2.0  # sigma_h^2 over its SE above which the surface is reported as detected


@dataclass(frozen=True)
class Repeats:
    """The misclosures of ``K`` repeated scans on the cells they share (sorted by line, then row)."""

    cols: NDArray[np.int64]
    rows: NDArray[np.int64]
    W: NDArray[np.float64]  # (K, m)
    B: NDArray[np.float64]  # (m, 3): the repeats' mean condition Jacobian
    intensity: NDArray[np.float64] | None
    steps: NDArray[np.float64]  # (2, 3): the mean step on the target per line and per row [m]
    names: tuple[str, ...] = ()
    overlap: tuple[float, ...] = ()  # each repeat's share of its cells that the repeats share
    misalignment: float = 0.0  # median angular distance of the paired cells [angular steps]

    @property
    def K(self) -> int:
        return int(self.W.shape[0])


def common_cells(misclosures: list[Any], names: tuple[str, ...] = ()) -> Repeats:
    """The cells every repeat has (``misclosures[k]``: ``cols, rows, w, B, intensity, steps`` and
    ``directions`` of one scan's inliers, :class:`~tlsnoise.extraction.target.Misclosures`), paired
    by direction: each cell of the first repeat with the point of every other repeat nearest to its
    direction, within half an angular step (by grid index where the directions are not known).
    Raises when a repeat shares less than :data:`MIN_SHARED` of its cells with the others, or when
    the repeats' planes differ (by more than :data:`MAX_TILT_RAD` or :data:`MAX_OFFSET_M`): then
    they are not repeated scans of one unmoved target.  ``Repeats.overlap`` and
    ``Repeats.misalignment`` say how much the repeats share and how far the paired directions lie
    apart."""
    if len(misclosures) < 2:
        raise TlsnoiseError("a surface term needs at least two repeated scans", field="repeat")
    who = [names[i] if i < len(names) else f"repeat {i + 1}" for i in range(len(misclosures))]
    by_direction = all(getattr(mc, "directions", None) is not None for mc in misclosures)
    pos, mis = _pair_by_direction(misclosures) if by_direction else (_pair_by_index(misclosures), 0.0)
    m = pos[0].size
    overlap = tuple(m / max(len(mc.w), 1) for mc in misclosures)
    for i, share in enumerate(overlap):
        if share < MIN_SHARED:
            raise TlsnoiseError(
                f"{who[i]} shares {100 * share:.0f} % of its {len(misclosures[i].w)} cells with the other "
                f"repeats (at least {100 * MIN_SHARED:.0f} % expected): not repeated scans of one unmoved "
                "target from one scanner position",
                field="repeat",
            )
    _check_same_plane(misclosures, who)
    W = [np.asarray(mc.w, float)[p] for mc, p in zip(misclosures, pos, strict=True)]
    B = [np.asarray(mc.B, float)[p] for mc, p in zip(misclosures, pos, strict=True)]
    mc0 = misclosures[0]
    inten = None if mc0.intensity is None else np.asarray(mc0.intensity, float)[pos[0]]
    cols = np.asarray(mc0.cols, np.int64)[pos[0]]
    rows = np.asarray(mc0.rows, np.int64)[pos[0]]
    _check_independent(np.array(W), who)
    steps = [mc.steps for mc in misclosures if getattr(mc, "steps", None) is not None]
    if not steps:
        raise TlsnoiseError("the repeats' misclosures carry no grid steps", field="repeat")
    return Repeats(
        cols, rows, np.array(W), np.mean(B, axis=0), inten, np.mean(steps, axis=0), tuple(names), overlap, mis
    )


SAME_NOISE = 0.1  # contrasts' robust scale below this share of the misclosures': the same noise twice


def _check_independent(W: NDArray[np.float64], who: list[str]) -> None:
    """Repeats whose paired misclosures hardly differ carry the same noise (one scan written twice,
    re-rounded): their contrasts would hold the rounding, not the noise."""
    scale = lambda x: 1.4826 * float(np.median(np.abs(x - np.median(x))))  # noqa: E731
    ref = scale(W[0])
    for i in range(1, W.shape[0]):
        c = scale((W[i] - W[0]) / math.sqrt(2.0))
        if ref > 0 and c < SAME_NOISE * ref:
            raise TlsnoiseError(
                f"{who[i]} and {who[0]} carry the same noise (the scale of their difference is "
                f"{100 * c / ref:.2g} % of their misclosures'): one scan written twice (re-rounded?), not "
                "independent repeats; give each scan once",
                field="repeat",
            )


MAX_TILT_RAD = math.radians(1.0)  # repeats' planes further apart than this are different targets
MAX_OFFSET_M = 0.01


def _check_same_plane(misclosures: list[Any], who: list[str]) -> None:
    """The repeats' planes agree: one unmoved target, not another one seen in the same directions."""
    n0, d0 = getattr(misclosures[0], "normal", None), getattr(misclosures[0], "d", None)
    if n0 is None or d0 is None:
        return
    for i, mc in enumerate(misclosures[1:], start=1):
        if mc.normal is None or mc.d is None:
            continue
        tilt = math.acos(min(1.0, abs(float(np.dot(n0, mc.normal)))))
        off = abs(float(mc.d) - float(d0))
        if tilt > MAX_TILT_RAD or off > MAX_OFFSET_M:
            raise TlsnoiseError(
                f"{who[i]}'s plane lies {math.degrees(tilt):.2f} deg and {1e3 * off:.1f} mm from {who[0]}'s "
                f"(at most {math.degrees(MAX_TILT_RAD):g} deg and {1e3 * MAX_OFFSET_M:g} mm expected): not "
                "repeated scans of one unmoved target (analyse them as targets of their own, or with "
                "tlsnoise deform)",
                field="repeat",
            )


def _pair_by_index(misclosures: list[Any]) -> list[NDArray[np.int64]]:
    """Each repeat's indices of the cells (column, row) all of them have, in the first's order."""
    keys = [np.asarray(mc.cols, np.int64) * (1 << 32) + np.asarray(mc.rows, np.int64) for mc in misclosures]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    out = []
    for k in keys:
        order = np.argsort(k, kind="stable")
        out.append(order[np.searchsorted(k[order], common)])
    return out


def _pair_by_direction(misclosures: list[Any]) -> tuple[list[NDArray[np.int64]], float]:
    """Each repeat's indices of the points paired with the first repeat's cells by direction (the
    nearest within half the first's angular step), for the cells every repeat pairs; and the median
    angular distance of the pairs in units of that step."""
    from scipy.spatial import cKDTree

    def plane_coords(dirs: NDArray[np.float64], s: float) -> NDArray[np.float64]:
        return np.column_stack([dirs[:, 0], dirs[:, 1] * s])  # lam scaled to an angle on the sphere

    ref = np.asarray(misclosures[0].directions, float)
    s = math.sin(float(np.median(ref[:, 0]))) if ref.size else 1.0
    tree = cKDTree(plane_coords(ref, s))
    probe = plane_coords(ref[:: max(1, ref.shape[0] // 2000)], s)
    step = float(np.median(tree.query(probe, k=2)[0][:, 1])) if ref.shape[0] > 1 else 0.0
    if not step > 0:
        return _pair_by_index(misclosures), 0.0
    common = np.arange(ref.shape[0])
    pairs = []
    for mc in misclosures[1:]:
        dist, j = tree.query(
            plane_coords(np.asarray(mc.directions, float), s), distance_upper_bound=0.5 * step
        )
        ok = np.flatnonzero(np.isfinite(dist))
        ri, di = j[ok], dist[ok]
        order = np.lexsort((di, ri))  # one point per cell of the first repeat: the nearest
        ri, ki, di = ri[order], ok[order], di[order]
        first = np.r_[True, ri[1:] != ri[:-1]] if ri.size else np.zeros(0, bool)
        pairs.append((ri[first], ki[first], di[first]))
        common = np.intersect1d(common, ri[first])
    pos = [common]
    dists = []
    for ri, ki, di in pairs:
        at = np.searchsorted(ri, common)
        pos.append(ki[at])
        dists.append(di[at])
    mis = float(np.median(np.concatenate(dists))) / step if common.size else 0.0
    return pos, mis


def helmert(W: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(K - 1, m)`` Helmert contrasts of the ``K`` rows of ``W`` (module docstring): orthonormal,
    so independent noises of one covariance stay independent with that covariance, and a component
    common to all rows cancels.

    >>> helmert(np.array([[1.0, 2.0], [3.0, 2.0]])).round(6).tolist()
    [[-1.414214, 0.0]]
    """
    W = np.asarray(W, float)
    K = W.shape[0]
    out = np.empty((K - 1, W.shape[1]))
    csum = np.cumsum(W, axis=0)
    for k in range(1, K):
        out[k - 1] = (csum[k - 1] - k * W[k]) / math.sqrt(k * (k + 1))
    return out


@dataclass(frozen=True)
class SurfaceTerm:
    """The repeatable surface: ``sigma`` [m] and correlation ``length`` [m] of a Gaussian-process
    surface (``sigma^2 exp(-d^2 / (2 length^2))``), with ``se_sigma``; ``detected`` when
    ``sigma^2`` exceeds :data:`DETECT_Z` standard errors."""

    sigma: float
    se_sigma: float
    length: float
    detected: bool
    n_repeats: int
    n_cells: int
    covariogram: list[dict[str, float]] = field(default_factory=list)
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        f = lambda v: v if v is not None and math.isfinite(v) else None  # noqa: E731
        return {
            "sigma_m": f(self.sigma),
            "se_sigma_m": f(self.se_sigma),
            "length_m": f(self.length) if self.detected else None,
            "detected": self.detected,
            "covariance": "gaussian: sigma^2 exp(-d^2 / (2 length^2)), d on the target",
            "n_repeats": self.n_repeats,
            "n_cells": self.n_cells,
            "method": "products of different repeats on the same cells (the noise cancels), a Gaussian "
            "covariance fitted by weighted least squares; SE by a jackknife over 10 blocks of lines",
            "covariogram": self.covariogram,
            "note": self.note,
        }


def _cross_moments(rep: Repeats, cols: NDArray[np.bool_] | None = None):
    """``(sum of cross-repeat products, pair counts)`` per offset ``(dcol, drow)`` on the grid, by FFT;
    ``cols``: the cells used (a mask)."""
    use = np.ones(rep.cols.size, bool) if cols is None else cols
    c0 = rep.cols - rep.cols.min()
    r0 = rep.rows - rep.rows.min()
    L, n = int(c0.max()) + 1, int(r0.max()) + 1
    shape = (2 * L, 2 * n)
    M = np.zeros((L, n))
    M[c0[use], r0[use]] = 1.0
    S = np.zeros((L, n))
    S[c0[use], r0[use]] = rep.W[:, use].sum(axis=0)
    Fm = np.fft.rfft2(M, s=shape)
    Fs = np.fft.rfft2(S, s=shape)
    prod = np.fft.irfft2(np.conj(Fs) * Fs, s=shape)
    for k in range(rep.K):
        G = np.zeros((L, n))
        G[c0[use], r0[use]] = rep.W[k, use]
        Fg = np.fft.rfft2(G, s=shape)
        prod -= np.fft.irfft2(np.conj(Fg) * Fg, s=shape)
    cnt = np.fft.irfft2(np.conj(Fm) * Fm, s=shape)
    return prod, np.rint(cnt), (L, n)


def _offsets(L: int, n: int, max_c: int, max_r: int):
    dc = np.arange(-min(max_c, L - 1), min(max_c, L - 1) + 1)
    dr = np.arange(-min(max_r, n - 1), min(max_r, n - 1) + 1)
    return np.meshgrid(dc, dr, indexing="ij")


def _fit(prod, cnt, shape, K, uc, ur, d_max):
    L2, n2 = 2 * shape[0], 2 * shape[1]
    step = max(float(np.linalg.norm(uc)), float(np.linalg.norm(ur)), 1e-12)
    max_c = int(d_max / max(float(np.linalg.norm(uc)), 1e-12)) + 1
    max_r = int(d_max / max(float(np.linalg.norm(ur)), 1e-12)) + 1
    DC, DR = _offsets(shape[0], shape[1], max_c, max_r)
    p = prod[DC % L2, DR % n2]
    c = cnt[DC % L2, DR % n2]
    d = np.linalg.norm(DC[..., None] * uc + DR[..., None] * ur, axis=-1)
    ok = (c > 0) & (d <= d_max)
    cov = np.where(ok, p / np.maximum(c, 1) / (K * (K - 1)), 0.0)
    d, cov, wgt = d[ok], cov[ok], c[ok]
    best = (math.inf, 0.0, math.nan)
    for ell in np.geomspace(step, max(d_max, 2 * step), 60):
        g = np.exp(-0.5 * (d / ell) ** 2)
        s2 = max(float(np.sum(wgt * g * cov) / np.sum(wgt * g * g)), 0.0)
        sse = float(np.sum(wgt * (cov - s2 * g) ** 2))
        if sse < best[0]:
            best = (sse, s2, float(ell))
    # the covariance at offset 0: the surface's variance without any shape assumed
    s0 = float(cov[d == 0].mean()) if np.any(d == 0) else math.nan
    return best[1], best[2], s0, (d, cov, wgt)


def fit_surface(rep: Repeats, d_max: float | None = None) -> SurfaceTerm:
    """The surface term of ``rep`` (module docstring); ``d_max``: the largest distance fitted
    (default a third of the target's extent)."""
    if rep.K < 2:
        raise TlsnoiseError("a surface term needs at least two repeated scans", field="repeat")
    uc, ur = rep.steps[0], rep.steps[1]
    ext = max(
        float(np.linalg.norm(uc)) * float(np.ptp(rep.cols)),
        float(np.linalg.norm(ur)) * float(np.ptp(rep.rows)),
    )
    d_max = d_max if d_max is not None else ext / 3.0
    prod, cnt, shape = _cross_moments(rep)
    s2, ell, s0, (d, cov, wgt) = _fit(prod, cnt, shape, rep.K, uc, ur, d_max)
    # jackknife over blocks of lines, the shape held
    ucols = np.unique(rep.cols)
    blocks = np.array_split(ucols, min(JACKKNIFE_BLOCKS, ucols.size))
    jk = []
    for blk in blocks:
        keep = ~np.isin(rep.cols, blk)
        if keep.sum() < 10:
            continue
        pr, cn, sh = _cross_moments(rep, keep)
        s2j, *_ = _fit(pr, cn, sh, rep.K, uc, ur, d_max)
        jk.append(s2j)
    nb = len(jk)
    se_s2 = (
        math.sqrt((nb - 1) / nb * float(np.sum((np.array(jk) - np.mean(jk)) ** 2))) if nb > 1 else math.inf
    )
    detected = bool(s2 > DETECT_Z * se_s2)
    sigma = math.sqrt(s2)
    se_sigma = se_s2 / (2 * sigma) if sigma > 0 else math.sqrt(se_s2)
    edges = np.linspace(0.0, d_max, 9)
    gram = []
    for a, b in itertools.pairwise(edges):
        sel = (d >= a) & (d < b) if a > 0 else d < b
        if np.any(sel):
            gram.append(
                {
                    "d_m": float(np.average(d[sel], weights=wgt[sel])),
                    "covariance_m2": float(np.average(cov[sel], weights=wgt[sel])),
                    "pairs": float(wgt[sel].sum()),
                }
            )
    note = (
        f"a repeatable surface: sd {1e3 * sigma:.3f} +- {1e3 * se_sigma:.3f} mm, correlation length "
        f"{1e3 * ell:.1f} mm (from {rep.K} repeats on {rep.cols.size} shared cells)"
        if detected
        else f"no repeatable surface detected (sd {1e3 * sigma:.3f} +- {1e3 * se_sigma:.3f} mm from {rep.K} "
        f"repeats; the cross-repeat covariance at offset 0 is {s0:.3g} m^2)"
    )
    if rep.overlap:
        note += (
            f"; cells paired by direction: the repeats share {100 * min(rep.overlap):.0f} % or more of "
            f"their cells, paired directions {rep.misalignment:.2f} angular steps apart (median)"
        )
    return SurfaceTerm(sigma, se_sigma, ell, detected, rep.K, int(rep.cols.size), gram, note)


def _line_mean_p(cols: NDArray[np.int64], w: NDArray[np.float64]) -> tuple[float, float]:
    """Ljung-Box p and lag-1 autocorrelation of the line means of ``w`` (a level and a slope across
    the lines removed, as the plane does; scale-free)."""
    from .sources.across import ljung_box

    u, inv = np.unique(cols, return_inverse=True)
    m = np.bincount(inv, w) / np.bincount(inv)
    L = m.size
    if L < 10:
        return math.nan, math.nan
    X = np.stack([np.ones(L), u - u.mean()], 1)
    e = m - X @ np.linalg.lstsq(X, m, rcond=None)[0]
    _, _, p, r = ljung_box(e)
    return p, float(r[0])


def attribution(rep: Repeats, across: Any) -> dict[str, Any]:
    """Who correlates the lines: the test of independent lines on the repeats' mean misclosure
    (surface and noise) against the source fit's verdict on the contrasts (noise alone)."""
    from ..noise.sources.params import P_INDEPENDENT

    p_mean, r1 = _line_mean_p(rep.cols, rep.W.mean(axis=0))
    contrasts_ok = across is not None and (
        across.independent is not False
        or (
            across.time is not None
            and across.time.get("model") == "continuous"
            and (across.time.get("adequacy") or {}).get("p", 0.0) >= P_INDEPENDENT
        )
    )
    mean_rejects = math.isfinite(p_mean) and p_mean < P_INDEPENDENT
    if mean_rejects and contrasts_ok:
        verdict = (
            f"across lines: the scans' line means are correlated (p = {p_mean:.2g}, lag-1 {r1:+.2f}) and "
            "the correlation repeats from scan to scan: it is the target's surface; the noise itself "
            "(the contrasts) is described by the source model's time model"
        )
        who = "surface"
    elif mean_rejects:
        verdict = (
            f"across lines: the scans' line means are correlated (p = {p_mean:.2g}, lag-1 {r1:+.2f}) and "
            "so is the noise without the surface (the contrasts): noise or systematics that do not "
            "repeat correlate the lines, besides any surface"
        )
        who = "noise"
    else:
        verdict = (
            f"across lines: the scans' line means show no correlation the test sees (p = {p_mean:.2g}); "
            "nothing to attribute"
        )
        who = "none"
    return {"p_line_means_of_the_mean": p_mean, "lag1": r1, "attributed_to": who, "verdict": verdict}
