"""Deformation test between two epochs (Kermarrec & Hartmann 2021, Sec. 3.3; Pelzer 1971; Caspary 1990).

``D = x2 - x1`` with ``x = (n, d)``, ``Sigma_D = Sigma_x1 + Sigma_x2`` (rank 3 because ``n^T n = 1``),
``T = D^T Sigma_D^+ D`` against ``k = chi2_{u, 1 - alpha}`` with ``u = rank(Sigma_D)``: H0 (no deformation)
is accepted if ``T <= k``.  Run with the fully populated and with the diagonal covariance side by side:
with correlated noise the diagonal model rejects H0 far more often than alpha when nothing moved.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import chdtrc, chdtri
from threadpoolctl import threadpool_limits

from ..errors import TlsnoiseError
from ..extraction.roi import Region
from ..geometry.ghm import PlaneFit
from ..model.stochastic import StochasticModel
from ..scan import Scan
from ..units import ARCSEC
from .agreement import ModelsDiffer
from .weighted import inlier_observations, weighted_plane_fit

__all__ = ["EpochComparison", "compare_epochs", "congruence_test", "normal_offset"]


def _projection(x1: NDArray[np.float64], x2: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(4, 3)`` basis orthogonal to ``(n, 0)``: ``Sigma_D`` has rank 3, its null direction is the
    (common) normal.  Two epochs' normals differ slightly, so that direction is removed explicitly
    instead of trusting a tiny eigenvalue."""
    nm = x1[:3] + x2[:3]
    e = np.concatenate([nm / np.linalg.norm(nm), [0.0]])
    return np.linalg.svd(np.eye(4) - np.outer(e, e))[0][:, :3]


def congruence_test(
    x1: NDArray[np.float64],
    cov1: NDArray[np.float64],
    x2: NDArray[np.float64],
    cov2: NDArray[np.float64],
    alpha: float = 0.05,
    draws: NDArray[np.float64] | None = None,
    z_per_draw: int = 32,
    seed: int = 0,
) -> dict[str, Any]:
    """``T = D^T Sigma_D^+ D`` with its critical value, p-value and decision.

    Without ``draws``: ``k = chi2_{u, 1 - alpha}`` (the model is taken as known; Pelzer 1971).
    With ``draws`` (``(b, 4, 4)`` covariances of ``D`` under models drawn from the estimation
    distribution of the model, :class:`~tlsnoise.model.propagation.FitSensitivity`), the
    critical value and p-value are those of the predictive distribution of ``T``: for each draw
    ``T* = sum_i lambda_i z_i^2`` with ``lambda`` the eigenvalues of ``Sigma_D^+`` times the drawn
    covariance and ``z`` standard normal (``z_per_draw`` per draw, seeded).  This carries the
    uncertainty of an estimated model into the test (a parametric bootstrap of ``T`` over the model's
    estimation distribution; ``docs/validation_deformation.md``); the chi-square values stay in the
    result as ``k_known_model``, ``p_known_model``.
    """
    if not 0.0 < alpha < 1.0:
        raise TlsnoiseError(f"alpha must lie in (0, 1), got {alpha}", field="alpha")
    x1 = np.asarray(x1, float)
    x2 = np.asarray(x2, float)
    D = x2 - x1
    S = np.asarray(cov1, float) + np.asarray(cov2, float)
    V = _projection(x1, x2)
    ev, W = np.linalg.eigh(V.T @ S @ V)
    keep = ev > 1e-12 * ev.max()
    u = int(keep.sum())
    L = W[:, keep] / np.sqrt(ev[keep])  # whitening of the kept directions
    proj = L.T @ (V.T @ D)
    T = float(proj @ proj)
    k = float(chdtri(u, alpha))  # the chi-square quantile of 1 - alpha (scipy.stats.chi2.ppf)
    p = float(chdtrc(u, T))
    out = {"T": T, "k": k, "df": u, "p": p, "reject": bool(T > k), "alpha": alpha}
    if draws is None:
        return out
    LV = V @ L  # (4, u)
    lam = np.linalg.eigvalsh(np.einsum("ai,nab,bj->nij", LV, np.asarray(draws, float), LV, optimize=True))
    rng = np.random.default_rng(seed)
    z2 = rng.standard_normal((lam.shape[0], z_per_draw, u)) ** 2
    Ts = np.einsum("bu,bku->bk", np.clip(lam, 0.0, None), z2).ravel()
    kp = float(np.quantile(Ts, 1.0 - alpha))
    pp = float((np.count_nonzero(Ts >= T) + 1) / (Ts.size + 1))
    out.update(
        k=kp,
        p=pp,
        # no drawn T reached the observed one: p is below the Monte Carlo resolution, not equal to it
        p_below_resolution=bool(np.count_nonzero(Ts >= T) == 0),
        p_resolution=1.0 / (Ts.size + 1),
        reject=bool(T > kp),
        k_known_model=k,
        p_known_model=p,
        reject_known_model=bool(T > k),
        critical_value="predictive: the model's estimation uncertainty propagated "
        f"({lam.shape[0]} models drawn, {Ts.size} values of T)",
    )
    return out


