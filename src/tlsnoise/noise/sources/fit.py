"""The source fit: one likelihood, several starts, the best optimum kept.

Stages, each a function with a small typed result:

1. :func:`starts`: where the optimiser begins.  The variances from the misclosures' second moments
   (``E w^2 = sum_s B_s^2 sigma_s^2``, non-negative least squares over the segments, no prior), a
   screening of flicker shapes ``(R, H)`` per source on a grid, and the prior;
2. :func:`multistart`: bounded Fisher scoring (:func:`~tlsnoise.noise.sources.spectral.fisher_scoring`)
   from every start, every parameter free; the best optimum kept, the others within
   :data:`~tlsnoise.noise.sources.params.MULTIMODAL_DL` units of ``-2 log L`` recorded;
3. the across-line test (:mod:`~tlsnoise.noise.sources.across`) at the within-line fit: while the
   lines are independent, the line means join the likelihood and the fit is repeated;
4. the range models (constant, incidence, intensity, both) by BIC of the same likelihood;
5. the cross term ``rho`` where the information at ``rho = 0`` says it would be identified;
6. :func:`~tlsnoise.noise.sources.results.covariance_at` and the rule, judged at the optimum of the
   full model: an unidentified source stays free in the fit (a nuisance whose uncertainty the
   others' covariance carries) and holds the prior in the result.

The prior is one start among several and the value an unidentified source reports; it does not
steer the estimate (tests/test_sources.py runs the same data with the prior scaled by 0.3 and 3).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from .across import across_line_test
from .bound import annotate_bounds
from .continuous import MIN_LINES as CONTINUOUS_MIN_LINES
from .continuous import MeansTerm, TimeChoice
from .data import SourceData, normalise_intensity, thin
from .intervals import profile_judgement

# the time model's choice: each model's optimum to the fit's own tolerance.  Stopped at 0.02 per
# step the continuous model's optimum depended on the start by up to 1.1 units of -2 log L (the
# choice decides at TIME_TIE = 2; tests/test_sources.py), so the choice depended on the start
from .judgement import (
    Judgement,
    ModelChoice,
    MultiStart,
    _notes,
    _optima,
    choose_range_model,
    judge_at_optimum,
    range_candidates,
)
from .modulation import Design
from .params import (
    IDX,
    MAX_POINTS,
    MULTIMODAL_DL,
    P_INDEPENDENT,
    SOURCES,
    Theta,
    with_values,
)
from .results import (
    SourceFit,
    estimation_covariance,
)
from .spectral import Optimum, SpectralModel, fisher_scoring

CHOICE_ITER = 300


CHOICE_TOL = 2e-3


CHOICE_POINTS = 40_000


TIME_TIE = 2.0  # units of -2 log L the continuous model must gain to be chosen


SHAPES = ((0.2, 0.6), (0.5, 0.85), (0.8, 0.97))  # (R, H) per source screened for the starts


N_SCREENED = 2  # best screened starts fitted


DEFAULT_PRIOR = {"r": 0.3e-3, "phi": 9.696273622190722e-06, "lam": 9.696273622190722e-06}  # 2"


@dataclass(frozen=True)
class Start:
    """One start of the optimiser."""

    label: str
    theta: NDArray[np.float64]


def moment_variances(data: SourceData) -> NDArray[np.float64]:
    """``sigma_s^2`` from the misclosures' second moments, ``E w_i^2 = sum_s B_s,i^2 sigma_s^2`` at every
    point (non-negative least squares through the 3 x 3 normal equations; no prior).  Each is at least
    1e-4 of the variance that alone would explain the misclosures of the points most sensitive to it.
    Per point, not per line: along a line ``B_phi`` of a facing panel grows from its centre while
    ``B_r`` stays, which separates them; the lines' means of ``B^2`` hardly differ."""
    from scipy.optimize import nnls

    X = data.B**2
    y = data.w**2
    scale = np.maximum(X.max(axis=0), 1e-300)
    Xs = X / scale
    G = Xs.T @ Xs
    b = Xs.T @ y
    try:
        Rm = np.linalg.cholesky(G + 1e-12 * np.trace(G) * np.eye(3)).T
        sol, _ = nnls(Rm, np.linalg.solve(Rm.T, b))
    except np.linalg.LinAlgError:
        sol = np.zeros(3)
    s2 = sol / scale
    floor = 1e-4 * float(np.mean(y)) / scale
    return np.maximum(s2, floor)


