"""The source fit: the model search (range models, which sources the geometry identifies), the
likelihood-ratio test of flicker, H held at its bound, the debiased refinement."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from .data import SourceData, normalise_intensity, thin
from .params import (
    GEOMETRY_HINT,
    H_HI,
    H_HOLD,
    INCIDENCE_SPREAD_MIN,
    LR_WHITE,
    MAX_POINTS,
    NAMES,
    RANGE_MODELS,
    SE_SHAPE,
    SOURCES,
    UNITS,
)
from .results import SourceFit, derived_parameters, estimation_covariance, inverse_information
from .spectral import Spectral, fisher_scoring, information, spectrum


def start_values(sp: Spectral, prior: dict[str, float]) -> NDArray[np.float64]:
    """Start values: the angles at the prior (half white, half flicker, H = 0.75), the range variance
    from the misclosures' variance left over by them."""
    d = sp.data
    X = d.B**2
    y = float(np.mean(d.w**2))
    ang = float(np.mean(X[:, 1]) * prior["phi"] ** 2 + np.mean(X[:, 2]) * prior["lam"] ** 2)
    var_r = max(y - ang, 0.1 * y) / max(float(np.mean(X[:, 0])), 1e-300)
    th = np.zeros(len(NAMES))
    for k, v in enumerate((var_r, prior["phi"] ** 2, prior["lam"] ** 2)):
        th[3 * k] = 0.5 * v
        th[3 * k + 1] = 0.5 * v
        th[3 * k + 2] = 0.75
    return th


def fit_sources(
    data: SourceData,
    prior: dict[str, float] | None = None,
    range_models: tuple[str, ...] | str = "auto",
    cross: bool = True,
    criterion: str = "bic",
    max_points: int = MAX_POINTS,
    debiased: bool = True,
) -> SourceFit:
    """Maximum-likelihood estimate of the range, phi and lam noise (see the module docstring).

    Parameters
    ----------
    data
        Segments of one or several targets (:func:`source_data`, :func:`combine`).
    prior
        Prior standard deviations ``{"r": m, "phi": rad, "lam": rad}``: the values used for a source
        that the geometry does not identify (default 0.3 mm and 2 arcseconds).
    range_models
        Candidates for the range noise's dependence (:data:`RANGE_MODELS`); ``"auto"``: constant,
        incidence where the incidence angle varies (SD of ``log(1/cos alpha)`` above
        :data:`INCIDENCE_SPREAD_MIN`), the intensity models where intensities vary.  The one with the smallest
        ``criterion`` (``"bic"`` or ``"aic"`` of the Whittle likelihood) is kept.
    cross
        Estimate the correlation ``rho`` of the phi and lam flicker parts.
    max_points
        Samples used at most (whole segments, evenly spread; :func:`thin`).
    debiased
        Refine the chosen model with the debiased Whittle likelihood (the expected periodogram of
        each segment's length instead of the spectral density; Sykulski et al. 2019): removes the
        leakage bias of H and R on segments of a few hundred samples (measured: sigma_r +2.9 %,
        R +0.015, H +0.011 with 70-78 % coverage of the 95 % intervals without it;
        ``docs/validation_sources.md``).
    """
    from threadpoolctl import threadpool_limits

    from ...units import ARCSEC

    prior = dict({"r": 0.3e-3, "phi": 2 * ARCSEC, "lam": 2 * ARCSEC}, **(prior or {}))
    if criterion not in ("bic", "aic"):
        raise TlsnoiseError(f"criterion must be 'bic' or 'aic', got {criterion!r}", field="criterion")
    data = normalise_intensity(thin(data, max_points))
    if isinstance(range_models, str):
        if range_models == "auto":
            # the incidence term only where incidence varies (else it is sigma_r itself), the
            # intensity terms only where intensities vary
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
    with threadpool_limits(1):
        # the model search (range models, which sources are identified) on the spectral density;
        # the chosen model is then refined with the debiased Whittle likelihood (below)
        sp = Spectral.build(data, debiased=False)
        if sp.omega.size < 20:
            raise TlsnoiseError("too few frequencies for the source fit (enlarge the region)", field="region")
        start = start_values(sp, prior)
        fits = []
        # the constant range model first: the others start from its estimate
        order = sorted(range_models, key=lambda k: k != "constant")
        base = None
        for rmk in order:
            if base is not None and "r" in base["fixed"]:
                break  # the range is not identified: a range model has nothing to describe
            if base is not None and "r" in base["h_bound"]:
                # the range flicker sits at the bound of H: its variance is not separable from a
                # level, so neither is a dependence of it on incidence or intensity
                base["notes"].append(
                    "the range models (incidence, intensity) were not compared: the range flicker sits "
                    "at the upper bound of H, where the flicker variance is not separable from a level"
                )
                break
            fits.append(fit_one(sp, start, prior, rmk, cross, warm=base))
            if rmk == "constant":
                base = fits[-1]
    n_f = sp.omega.size
    for f in fits:
        k = int(f["active"].sum())
        f["aic"] = f["L"] + 2 * k
        f["bic"] = f["L"] + k * math.log(n_f)
    # a range model is only a candidate when the range noise itself is identified
    usable = [f for f in fits if f["kind"] == "constant" or "r" not in f["fixed"]] or fits[:1]
    best = min(usable, key=lambda f: f[criterion])
    if debiased:
        with threadpool_limits(1):
            refine(Spectral.build(data, debiased=True), best)
    comparison = [
        {
            "range_model": f["kind"],
            "neg2loglik": f["L"],
            "k": int(f["active"].sum()),
            "aic": f["aic"],
            "bic": f["bic"],
            "chosen": f is best,
            "candidate": f in usable,
        }
        for f in fits
    ]
    params, crs, rm = derived_parameters(
        best["theta"], best["cov"], best["active"], best["fixed"], best["no_cross"], best["kind"]
    )
    for s in best["white"] - set(best["fixed"]):
        # the likelihood-ratio test kept white noise: R = 0 by that test, not an estimate with an SE
        params[s]["flicker"] = "not detected (likelihood-ratio test against white noise, 95 %)"
        params[s]["se"]["R"] = None
        params[s].get("ci95", {}).pop("R", None)
    for s in best.get("h_bound", set()) - set(best["fixed"]):
        # H held at its upper bound: a value of the box, not an estimate (the model uses it)
        params[s]["origin"]["H"] = "bound"
        params[s]["H"] = H_HI
        params[s]["H_note"] = f"held at the upper bound {H_HI}: the data put H there (conservative)"
    notes = list(best["notes"])
    estimation = estimation_covariance(best["theta"], best["cov"], best["active"], params)
    return SourceFit(
        params,
        crs,
        rm,
        best["L"],
        int(n_f),
        data.m,
        int(data.lengths.size),
        len(set(data.target.tolist())),
        best["iterations"],
        best["converged"],
        comparison,
        notes,
        best["theta"],
        best["cov"],
        estimation,
    )