def normal_offset(f1: PlaneFit, cov1: NDArray, f2: PlaneFit, cov2: NDArray, at: NDArray) -> dict[str, float]:
    """Signed displacement along the normal at point ``at``: ``(d2 - n2.c) - (d1 - n1.c)`` and its sd."""
    c = np.asarray(at, float)
    g = np.concatenate([-c, [1.0]])
    val = (f2.d - f2.normal @ c) - (f1.d - f1.normal @ c)
    sd = float(np.sqrt(g @ cov1 @ g + g @ cov2 @ g))
    return {"value": float(val), "sd": sd}


@dataclass(frozen=True)
class EpochComparison:
    """The deformation test of two epochs: ``full`` and ``diagonal`` results of
    :func:`congruence_test`, the parameter difference ``delta``, the offset along the normal at the
    first epoch's centroid under both models, the models and the fits, the model-uncertainty record,
    the notes (what the models hold at their priors) and, when the epochs' models differ, what differs
    and which model the conservative test used (:class:`~tlsnoise.adjustment.agreement.ModelsDiffer`)."""

    full: dict[str, Any]
    diagonal: dict[str, Any]
    delta: list[float]
    normal_offset: dict[str, float]
    normal_offset_diagonal: dict[str, float]
    models: list[dict[str, Any]]
    fits: list[dict[str, Any]]
    model_uncertainty: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    models_differ: ModelsDiffer | None = None

    def to_dict(self) -> dict[str, Any]:
        """The comparison as ``deform --json`` prints it (``models_differ`` only when the epochs'
        models differ: the reasons, the model the test used, both candidates)."""
        out = {
            "notes": list(self.notes),
            "model_uncertainty": self.model_uncertainty,
            "full": self.full,
            "diagonal": self.diagonal,
            "delta": self.delta,
            "normal_offset": self.normal_offset,
            "normal_offset_diagonal": self.normal_offset_diagonal,
            "models": self.models,
            "fits": self.fits,
        }
        if self.models_differ is not None:
            out["models_differ"] = self.models_differ.to_dict()
        return out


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


def _check_same_setting(scan1: Scan, scan2: Scan) -> None:
    """Two epochs of one test: the same scanner setting (angular step within 2 %), else their noise
    and its correlation differ and one model cannot describe both."""
    from ..presets import steps_differ

    steps = [s.angular_steps()[0] for s in (scan1, scan2)]
    if steps_differ(steps):
        raise TlsnoiseError(
            f"the epochs were scanned at different settings (angular step {steps[0]:.3g} and "
            f"{steps[1]:.3g} rad: {scan1.meta.source} and {scan2.meta.source}); scan both epochs at "
            "the same setting",
            field="epochs",
        )


@dataclass
class _EpochFit:
    """One epoch fitted with one model: the full and diagonal fits, the inlier points, and the
    sensitivity of the fit to the model's parameters with their distribution (or ``None``)."""

    full: PlaneFit
    diag: PlaneFit
    pts: NDArray[np.float64]
    sens: Any
    dist: Any


def _fit_epoch(
    scan: Scan, m: StochasticModel, region: Region | None, seed: int, model_uncertainty: bool
) -> _EpochFit:
    """The one weighted fit (adjust's) of ``scan`` with ``m``; a repeatable surface is common to both
    epochs: out of it."""
    from ..model.propagation import FitSensitivity, parameter_distribution

    wf = weighted_plane_fit(scan, m, region, seed=seed, surface=False)
    plane = wf.plane
    dist = parameter_distribution(m) if model_uncertainty else None
    sens = None
    if dist is not None:
        cols, rows, obs = inlier_observations(plane, scan)
        with threadpool_limits(1):
            sens = FitSensitivity(wf.full, obs, cols, rows, m, dist)
    return _EpochFit(wf.full, wf.diagonal, scan.xyz[plane.inliers], sens, dist)