def starts(model: SpectralModel, prior: dict[str, float], kind: str) -> list[Start]:
    """The starts of one fit: the best :data:`N_SCREENED` of the shape grid at the moment variances,
    the range alone (the angles at 1e-4 of their moment variances), and the prior (``R`` 0.5, ``H``
    0.75; the range variance from the moments)."""
    s2 = moment_variances(model.data)
    kappa = 1.0 if "incidence" in kind else 0.0
    scored = []
    for shapes in itertools.product(SHAPES, repeat=3):
        th = Theta.from_sources(
            {s: (math.sqrt(s2[i]), R, H) for i, (s, (R, H)) in enumerate(zip(SOURCES, shapes, strict=True))}
        ).values
        E, _ = model.evaluate(th, deriv=False)
        if np.all(E > 0):
            scored.append((model.neg2loglik(E), shapes, th))
    scored.sort(key=lambda z: z[0])
    out = [Start(f"moments, shapes {sh}", th) for _, sh, th in scored[:N_SCREENED]]
    # the angles nearly absent, the range with all of the misclosures' variance
    v_r = float(np.mean(model.data.w**2)) / max(float(np.mean(model.data.B[:, 0] ** 2)), 1e-300)
    tiny = 1e-4 * s2
    out.append(
        Start(
            "range only",
            Theta.from_sources(
                {
                    "r": (math.sqrt(v_r), 0.5, 0.85),
                    "phi": (math.sqrt(tiny[1]), 0.5, 0.85),
                    "lam": (math.sqrt(tiny[2]), 0.5, 0.85),
                }
            ).values,
        )
    )
    pr = Theta.from_sources(
        {
            "r": (math.sqrt(s2[0]), 0.5, 0.75),
            "phi": (prior["phi"], 0.5, 0.75),
            "lam": (prior["lam"], 0.5, 0.75),
        }
    ).values
    out.append(Start("prior", pr))
    if kappa:
        out = [Start(s.label, with_values(s.theta, kappa=kappa)) for s in out]
    return out


COARSE_POINTS = 80_000  # samples of the coarse likelihood the starts are fitted on (whole segments)


COARSE_KEEP = 6.0  # coarse optima within this many units of -2 log L of the best are refined on all data


def coarse_model(model: SpectralModel) -> SpectralModel | None:
    """The same likelihood on at most :data:`COARSE_POINTS` samples (whole segments, evenly spread,
    :func:`thin`; the line sums' term rebuilt on them), or ``None`` when the data are not more than
    twice that.  The multistart runs on it and only its best optima are refined on all the data: the
    optima of the two lie close (the thinned data are a sample of the same segments), so that the
    refinement takes a few steps where every start would take tens."""
    if model.data.m <= 2 * COARSE_POINTS:
        return None
    small = SpectralModel.build(thin(model.data, COARSE_POINTS), with_means=model.with_means)
    if model.across_term is not None:
        t = model.across_term
        term = MeansTerm.build(small, t.samples_per_line, t.continuous)
        if term.n_lines == 0:
            return None
        small = small.with_time_term(term)
    return small


AGREE = 3  # starts that reached the best optimum (within AGREE_DL) before the others are skipped


AGREE_DL = 0.05


