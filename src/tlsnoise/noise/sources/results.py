"""The source fit's result: the derived ``sigma, R, H``, their standard errors (delta method) and
the identifiability rule, the estimation covariance."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .params import GEOMETRY_HINT, H_HI, H_LO, NAMES, REL_SE_SIGMA, RHO_MAX, SE_SHAPE, SOURCES, UNITS

# ---------------------------------------------------------------- results


@dataclass(frozen=True)
class SourceFit:
    """The instrument's noise per observation, estimated from the misclosures.

    ``params[s]`` holds ``sigma`` [m or rad], ``R`` (flicker share of the model variance) and ``H``
    with ``se``, ``identified``, ``at_bound`` and ``origin`` (``"estimate"`` or ``"prior"``) per
    parameter; ``cross`` holds ``rho`` likewise (or ``None`` without the cross term);
    ``range_model`` the range noise's dependence on incidence and intensity.
    """

    params: dict[str, dict[str, Any]]
    cross: dict[str, Any] | None
    range_model: dict[str, Any]
    neg2loglik: float
    n_frequencies: int
    n_points: int
    n_segments: int
    n_targets: int
    iterations: int
    converged: bool
    comparison: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    theta: NDArray[np.float64] | None = None
    cov: NDArray[np.float64] | None = None
    estimation: dict[str, Any] | None = None

    def value(self, source: str, name: str) -> float:
        """``params[source][name]`` as a float."""
        return float(self.params[source][name])

    def identified(self, source: str, name: str = "sigma") -> bool:
        """Whether the geometry identifies ``name`` of ``source`` (the rule of the package docstring)."""
        return bool(self.params[source]["identified"][name])

    def to_dict(self) -> dict[str, Any]:
        """The fit as ``result.json``'s ``sources`` (estimates, SEs, flags, the range-model comparison)."""
        return {
            "estimator": "maximum Whittle likelihood of the misclosures, white + fGn per source "
            "(locally stationary, per-segment effective coefficients)",
            "sources": {s: jsonable(v) for s, v in self.params.items()},
            "cross": jsonable(self.cross) if self.cross else None,
            "range_model": jsonable(self.range_model),
            "neg2loglik_whittle": self.neg2loglik,
            "n_frequencies": self.n_frequencies,
            "n_points": self.n_points,
            "n_segments": self.n_segments,
            "n_targets": self.n_targets,
            "iterations": self.iterations,
            "converged": self.converged,
            "comparison": jsonable(self.comparison),
            "estimation": jsonable(self.estimation),
            "notes": list(self.notes),
            "rule": {
                "sigma": f"identified when SE / sigma <= {REL_SE_SIGMA}",
                "R, H, rho": f"identified when SE <= {SE_SHAPE} and sigma is identified",
            },
        }


def jsonable(x: Any) -> Any:
    """``x`` with NumPy scalars as Python numbers and non-finite floats as ``None``."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def inverse_information(F: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of the information, directions without information at infinite variance."""
    if F.size == 0:
        return F.copy()
    sc = np.sqrt(np.diag(F))
    sc[sc == 0] = 1.0
    Fs = F / np.outer(sc, sc)
    ev, V = np.linalg.eigh(Fs)
    ev = np.where(ev > 1e-12 * max(ev.max(), 1e-300), ev, 1e-300)
    return (V / ev) @ V.T / np.outer(sc, sc)


