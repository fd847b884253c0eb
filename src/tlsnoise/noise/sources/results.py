"""The source fit's result: the derived ``sigma, R, H`` with standard errors (delta method on the
cluster-robust covariance), the identifiability rule judged in the full model at its optimum, the
confounding of the angles with the range model, and the estimation covariance."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .params import (
    ANGLE_MAX,
    CONFOUND_CORR,
    CONFOUNDED_HINT,
    GEOMETRY_HINT,
    H_HI,
    H_LO,
    IDX,
    NAMES,
    REL_SE_SIGMA,
    RHO_MAX,
    SE_SHAPE,
    SOURCES,
    SYSTEMATIC_SE,
    UNITS,
    Theta,
)
from .view import Named, SourceResults

# ---------------------------------------------------------------- results

# Below this many lines (the clusters of the cluster-robust covariance) its standard errors are
# small-sample ones: the sandwich's meat is scaled by G / (G - 1) (CR1; Cameron & Miller 2015,
# Sec. VI) and the intervals use t with G - 1 degrees of freedom instead of the normal quantile.
# With G < 10 the meat, a sum of G outer products, estimates the variance with fewer than 9 degrees
# of freedom (relative SE of a variance above sqrt(2 / 9) = 47 %) and the normal quantile is more
# than 15 % short of t's (t_8 = 2.31 against 1.96); above, the existing normal intervals are kept.
FEW_CLUSTERS = 10


class Origin(StrEnum):
    """Where a value of the model comes from."""

    ESTIMATE = "estimate"  # the fit, with its standard error
    PRIOR = "prior"  # not identified: the prior the analysis was given
    BOUND = "bound"  # H at the upper bound of its box (sigma and R conditional on it)


UNIT_SCALE = {
    "r": (1e3, " mm"),
    "phi": (1 / 4.84813681109536e-06, '"'),
    "lam": (1 / 4.84813681109536e-06, '"'),
}


@dataclass(frozen=True)
class SourceEstimate:
    """The noise of one observation (``source`` "r", "phi" or "lam"), typed: what the VCM uses.

    ``sigma`` [m or rad], ``R`` (flicker share of the variance), ``H``; ``se``, ``identified`` and
    ``origin`` (:class:`Origin`) per parameter; ``note`` says why a source is not identified (and
    what geometry would identify it), ``flicker`` why its R is 0 where no flicker was detected.
    """

    source: str
    sigma: float
    R: float
    H: float
    se: dict[str, float | None]
    identified: dict[str, bool]
    origin: dict[str, Origin]
    unit: str
    note: str | None = None
    flicker: str | None = None
    confounded: bool = False

    @classmethod
    def from_params(cls, source: str, p: dict[str, Any]) -> SourceEstimate:
        """From a ``params`` entry of :class:`SourceFit` (or its JSON)."""
        return cls(
            source,
            float(p["sigma"]),
            float(p["R"]),
            float(p["H"]),
            {k: (None if v is None else float(v)) for k, v in p["se"].items()},
            {k: bool(v) for k, v in p["identified"].items()},
            {k: Origin(v) for k, v in p["origin"].items()},
            p.get("unit", UNITS[source]),
            p.get("note"),
            p.get("flicker"),
            bool(p.get("confounded", False)),
        )

    def cells(self) -> dict[str, str]:
        """``sigma``, ``R``, ``H`` as text with their SEs (mm or arcseconds), or why not: the one
        view of a source that the terminal, the demo and the report print."""
        if not self.identified["sigma"]:
            return {"sigma": "not identified", "R": "–", "H": "–"}
        f, u = UNIT_SCALE[self.source]
        se = self.se
        if self.origin["H"] == Origin.BOUND:  # sigma and R follow the bound: no SEs (noise/sources/bound.py)
            return {"sigma": f"{self.sigma * f:.4g}{u} at the H bound", "R": f"{100 * self.R:.1f} % at it",
                    "H": f"at the bound {self.H:.2f} (sigma, R conditional on it)"}  # fmt: skip
        out = {"sigma": f"{self.sigma * f:.4g} ± {se['sigma'] * f:.2g}{u}"}
        if self.flicker:
            out["R"] = "0: no flicker detected"
        elif self.identified["R"] and se.get("R") is not None:
            out["R"] = f"{100 * self.R:.1f} ± {100 * se['R']:.1f} %"
        else:
            out["R"] = "not identified"
        if self.identified["H"] and se.get("H") is not None:
            out["H"] = f"{self.H:.3f} ± {se['H']:.3f}"
        else:
            out["H"] = "not identified"
        return out

    def verdict(self) -> str:
        """One line: the estimate with its SEs, or "not identified" and why."""
        if not self.identified["sigma"]:
            return self.note or "not identified"
        c = self.cells()
        return f"sigma {c['sigma']}, R {c['R']}, H {c['H']}"


@dataclass(frozen=True, repr=False)
class SourceFit(SourceResults):
    """The instrument's noise per observation, estimated from the misclosures.

    ``params[s]`` holds ``sigma`` [m or rad], ``R`` (flicker share of the model variance) and ``H``
    with ``se`` (cluster-robust), ``se_model`` (inverse Fisher information), ``identified``,
    ``at_bound`` and ``origin`` (``"estimate"``, ``"bound"`` or ``"prior"``) per parameter; a source
    that is not identified holds the prior (``origin`` "prior", with a ``note`` saying why);
    ``cross`` holds ``rho`` likewise (or ``None`` without the cross term); ``range_model`` the range
    noise's dependence on incidence and intensity; ``across`` the test of independent lines
    (:class:`~tlsnoise.noise.sources.across.AcrossLines`); ``optima`` every local optimum the starts
    reached within :data:`~tlsnoise.noise.sources.params.MULTIMODAL_DL` of the best.

    As a statistical result (statsmodels' pattern, :mod:`~tlsnoise.noise.sources.view`; built once,
    on first use): ``params.r.sigma`` (also ``params["r"]["sigma"]``, ``params["r.sigma"]``) the
    values, :attr:`bse` their standard errors, :attr:`parameters` typed
    :class:`~tlsnoise.noise.sources.view.Parameter` records, :meth:`cov_params` the labelled
    covariance of the estimated ``sigma, R, H`` (``estimation["cov"]``), :attr:`theta_cov` that of
    the internal ``theta``, :meth:`conf_int` Wald intervals and :meth:`summary` the printable table.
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
    across: Any = None
    likelihood: str = "within-line spectra and line means"
    optima: list[dict[str, Any]] = field(default_factory=list)
    cov_model: NDArray[np.float64] | None = None
    surface: dict[str, Any] | None = None  # repeated scans: the surface term (tlsnoise.noise.surface)

    def __post_init__(self) -> None:
        # named access (params.r.sigma) to the same entries, which stay dicts
        object.__setattr__(self, "params", Named({s: Named(v) for s, v in self.params.items()}))

    def value(self, source: str, name: str) -> float:
        """``params[source][name]`` as a float."""
        return float(self.params[source][name])

    @cached_property
    def _estimates(self) -> dict[str, SourceEstimate]:
        return {s: SourceEstimate.from_params(s, p) for s, p in self.params.items()}

    def __getitem__(self, source: str) -> SourceEstimate:
        """The typed estimate of ``source`` ("r", "phi", "lam"), built once."""
        if source not in self.params:
            raise KeyError(f"unknown source {source!r} (expected r, phi, lam)")
        return self._estimates[source]

    @property
    def few_lines(self) -> dict[str, Any] | None:
        """The small-sample flag of the standard errors (fewer than :data:`FEW_CLUSTERS` lines: the
        correction G / (G - 1), t quantiles with G - 1 degrees of freedom, a caution), or ``None``."""
        return next((dict(p["small_sample"]) for p in self.params.values() if "small_sample" in p), None)

    @property
    def multimodal(self) -> bool:
        """Whether another start reached an optimum within a few likelihood units whose identified
        parameters differ from the best by more than one standard error."""
        return any(o.get("distinct") for o in self.optima[1:])

    def to_dict(self) -> dict[str, Any]:
        """The fit as ``result.json``'s ``sources`` (estimates, SEs, flags, the range-model comparison)."""
        return {
            "estimator": "maximum likelihood (Whittle form) of the misclosures, white + fGn per "
            f"source, every segment's exact expected periodogram; data: {self.likelihood}; "
            "several starts, the best kept",
            "sources": {s: jsonable(v) for s, v in self.params.items()},
            "cross": jsonable(self.cross) if self.cross else None,
            "range_model": jsonable(self.range_model),
            "neg2loglik": self.neg2loglik,
            "n_frequencies": self.n_frequencies,
            "n_points": self.n_points,
            "n_segments": self.n_segments,
            "n_targets": self.n_targets,
            "iterations": self.iterations,
            "converged": self.converged,
            "comparison": jsonable(self.comparison),
            "estimation": jsonable(self.estimation),
            "across_lines": self.across.to_dict() if self.across is not None else None,
            "surface": jsonable(self.surface),
            "optima": jsonable(self.optima),
            "multimodal": self.multimodal,
            **({"few_lines": self.few_lines} if self.few_lines is not None else {}),
            "notes": list(self.notes),
            "rule": {
                "sigma": f"identified when SE / sigma <= {REL_SE_SIGMA}",
                "R, H, rho": f"identified when SE <= {SE_SHAPE} and sigma is identified",
                "SE": "cluster-robust (lines the units); the rule judges by the larger of it and the "
                "model-based standard error",
                "confounded": f"an angle whose variance correlates with kappa or b beyond {CONFOUND_CORR}",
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
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    return x


def inverse_information(F: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of the information, directions without information at (practically) infinite variance."""
    if F.size == 0:
        return F.copy()
    sc = np.sqrt(np.diag(F))
    sc[sc == 0] = 1.0
    Fs = F / np.outer(sc, sc)
    ev, V = np.linalg.eigh(Fs)
    ev = np.where(ev > 1e-12 * max(ev.max(), 1e-300), ev, 1e-300)
    return (V / ev) @ V.T / np.outer(sc, sc)


# ---------------------------------------------------------------- covariance at the optimum


def interior_mask(
    theta: NDArray[np.float64], free: NDArray[np.bool_], nuisances: tuple[str, ...] = ()
) -> NDArray[np.bool_]:
    """The free parameters not at a bound of the box: the information describes those; one at its
    bound is held there (a variance at 0, H at a bound, ``kappa``/``b`` at their range's end, ``c_x``
    at the coherence limit), and a source without flicker variance has no H.  The parameters of the
    sources in ``nuisances`` (not identified) stay in wherever they are: they are integrated over
    their plausible range, a bound of which the data do not establish."""
    from .params import ANGLE_MAX, B_RANGE, KAPPA_RANGE
    from .spectral import rho_bound

    th = Theta(theta)
    m = free.copy()
    for s in SOURCES:
        v = th.variance(s)
        ia, ic, ih = IDX[f"a_{s}"], IDX[f"c_{s}"], IDX[f"H_{s}"]
        if s != "r" and v >= ANGLE_MAX**2 * (1 - 1e-6):
            m[ia] = m[ic] = m[ih] = False  # at the plausible range's end: held there
        if th.a(s) <= 1e-9 * v:
            m[ia] = False
        if th.c(s) <= 1e-9 * v:
            m[ic] = m[ih] = False
        if not (H_LO + 1e-6 < th.H(s) < H_HI - 1e-6):
            m[ih] = False
    lim = rho_bound(theta)
    if m[IDX["c_x"]] and (lim <= 0 or abs(theta[IDX["c_x"]]) >= lim * (1 - 1e-6)):
        m[IDX["c_x"]] = False
    if not (KAPPA_RANGE[0] + 1e-6 < th.kappa < KAPPA_RANGE[1] - 1e-6):
        m[IDX["kappa"]] = False
    if not (B_RANGE[0] + 1e-6 < th.b < B_RANGE[1] - 1e-6):
        m[IDX["b"]] = False
    for s in nuisances:
        for v in ("a", "c", "H"):
            m[IDX[f"{v}_{s}"]] = free[IDX[f"{v}_{s}"]]
    return m


@dataclass(frozen=True)
class Covariance:
    """The covariance of ``theta`` at an optimum, ``(12, 12)`` with zeros for the parameters held
    (fixed or at a bound): model-based (inverse of the Fisher information plus the plausible ranges'
    precision, :func:`~tlsnoise.noise.sources.spectral.plausible_widths`) and cluster-robust (the
    sandwich ``F^-1 (sum_lines g g^T) F^-1`` of the per-line scores: lines are the independent units;
    it carries what the Whittle form and the one scale per line leave out of the model, Liang &
    Zeger 1986; both with the plausible ranges' precision ``P``, the sandwich as
    ``(F + P)^-1 (sum g g^T + P) (F + P)^-1``).  The standard errors are the robust ones; the rule
    judges a parameter by the larger of the two."""

    model: NDArray[np.float64]
    robust: NDArray[np.float64]
    interior: NDArray[np.bool_]
    n_clusters: int | None = None  # the lines, the units of the sandwich (None: not known)

    @property
    def reported(self) -> NDArray[np.float64]:
        """The covariance the standard errors come from: the cluster-robust one."""
        return self.robust

    @property
    def few_clusters(self) -> bool:
        """Whether the cluster-robust covariance rests on fewer than :data:`FEW_CLUSTERS` lines."""
        return self.n_clusters is not None and 1 < self.n_clusters < FEW_CLUSTERS

    @property
    def quantile(self) -> float:
        """The 97.5 % quantile of the intervals: t with ``G - 1`` degrees of freedom for few lines
        (:data:`FEW_CLUSTERS`), else the normal one, 1.96."""
        if not self.few_clusters:
            return 1.96
        from scipy.special import stdtrit

        return float(stdtrit(self.n_clusters - 1, 0.975))

    def small_sample(self) -> dict[str, Any] | None:
        """The flag of a small-sample covariance (``None`` with :data:`FEW_CLUSTERS` or more lines)."""
        if not self.few_clusters:
            return None
        G = int(self.n_clusters)
        return {
            "n_clusters": G,
            "threshold": FEW_CLUSTERS,
            "correction": f"cluster-robust meat scaled by G / (G - 1) = {G / (G - 1):.3f}",
            "quantile": f"t with G - 1 = {G - 1} degrees of freedom: {self.quantile:.3f} (not 1.96)",
            "caution": f"standard errors from only {G} lines (cluster-robust, lines the units): "
            f"small-sample, uncertain themselves; {FEW_CLUSTERS} or more lines make them reliable",
        }


def covariance_at(
    model: Any, theta: NDArray[np.float64], E, D, free: NDArray[np.bool_], nuisances: tuple[str, ...] = ()
) -> Covariance:
    """:class:`Covariance` of the fit ``theta`` (``E``, ``D`` its expected periodogram and
    derivatives); ``nuisances``: sources integrated over their plausible range (:func:`interior_mask`)."""
    m = interior_mask(theta, free, nuisances)
    act = np.flatnonzero(m)
    p = len(NAMES)
    Fm = np.zeros((p, p))
    Rb = np.zeros((p, p))
    if act.size:
        Da = D[:, act]
        # the plausible ranges' precision (spectral.plausible_widths): nuisances integrated over them,
        # in the information and in the meat of the sandwich (so that a direction the data do not
        # determine keeps its plausible range in both)
        prec = np.diag(12.0 / model.plausible[act] ** 2)
        F = model.information(E, Da) + prec
        g = model.cluster_scores(E, Da)
        G = g.shape[0]
        # few lines: the small-sample correction G / (G - 1) of the sandwich (CR1; FEW_CLUSTERS)
        meat = g.T @ g * (G / (G - 1) if 1 < G < FEW_CLUSTERS else 1.0) + prec
        # the line sums' exact likelihood of a time model: its information enters bread and meat
        # alike (its lines are not independent units)
        x_info = model.extra(theta, E, D)[2] if hasattr(model, "extra") else None
        if x_info is not None:
            F = F + x_info[np.ix_(act, act)]
            meat = meat + x_info[np.ix_(act, act)]
        Finv = inverse_information(F)
        Fm[np.ix_(act, act)] = Finv
        Rb[np.ix_(act, act)] = Finv @ meat @ Finv
    G_lines = getattr(model, "n_clusters", None)
    return Covariance(Fm, Rb, m, int(G_lines) if G_lines is not None else None)


def _se(grad: NDArray[np.float64], C: NDArray[np.float64]) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        v = float(grad @ C @ grad)
    return math.sqrt(v) if v >= 0 and math.isfinite(v) else math.inf


def confounding(theta: NDArray[np.float64], C: NDArray[np.float64]) -> dict[str, float]:
    """Per angle: the largest ``|correlation|`` of its variance ``a + c`` with ``kappa`` or ``b``."""
    out = {}
    for s in ("phi", "lam"):
        g = np.zeros(len(NAMES))
        g[IDX[f"a_{s}"]] = g[IDX[f"c_{s}"]] = 1.0
        vs = float(g @ C @ g)
        worst = 0.0
        for k in ("kappa", "b"):
            i = IDX[k]
            if C[i, i] > 0 and vs > 0:
                worst = max(worst, abs(float(g @ C[:, i])) / math.sqrt(vs * C[i, i]))
        out[s] = worst
    return out


def derived_parameters(
    theta: NDArray[np.float64],
    cov: Covariance,
    prior: dict[str, float],
    cross_fitted: bool,
    range_kind: str,
    confounded: dict[str, bool] | None = None,
    forced: dict[str, str] | None = None,
):
    """``sigma, R, H`` per source and ``rho`` with delta-method SEs and the identifiability rule.

    A source whose sigma is not identified (or an angle ``confounded`` with the range model, or a
    source in ``forced``, whose value is the note that says why) holds the prior in the returned
    entries (``origin`` "prior"); the fit itself kept it free (a nuisance whose uncertainty the other
    sources' covariance carries)."""
    th = Theta(theta)
    C = cov.reported
    q = cov.quantile  # 1.96, or t's with G - 1 degrees of freedom for few lines
    small = cov.small_sample()
    params: dict[str, dict[str, Any]] = {}
    for s in SOURCES:
        grads = th.gradients(s)
        se = {k: _se(g, C) for k, g in grads.items()}
        se_m = {k: _se(g, cov.model) for k, g in grads.items()}
        ih = IDX[f"H_{s}"]
        for k, sys_se in SYSTEMATIC_SE.items():  # the approximation's own bias, measured
            se[k] = math.hypot(se[k], sys_se)
        if not cov.interior[ih]:
            se["H"] = se_m["H"] = math.inf
        sigma, R, H = th.sigma(s), th.R(s), th.H(s)
        at_max = s != "r" and not (cov.interior[IDX[f"a_{s}"]] or cov.interior[IDX[f"c_{s}"]]) and sigma > 0
        if at_max:
            se["sigma"] = se_m["sigma"] = math.inf
        no_flicker = th.c(s) <= 1e-9 * max(th.variance(s), 1e-300)
        se_id = {k: max(se[k], se_m[k]) for k in se}  # the rule: the larger of robust and model SE
        sig_id = bool(sigma > 0 and se_id["sigma"] <= REL_SE_SIGMA * sigma)
        conf = bool(confounded and confounded.get(s))
        why_forced = (forced or {}).get(s)
        if conf or why_forced is not None:
            sig_id = False
        # R at a bound (no white part, or no flicker) is a value of the box, not an estimate
        R_at = no_flicker or th.a(s) <= 1e-9 * max(th.variance(s), 1e-300)
        R_id = bool(sig_id and not R_at and se_id["R"] <= SE_SHAPE)
        H_at = not (H_LO + 1e-6 < H < H_HI - 1e-6)
        H_id = bool(R_id and R > 0.02 and not H_at and se_id["H"] <= SE_SHAPE)
        if not sig_id:
            why = CONFOUNDED_HINT if conf else f"{GEOMETRY_HINT[s]} would identify it"
            if at_max and not conf and why_forced is None:
                why_forced = (
                    "not identified: its estimate runs to the end of its plausible range "
                    f"({ANGLE_MAX / 4.84813681109536e-06:.1f} arcsec), where the data leave it; "
                    f"{GEOMETRY_HINT[s]} would identify it"
                )
            params[s] = {
                "sigma": prior[s],
                "R": 0.0,
                "H": 0.5,
                "se": {"sigma": None, "R": None, "H": None},
                "identified": {"sigma": False, "R": False, "H": False},
                "at_bound": {"sigma": False, "R": False, "H": False},
                "origin": {"sigma": "prior", "R": "prior", "H": "prior"},
                "unit": UNITS[s],
                "confounded": conf,
                "relative_se": se_id["sigma"] / sigma if sigma > 0 else math.inf,
                "note": why_forced
                if why_forced is not None and not conf
                else ("not identified: " if conf else "not identified by this geometry: ") + why,
            }
            continue
        ent: dict[str, Any] = {
            "sigma": sigma,
            "R": R,
            "H": H,
            "se": dict(se),
            "se_model": dict(se_m),
            "identified": {"sigma": sig_id, "R": R_id, "H": H_id},
            "at_bound": {
                "sigma": False,
                "R": bool(no_flicker or th.a(s) <= 1e-9 * th.variance(s)),
                "H": H_at,
            },
            "origin": {"sigma": "estimate", "R": "estimate" if R_id else "prior", "H": "estimate"},
            "unit": UNITS[s],
            "confounded": False,
        }
        if small is not None:
            ent["small_sample"] = dict(small)
        lo, hi = log_interval(sigma, se["sigma"], q)
        ent["ci95"], ent["ci95_method"] = {"sigma": [lo, hi]}, "delta method, cluster-robust SE"
        if no_flicker:
            ent["flicker"] = "not detected (the flicker variance is at 0)"
            ent["se"]["R"] = None
        elif R_id:
            ent["ci95"]["R"] = [max(0.0, R - q * se["R"]), min(1.0, R + q * se["R"])]
        if H_id:
            ent["ci95"]["H"] = [max(0.0, H - q * se["H"]), min(1.0, H + q * se["H"])]
        elif R_id and H >= H_HI - 1e-6:
            ent["origin"]["H"] = "bound"
            ent["H"] = H_HI
            ent["H_note"] = (
                f"at the upper bound {H_HI}: the data put H there; sigma and R are conditional on it "
                "(the most correlated model the box allows, conservative for a deformation test)"
            )
        else:
            ent["origin"]["H"] = "prior"
            ent["H_estimate"] = H
        params[s] = ent
    cross = None
    if cross_fitted:
        rho = th.rho
        se_rho = _se(th.rho_gradient(), C)
        ident = bool(
            params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"] and se_rho <= SE_SHAPE
        )
        cross = {
            "rho": rho,
            "se": {"rho": se_rho},
            "identified": {"rho": ident},
            "at_bound": {"rho": not cov.interior[IDX["c_x"]]},
            "H": 0.5 * (th.H("phi") + th.H("lam")),
            "r_c": None,
            "note_r_c": "Eq. 5's r_c describes the residual series (result.json summary.r_c); the "
            "source model correlates the phi and lam flicker parts by rho",
        }
    rm = {"kind": range_kind, "kappa": th.kappa, "b": th.b}
    rm["se"] = {
        "kappa": _se(np.eye(len(NAMES))[IDX["kappa"]], C) if "incidence" in range_kind else None,
        "b": _se(np.eye(len(NAMES))[IDX["b"]], C) if "intensity" in range_kind else None,
    }
    return params, cross, rm


def log_interval(x: float, se: float, q: float = 1.96) -> tuple[float, float]:
    """95 % interval of a positive quantity, symmetric on the log scale (``q`` the 97.5 % quantile:
    the normal one, or t's for few lines, :attr:`Covariance.quantile`)."""
    if not (x > 0 and math.isfinite(se)):
        return (0.0, math.inf)
    f = math.exp(q * se / x)
    return (x / f, x * f)


def estimation_covariance(theta: NDArray[np.float64], C: NDArray[np.float64], params: dict) -> dict[str, Any]:
    """The joint covariance of the estimated ``sigma, R, H`` of every source (delta method).

    Only the parameters the model file takes from the estimate are listed (``origin`` "estimate",
    with a standard error): ``names`` like ``"r.sigma"``, ``"r.R"``, ``"r.H"``, and ``cov`` their
    covariance (the covariance the standard errors come from).  The deformation test draws models
    from it to carry the model's uncertainty into its critical value
    (:mod:`tlsnoise.adjustment.deformation`).  The systematic part of the SEs
    (:data:`~tlsnoise.noise.sources.params.SYSTEMATIC_SE`) is on the diagonal.
    """
    th = Theta(theta)
    names: list[str] = []
    grads: list[NDArray[np.float64]] = []
    for s in SOURCES:
        p = params[s]
        idf, se = p["identified"], p["se"]
        if not idf["sigma"] or th.variance(s) <= 0:
            continue
        g = th.gradients(s)
        names.append(f"{s}.sigma")
        grads.append(g["sigma"])
        if idf["R"] and se["R"] is not None:
            names.append(f"{s}.R")
            grads.append(g["R"])
            if idf["H"]:
                names.append(f"{s}.H")
                grads.append(g["H"])
    J = np.array(grads).reshape(len(grads), len(NAMES))
    cov = J @ C @ J.T
    cov = 0.5 * (cov + cov.T)
    for i, nm in enumerate(names):  # the systematic part of the SE, as in the reported SEs
        cov[i, i] += SYSTEMATIC_SE.get(nm.split(".")[1], 0.0) ** 2
    out: dict[str, Any] = {"names": names, "cov": cov.tolist()}
    small = next((params[s]["small_sample"] for s in SOURCES if "small_sample" in params[s]), None)
    if small is not None:  # few lines: the deformation test says so (FEW_CLUSTERS)
        out["small_sample"] = dict(small)
    return out


__all__ = [
    "RHO_MAX",
    "Covariance",
    "SourceFit",
    "covariance_at",
    "derived_parameters",
    "estimation_covariance",
]