def _pair_test(
    e1: _EpochFit,
    e2: _EpochFit,
    shared: bool,
    c: NDArray[np.float64],
    alpha: float,
    seed: int,
    model_uncertainty: bool,
    draws: int,
) -> tuple[dict[str, Any], dict[str, Any], dict[str, float], dict[str, float], dict[str, Any] | None]:
    """The full and diagonal tests of two fitted epochs, the normal offsets at ``c`` under both, and
    the model-uncertainty record (``shared``: the same model drawn for both epochs)."""
    sens = (e1.sens, e2.sens)
    f1, f2 = e1.full, e2.full
    S_draws = None
    mu = None
    if any(x is not None for x in sens):
        from ..memory import check_allocation

        span = max(x.span for x in sens if x is not None)
        check_allocation(
            draws * (2 * span * 8 + 6 * 16 * 8 + 2 * 12 * 8),  # fGn lags, 4 x 4 blocks, parameters
            f"{draws} draws of the model (lines of up to {span} samples)",
            "choose fewer --draws (2,000 put the critical value within about 1 %)",
            field="draws",
        )
        rng = np.random.default_rng(seed + 7919)
        dists = (e1.dist, e2.dist)
        theta = [d.sample(draws, rng) if d is not None else None for d in dists]
        if shared and theta[0] is not None:
            theta[1] = theta[0]
        S_draws = np.zeros((draws, 4, 4))
        for x, f, th in zip(sens, (f1, f2), theta, strict=True):
            S_draws += x.covariance(th) if x is not None else f.cov_apriori
        mu = {
            "method": "predictive critical value: models drawn from each model's estimation "
            "distribution (normal, from its Fisher information), T's distribution averaged over them",
            "draws": draws,
            "shared_model": shared,
            "parameters": [list(d.names) if d is not None else [] for d in dists],
            "origin": [d.origin if d is not None else "no uncertainty (priors only)" for d in dists],
        }
    elif model_uncertainty:
        mu = {"method": "none: the model(s) carry no estimation uncertainty (every parameter a prior)"}
    full = congruence_test(f1.params, f1.cov_apriori, f2.params, f2.cov_apriori, alpha, S_draws, seed=seed)
    d1, d2 = e1.diag, e2.diag
    diag = congruence_test(d1.params, d1.cov_apriori, d2.params, d2.cov_apriori, alpha)
    off = normal_offset(f1, f1.cov_apriori, f2, f2.cov_apriori, c)
    if S_draws is not None:
        g = np.concatenate([-c, [1.0]])
        sd = np.sqrt(np.einsum("a,nab,b->n", g, S_draws, g))
        off["sd_predictive"] = float(np.sqrt(np.mean(sd**2)))
    return full, diag, off, normal_offset(d1, d1.cov_apriori, d2, d2.cov_apriori, c), mu


def _summary(full: dict[str, Any], off: dict[str, float]) -> dict[str, Any]:
    """A candidate's test in brief (``models_differ``): the offset's sd under the candidate model
    (``offset_sd``, as ``normal_offset["sd"]``) and, with the model's uncertainty, the predictive one."""
    out = {k: full[k] for k in ("T", "k", "p", "reject")}
    out["offset"] = off["value"]
    out["offset_sd"] = off["sd"]
    if "sd_predictive" in off:
        out["offset_sd_predictive"] = off["sd_predictive"]
    return out


def compare_epochs(
    scan1: Scan,
    scan2: Scan,
    model: StochasticModel | list[StochasticModel],
    region: Region | None = None,
    alpha: float = 0.05,
    seed: int = 0,
    model_uncertainty: bool = True,
    draws: int = 2000,
) -> EpochComparison:
    """Fit both epochs with the full and the diagonal covariance and test for deformation.

    ``model`` is one model for both epochs or one per epoch.  With ``model_uncertainty`` the
    fully populated test's critical value carries the estimation uncertainty of the model(s)
    (``draws`` models drawn from each model's estimation distribution, the same draws for both
    epochs when they share one model; :func:`congruence_test`); a model without any (every
    parameter a prior) is held fixed.  The diagonal test is the known-model chi-square test.

    When the two epochs' models differ (:func:`~tlsnoise.adjustment.agreement.model_differences`:
    the time model, the range model, or a channel's sigma beyond 3 joint standard errors), each
    model is applied to both epochs and the test with the larger p-value decides (H0 rejected only
    if rejected under both; the false-alarm rate stays at most alpha when either model is right,
    :mod:`tlsnoise.adjustment.agreement`); ``models_differ`` of the result records the reasons, the
    model used, both candidates and the test with each epoch's own model.  Models that agree give
    the test with each epoch's own model, as before.

    Parameters
    ----------
    scan1, scan2
        The two epochs (the same scanner setting and region of the target).
    model
        One model for both epochs, or ``[model_1, model_2]``.
    region
        The region of interest of the target (both epochs), or ``None``.
    alpha
        The significance level.
    seed
        Seeds the fits and the predictive critical value.
    model_uncertainty
        Carry the models' estimation uncertainty into the critical value.
    draws
        Models drawn from each estimation distribution.

    Returns
    -------
    EpochComparison
    """
    from .agreement import ModelsDiffer, choose_conservative, model_differences

    _check_same_setting(scan1, scan2)
    models = model if isinstance(model, list) else [model, model]
    shared = models[0] is models[1]
    scans = (scan1, scan2)

    def fit(e: int, k: int) -> _EpochFit:
        return _fit_epoch(scans[e], models[k], region, seed, model_uncertainty)

    own = (fit(0, 0), fit(1, 1))
    _check_same_target(own[0].pts, own[1].pts, own[0].full.normal)
    c = own[0].pts.mean(axis=0)
    args = (c, alpha, seed, model_uncertainty, draws)
    reasons = [] if shared else model_differences(models[0], models[1])
    used = own
    full, diag, off, off_diag, mu = _pair_test(*own, shared, *args)
    notes = prior_notes(models) + few_lines_notes(models) + time_notes(models)
    differ = None
    if reasons:
        pairs = ((own[0], fit(1, 0)), (fit(0, 1), own[1]))  # epoch 1's model, epoch 2's model
        tests = [_pair_test(a, b, True, *args) for a, b in pairs]
        summaries = [_summary(t[0], t[2]) for t in tests]
        k = choose_conservative(summaries)
        differ = ModelsDiffer(reasons, k + 1, summaries, _summary(full, off))
        used = pairs[k]
        full, diag, off, off_diag, mu = tests[k]
        notes = [*prior_notes(models), *few_lines_notes(models), differ.message()]
    f1, f2 = used[0].full, used[1].full
    return EpochComparison(
        full,
        diag,
        (f2.params - f1.params).tolist(),
        off,
        off_diag,
        [m.to_dict() for m in models],
        [
            {
                "full": {"normal": e.full.normal.tolist(), "d": e.full.d},
                "diagonal": {"normal": e.diag.normal.tolist(), "d": e.diag.d},
                "n_points": int(e.pts.shape[0]),
            }
            for e in used
        ],
        mu,
        notes,
        differ,
    )