def derived_parameters(theta, cov, active, fixed_prior: dict[str, float], fixed_cross: bool, range_kind: str):
    """``sigma, R, H`` per source and ``rho`` with delta-method SEs and the identifiability rule."""
    full = np.full((len(NAMES), len(NAMES)), 0.0)
    act = np.flatnonzero(active)
    full[np.ix_(act, act)] = cov

    def se_of(grad: NDArray[np.float64]) -> float:
        with np.errstate(over="ignore", invalid="ignore"):
            v = float(grad @ full @ grad)
        return math.sqrt(v) if v >= 0 and math.isfinite(v) else math.inf

    params: dict[str, dict[str, Any]] = {}
    for k, s in enumerate(SOURCES):
        ia, ic, ih = 3 * k, 3 * k + 1, 3 * k + 2
        a, c, H = theta[ia], theta[ic], theta[ih]
        var = a + c
        if s in fixed_prior:
            params[s] = {
                "sigma": fixed_prior[s],
                "R": 0.0,
                "H": 0.5,
                "se": {"sigma": None, "R": None, "H": None},
                "identified": {"sigma": False, "R": False, "H": False},
                "at_bound": {"sigma": False, "R": False, "H": False},
                "origin": {"sigma": "prior", "R": "prior", "H": "prior"},
                "unit": UNITS[s],
                "note": f"not identified by this geometry: {GEOMETRY_HINT[s]} would identify it",
            }
            continue
        sigma = math.sqrt(max(var, 0.0))
        g_sig = np.zeros(len(NAMES))
        g_R = np.zeros(len(NAMES))
        g_H = np.zeros(len(NAMES))
        if var > 0:
            g_sig[ia] = g_sig[ic] = 0.5 / sigma
            g_R[ia] = -c / var**2
            g_R[ic] = a / var**2
        g_H[ih] = 1.0
        se_sig, se_R = se_of(g_sig), se_of(g_R)
        se_H = se_of(g_H) if active[ih] else math.inf
        R = c / var if var > 0 else 0.0
        sig_id = bool(sigma > 0 and se_sig <= REL_SE_SIGMA * sigma)
        R_id = bool(sig_id and se_R <= SE_SHAPE)
        H_id = bool(sig_id and R_id and R > 0.02 and se_H <= SE_SHAPE)
        params[s] = {
            "sigma": sigma,
            "R": R,
            "H": float(H),
            "se": {"sigma": se_sig, "R": se_R, "H": se_H},
            "identified": {"sigma": sig_id, "R": R_id, "H": H_id},
            "at_bound": {
                "sigma": bool(var <= 0),
                "R": bool(a <= 0 or c <= 0),
                "H": bool(H <= H_LO + 1e-9 or H >= H_HI - 1e-9),
            },
            "origin": {"sigma": "estimate", "R": "estimate", "H": "estimate" if H_id else "prior"},
            "unit": UNITS[s],
        }
        if sig_id:
            lo, hi = log_interval(sigma, se_sig)
            params[s]["ci95"] = {"sigma": [lo, hi]}
            if R_id:
                params[s]["ci95"]["R"] = [max(0.0, R - 1.96 * se_R), min(1.0, R + 1.96 * se_R)]
            if H_id:
                params[s]["ci95"]["H"] = [max(0.0, H - 1.96 * se_H), min(1.0, H + 1.96 * se_H)]
        else:
            params[s]["note"] = f"not identified by this geometry: {GEOMETRY_HINT[s]} would identify it"
        if not H_id:
            params[s]["H_estimate"] = float(H)
    cross = None
    if not fixed_cross:
        cp, cl, cx = theta[4], theta[7], theta[9]
        den = math.sqrt(cp * cl) if cp > 0 and cl > 0 else 0.0
        rho = cx / den if den > 0 else 0.0
        g = np.zeros(len(NAMES))
        if den > 0:
            g[9] = 1.0 / den
            g[4] = -0.5 * rho / cp
            g[7] = -0.5 * rho / cl
        se_rho = se_of(g)
        ident = bool(
            params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"] and se_rho <= SE_SHAPE
        )
        cross = {
            "rho": rho,
            "se": {"rho": se_rho},
            "identified": {"rho": ident},
            "at_bound": {"rho": bool(abs(rho) >= RHO_MAX - 1e-9)},
            "H": 0.5 * (theta[5] + theta[8]),
            "r_c": None,
            "note_r_c": "Eq. 5's r_c describes the residual series (result.json summary.r_c); the "
            "source model correlates the phi and lam flicker parts by rho",
        }
    rm = {"kind": range_kind, "kappa": float(theta[10]), "b": float(theta[11])}
    rm["se"] = {
        "kappa": se_of(np.eye(len(NAMES))[10]) if active[10] else None,
        "b": se_of(np.eye(len(NAMES))[11]) if active[11] else None,
    }
    return params, cross, rm


def log_interval(x: float, se: float) -> tuple[float, float]:
    """95 % interval of a positive quantity, symmetric on the log scale."""
    if not (x > 0 and math.isfinite(se)):
        return (0.0, math.inf)
    f = math.exp(1.96 * se / x)
    return (x / f, x * f)


def estimation_covariance(
    theta: NDArray[np.float64], cov: NDArray[np.float64], active: NDArray[np.bool_], params: dict
) -> dict[str, Any]:
    """The joint covariance of the estimated ``sigma, R, H`` of every source (delta method).

    Only the parameters the model file takes from the estimate are listed (``origin`` "estimate",
    with a standard error): ``names`` like ``"r.sigma"``, ``"r.R"``, ``"r.H"``, and ``cov`` their
    covariance (from the inverse Fisher information, as the standard errors).  The deformation test
    draws models from it to carry the model's uncertainty into its critical value
    (:mod:`tlsnoise.adjustment.deformation`).
    """
    full = np.zeros((len(NAMES), len(NAMES)))
    act = np.flatnonzero(active)
    full[np.ix_(act, act)] = cov
    names: list[str] = []
    grads: list[NDArray[np.float64]] = []
    for k, s in enumerate(SOURCES):
        p = params[s]
        idf, se = p["identified"], p["se"]
        ia, ic, ih = 3 * k, 3 * k + 1, 3 * k + 2
        a, c = theta[ia], theta[ic]
        var = a + c
        if not idf["sigma"] or var <= 0:
            continue
        sigma = math.sqrt(var)
        g = np.zeros(len(NAMES))
        g[ia] = g[ic] = 0.5 / sigma
        names.append(f"{s}.sigma")
        grads.append(g)
        if idf["R"] and se["R"] is not None:
            g = np.zeros(len(NAMES))
            g[ia], g[ic] = -c / var**2, a / var**2
            names.append(f"{s}.R")
            grads.append(g)
            if idf["H"] and active[ih]:
                g = np.zeros(len(NAMES))
                g[ih] = 1.0
                names.append(f"{s}.H")
                grads.append(g)
    J = np.array(grads).reshape(len(grads), len(NAMES))
    C = J @ full @ J.T
    return {"names": names, "cov": C.tolist()}
