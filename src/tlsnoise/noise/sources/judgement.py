"""The judgement at the source fit's optimum (:func:`~tlsnoise.noise.sources.fit.fit_sources`):
the range model chosen, which sources the data identify, a flicker the likelihood ratio does not
establish, an H held at its bound where that identifies a source, angles confounded with the range
model, the phi/lam cross term, the covariance the standard errors come from, the other optima and
the notes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from .data import SourceData
from .params import (
    GEOMETRY_HINT,
    H_HI,
    IDX,
    INCIDENCE_SPREAD_MIN,
    MULTIMODAL_DL,
    RANGE_MODELS,
    SE_SHAPE,
    SOURCES,
    UNITS,
    Theta,
)
from .presence import LR_PRESENT, presence_test
from .results import (
    Covariance,
    covariance_at,
    derived_parameters,
)
from .spectral import Optimum, SpectralModel, fisher_scoring

# the time model's choice: each model's optimum to the fit's own tolerance.  Stopped at 0.02 per
# step the continuous model's optimum depended on the start by up to 1.1 units of -2 log L (the
# choice decides at TIME_TIE = 2; tests/test_sources.py), so the choice depended on the start


SOURCE_CONFOUND_CORR = 0.95  # an angle's variance this correlated with the range's: confounded with it


H_HOLD = 0.9  # a source not identified with its flicker's H above this: H held at the upper bound


LR_WHITE = 5.991  # chi-square(2) 95 %: a source's flicker (c, H) against white noise


CONFOUND_SE_RATIO = 5.0  # angle SE in the general range model over the chosen one's: confounded


@dataclass(frozen=True)
class MultiStart:
    """The optima reached from every start of one range model, best first."""

    kind: str
    free: NDArray[np.bool_]
    optima: list[tuple[str, Optimum]]

    @property
    def best(self) -> Optimum:
        return self.optima[0][1]

    @property
    def iterations(self) -> int:
        return sum(o.iterations for _, o in self.optima)


@dataclass(frozen=True)
class ModelChoice:
    """The range models fitted and the one chosen."""

    fits: list[MultiStart]
    chosen: MultiStart
    table: list[dict[str, Any]] = field(default_factory=list)


def choose_range_model(model: SpectralModel, fits: list[MultiStart], criterion: str) -> ModelChoice:
    """The range model with the smallest AIC or BIC of ``-2 log L`` (``n`` the frequencies used)."""
    n_f = model.n_frequencies
    rows = []
    for f in fits:
        k = int(f.free.sum())
        L = f.best.neg2loglik
        rows.append(
            {"range_model": f.kind, "neg2loglik": L, "k": k, "aic": L + 2 * k, "bic": L + k * math.log(n_f)}
        )
    i = int(np.argmin([r[criterion] for r in rows]))
    for j, r in enumerate(rows):
        r["chosen"] = j == i
        r["candidate"] = True
    return ModelChoice(fits, fits[i], rows)


@dataclass
class Judgement:
    """Stage 5-6: where the fit ends and what the rule says of it.  ``forced`` holds the sources
    that are not identified (their note): nuisances integrated over their plausible range."""

    opt: Optimum
    free: NDArray[np.bool_]
    cov: Covariance
    params: dict[str, dict[str, Any]]
    cross: dict[str, Any] | None
    range_model: dict[str, Any]
    forced: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    cross_fitted: bool = False
    confounded: dict[str, bool] = field(default_factory=dict)


def judge_at_optimum(
    model: SpectralModel, choice: ModelChoice, prior: dict[str, float], cross: bool
) -> Judgement:
    """Stages 5 and 6 in order: the cross term, confounding with the range model, the rule at the
    optimum, H held at its bound where that identifies a source, the nuisances integrated, the
    likelihood-ratio tests of presence and of flicker.  Each step refits only what it must."""
    chosen = choice.chosen
    opt, free = chosen.best, chosen.free
    cov = covariance_at(model, opt.theta, opt.E, opt.D, free)
    st = Judgement(opt, free, cov, {}, None, {})
    if cross:
        st.opt, st.free, st.cov, st.cross_fitted, note = _cross_term(model, chosen, opt, free, cov, prior)
        if note:
            st.notes.append(note)
    st.confounded = _confounded(model, choice, st.cov, st.opt.theta)
    _rejudge(st, model, prior, chosen.kind, integrate=False)
    st.forced = {s: st.params[s]["note"] for s in SOURCES if not st.params[s]["identified"]["sigma"]}
    for s, c in _with_range(st.opt.theta, st.cov).items():
        if c > SOURCE_CONFOUND_CORR:
            # the targets modulate this angle's noise and the range noise alike: their sum is
            # determined, their split is not; neither is identified
            st.forced.setdefault(
                s,
                f"not identified: confounded with the range noise (the targets modulate the two alike: "
                f"correlation of their variances {c:.2f}); add a target facing the scanner",
            )
            st.forced.setdefault(
                "r",
                f"not identified: confounded with the {s} noise (the targets modulate the two alike: "
                f"correlation of their variances {c:.2f}); add a target facing the scanner",
            )
    held = _hold_h_at_bound(
        model, st.opt, st.free, st.params, prior, st.cross_fitted, chosen.kind, st.confounded
    )
    if held is not None:
        st.opt, st.free, st.cov, st.params, st.cross, st.range_model, note, won = held
        st.notes.append(note)
        st.forced = {s: v for s, v in st.forced.items() if s not in won}
    if st.forced:
        _rejudge(st, model, prior, chosen.kind)
    absent = presence_test(model, st.opt, st.free, st.params)
    if absent:
        for s_, lr in absent.items():
            st.forced[s_] = (
                f"not identified: its presence is not established (likelihood ratio at most {lr:.1f} "
                f"against no {s_} noise, below the chi-square(3) 95 % quantile {LR_PRESENT:.1f}); "
                f"{GEOMETRY_HINT[s_]} would identify it"
            )
        _rejudge(st, model, prior, chosen.kind)
    white = _flicker_test(model, st.opt, st.free, st.params)
    if white:
        _fit_white(st, model, prior, chosen.kind, white)
    return st


def _rejudge(st: Judgement, model: SpectralModel, prior, kind: str, integrate: bool = True) -> None:
    """The covariance (the forced sources integrated over their plausible range) and the rule again."""
    if integrate:
        st.cov = covariance_at(model, st.opt.theta, st.opt.E, st.opt.D, st.free, tuple(st.forced))
    st.params, st.cross, st.range_model = derived_parameters(
        st.opt.theta, st.cov, prior, st.cross_fitted, kind, st.confounded, st.forced
    )


def _fit_white(st: Judgement, model: SpectralModel, prior, kind: str, white: dict[str, float]) -> None:
    """The sources whose flicker the likelihood ratio does not establish: white noise (the simpler
    model the data do not reject), fitted as such."""
    t2 = st.opt.theta.copy()
    fr = st.free.copy()
    for s in white:
        t2[IDX[f"a_{s}"]] += t2[IDX[f"c_{s}"]]
        t2[IDX[f"c_{s}"]], t2[IDX[f"H_{s}"]] = 0.0, 0.5
        fr[[IDX[f"c_{s}"], IDX[f"H_{s}"]]] = False
        if s != "r":
            t2[IDX["c_x"]], fr[IDX["c_x"]] = 0.0, False
    st.opt, st.free = fisher_scoring(model, t2, fr), fr
    _rejudge(st, model, prior, kind)
    for s, lr in white.items():
        p = st.params[s]
        if not p["identified"]["sigma"]:
            continue
        p["flicker"] = (
            f"not detected (likelihood ratio {lr:.2f} against white noise, below the 95 % quantile "
            f"{LR_WHITE:.2f} of chi-square(2)): fitted as white noise"
        )
        p["se"]["R"] = None
        p["identified"]["R"] = p["identified"]["H"] = False
        p.get("ci95", {}).pop("R", None)
        st.notes.append(
            f"no flicker detected in the {s} noise (likelihood ratio {lr:.2f} against white noise): "
            "fitted as white noise"
        )


def _cross_term(model, chosen: MultiStart, opt: Optimum, free, cov: Covariance, prior):
    """Fit ``rho`` when both angles' flicker is identified and the information at ``rho = 0`` gives
    it a standard error of at most :data:`SE_SHAPE`; keep it when it is then identified."""
    params, _, _ = derived_parameters(opt.theta, cov, prior, False, chosen.kind)
    if not (params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"]):
        return (
            opt,
            free,
            cov,
            False,
            "the phi/lam flicker correlation rho needs both angles' flicker identified: left out",
        )
    free_x = free.copy()
    free_x[IDX["c_x"]] = True
    cov0 = covariance_at(model, opt.theta, opt.E, opt.D, free_x)
    th = Theta(opt.theta)
    g = np.zeros(12)
    den = math.sqrt(th.c("phi") * th.c("lam"))
    g[IDX["c_x"]] = 1.0 / den if den > 0 else 0.0
    se0 = math.sqrt(max(float(g @ cov0.reported @ g), 0.0)) if den > 0 else math.inf
    if not se0 <= SE_SHAPE:
        return (
            opt,
            free,
            cov,
            False,
            f"the phi/lam flicker correlation rho is not identified by this geometry (SE {se0:.2g} at "
            "rho = 0): left out (rho = 0)",
        )
    o2 = fisher_scoring(model, opt.theta, free_x)
    c2 = covariance_at(model, o2.theta, o2.E, o2.D, free_x)
    _, crs, _ = derived_parameters(o2.theta, c2, prior, True, chosen.kind)
    if crs["identified"]["rho"]:
        return o2, free_x, c2, True, None
    return (
        opt,
        free,
        cov,
        False,
        f"the phi/lam flicker correlation rho is not identified (SE {crs['se']['rho']:.2g}): left out "
        "(rho = 0)",
    )


def _hold_h_at_bound(model, opt: Optimum, free, params, prior, cross_fitted, kind, conf):
    """A source whose sigma is not identified with H free while its flicker runs towards H = 1
    (estimate at least :data:`H_HOLD`): with H near 1 on short lines the flicker variance is hardly
    separable from a level (above all without the line means), and the likelihood's ridge runs to the
    bound.  Refit with that H held at the upper bound (the most correlated model the box allows,
    conservative for a deformation test); kept when sigma and R are then identified.  Returns the
    new ``(opt, free, cov, params, cross, range_model, note, sources held)`` or ``None``."""
    th = Theta(opt.theta)
    cand = [
        s
        for s in SOURCES
        if not params[s]["identified"]["sigma"]
        and not params[s].get("confounded")
        and th.c(s) > 0.02 * th.variance(s)
        and th.H(s) >= H_HOLD
        and (s == "r" or th.variance(s) > 0)
    ]
    if not cand:
        return None
    t2 = opt.theta.copy()
    fr = free.copy()
    for s in cand:
        t2[IDX[f"H_{s}"]] = H_HI
        fr[IDX[f"H_{s}"]] = False
    o2 = fisher_scoring(model, t2, fr)
    c2 = covariance_at(model, o2.theta, o2.E, o2.D, fr)
    p2, crs2, rm2 = derived_parameters(o2.theta, c2, prior, cross_fitted, kind, conf)
    won = [s for s in cand if p2[s]["identified"]["sigma"] and p2[s]["identified"]["R"]]
    if not won:
        return None
    for s in won:
        p2[s]["origin"]["H"] = "bound"
        p2[s]["H"] = H_HI
        p2[s]["identified"]["H"] = False
        p2[s]["H_note"] = (
            f"held at the upper bound {H_HI}: with H free (estimate {th.H(s):.3f}) sigma is not identified, "
            "the flicker variance of H near 1 being hardly separable from a level on lines this short; "
            "sigma and R are fitted with H held there (conservative for a deformation test)"
        )
    note = (
        f"the {', '.join(won)} flicker runs towards H = 1, where on lines this short its variance is hardly "
        f"separable from a level: H is held at the upper bound {H_HI} and sigma, R fitted with it"
    )
    return o2, fr, c2, p2, crs2, rm2, note, won


def _flicker_test(model: SpectralModel, opt: Optimum, free, params: dict) -> dict[str, float]:
    """The likelihood-ratio test of flicker (``c_s = 0``, two parameters: ``c_s``, ``H_s``) for every
    identified source whose flicker is not clearly established (``R`` within two SE of 0, or ``H``
    below 0.55, where fGn is nearly white); returns the sources whose ratio stays at or below
    :data:`LR_WHITE` with their ratios."""
    th = Theta(opt.theta)
    out = {}
    for s in SOURCES:
        p = params[s]
        if not p["identified"]["sigma"]:
            continue
        se_R = p["se"].get("R")
        weak = th.c(s) <= 1e-9 * th.variance(s) or th.H(s) < 0.55 or se_R is None or not (th.R(s) > 2 * se_R)
        if not weak:
            continue
        t2 = opt.theta.copy()
        t2[IDX[f"a_{s}"]] += t2[IDX[f"c_{s}"]]
        t2[IDX[f"c_{s}"]], t2[IDX[f"H_{s}"]] = 0.0, 0.5
        fr = free.copy()
        fr[[IDX[f"c_{s}"], IDX[f"H_{s}"]]] = False
        if s != "r":
            t2[IDX["c_x"]], fr[IDX["c_x"]] = 0.0, False
        try:
            o = fisher_scoring(model, t2, fr)
        except TlsnoiseError:
            continue
        lr = max(o.neg2loglik - opt.neg2loglik, 0.0)
        if lr <= LR_WHITE:
            out[s] = float(lr)
    return out


def _with_range(theta, cov: Covariance) -> dict[str, float]:
    """Per angle: ``|correlation|`` of its variance with the range's in the model-based covariance."""
    out = {}
    C = cov.model
    g_r = np.zeros(12)
    g_r[[IDX["a_r"], IDX["c_r"]]] = 1.0
    v_r = float(g_r @ C @ g_r)
    for s in ("phi", "lam"):
        g = np.zeros(12)
        g[[IDX[f"a_{s}"], IDX[f"c_{s}"]]] = 1.0
        v = float(g @ C @ g)
        out[s] = abs(float(g_r @ C @ g)) / math.sqrt(v_r * v) if v > 0 and v_r > 0 else 0.0
    return out