def time_notes(models: list[StochasticModel]) -> list[str]:
    """The time model each epoch's covariance uses (lines independent, or flicker continuous in time
    with its covariance across lines)."""
    kinds = [m.time.kind for m in models]
    if all(k == "lines_independent" for k in kinds) and all(
        m.meta.get("schema") != "tlsnoise.model/3" for m in models
    ):
        return []
    say = {
        "continuous": "flicker continuous in time (the covariance across lines included)",
        "lines_independent": "lines independent",
    }
    if models[0] is models[-1] or kinds[0] == kinds[1]:
        return [f"time model: {say[kinds[0]]}"]
    return [f"time model: epoch 1 {say[kinds[0]]}, epoch 2 {say[kinds[1]]}"]


def few_lines_notes(models: list[StochasticModel]) -> list[str]:
    """A caution for each model whose standard errors rest on few lines (``estimation.small_sample``
    of the model file, :data:`tlsnoise.noise.sources.results.FEW_CLUSTERS`): its estimation
    distribution is drawn as multivariate t with ``G - 1`` degrees of freedom
    (:class:`~tlsnoise.model.propagation.ParameterDistribution`)."""
    out = []
    for k, m in enumerate(models, start=1):
        if k == 2 and m is models[0]:
            break
        small = (m.meta.get("estimation") or {}).get("small_sample")
        if small:
            who = "the model" if models[0] is models[-1] else f"epoch {k}'s model"
            out.append(
                f"{who}: {small['caution']}; the predictive critical value draws it as multivariate t "
                f"with {int(small['n_clusters']) - 1} degrees of freedom"
            )
    return out


def prior_notes(models: list[StochasticModel]) -> list[str]:
    """What the models take from the prior instead of the data (``origin`` of a model file): the test
    assumes those values, and a flicker the data would show but the geometry did not identify is
    then missing from the covariance (false alarms, as with the diagonal model)."""
    notes = []
    seen: set[int] = set()
    for k, m in enumerate(models, start=1):
        if id(m) in seen:
            continue
        seen.add(id(m))
        origin = m.meta.get("origin") or {}
        held = [c for c in ("r", "phi", "lam") if (origin.get(c) or {}).get("sigma") == "prior"]
        if not held:
            continue
        who = "the model" if models[0] is models[-1] else f"epoch {k}'s model"
        desc = ", ".join(
            f"{c} ({'white' if m.channels[c].R == 0 else 'R ' + format(m.channels[c].R, '.2f')}, "
            + (
                f"{1e3 * m.channels[c].sigma:.3f} mm)"
                if c == "r"
                else f'{m.channels[c].sigma / ARCSEC:.2f}")'
            )
            for c in held
        )
        text = f"{who} holds the prior for {desc}: not identified by its scan, so the test assumes it"
        if "r" in held:
            text += (
                "; the range noise matters most for the offset: if it is correlated, this test sees "
                "movement that is not there (as the diagonal model does). Estimate the model from a "
                "larger region or an independent scan of a larger target (analyze), and give it with --model"
            )
        notes.append(text)
    return notes