def multistart(
    model: SpectralModel,
    kind: str,
    begin: list[Start],
    cross: bool = False,
    coarse: SpectralModel | None = None,
) -> MultiStart:
    """Fit the range model ``kind`` from the starts in ``begin``, in order, until :data:`AGREE` of them
    have reached the best optimum so far (within :data:`AGREE_DL` of ``-2 log L``); optima sorted by
    ``-2 log L``.  A likelihood whose starts disagree is fitted from all of them.

    ``coarse`` (:func:`coarse_model`): the starts are fitted on it, and its distinct optima within
    :data:`COARSE_KEEP` of its best are refined on ``model``; the result holds the refined optima."""
    free = Theta(np.zeros(12)).free_mask(kind, cross)
    if coarse is not None:
        first = multistart(coarse, kind, begin, cross)
        best = first.best.neg2loglik
        keep: list[tuple[str, Optimum]] = []
        for label, o in first.optima:
            if o.neg2loglik - best > COARSE_KEEP:
                break
            if any(abs(o.neg2loglik - k.neg2loglik) <= AGREE_DL for _, k in keep):
                continue  # the same optimum reached from another start
            keep.append((label, o))
        refined = [(label, fisher_scoring(model, o.theta, free)) for label, o in keep]
        refined.sort(key=lambda z: z[1].neg2loglik)
        return MultiStart(kind, free, refined)
    opts = []
    for st in begin:
        if len(opts) >= AGREE:
            best = min(o.neg2loglik for _, o in opts)
            if sum(o.neg2loglik - best <= AGREE_DL for _, o in opts) >= AGREE:
                break
        th = st.theta.copy()
        if not cross:
            th[IDX["c_x"]] = 0.0
        if "incidence" not in kind:
            th[IDX["kappa"]] = 0.0
        if "intensity" not in kind:
            th[IDX["b"]] = 0.0
        opts.append((st.label, fisher_scoring(model, th, free)))
    opts.sort(key=lambda z: z[1].neg2loglik)
    return MultiStart(kind, free, opts)


def fit_sources(
    data: SourceData,
    prior: dict[str, float] | None = None,
    range_models: tuple[str, ...] | str = "auto",
    cross: bool = True,
    criterion: str = "bic",
    max_points: int = MAX_POINTS,
    across: str = "auto",
    samples_per_line: float | None = None,
    time_model: str = "auto",
) -> SourceFit:
    """Maximum-likelihood estimate of the range, phi and lam noise (see the module docstring).

    Parameters
    ----------
    data
        Segments of one or several targets (:func:`source_data`, :func:`combine`).
    prior
        Prior standard deviations ``{"r": m, "phi": rad, "lam": rad}``: one start of the optimiser and
        the value reported for a source the geometry does not identify (default 0.3 mm and
        2 arcseconds).
    range_models
        Candidates for the range noise's dependence (:data:`RANGE_MODELS`); ``"auto"``: constant,
        incidence where the incidence angle varies (SD of ``log(1/cos alpha)`` above
        :data:`~tlsnoise.noise.sources.params.INCIDENCE_SPREAD_MIN`), the intensity models where
        intensities vary.  The one with the smallest ``criterion`` (``"bic"`` or ``"aic"`` of
        ``-2 log L``) is kept.
    cross
        Estimate the correlation ``rho`` of the phi and lam flicker parts where identified.
    max_points
        Samples used at most (whole segments, evenly spread; :func:`thin`).
    across
        ``"auto"``: the line means join the likelihood unless the across-line test rejects
        independent lines; ``"independent"``: always; ``"within"``: never (the within-line spectra
        only).
    samples_per_line
        ``P = T_line f_laser``, the samples of one line period (the time from one line to the next);
        ``None``: unknown, the time model cannot be judged and lines are taken as independent.
    time_model
        ``"auto"``: the time model whose likelihood of the line sums is larger at the within-line
        estimate (:mod:`~tlsnoise.noise.sources.continuous`); ``"continuous"`` or
        ``"lines_independent"``: that one.  With ``"continuous"`` the fit maximises the within-line
        likelihood plus the exact likelihood of the line sums.
    """
    from threadpoolctl import threadpool_limits

    prior = dict(DEFAULT_PRIOR, **(prior or {}))
    if criterion not in ("bic", "aic"):
        raise TlsnoiseError(f"criterion must be 'bic' or 'aic', got {criterion!r}", field="criterion")
    if across not in ("auto", "independent", "within"):
        raise TlsnoiseError(
            f"across must be 'auto', 'independent' or 'within', got {across!r}", field="across"
        )
    if time_model not in ("auto", "continuous", "lines_independent"):
        raise TlsnoiseError(
            f"time_model must be 'auto', 'continuous' or 'lines_independent', got {time_model!r}",
            field="time_model",
        )
    data = normalise_intensity(thin(data, max_points))
    kinds = range_candidates(data, range_models)
    with threadpool_limits(1):
        lik = build_likelihood(data, prior, across, samples_per_line, time_model)
        choice = fit_range_models(lik, prior, kinds, criterion)
        state = judge_at_optimum(lik.model, choice, prior, cross)
        profile_judgement(lik.model, state)  # the intervals: profile likelihood (intervals.py)
        test = _time_verdict(lik, state.opt)
    annotate_bounds(state.params, data.lengths)  # an H at its bound: what the data identify
    notes = _notes(state.params, test, lik.use_means, across, choice.chosen, state.opt) + state.notes
    C = state.cov.reported
    optima = _optima(choice.chosen, state.params, C)
    if any(o["distinct"] for o in optima[1:]):
        notes.append(
            "another start reached an optimum within "
            f"{MULTIMODAL_DL:g} units of -2 log L with estimates more than one standard error away "
            "(result.json sources.optima): the likelihood is multimodal for this geometry"
        )
    opt = state.opt
    return SourceFit(
        state.params,
        state.cross,
        state.range_model,
        opt.neg2loglik,
        lik.model.n_frequencies,
        data.m,
        int(data.lengths.size),
        len(set(data.target.tolist())),
        sum(f.iterations for f in choice.fits),
        opt.converged,
        choice.table,
        notes,
        opt.theta,
        C,
        estimation_covariance(opt.theta, C, state.params),
        test,
        (
            "within-line spectra and the exact likelihood of the line sums, flicker continuous in time"
            if lik.time is not None and lik.time.continuous
            else "within-line spectra and line means"
            if lik.use_means
            else "within-line spectra"
        ),
        optima,
        state.cov.model,
    )