def _confounded(model: SpectralModel, choice: ModelChoice, cov: Covariance, theta) -> dict[str, bool]:
    """Angles whose estimate rests on the chosen range model: in the most general range model
    fitted (incidence and/or intensity terms free), their sigma's standard error is more than
    :data:`CONFOUND_SE_RATIO` times that of the chosen model, or their sigma there lies more than 2
    of its standard errors from the chosen model's.  At one distance, range noise that grows with
    incidence adds to a tilted target's misclosures what angle noise adds (docs/method.md, step 9):
    the data then cannot tell the two apart, and the chosen model's small SE only restates its
    assumption.  Measured: three SH targets at 10 m with 1 m panels, SE ratio 2-3 (kappa SE 0.07);
    three EH targets at 20 m with 0.6 m panels, 10-25 (kappa SE 0.35)."""
    out = {"phi": False, "lam": False}
    general = max(choice.fits, key=lambda f: int(f.free.sum()))
    if general is choice.chosen or general.free.sum() <= choice.chosen.free.sum():
        return out
    g_opt = general.best
    g_cov = covariance_at(model, g_opt.theta, g_opt.E, g_opt.D, general.free).reported
    th, tg = Theta(theta), Theta(g_opt.theta)
    C = cov.reported
    for s in ("phi", "lam"):
        se_c = math.sqrt(max(float(th.gradients(s)["sigma"] @ C @ th.gradients(s)["sigma"]), 0.0))
        gg = tg.gradients(s)["sigma"]
        se_g = math.sqrt(max(float(gg @ g_cov @ gg), 0.0))
        if se_c > 0 and se_g > CONFOUND_SE_RATIO * se_c:
            out[s] = True
        if se_g > 0 and abs(tg.sigma(s) - th.sigma(s)) > 2.0 * se_g:
            out[s] = True
        if not math.isfinite(se_g) or tg.sigma(s) <= 0:
            out[s] = True
    return out


