"""Target extraction and plane fit of a scan (docs/method.md, steps 2-5): the first half of ``analyze``.

``region -> LMedS outlier rejection -> Gauss-Helmert plane fit -> polar residuals on the grid ->
identifiability shares``.  Per-line residual series follow with
:func:`tlsnoise.extraction.residuals.line_series`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..geometry.ghm import PlaneFit, condition_rows, fit_plane_ghm
from ..geometry.polar import cartesian_to_polar, polar_jacobian
from ..scan import Scan
from ..units import ARCSEC
from .identifiability import Identifiability, ShareSums
from .lmeds import LMedSResult, lmeds_plane
from .residuals import CHANNELS, MAX_GAP, LineSeries, cartesian_to_polar_residuals, line_series_points
from .roi import Region, region_mask

__all__ = ["PlaneAnalysis", "Points", "PolarPrior", "extract_plane", "fit_points"]


@dataclass(frozen=True)
class PolarPrior:
    """Prior standard deviations of the polar observations (the stochastic model of the fit).

    ``s_r = a + b r`` [m]; ``s_phi``, ``s_lam`` [rad].  Defaults: 0.3 mm and 2 arcseconds, the order
    of magnitude of the datasheets of current phase-based scanners (override them with yours).
    """

    range_a: float = 0.3e-3
    range_b: float = 0.0
    phi: float = 2.0 * ARCSEC
    lam: float = 2.0 * ARCSEC

    def __post_init__(self) -> None:
        for name in ("range_a", "range_b", "phi", "lam"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise TlsnoiseError(f"expected a finite number [m or rad], got {v!r}", field=f"prior.{name}")
        if not (self.range_a > 0 and self.range_b >= 0 and self.phi > 0 and self.lam > 0):
            raise TlsnoiseError("prior standard deviations must be positive", field="sigma")

    def variances(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(m, 3)`` prior variances at ranges ``r``."""
        sr = self.range_a + self.range_b * np.asarray(r, float)
        return np.stack([sr * sr, np.full_like(sr, self.phi**2), np.full_like(sr, self.lam**2)], axis=1)

    def scaled(self, factor: float) -> PolarPrior:
        """Every standard deviation times ``factor`` (the prior's scale, e.g. ``sigma0``)."""
        f = float(factor)
        return PolarPrior(self.range_a * f, self.range_b * f, self.phi * f, self.lam * f)

    def to_dict(self) -> dict:
        """The prior standard deviations [m, rad] as plain numbers."""
        return {
            "range_a_m": self.range_a,
            "range_b": self.range_b,
            "phi_rad": self.phi,
            "lam_rad": self.lam,
        }


@dataclass(frozen=True)
class Points:
    """The points of a region of interest, compact: grid cell and coordinates, in line-major order.

    Attributes
    ----------
    shape
        ``(n_cols, n_rows)`` of the scan grid.
    cols, rows
        Grid cell of each point (sorted by column, then row: the time order of each line).
    xyz
        ``(m, 3)`` coordinates [m] in the scanner frame.
    intensity
        ``(m,)`` intensities as in the file (NaN where unknown), or ``None``.
    """

    shape: tuple[int, int]
    cols: NDArray[np.int32]
    rows: NDArray[np.int32]
    xyz: NDArray[np.float64]
    intensity: NDArray[np.float64] | None = None

    @classmethod
    def from_mask(cls, scan: Scan, mask: NDArray[np.bool_]) -> Points:
        """The points of ``scan`` in the cells of ``mask``."""
        cols, rows = np.nonzero(mask)
        return cls(
            scan.shape,
            cols.astype(np.int32),
            rows.astype(np.int32),
            scan.xyz[cols, rows],
            scan.intensity[cols, rows],
        )

    @property
    def size(self) -> int:
        return int(self.cols.size)


SOURCE_CUT = 4.0  # the source model's points: |misclosure| <= SOURCE_CUT robust scales


