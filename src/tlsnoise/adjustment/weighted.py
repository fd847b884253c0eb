"""Weighted adjustment with the fully populated covariance per line (docs/method.md, step 10).

The plane is fitted twice on the same inliers: with the fully populated ``Q`` of the stochastic model
(per line, :class:`~tlsnoise.model.observation.LineBlockCovariance`) and with its diagonal (the same
variances, no correlation).  Under the continuous time model the full fit keeps the per-line weights
and its covariance adds the correlation across lines
(:func:`~tlsnoise.model.propagation.fit_covariance`, the sandwich of
:mod:`tlsnoise.model.propagation`).  The ratio of their parameter standard deviations says how much
the diagonal model overstates the precision.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from ..extraction.roi import Region
from ..extraction.target import PlaneAnalysis, PolarPrior, extract_plane, grid_steps
from ..geometry.ghm import PlaneFit, fit_plane_ghm
from ..model.observation import LineBlockCovariance
from ..model.propagation import fit_covariance
from ..model.stochastic import StochasticModel
from ..scan import Scan

__all__ = ["WeightedFit", "fit_with_model", "inlier_observations", "precision_ratio", "weighted_plane_fit"]


def precision_ratio(full: NDArray[np.float64], diag: NDArray[np.float64]) -> dict[str, float]:
    """``sd_full / sd_diag`` of the distance ``d`` and of the tilt of the normal.

    The tilt standard deviation is ``sqrt(trace Sigma_nn)`` (the normal's covariance has rank 2).
    """
    return {
        "d": float(np.sqrt(full[3, 3] / diag[3, 3])),
        "tilt": float(np.sqrt(np.trace(full[:3, :3]) / np.trace(diag[:3, :3]))),
    }


@dataclass(frozen=True)
class WeightedFit:
    """Full-VCM and diagonal-VCM fits of the same inliers."""

    full: PlaneFit
    diagonal: PlaneFit
    plane: PlaneAnalysis
    centroid: NDArray[np.float64]

    @property
    def ratio(self) -> dict[str, float]:
        return precision_ratio(self.full.cov_apriori, self.diagonal.cov_apriori)

    def to_dict(self) -> dict:
        """Both fits, the precision ratio, the point and line counts and the centroid (``adjust --json``)."""

        def fit(f: PlaneFit) -> dict:
            return {
                "normal": f.normal.tolist(),
                "d": f.d,
                "cov": f.cov_apriori.tolist(),
                "sd_d": float(np.sqrt(f.cov_apriori[3, 3])),
                "sigma0": f.sigma0,
                "iterations": f.iterations,
                "converged": f.converged,
            }

        return {
            "full": fit(self.full),
            "diagonal": fit(self.diagonal),
            "precision_ratio": self.ratio,
            "n_points": self.plane.n_points,
            "n_lines": int(np.unique(np.nonzero(self.plane.inliers)[0]).size),
            "centroid": self.centroid.tolist(),
        }


def inlier_observations(plane: PlaneAnalysis, scan: Scan) -> tuple[NDArray, NDArray, NDArray[np.float64]]:
    """Line, row and ``(r, phi, lam)`` of the inliers of ``plane``, sorted by line, then row."""
    cols, rows = np.nonzero(plane.inliers)
    obs = np.stack([scan.r[cols, rows], scan.phi[cols, rows], scan.lam[cols, rows]], axis=1)
    return cols, rows, obs


def fit_with_model(
    plane: PlaneAnalysis, scan: Scan, model: StochasticModel, surface: bool = True
) -> tuple[PlaneFit, PlaneFit]:
    """Full and diagonal fits of the inliers of ``plane`` with the covariance of ``model``;
    ``surface``: the full fit's covariance carries the model's repeatable surface term too (``adjust``;
    ``deform`` leaves it out: it is common to the two epochs and cancels in their difference)."""
    cols, rows, obs = inlier_observations(plane, scan)
    x0 = (plane.fit.normal, plane.fit.d)
    var = np.array([model.channels[c].sigma ** 2 for c in ("r", "phi", "lam")])
    diag = fit_plane_ghm(obs, var, "polar", x0=x0)
    # hundreds of small per-line Cholesky factorisations: BLAS threads would only fight over the
    # cores (and with any other load on them), so BLAS runs on one thread here
    with threadpool_limits(1):
        full = fit_plane_ghm(obs, LineBlockCovariance(model, cols, rows), "polar", x0=x0)
        steps = (
            grid_steps(cols, rows, scan.xyz[cols, rows]) if surface and model.surface is not None else None
        )
        if model.time.continuous or steps is not None:
            # the same estimate; its covariance across lines (continuous time) and of the surface
            S = fit_covariance(full, obs, cols, rows, model, steps)
            full = replace(full, cov_apriori=S, cov_aposteriori=full.sigma0_2 * S, cov_lines=full.cov_apriori)
    return full, diag


def weighted_plane_fit(
    scan: Scan,
    model: StochasticModel,
    region: Region | None = None,
    seed: int = 0,
    reject_outliers: bool = True,
    surface: bool = True,
) -> WeightedFit:
    """Region -> LMedS -> full and diagonal Gauss-Helmert fits with the model's covariance."""
    prior = PolarPrior(
        model.channels["r"].sigma, 0.0, model.channels["phi"].sigma, model.channels["lam"].sigma
    )
    plane = extract_plane(scan, region, prior, seed=seed, reject_outliers=reject_outliers)
    full, diag = fit_with_model(plane, scan, model, surface)
    centroid = scan.xyz[plane.inliers].mean(axis=0)
    return WeightedFit(full, diag, plane, centroid)
