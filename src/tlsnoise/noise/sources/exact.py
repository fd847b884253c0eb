"""The Cramer-Rao bound of a planned geometry and the exact Gaussian likelihood (the tests'
reference)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .data import SourceData
from .params import IDX, NAMES, SOURCES, TWO_PI, Theta
from .results import Covariance, derived_parameters, interior_mask, inverse_information, jsonable
from .spectral import SpectralModel


def source_information(
    data: SourceData,
    values: dict[str, dict[str, float]],
    rho: float = 0.0,
    kappa: float = 0.0,
    with_means: bool = True,
    range_model: str = "auto",
) -> dict[str, Any]:
    """Expected standard errors (Cramer-Rao bound of the likelihood the fit maximises) of the source
    parameters for a planned geometry: ``data`` holds the Jacobians (its misclosures are not used),
    ``values`` the assumed ``{"r"|"phi"|"lam": {"sigma", "R", "H"}}``; ``with_means``: lines
    independent, so that their means enter the likelihood (as in the fit when the across-line test
    does not reject it).  Returns :meth:`SourceFit.to_dict`-like ``sources`` entries with ``se`` and
    ``identified`` (by the rule of the module docstring, in the full model; an angle is
    ``confounded`` when freeing the incidence term of the range noise, where the incidence varies,
    multiplies its SE more than five-fold, as the fit judges it; ``range_model`` "constant": the
    range noise asserted not to depend on the incidence, no such check)."""
    from dataclasses import replace

    from .judgement import CONFOUND_SE_RATIO
    from .params import INCIDENCE_SPREAD_MIN
    from .spectral import plausible_widths

    model = SpectralModel.build(data, with_means=with_means, periodogram=False)
    model = replace(model, plausible=plausible_widths(data, values["r"]["sigma"] ** 2))
    th = Theta.from_sources({s: (v["sigma"], v["R"], v["H"]) for s, v in values.items()}, rho, kappa).values
    kind = "incidence" if kappa else "constant"
    p = len(NAMES)

    def bound(free):
        model._range_free = ("kappa",) if free[IDX["kappa"]] else ()
        E, D = model.evaluate(th)
        m = interior_mask(th, free)
        act = np.flatnonzero(m)
        C = np.zeros((p, p))
        C[np.ix_(act, act)] = inverse_information(
            model.information(E, D[:, act]) + np.diag(12.0 / model.plausible[act] ** 2)
        )
        return Covariance(C, C, m)

    free = Theta(th).free_mask(kind, rho != 0.0)
    cov = bound(free)
    # as the fit does: with the incidence term free (where the incidence varies), an angle whose SE
    # grows more than CONFOUND_SE_RATIO-fold is confounded with incidence-dependent range noise
    confounded = {"phi": False, "lam": False}
    if (
        kind == "constant"
        and range_model != "constant"
        and float(np.std(data.log_inc)) > INCIDENCE_SPREAD_MIN
    ):
        general = bound(Theta(th).free_mask("incidence", rho != 0.0))
        tv = Theta(th)
        for s in ("phi", "lam"):
            g = tv.gradients(s)["sigma"]
            se_c = math.sqrt(max(float(g @ cov.model @ g), 0.0))
            se_g = math.sqrt(max(float(g @ general.model @ g), 0.0))
            confounded[s] = bool(se_c > 0 and se_g > CONFOUND_SE_RATIO * se_c)
    prior = {s: values[s]["sigma"] for s in SOURCES}
    params, crs, _ = derived_parameters(th, cov, prior, rho != 0.0, kind, confounded)
    # the bound of every parameter, also where the rule does not call it identified
    tv = Theta(th)
    for s in SOURCES:
        g = tv.gradients(s)
        se = {
            k: math.sqrt(max(float(v @ cov.model @ v), 0.0))
            if cov.interior[IDX[f"H_{s}"]] or k != "H"
            else math.inf
            for k, v in g.items()
        }
        params[s]["se"] = se
        params[s]["sigma"], params[s]["R"], params[s]["H"] = tv.sigma(s), tv.R(s), tv.H(s)
        params[s]["confounded"] = bool(confounded.get(s, False))
    return {
        "sources": jsonable(params),
        "cross": jsonable(crs),
        "n_points": data.m,
        "n_segments": int(data.lengths.size),
        "with_means": with_means,
    }


def exact_neg2loglik(
    values: dict[str, dict[str, float]],
    data: SourceData,
    rho: float = 0.0,
    kappa: float = 0.0,
    b: float = 0.0,
) -> float:
    """Exact Gaussian ``-2 log L`` of the misclosures under the source model (dense per segment;
    a segment's missing samples are simply absent from its covariance).

    The reference for the Whittle approximation on small cases: ``Cov(w)`` of a segment is
    ``sum_(s,s') diag(B_s g_s) T_ss' diag(B_s' g_s')`` with ``T`` the white + fGn blocks of the
    sources (and the flicker cross block), ``g_r`` the range model's factor, ``g_phi = g_lam = 1``.
    """
    from scipy.linalg import cho_factor, cho_solve

    from ..acvf import fgn_acvf

    out = 0.0
    for a, n, span in zip(data.starts, data.lengths, data.span, strict=True):
        sl = slice(a, a + n)
        B = data.B[sl]
        expo = kappa * data.log_inc[sl] + (b * data.log_int[sl] if data.log_int is not None else 0.0)
        scale = np.stack([B[:, 0] * np.exp(expo), B[:, 1], B[:, 2]], axis=1)
        t = np.arange(n) if data.pos is None else data.pos[sl]  # missing samples: their rows left out
        lag = np.abs(t[:, None] - t[None, :])
        C = np.zeros((n, n))
        T = {}
        for k, s in enumerate(SOURCES):
            v = values[s]
            col = v["sigma"] ** 2 * v["R"] * fgn_acvf(v["H"], np.arange(span))
            col[0] += v["sigma"] ** 2 * (1 - v["R"])
            T[s] = col[lag]
            C += scale[:, k, None] * T[s] * scale[None, :, k]
        if rho:
            vp, vl = values["phi"], values["lam"]
            cx = rho * vp["sigma"] * vl["sigma"] * math.sqrt(vp["R"] * vl["R"])
            Tx = cx * fgn_acvf(0.5 * (vp["H"] + vl["H"]), np.arange(span))[lag]
            C += scale[:, 1, None] * Tx * scale[None, :, 2] + scale[:, 2, None] * Tx * scale[None, :, 1]
        cf = cho_factor(C, lower=True)
        x = data.w[sl]
        out += 2 * np.sum(np.log(np.diag(cf[0]))) + float(x @ cho_solve(cf, x)) + n * math.log(TWO_PI)
    return float(out)