def _optima(chosen: MultiStart, params: dict, C) -> list[dict[str, Any]]:
    """The optima within :data:`MULTIMODAL_DL` of the best, each with its sigmas and whether its
    identified parameters differ from the best's by more than one SE."""
    best = chosen.best
    out = []
    th0 = Theta(best.theta)
    for label, o in chosen.optima:
        if o.neg2loglik - best.neg2loglik > MULTIMODAL_DL:
            continue
        th = Theta(o.theta)
        distinct = False
        for s in SOURCES:
            if not params[s]["identified"]["sigma"]:
                continue
            for name in ("sigma", "R", "H"):
                se = params[s]["se"].get(name) if params[s]["identified"][name] else None
                if se and math.isfinite(se):
                    a, b = getattr(th, name)(s), getattr(th0, name)(s)
                    distinct |= abs(a - b) > se
        out.append(
            {
                "start": label,
                "neg2loglik": o.neg2loglik,
                "delta": o.neg2loglik - best.neg2loglik,
                "sigma": {s: th.sigma(s) for s in SOURCES},
                "R": {s: th.R(s) for s in SOURCES},
                "H": {s: th.H(s) for s in SOURCES},
                "distinct": bool(distinct),
            }
        )
    return out


def _notes(params, test, use_means: bool, across: str, chosen: MultiStart, opt: Optimum) -> list[str]:
    notes = [f"across lines: {test.verdict}"] if test.independent is not None else []
    if test.independent is False and across == "independent":
        notes.append("the line means were used anyway (across = 'independent')")
    if not use_means and across == "auto" and test.independent is None:
        notes.append("the line means were left out: too few lines to test their independence")
    for s in SOURCES:
        p = params[s]
        if not p["identified"]["sigma"]:
            notes.append(
                f"the {s} noise is {p['note']}; the VCM uses the prior ({p['sigma']:.3g} {UNITS[s]}, white)"
            )
        elif p.get("origin", {}).get("H") == "bound":
            notes.append(
                f"the {s} flicker's H is at the upper bound of its box; sigma and R are conditional on it"
            )
    if not opt.converged:
        notes.append("the source fit did not converge within its iteration limit")
    return notes


def range_candidates(data: SourceData, range_models: tuple[str, ...] | str) -> tuple[str, ...]:
    """The range models to compare (``"auto"``: constant, incidence where the incidence varies,
    the intensity models where intensities vary); checked against what the data hold."""
    if isinstance(range_models, str):
        if range_models == "auto":
            inc = float(np.std(data.log_inc)) > INCIDENCE_SPREAD_MIN
            ints = data.log_int is not None
            range_models = ("constant",) + (("incidence",) if inc else ()) + (("intensity",) if ints else ())
            range_models += ("incidence+intensity",) if inc and ints else ()
        else:
            range_models = (range_models,)
    for rmk in range_models:
        if rmk not in RANGE_MODELS:
            raise TlsnoiseError(
                f"range model must be one of {RANGE_MODELS}, got {rmk!r}", field="range_model"
            )
        if "intensity" in rmk and data.log_int is None:
            raise TlsnoiseError(
                "the intensity range model needs intensities that vary over the points", field="range_model"
            )
    return tuple(sorted(range_models, key=lambda k: k != "constant"))