# ---------------------------------------------------------------------- stages


@dataclass(frozen=True)
class Likelihood:
    """Stages 1-3: the likelihood the fit maximises (with the line means where the across-line test
    does not reject independent lines), the test, and the within-line fit it was judged at."""

    model: SpectralModel
    test: Any  # AcrossLines
    base: MultiStart
    first: list[Start]
    time: TimeChoice | None = None
    terms: dict[str, MeansTerm] = field(default_factory=dict)
    coarse: SpectralModel | None = None  # the same likelihood on fewer samples (coarse_model)

    @property
    def use_means(self) -> bool:
        return self.model.with_means


def build_likelihood(
    data: SourceData,
    prior: dict[str, float],
    across: str,
    samples_per_line: float | None = None,
    time_model: str = "auto",
) -> Likelihood:
    """The within-line fit (one start: the across-line test is scale-free), the test of independent
    lines at it, the time model (the likelihood of the line sums under each, at the within-line
    estimate) and the likelihood the fit then maximises."""
    design = Design.build(data)
    within = SpectralModel.build(data, with_means=False, design=design)
    if within.n_frequencies < 20:
        raise TlsnoiseError("too few frequencies for the source fit (enlarge the region)", field="region")
    small = coarse_model(within)
    first = starts(small or within, prior, "constant")
    if small is not None and across != "within":
        # the within-line fit is a start and the point the test is judged at, not a result: its
        # optimum on the coarse likelihood (refined on all data it crawls along the H of an angle
        # that the within-line spectra hardly determine, to the same test and the same final fit)
        base = multistart(small, "constant", first[:1])
        at = base.best.theta
        E_base = within.evaluate(at, deriv=False)[0]
    else:
        base = multistart(within, "constant", first if across == "within" else first[:1], coarse=small)
        at, E_base = base.best.theta, base.best.E
    test = across_line_test(within, E_base, data.names)
    time, terms = choose_time_model(within, at, samples_per_line, time_model)
    if time is not None and time.continuous:
        model = within.with_time_term(terms["continuous"])
        return Likelihood(model, test, base, first, time, terms, coarse_model(model))
    use_means = across == "independent" or (across == "auto" and test.independent is not False)
    model = within.with_means_weight(True) if use_means and data.lengths.size > 3 else within
    coarse = None if small is None else small.with_means_weight(model.with_means)
    return Likelihood(model, test, base, first, time, terms, coarse)