@dataclass(frozen=True)
class Misclosures:
    """The points of the region within :data:`SOURCE_CUT` robust scales of the fitted plane.

    The source model needs the noise untruncated: the LMedS cut at 2.5 scales (right for the plane)
    would remove about 9 % of the variance of Gaussian noise; at 4 scales 0.1 %.

    Attributes
    ----------
    cols, rows
        Grid cell of each point, line-major.
    B
        ``(m, 3)`` condition Jacobian at the observations.
    w
        ``(m,)`` misclosures ``n^T P(l) - d`` at the fitted plane [m].
    intensity
        ``(m,)`` intensities or ``None``.
    scale
        The robust scale ``1.4826 med |w|`` of the region's misclosures [m].
    steps, directions
        The mean step on the target per line and per row [m]; each point's ``phi, lam`` [rad]
        (repeated scans are paired by direction, :func:`tlsnoise.noise.surface.common_cells`).
    normal, d
        The plane the misclosures are taken at.
    """

    cols: NDArray[np.int32]
    rows: NDArray[np.int32]
    B: NDArray[np.float64]
    w: NDArray[np.float64]
    intensity: NDArray[np.float64] | None
    scale: float
    steps: NDArray[np.float64] | None = None  # (2, 3): the mean step on the target per line, per row [m]
    directions: NDArray[np.float64] | None = None  # (m, 2): phi, lam of each point [rad]
    normal: NDArray[np.float64] | None = None  # the plane the misclosures are taken at
    d: float | None = None


