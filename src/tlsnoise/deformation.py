"""Deformation test between two epochs (Kermarrec & Hartmann 2021, Sec. 3.3; Pelzer 1971; Caspary 1990).

``D = x2 - x1`` with ``x = (n, d)``, ``Sigma_D = Sigma_x1 + Sigma_x2`` (rank 3 because ``n^T n = 1``),
``T = D^T Sigma_D^+ D`` against ``k = chi2_{u, 1 - alpha}`` with ``u = rank(Sigma_D)``: H0 (no deformation)
is accepted if ``T <= k``.  Run with the fully populated and with the diagonal covariance side by side:
with correlated noise the diagonal model rejects H0 far more often than alpha when nothing moved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import chdtrc, chdtri

from .adjustment import fit_with_model
from .covariance.models import StochasticModel
from .errors import TlsnoiseError
from .geometry.ghm import PlaneFit
from .geometry.roi import Region
from .scan import Scan
from .target import PolarPrior, extract_plane

__all__ = ["EpochComparison", "compare_epochs", "congruence_test", "normal_offset"]


def congruence_test(
    x1: NDArray[np.float64],
    cov1: NDArray[np.float64],
    x2: NDArray[np.float64],
    cov2: NDArray[np.float64],
    alpha: float = 0.05,
) -> dict[str, Any]:
    """``T = D^T Sigma_D^+ D`` with its chi-square quantile, p-value and decision."""
    if not 0.0 < alpha < 1.0:
        raise TlsnoiseError(f"alpha must lie in (0, 1), got {alpha}", field="alpha")
    x1 = np.asarray(x1, float)
    x2 = np.asarray(x2, float)
    D = x2 - x1
    S = np.asarray(cov1, float) + np.asarray(cov2, float)
    # Sigma_D has rank 3: its null direction is the (common) normal, (n, 0).  Two epochs' normals
    # differ slightly, so remove that direction explicitly instead of trusting a tiny eigenvalue.
    nm = x1[:3] + x2[:3]
    e = np.concatenate([nm / np.linalg.norm(nm), [0.0]])
    V = np.linalg.svd(np.eye(4) - np.outer(e, e))[0][:, :3]
    Dp = V.T @ D
    Sp = V.T @ S @ V
    ev, W = np.linalg.eigh(Sp)
    keep = ev > 1e-12 * ev.max()
    u = int(keep.sum())
    proj = W[:, keep].T @ Dp
    T = float(np.sum(proj * proj / ev[keep]))
    k = float(chdtri(u, alpha))  # the chi-square quantile of 1 - alpha (scipy.stats.chi2.ppf)
    return {"T": T, "k": k, "df": u, "p": float(chdtrc(u, T)), "reject": bool(T > k), "alpha": alpha}


def normal_offset(f1: PlaneFit, cov1: NDArray, f2: PlaneFit, cov2: NDArray, at: NDArray) -> dict[str, float]:
    """Signed displacement along the normal at point ``at``: ``(d2 - n2.c) - (d1 - n1.c)`` and its sd."""
    c = np.asarray(at, float)
    g = np.concatenate([-c, [1.0]])
    val = (f2.d - f2.normal @ c) - (f1.d - f1.normal @ c)
    sd = float(np.sqrt(g @ cov1 @ g + g @ cov2 @ g))
    return {"value": float(val), "sd": sd}


@dataclass(frozen=True)
class EpochComparison:
    full: dict[str, Any]
    diagonal: dict[str, Any]
    delta: list[float]
    normal_offset: dict[str, float]
    normal_offset_diagonal: dict[str, float]
    models: list[dict[str, Any]]
    fits: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return {
            "full": self.full,
            "diagonal": self.diagonal,
            "delta": self.delta,
            "normal_offset": self.normal_offset,
            "normal_offset_diagonal": self.normal_offset_diagonal,
            "models": self.models,
            "fits": self.fits,
        }


def _check_same_target(p1: np.ndarray, p2: np.ndarray, n: np.ndarray) -> None:
    """Both epochs must cover the same part of the target: each centroid inside the other's footprint."""
    proj = np.eye(3) - np.outer(n, n)
    for p, q, i in ((p1, p2, 1), (p2, p1, 2)):
        # the footprint's own principal axes in the plane, so that its bounding box is tight
        c = p.mean(axis=0)
        inplane = (p - c) @ proj
        axes = np.linalg.svd(inplane, full_matrices=False)[2][:2].T
        uv = inplane @ axes
        cq = ((q.mean(axis=0) - c) @ proj) @ axes
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        if np.any(cq < lo) or np.any(cq > hi):
            raise TlsnoiseError(
                f"the two epochs do not cover the same region of the target (the centroid of epoch "
                f"{3 - i} lies outside the footprint of epoch {i}); use the same region of interest",
                field="region",
            )


def compare_epochs(
    scan1: Scan,
    scan2: Scan,
    model: StochasticModel | list[StochasticModel],
    region: Region | None = None,
    alpha: float = 0.05,
    seed: int = 0,
) -> EpochComparison:
    """Fit both epochs with the full and the diagonal covariance and test for deformation.

    ``model`` is one model for both epochs or one per epoch.
    """
    models = model if isinstance(model, list) else [model, model]
    fits = []
    pts = []
    for scan, m in zip((scan1, scan2), models, strict=True):
        prior = PolarPrior(m.channels["r"].sigma, 0.0, m.channels["phi"].sigma, m.channels["lam"].sigma)
        plane = extract_plane(scan, region, prior, seed=seed)
        full, diag = fit_with_model(plane, scan, m)
        fits.append((full, diag))
        pts.append(scan.xyz[plane.inliers])
    _check_same_target(pts[0], pts[1], fits[0][0].normal)
    (f1, d1), (f2, d2) = fits
    c = pts[0].mean(axis=0)
    full = congruence_test(f1.params, f1.cov_apriori, f2.params, f2.cov_apriori, alpha)
    diag = congruence_test(d1.params, d1.cov_apriori, d2.params, d2.cov_apriori, alpha)
    return EpochComparison(
        full,
        diag,
        (f2.params - f1.params).tolist(),
        normal_offset(f1, f1.cov_apriori, f2, f2.cov_apriori, c),
        normal_offset(d1, d1.cov_apriori, d2, d2.cov_apriori, c),
        [m.to_dict() for m in models],
        [
            {
                "full": {"normal": f.normal.tolist(), "d": f.d},
                "diagonal": {"normal": d.normal.tolist(), "d": d.d},
                "n_points": int(p.shape[0]),
            }
            for (f, d), p in zip(fits, pts, strict=True)
        ],
    )