def choose_time_model(
    within: SpectralModel, at: NDArray[np.float64], samples_per_line: float | None, time_model: str
) -> tuple[TimeChoice | None, dict[str, MeansTerm]]:
    """The time model with the larger likelihood, each at its own optimum of the within-line
    likelihood plus its line sums' term (both have the same parameters: the likelihood ratio
    decides; on at most :data:`CHOICE_POINTS` samples, whole segments evenly spread), or the one
    asked for; ``None`` when the line period is unknown or no target has enough lines."""
    if samples_per_line is None or not math.isfinite(samples_per_line) or samples_per_line < 1:
        if time_model == "continuous":
            raise TlsnoiseError(
                "the continuous time model needs the line period (--line-period, time stamps or a "
                "preset with its mirror speed)",
                field="time_model",
            )
        return None, {}
    span = int(within.data.span.max())
    if samples_per_line < span:
        raise TlsnoiseError(
            f"one line period of {samples_per_line:g} samples is shorter than the lines' {span} samples: "
            "the line period or the laser frequency is wrong; give the time of one mirror revolution "
            "with --line-period [s], or the setting with --preset or --f-laser",
            field="line_period",
        )
    terms = {
        "continuous": MeansTerm.build(within, samples_per_line, True),
        "lines_independent": MeansTerm.build(within, samples_per_line, False),
    }
    n_lines = terms["continuous"].n_lines
    if n_lines == 0:
        if time_model == "continuous":
            raise TlsnoiseError(
                f"the continuous time model needs a target of at least {CONTINUOUS_MIN_LINES} lines",
                field="time_model",
            )
        return None, {}
    n2: dict[str, float] = {}
    optima: dict[str, Optimum] = {}
    if time_model == "auto":
        # each time model at its own optimum of the within-line likelihood plus its line sums' term
        # (the within-line optimum alone extrapolates the flicker to the line sums poorly)
        free = Theta(np.zeros(12)).free_mask("constant", False)
        th = at.copy()
        th[IDX["c_x"]] = th[IDX["kappa"]] = th[IDX["b"]] = 0.0
        small, small_terms = within, terms
        if within.data.m > CHOICE_POINTS:
            small = SpectralModel.build(thin(within.data, CHOICE_POINTS), with_means=False)
            small_terms = {k: MeansTerm.build(small, samples_per_line, k == "continuous") for k in terms}
            if small_terms["continuous"].n_lines == 0:
                small, small_terms = within, terms
        for k, term in small_terms.items():
            optima[k] = fisher_scoring(
                small.with_time_term(term), th, free, max_iter=CHOICE_ITER, tol=CHOICE_TOL
            )
            n2[k] = optima[k].neg2loglik
        # continuous only where the data say so: within TIME_TIE units the two models describe the
        # lines alike, and the per-line model keeps every line's mean (the continuous term thins
        # targets of more than 256 lines: on EH targets of 345 lines a near-tie chose continuous in
        # a third of the runs and phi's spread grew tenfold, docs/validation_sources.md)
        kind = "continuous" if n2["continuous"] < n2["lines_independent"] - TIME_TIE else "lines_independent"
        note = (
            f"chosen by the likelihood (within-line spectra and the line sums, each time model at its own "
            f"optimum): -2 log L {n2['continuous']:.1f} continuous, {n2['lines_independent']:.1f} lines "
            "independent"
        )
    else:
        kind, note = time_model, "given (time_model)"
    return TimeChoice(kind, n2, float(samples_per_line), n_lines, note, optima), terms