def interior(theta: NDArray[np.float64], active: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``active`` without the H of a source whose flicker variance sits at 0 (white noise: its H
    carries no information, and left in it would make the information singular along the flicker
    variance too)."""
    act = active.copy()
    for k in range(3):
        a, c = theta[3 * k], theta[3 * k + 1]
        if act[3 * k + 2] and c <= 1e-6 * (a + c):
            act[3 * k + 2] = False
    return act


def active_mask(kind: str, fixed: dict[str, float], no_cross: bool) -> NDArray[np.bool_]:
    """Which of the twelve parameters (:data:`~tlsnoise.noise.sources.params.NAMES`) are free for a range
    model ``kind`` with the sources in ``fixed`` held at the prior (and ``rho`` unless ``no_cross``)."""
    act = np.ones(len(NAMES), bool)
    for k, s in enumerate(SOURCES):
        if s in fixed:
            act[3 * k : 3 * k + 3] = False
    if no_cross:
        act[9] = False
    act[10] = "incidence" in kind
    act[11] = "intensity" in kind
    return act


def fit_one(sp: Spectral, start, prior, kind: str, cross: bool, warm: dict | None = None) -> dict[str, Any]:
    """One range model: fit without the cross term, fix the sources that are not identified at the
    prior and refit; then, when both angle sources are identified, test whether ``rho`` would be
    (its standard error at ``rho = 0``) and fit it only then.  ``warm``: the constant range model's
    fit, the start of the others (its identified sources free, the new range terms at 0)."""
    fixed: dict[str, float] = {}
    theta = start.copy()
    theta[9] = 0.0
    notes: list[str] = []
    total_it = 0

    white: set[str] = set()  # sources whose flicker the likelihood-ratio test does not detect
    # sources whose flicker runs to the upper bound of H: H held there (the other range models start
    # from the constant model's choice)
    h_bound: set[str] = set(warm.get("h_bound", ())) if warm is not None else set()

    def run(th, fixed, no_cross):
        th = th.copy()
        for k, s in enumerate(SOURCES):
            if s in fixed:
                th[3 * k], th[3 * k + 1], th[3 * k + 2] = fixed[s] ** 2, 0.0, 0.5
        if no_cross:
            th[9] = 0.0
        th[10] = th[10] if "incidence" in kind else 0.0
        th[11] = th[11] if "intensity" in kind else 0.0
        active = active_mask(kind, fixed, no_cross)
        for k, s in enumerate(SOURCES):
            if s in white and s not in fixed:
                th[3 * k] += th[3 * k + 1]
                th[3 * k + 1], th[3 * k + 2] = 0.0, 0.5
                active[3 * k + 1] = active[3 * k + 2] = False
            if s in h_bound and s not in fixed:
                th[3 * k + 2] = H_HI
                active[3 * k + 2] = False
        th, L, it, conv, S, D = fisher_scoring(th, active, sp)
        active = interior(th, active)
        cov = inverse_information(information(D[:, active], S))
        return th, L, it, conv, S, D, active, cov

    # 1. the range alone, the angles white at the prior; 2. which angle sources the geometry
    # identifies, judged by the information at that fit with the angles at their start (not at a
    # free fit, where an unidentified angle flicker can run off and mimic the range flicker);
    # 3. the free fit of the identified sources, refitted while any turns out unidentified
    if warm is not None:
        # from the constant model's estimate: the new range terms start at 0, every source free,
        # judged at the free fit (the staged start below would judge the angles where the range
        # terms have absorbed them)
        fixed = {s: v for s, v in warm["fixed"].items() if s == "r"}
        best = None
        # two starts: the constant model's estimate with the new terms at 0, and the angles back at
        # their start with kappa = 1 (Soudarissanane's 1 / cos); the better likelihood is kept
        th2 = warm["theta"].copy()
        th2[3:9] = start[3:9]
        th2[10] = 1.0 if "incidence" in kind else 0.0
        for th0 in (warm["theta"].copy(), th2):
            out = run(th0, fixed, True)
            total_it += out[2]
            if best is None or out[1] < best[1]:
                best = out
        theta, L, it, conv, S, D, active, cov = best
        params, _, _ = derived_parameters(theta, cov, active, fixed, True, kind)
    else:
        ang_prior = {s: prior[s] for s in ("phi", "lam")}
        theta, L, it, conv, S, D, active, cov = run(theta, ang_prior, True)
        total_it += it
        probe = theta.copy()
        for k in (1, 2):
            probe[3 * k : 3 * k + 3] = start[3 * k : 3 * k + 3]
        act_p = active_mask(kind, {}, True)
        S_p, D_p = spectrum(probe, sp)
        params, _, _ = derived_parameters(
            probe, inverse_information(information(D_p[:, act_p], S_p)), act_p, {}, True, kind
        )
        theta = probe

    def rel(src: str) -> float:
        return params[src]["se"]["sigma"] / max(params[src]["sigma"], 1e-300)

    for _stage in range(6):
        # one source at a time, the worst determined first: an angle the geometry does not see
        # inflates the others' standard errors until it is held
        unid = [s for s in SOURCES if s not in fixed and not params[s]["identified"]["sigma"]]
        ang = [s for s in unid if s != "r"]
        free = [a for a in ("phi", "lam") if a not in fixed]
        if ang:
            pick = max(ang, key=rel)
        elif "r" in unid and not (_stage == 0 and warm is None):
            # the range is confounded with a free angle: hold the angle, not the range (held only
            # when it fails alone)
            pick = max(free, key=rel) if free else "r"
        else:
            pick = None
        fitted = not (_stage == 0 and warm is None)  # the probe is not a fit
        if pick == "r" and fitted and "r" not in white and not params["r"]["identified"]["H"]:
            # first: is it white noise?  (an undetected flicker at H near 1 leaves its variance
            # undetermined; the white model then identifies sigma)
            white.add(pick)
            out = run(theta, fixed, True)
            lr = 2.0 * (out[1] - L)
            if lr <= LR_WHITE:
                theta, L, it, conv, S, D, active, cov = out
                total_it += it
                params, _, _ = derived_parameters(theta, cov, active, fixed, True, kind)
                notes.append(
                    f"no flicker detected in the {pick} noise (likelihood ratio {lr:.2f} against white "
                    f"noise, below the 95 % quantile {LR_WHITE:.2f} of chi-square(2)): fitted as white noise"
                )
                if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
                    break
                continue
            white.discard(pick)
            if params["r"]["H"] >= H_HOLD:
                # flicker detected with H near 1, where its variance is hardly separable from a
                # level on lines this short: hold H at the upper bound (the most correlated model
                # the box allows, a conservative covariance) and fit sigma and R with it
                h_bound.add("r")
                h_free = float(params["r"]["H"])
                out = run(theta, fixed, True)
                p_h, _, _ = derived_parameters(out[0], out[7], out[6], fixed, True, kind)
                if p_h["r"]["identified"]["sigma"] and p_h["r"]["identified"]["R"]:
                    theta, L, it, conv, S, D, active, cov = out
                    total_it += it
                    params = p_h
                    notes.append(
                        f"the range noise is flicker with H near 1 (estimate {h_free:.3f}), where on lines "
                        "this short the flicker variance is hardly separable from a level and sigma is "
                        f"not identified with H free: H is held at the upper bound {H_HI}, the most "
                        "correlated model the box allows (conservative for a deformation test), and "
                        "sigma and R are fitted with it"
                    )
                    if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
                        break
                    continue
                h_bound.discard("r")
        new = {pick: prior[pick]} if pick else {}
        if pick and pick != "r":  # angles far from identified (relative SE above 10) go together
            new.update({a: prior[a] for a in ang if rel(a) > 10.0})
        for s in new:
            notes.append(
                f"the {s} noise is not identified by this geometry (relative SE "
                f"{rel(s):.2g}); it is fixed at the "
                "prior "
                f"({prior[s]:.3g} {UNITS[s]}, white) and the other sources refitted (they carry what of its "
                f"noise this geometry lets into the misclosure); {GEOMETRY_HINT[s]} would identify it"
            )
        fixed = {**fixed, **new}
        theta, L, it, conv, S, D, active, cov = run(theta, fixed, True)
        total_it += it
        params, _, _ = derived_parameters(theta, cov, active, fixed, True, kind)
        if all(s in fixed or params[s]["identified"]["sigma"] for s in SOURCES):
            break
        if "r" not in fixed and not params["r"]["identified"]["sigma"] and params["r"]["at_bound"]["H"]:
            notes.append(
                f"the range flicker runs to H = {params['r']['H']:.3f} (a bound) and its sigma is not "
                "identified: with H near 1 on lines this short the flicker variance is hardly separable "
                "from a level; if the residual model is also not adequate (the verdict of the residual "
                "series), a trend or a curved target along the lines is the likelier cause: try a "
                "tighter or flatter region"
            )
    no_cross = True
    if cross and not fixed and params["phi"]["identified"]["R"] and params["lam"]["identified"]["R"]:
        act_x = active_mask(kind, fixed, False)
        cov_x = inverse_information(information(D[:, act_x], S))
        _, crs0, _ = derived_parameters(theta, cov_x, act_x, fixed, False, kind)
        if crs0["se"]["rho"] <= SE_SHAPE:
            th_x, L_x, it, conv_x, _, _, act_x, cov_x = run(theta, fixed, False)
            total_it += it
            _, crs, _ = derived_parameters(th_x, cov_x, act_x, fixed, False, kind)
            if crs["identified"]["rho"]:
                theta, L, conv, active, cov, no_cross = th_x, L_x, conv_x, act_x, cov_x, False
        if no_cross:
            notes.append(
                "the phi/lam flicker correlation rho is not identified by this geometry "
                f"(SE {crs0['se']['rho']:.2g} at rho = 0): left out (rho = 0)"
            )
    elif cross:
        notes.append("the phi/lam flicker correlation rho needs both angle sources identified: left out")
    return {
        "kind": kind,
        "theta": theta,
        "L": L,
        "cov": cov,
        "active": active,
        "fixed": fixed,
        "no_cross": no_cross,
        "iterations": total_it,
        "converged": conv,
        "notes": notes,
        "white": set(white),
        "h_bound": set(h_bound),
    }


def refine(sp: Spectral, fit: dict[str, Any]) -> None:
    """Refit ``fit`` (a :func:`fit_one` result) on ``sp`` from its estimate, same free parameters."""
    act = active_mask(fit["kind"], fit["fixed"], fit["no_cross"])
    for k, s in enumerate(SOURCES):
        if s in fit["white"] and s not in fit["fixed"]:
            act[3 * k + 1] = act[3 * k + 2] = False
        if s in fit.get("h_bound", ()) and s not in fit["fixed"]:
            act[3 * k + 2] = False
    th, L, it, conv, S, D = fisher_scoring(fit["theta"], act, sp)
    active = interior(th, act)
    fit.update(
        theta=th,
        L=L,
        active=active,
        cov=inverse_information(information(D[:, active], S)),
        iterations=fit["iterations"] + it,
        converged=conv,
    )
