"""Target extraction and plane fit of a scan (SPEC sections 2 and 3): the first half of ``analyze``.

``region -> LMedS outlier rejection -> Gauss-Helmert plane fit -> polar residuals on the grid ->
identifiability shares``.  Per-line residual series follow with :func:`tlsnoise.residuals.line_series`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .errors import TlsnoiseError
from .geometry.ghm import PlaneFit, fit_plane_ghm
from .geometry.lmeds import LMedSResult, lmeds_plane
from .geometry.polar import cartesian_to_polar, polar_jacobian
from .geometry.roi import Region, region_mask
from .identifiability import Identifiability, identifiability
from .residuals import CHANNELS, LineSeries, cartesian_to_polar_residuals, line_series
from .scan import Scan
from .units import ARCSEC

__all__ = ["PlaneAnalysis", "PolarPrior", "extract_plane"]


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
        if not (self.range_a > 0 and self.range_b >= 0 and self.phi > 0 and self.lam > 0):
            raise TlsnoiseError("prior standard deviations must be positive", field="sigma")

    def variances(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(m, 3)`` prior variances at ranges ``r``."""
        sr = self.range_a + self.range_b * np.asarray(r, float)
        return np.stack([sr * sr, np.full_like(sr, self.phi**2), np.full_like(sr, self.lam**2)], axis=1)

    def to_dict(self) -> dict:
        return {
            "range_a_m": self.range_a,
            "range_b": self.range_b,
            "phi_rad": self.phi,
            "lam_rad": self.lam,
        }


@dataclass(frozen=True)
class PlaneAnalysis:
    """Everything from region to residual grids.

    Attributes
    ----------
    roi
        ``(n_cols, n_rows)`` cells inside the region.
    inliers
        ``(n_cols, n_rows)`` cells kept by LMedS.
    lmeds
        The LMedS result (``None`` if outlier rejection was off).
    fit
        The Gauss-Helmert fit on the inliers.
    residuals
        ``{"r", "phi", "lam"}``: ``(n_cols, n_rows)`` polar residual grids (NaN outside the inliers).
    identifiability
        Shares of the noise sources per residual channel.
    prior, observations
        The prior model and the kind of observations used.
    """

    roi: NDArray[np.bool_]
    inliers: NDArray[np.bool_]
    lmeds: LMedSResult | None
    fit: PlaneFit
    residuals: dict[str, NDArray[np.float64]]
    identifiability: Identifiability
    prior: PolarPrior
    observations: str

    def series(self, policy: str = "split", min_length: int = 128, detrend: str = "constant") -> LineSeries:
        """Residual series per line (SPEC section 3)."""
        return line_series(self.residuals, self.inliers, policy, min_length, detrend)

    @property
    def n_points(self) -> int:
        return int(self.inliers.sum())

    @property
    def n_outliers(self) -> int:
        return int(self.roi.sum() - self.inliers.sum())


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
        Seed of LMedS (and of the automatic plane detection).
    max_scale_ratio
        LMedS breakdown check: when its robust scale ``s0`` exceeds this many times the prior
        orthogonal standard deviation of the points, no plane holds half of them (LMedS has fitted a
        slab through clutter) and an error asks for a tighter region.
    """
    prior = prior or PolarPrior()
    if observations not in ("polar", "cartesian"):
        raise TlsnoiseError(
            f"observations must be 'polar' or 'cartesian', got {observations!r}", field="observations"
        )
    roi = region_mask(scan, region, seed)
    cols, rows = np.nonzero(roi)
    pts = scan.xyz[cols, rows]
    if pts.shape[0] == 0:
        raise TlsnoiseError("the scan holds no valid point (every cell is a no-return)", field="region")
    if pts.shape[0] < 10:
        raise TlsnoiseError(
            f"the region holds only {pts.shape[0]} points; a plane fit needs at least 10", field="region"
        )
    lm = None
    keep = np.ones(pts.shape[0], bool)
    x0 = None
    if reject_outliers:
        lm = lmeds_plane(pts, eps=outlier_share, seed=seed)
        r0, p0, l0 = cartesian_to_polar(pts)
        B0 = np.einsum("k,mkj->mj", lm.normal, polar_jacobian(r0, p0, l0))
        prior_sd = float(np.median(np.sqrt(np.sum(B0 * B0 * prior.variances(r0), axis=1))))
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
    inliers = np.zeros(scan.shape, bool)
    inliers[cols, rows] = True
    r, phi, lam = cartesian_to_polar(pts)
    var = prior.variances(r)
    J = polar_jacobian(r, phi, lam)
    if observations == "polar":
        fit = fit_plane_ghm(np.stack([r, phi, lam], axis=1), var, "polar", x0=x0)
        vpol = fit.residuals
        lt = np.stack([r, phi, lam], axis=1) + vpol
        Jt = polar_jacobian(lt[:, 0], lt[:, 1], lt[:, 2])
    else:
        Qc = np.einsum("mij,mj,mkj->mik", J, var, J)
        fit = fit_plane_ghm(pts, Qc, "cartesian", x0=x0)
        vpol = cartesian_to_polar_residuals(pts, fit.residuals)
        Jt = J
    grids = {}
    for i, c in enumerate(CHANNELS):
        g = np.full(scan.shape, np.nan)
        g[cols, rows] = vpol[:, i]
        grids[c] = g
    B = np.einsum("k,mkj->mj", fit.normal, Jt)
    ident = identifiability(B, var, cols)
    return PlaneAnalysis(roi, inliers, lm, fit, grids, ident, prior, observations)