def _time_verdict(lik: Likelihood, opt: Optimum):
    """The across-line test with the time model: its choice and, for the continuous model, its
    adequacy at the final estimate (the Ljung-Box test of the standardised line sums)."""
    from dataclasses import replace

    test = lik.test
    if lik.time is None:
        if test.independent is False:
            return replace(
                test,
                verdict=test.verdict + "; the continuous time model was not judged: the line period is "
                "unknown (give --preset, or --f-laser with --line-period)",
            )
        return test
    tm = lik.time.to_dict()
    p_ind = test.p_independent
    ind = (
        f"lines independent {'rejected' if test.independent is False else 'not rejected'} "
        f"(p = {p_ind:.2g}, lag-1 autocorrelation of the line means {test.line_mean_acf[0]:+.2f})"
        if test.independent is not None
        else "lines independent not tested"
    )
    if lik.time.continuous:
        ad = lik.terms["continuous"].adequacy(opt.theta, opt.E)
        tm["adequacy"] = ad
        tm["neg2loglik_line_sums_at_fit"] = {k: t.evaluate(opt.theta, opt.E)[0] for k, t in lik.terms.items()}
    n2c = lik.time.neg2loglik
    if not n2c:  # the time model given, not chosen
        verdict = f"{ind}; time model {lik.time.model.replace('_', ' ')}, as given"
        if lik.time.continuous:
            verdict += f" (under it the line sums give p = {tm['adequacy']['p']:.2g})"
        return replace(test, verdict=verdict, time=tm)
    lr = n2c["lines_independent"] - n2c["continuous"]
    if lik.time.continuous and ad["p"] >= P_INDEPENDENT:
        verdict = (
            f"flicker continuous in time across lines: {ind}; the likelihood prefers "
            f"continuous flicker by {lr:.1f} units of -2 log L, and under it the line sums are "
            f"white (p = {ad['p']:.2g}): the source fit and the covariance model use it (one scan "
            "cannot tell it from a repeatable surface: repeated scans can, analyze --repeat)"
        )
    elif lik.time.continuous:
        verdict = (
            f"lines not independent and not described by flicker continuous in time: {ind}; "
            f"continuous flicker is preferred by {lr:.1f} units of -2 log L but leaves the line "
            f"sums correlated (p = {ad['p']:.2g}): an uneven target, scanner systematics or a "
            "surface term; without repeated scans of the target the across-line correlation "
            "cannot be attributed. The covariance model uses continuous flicker, which describes "
            "part of it"
        )
    elif test.independent is not False:
        verdict = f"{test.verdict}; time model: lines independent " + (
            f"(the likelihood prefers them to flicker continuous in time by {-lr:.1f} units of -2 log L)"
            if lr <= 0
            else f"(continuous flicker gains only {lr:.1f} units of -2 log L, less than {TIME_TIE:g})"
        )
    else:
        verdict = f"{test.verdict}; flicker continuous in time does not explain it either " + (
            f"(its likelihood is {-lr:.1f} units of -2 log L worse than that of independent lines)"
            if lr <= 0
            else f"(it gains only {lr:.1f} units of -2 log L, less than {TIME_TIE:g})"
        )
    return replace(test, verdict=verdict, time=tm)


def fit_range_models(
    lik: Likelihood, prior: dict[str, float], kinds: tuple[str, ...], criterion: str
) -> ModelChoice:
    """Stage 4: the constant range model from several starts, the others from its optimum (kappa 0
    and 1), the one with the smallest criterion chosen."""
    model, base = lik.model, lik.base
    if model.across_term is not None:
        # the within-line optimum and the other starts, now in the likelihood with the line sums
        begin = [Start("within-line optimum", base.best.theta), *lik.first[1:]]
        if lik.time is not None and "continuous" in lik.time.optima:
            begin.insert(0, Start("time-model optimum", lik.time.optima["continuous"].theta))
        fits = [multistart(model, "constant", begin, coarse=lik.coarse)]
    elif lik.use_means:
        begin = [
            Start("within-line optimum", base.best.theta),
            *starts(lik.coarse or model, prior, "constant"),
        ]
        fits = [multistart(model, "constant", begin, coarse=lik.coarse)]
    elif len(base.optima) > 1:
        fits = [base]  # the within-line fit already ran from every start
    else:
        begin = [Start("first optimum", base.best.theta), *lik.first[1:]]
        fits = [multistart(model, "constant", begin, coarse=lik.coarse)]
    const = fits[0].best.theta
    for kind in (k for k in kinds if k != "constant"):
        begin = [Start("constant model, kappa 0", const)]
        if "incidence" in kind:
            begin.append(Start("constant model, kappa 1", with_values(const, kappa=1.0)))
        fits.append(multistart(model, kind, begin, coarse=lik.coarse))
    return choose_range_model(model, [f for f in fits if f.kind in kinds], criterion)


__all__ = [
    "Judgement",
    "Likelihood",
    "build_likelihood",
    "fit_range_models",
    "fit_sources",
    "judge_at_optimum",
    "moment_variances",
    "multistart",
    "starts",
]