def grid_steps(cols: NDArray, rows: NDArray, xyz: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``(2, 3)``: the mean step on the target from one line to the next and from one row to the next
    (least squares of the points on their cells; ``None`` with fewer than three points)."""
    if cols.size < 3:
        return None
    X = np.stack([np.ones(cols.size), np.asarray(cols, float), np.asarray(rows, float)], 1)
    coef, *_ = np.linalg.lstsq(X, np.asarray(xyz, float), rcond=None)
    return coef[1:3]


READMIT = 4.0  # points within 4 robust scales of the rigorous fit stay (Gaussian: all but 6e-5)


def _readmitted(
    points: Points, fit: PlaneFit, prior: PolarPrior, chunk: int = 1 << 18, polar: NDArray | None = None
) -> NDArray[np.bool_]:
    """The region's points whose misclosure ``n^T x - d`` at the Gauss-Helmert plane lies within
    ``READMIT`` robust scales: each misclosure standardised by its prior standard deviation
    ``sqrt(sum_j B_j^2 var_j)``, the scale 1.4826 times the median of their absolute values (not
    inflated by the outliers it is to exclude, unlike ``sigma0``)."""
    xyz = points.xyz
    u = np.empty(xyz.shape[0])
    for a in range(0, xyz.shape[0], chunk):
        b = min(xyz.shape[0], a + chunk)
        w = xyz[a:b] @ fit.normal - fit.d
        lp = polar[a:b] if polar is not None else np.stack(cartesian_to_polar(xyz[a:b]), axis=1)
        _, B = condition_rows("polar", lp, fit.normal)
        u[a:b] = w / np.sqrt(np.sum(B * B * prior.variances(lp[:, 0]), axis=1))
    scale = 1.4826 * float(np.median(np.abs(u)))
    return np.abs(u) <= READMIT * scale


MAX_CLASS_SCALE_RATIO = 5.0  # two intensity classes are fields of one target only within this
# ratio of their robust scales and this many (larger) scales apart: else one class is the outliers
MAX_CLASS_OFFSET = 4.0


def _class_centres(w: NDArray[np.float64], dark: NDArray[np.bool_]) -> list[tuple[float, float]]:
    out = []
    for c in (dark, ~dark):
        m = float(np.median(w[c]))
        out.append((m, 1.4826 * float(np.median(np.abs(w[c] - m)))))
    return out


def fields_of_one_target(w: NDArray[np.float64], dark: NDArray[np.bool_]) -> bool:
    """Whether two intensity classes of misclosures ``w`` are fields of one target: their robust
    scales within :data:`MAX_CLASS_SCALE_RATIO` of each other and their centres within
    :data:`MAX_CLASS_OFFSET` of the larger scale (not, e.g., a disc of outliers of another
    intensity)."""
    (m0, s0), (m1, s1) = _class_centres(w, dark)
    lo, hi = min(s0, s1), max(s0, s1)
    return lo > 0 and hi / lo <= MAX_CLASS_SCALE_RATIO and abs(m0 - m1) <= MAX_CLASS_OFFSET * hi


def class_cut(
    w: NDArray[np.float64], dark: NDArray[np.bool_], cut: float, keep: NDArray[np.bool_]
) -> NDArray:
    """The points kept of two intensity classes, each within ``cut`` robust scales of its own
    centre, where they are :func:`fields_of_one_target`; ``keep`` (the one-class cut) otherwise."""
    if not fields_of_one_target(w, dark):
        return keep
    out = keep.copy()
    for c, (m, s_c) in zip((dark, ~dark), _class_centres(w, dark), strict=True):
        out[c] = np.abs(w[c] - m) <= cut * s_c
    return out


def misclosures(
    points: Points,
    normal: NDArray[np.float64],
    d: float,
    cut: float | None = SOURCE_CUT,
    polar: NDArray[np.float64] | None = None,
) -> Misclosures:
    """The :class:`Misclosures` of the region's points at the plane ``(normal, d)`` (``cut=None``: all;
    ``polar``: the points' polar coordinates ``(m, 3)`` where already computed).  On a target of dark
    and bright fields (:func:`tlsnoise.extraction.intensity.intensity_classes`) each class is cut
    about its own centre at its own robust scale: the noisier, offset dark fields are not truncated
    at the bright fields' scale."""
    w = points.xyz @ normal - d
    scale = 1.4826 * float(np.median(np.abs(w))) if w.size else 0.0
    keep = np.abs(w) <= cut * scale if cut is not None else np.ones(w.size, bool)
    if cut is not None and points.intensity is not None:
        from .intensity import intensity_classes

        cls = intensity_classes(points.intensity, points.cols, points.rows)
        if cls is not None:  # dark and bright fields: each cut about its own centre at its own scale
            keep = class_cut(w, cls[0], cut, keep)
    l = polar[keep] if polar is not None else np.stack(cartesian_to_polar(points.xyz[keep]), axis=1)
    _, B = condition_rows("polar", l, normal)
    inten = None if points.intensity is None else points.intensity[keep]
    steps = grid_steps(points.cols[keep], points.rows[keep], points.xyz[keep])
    return Misclosures(
        points.cols[keep], points.rows[keep], B, w[keep], inten, scale, steps, l[:, 1:3].copy(), normal, d
    )


@dataclass(frozen=True)
class PlaneAnalysis:
    """Everything from region to residuals, kept compact (one entry per inlier).

    Attributes
    ----------
    shape
        ``(n_cols, n_rows)`` of the scan grid.
    cols, rows
        Grid cells of the inliers (LMedS kept them), in line-major order.
    n_roi
        Points in the region of interest.
    lmeds
        The LMedS result (``None`` if outlier rejection was off; its per-point mask refers to the
        region's points).
    fit
        The Gauss-Helmert fit on the inliers.
    polar_residuals
        ``(m, 3)`` polar residuals ``v_r, v_phi, v_lam`` of the inliers.
    identifiability
        Shares of the noise sources per residual channel.
    prior, observations
        The prior model and the kind of observations used.
    roi
        ``(n_cols, n_rows)`` cells inside the region when the analysis started from a grid
        (``None`` for a streamed file).
    misclosures
        The input of the source model (:class:`Misclosures`).
    systematics
        ``{"intensity_offset": ...}`` on a target of dark and bright fields
        (:func:`~tlsnoise.extraction.intensity.intensity_offset`; already taken out of
        ``misclosures``), else ``None``.
    """

    shape: tuple[int, int]
    cols: NDArray[np.int32]
    rows: NDArray[np.int32]
    n_roi: int
    lmeds: LMedSResult | None
    fit: PlaneFit
    polar_residuals: NDArray[np.float64]
    identifiability: Identifiability
    prior: PolarPrior
    observations: str
    roi: NDArray[np.bool_] | None = None
    misclosures: Misclosures | None = None
    tilt_condition: float = float("nan")  # of the normal equations of the tilts (tilt_condition)
    # what the plane leaves systematic: the dark fields' range offset of a black/white target
    # (tlsnoise.extraction.intensity.intensity_offset), taken out of ``misclosures``; None: none
    systematics: dict[str, Any] | None = None

    @property
    def inliers(self) -> NDArray[np.bool_]:
        """``(n_cols, n_rows)`` cells kept by LMedS (built on request)."""
        g = np.zeros(self.shape, bool)
        g[self.cols, self.rows] = True
        return g

    @property
    def residuals(self) -> dict[str, NDArray[np.float64]]:
        """``{"r", "phi", "lam"}``: ``(n_cols, n_rows)`` residual grids, NaN outside the inliers
        (built on request)."""
        grids = {}
        for i, c in enumerate(CHANNELS):
            g = np.full(self.shape, np.nan)
            g[self.cols, self.rows] = self.polar_residuals[:, i]
            grids[c] = g
        return grids

    def prior_check(self) -> dict:
        """Is the prior's scale right?  ``sigma0`` against its 95 % interval for a right prior and
        independent residuals (:meth:`~tlsnoise.geometry.ghm.PlaneFit.sigma0_ci95`), and the range
        noise the data imply when the angles' prior is right (``sigma0`` times the prior's).

        ``rescale`` is True when ``sigma0`` is outside the interval *and* more than 20 % from 1: the
        outlier cut of LMedS trims the residuals (``sigma0`` a few % below 1 on simulated scans with
        the true prior) and correlated noise widens the interval, so smaller departures say little.
        """
        lo, hi = self.fit.sigma0_ci95()
        s0 = self.fit.sigma0
        return {
            "sigma0": s0,
            "ci95": [lo, hi],
            "consistent": bool(lo <= s0 <= hi),
            "rescale": bool(not lo <= s0 <= hi and abs(s0 - 1.0) > 0.2),
            "implied_range_a_m": s0 * self.prior.range_a,
        }

    def series(
        self, policy: str = "keep", min_length: int = 128, detrend: str = "constant", max_gap: int = MAX_GAP
    ) -> LineSeries:
        """Residual series per line (docs/method.md, step 5;
        :func:`~tlsnoise.extraction.residuals.line_series_points`)."""
        values = {c: self.polar_residuals[:, i] for i, c in enumerate(CHANNELS)}
        return line_series_points(
            self.cols, self.rows, values, self.shape[0], policy, min_length, detrend, max_gap
        )

    @property
    def n_points(self) -> int:
        return int(self.cols.size)

    @property
    def n_outliers(self) -> int:
        return int(self.n_roi - self.cols.size)


def extract_plane(
    scan: Scan,
    region: Region | None = None,
    prior: PolarPrior | None = None,
    observations: str = "polar",
    outlier_share: float = 0.5,
    reject_outliers: bool = True,
    seed: int = 0,
    max_scale_ratio: float = 20.0,
) -> PlaneAnalysis:
    """Region -> LMedS -> Gauss-Helmert plane -> polar residuals -> identifiability.

    Parameters
    ----------
    scan
        The scan (scanner frame).
    region
        Region of interest (default: every valid cell).
    prior, observations, outlier_share, reject_outliers, seed, max_scale_ratio
        See :func:`fit_points`.
    """
    roi = region_mask(scan, region, seed)
    return fit_points(
        Points.from_mask(scan, roi),
        prior,
        observations,
        outlier_share,
        reject_outliers,
        seed,
        max_scale_ratio,
        roi=roi,
    )


# the fewest scanning lines and rows a region must span: one line (or row) is one curve on the plane
MIN_SPAN = 3


def fit_points(
    points: Points,
    prior: PolarPrior | None = None,
    observations: str = "polar",
    outlier_share: float = 0.5,
    reject_outliers: bool = True,
    seed: int = 0,
    max_scale_ratio: float = 20.0,
    roi: NDArray[np.bool_] | None = None,
    chunk: int = 1 << 18,
    keep_misclosures: bool = True,
) -> PlaneAnalysis:
    """LMedS -> Gauss-Helmert plane -> polar residuals -> identifiability, on the points of a region.

    Parameters
    ----------
    points
        The region's points (:class:`Points`).
    prior
        Prior standard deviations of the polar observations.
    observations
        ``"polar"`` (``r, phi, lam`` with the prior) or ``"cartesian"`` (``x, y, z`` with the prior
        propagated to full 3x3 blocks); residuals are returned in polar coordinates either way.
    outlier_share
        Assumed outlier share ``eps`` for the number of LMedS subsets.
    reject_outliers
        Run LMedS (default) or fit every point of the region.
    seed
        Seed of LMedS.
    max_scale_ratio
        LMedS breakdown check: when its robust scale ``s0`` exceeds this many times the prior
        orthogonal standard deviation of the points (median over at most 200,000 of them), no plane
        holds half of them (LMedS has fitted a slab through clutter) and an error asks for a tighter
        region.
    roi
        The region's grid mask, kept in the result when given.
    chunk
        Points per block in the plane fit and the identifiability sums (memory stays bounded by the
        compact arrays; no ``(m, 3, 3)`` table is formed for polar observations).
    keep_misclosures
        Keep the :class:`Misclosures` of the region for the source model.
    """
    prior = prior or PolarPrior()
    if observations not in ("polar", "cartesian"):
        raise TlsnoiseError(
            f"observations must be 'polar' or 'cartesian', got {observations!r}", field="observations"
        )
    pts = points.xyz
    m0 = pts.shape[0]
    if m0 == 0:
        raise TlsnoiseError("the scan holds no valid point (every cell is a no-return)", field="region")
    if m0 < 10:
        raise TlsnoiseError(
            f"the region holds only {m0} points; a plane fit needs at least 10", field="region"
        )
    lm = None
    x0 = None
    keep = None
    cols, rows = points.cols, points.rows
    n_lines, n_rows = np.unique(cols).size, np.unique(rows).size
    if min(n_lines, n_rows) < MIN_SPAN:
        raise TlsnoiseError(
            f"the region spans {n_lines} scanning line(s) and {n_rows} row(s): its points lie (nearly) "
            f"on one curve, which does not determine a plane; it needs at least {MIN_SPAN} of each "
            "(widen --cols/--rows, --lam/--phi or --box)",
            field="region",
        )
    if reject_outliers:
        lm = lmeds_plane(pts, eps=outlier_share, seed=seed)
        sub = pts[:: max(1, m0 // 200_000)]
        l0 = np.stack(cartesian_to_polar(sub), axis=1)
        _, B0 = condition_rows("polar", l0, lm.normal)
        prior_sd = float(np.median(np.sqrt(np.sum(B0 * B0 * prior.variances(l0[:, 0]), axis=1))))
        if lm.s0 > max_scale_ratio * prior_sd:
            raise TlsnoiseError(
                f"LMedS breaks down: the best plane is {1000 * lm.s0:.3g} mm thick (robust scale), "
                f"{lm.s0 / prior_sd:.0f} times the prior noise ({1000 * prior_sd:.2g} mm), so no plane "
                "holds half of the points; choose a tighter region of interest (--cols/--rows, "
                "--lam/--phi or --box) or a larger --sigma-range",
                field="region",
            )
        keep = lm.inliers
        x0 = (lm.normal, lm.d)
        cols, rows, pts = cols[keep], rows[keep], pts[keep]
    # the polar coordinates of every point of the region, once (the fit, the re-admission, the refit
    # and the misclosures take theirs from it)
    l_all = np.stack(cartesian_to_polar(points.xyz), axis=1) if observations == "polar" else None
    if l_all is None:
        l = np.stack(cartesian_to_polar(pts), axis=1)
    else:
        l = l_all if keep is None else l_all[keep]
    # constant prior (range_b = 0): one (3,) block for every point instead of an (m, 3) table
    var = prior.variances(l[:, 0]) if prior.range_b else prior.variances(l[:1, 0])[0]
    if observations == "polar":
        del pts
        fit = fit_plane_ghm(l, var, "polar", x0=x0, chunk=chunk)
        if reject_outliers:
            # re-admission by the rigorous fit: the LMedS cut (2.5 robust scales) also removes
            # 1-2 % of good points and cuts the lines there; keep every point of the region whose
            # standardised misclosure at the Gauss-Helmert plane lies within READMIT robust scales,
            # and refit once if the set changed
            keep2 = _readmitted(points, fit, prior, polar=l_all)
            if not np.array_equal(keep2, keep):
                keep = keep2
                cols, rows = points.cols[keep], points.rows[keep]
                l = l_all[keep]
                var = prior.variances(l[:, 0]) if prior.range_b else prior.variances(l[:1, 0])[0]
                fit = fit_plane_ghm(l, var, "polar", x0=(fit.normal, fit.d), chunk=chunk)
        vpol = fit.residuals
        adjusted = l  # identifiability at l + v, block by block below
    else:
        vb = np.broadcast_to(var, l.shape)
        J = polar_jacobian(l[:, 0], l[:, 1], l[:, 2])
        Qc = np.einsum("mij,mj,mkj->mik", J, vb, J)
        fit = fit_plane_ghm(pts, Qc, "cartesian", x0=x0)
        vpol = cartesian_to_polar_residuals(pts, fit.residuals)
        adjusted = None
    acc = ShareSums()
    for a in range(0, l.shape[0], chunk):
        b = min(l.shape[0], a + chunk)
        lt = l[a:b] + vpol[a:b] if adjusted is not None else l[a:b]
        _, B = condition_rows("polar", lt, fit.normal)
        acc.add(B, var if var.ndim == 1 else var[a:b], cols[a:b])
    ident = acc.result()
    mc = (
        misclosures(points, fit.normal, fit.d, SOURCE_CUT if reject_outliers else None, polar=l_all)
        if keep_misclosures
        else None
    )
    del l_all
    systematics = None
    if mc is not None and mc.intensity is not None:
        from .intensity import correct_misclosures, intensity_offset

        off = intensity_offset(mc)
        if off is not None:
            systematics = {"intensity_offset": off}
            mc = correct_misclosures(mc, off)
    sel = keep if reject_outliers else None
    return PlaneAnalysis(
        points.shape,
        cols,
        rows,
        m0,
        lm,
        fit,
        vpol,
        ident,
        prior,
        observations,
        roi,
        mc,
        tilt_condition=tilt_condition(points.xyz, fit.normal, sel, chunk),
        systematics=systematics,
    )


def tilt_condition(
    xyz: NDArray[np.float64],
    normal: NDArray[np.float64],
    keep: NDArray[np.bool_] | None = None,
    chunk: int = 1 << 20,
) -> float:
    """The condition number of a plane's normal equations for its two tilts, the points centred and
    unweighted: the ratio of the larger to the smaller spread of the points in the plane (the two
    non-zero eigenvalues of their scatter projected on the plane).  1 for a round patch; the ratio of
    the squared side lengths for a rectangle; infinite for collinear points.

    >>> g = np.stack(np.meshgrid(np.arange(4.0), np.arange(2.0), indexing="ij"), -1).reshape(-1, 2)
    >>> round(tilt_condition(np.c_[np.full(8, 5.0), g], np.array([1.0, 0, 0])), 6)
    5.0
    """
    m, s1, s2 = 0, np.zeros(3), np.zeros((3, 3))
    for a in range(0, xyz.shape[0], chunk):
        x = xyz[a : a + chunk] if keep is None else xyz[a : a + chunk][keep[a : a + chunk]]
        m += x.shape[0]
        s1 += x.sum(axis=0)
        s2 += x.T @ x
    if m < 3:
        return float("inf")
    c = s1 / m
    S = s2 / m - np.outer(c, c)
    T = np.eye(3) - np.outer(normal, normal)
    ev = np.sort(np.linalg.eigvalsh(T @ S @ T))[::-1]  # two spreads, then ~0 along the normal
    return float(ev[0] / ev[1]) if ev[1] > 1e-15 * max(ev[0], 1e-300) else float("inf")
