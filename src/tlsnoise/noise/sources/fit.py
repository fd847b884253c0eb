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
from .modulation import Design
from .params import (
    GEOMETRY_HINT,
    H_HI,
    IDX,
    INCIDENCE_SPREAD_MIN,
    MAX_POINTS,
    MULTIMODAL_DL,
    P_INDEPENDENT,
    RANGE_MODELS,
    SE_SHAPE,
    SOURCES,
    UNITS,
    Theta,
    with_values,
)
from .presence import LR_PRESENT, presence_test
from .results import (
    Covariance,
    SourceFit,
    covariance_at,
    derived_parameters,
    estimation_covariance,
)
from .spectral import Optimum, SpectralModel, fisher_scoring

# the time model's choice: each model's optimum to the fit's own tolerance.  Stopped at 0.02 per
# step the continuous model's optimum depended on the start by up to 1.1 units of -2 log L (the
# choice decides at TIME_TIE = 2; tests/test_sources.py), so the choice depended on the start
CHOICE_ITER = 300
CHOICE_TOL = 2e-3
CHOICE_POINTS = 40_000
TIME_TIE = 2.0  # units of -2 log L the continuous model must gain to be chosen
SHAPES = ((0.2, 0.6), (0.5, 0.85), (0.8, 0.97))  # (R, H) per source screened for the starts
N_SCREENED = 2  # best screened starts fitted
SOURCE_CONFOUND_CORR = 0.95  # an angle's variance this correlated with the range's: confounded with it
H_HOLD = 0.9  # a source not identified with its flicker's H above this: H held at the upper bound
LR_WHITE = 5.991  # chi-square(2) 95 %: a source's flicker (c, H) against white noise
CONFOUND_SE_RATIO = 5.0  # angle SE in the general range model over the chosen one's: confounded
DEFAULT_PRIOR = {"r": 0.3e-3, "phi": 9.696273622190722e-06, "lam": 9.696273622190722e-06}  # 2"


@dataclass(frozen=True)
class Start:
    """One start of the optimiser."""

    label: str
    theta: NDArray[np.float64]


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
        :data:`INCIDENCE_SPREAD_MIN`), the intensity models where intensities vary.  The one with the
        smallest ``criterion`` (``"bic"`` or ``"aic"`` of ``-2 log L``) is kept.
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
