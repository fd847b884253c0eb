"""The Cramer-Rao bound of a planned geometry and the exact Gaussian likelihood (the tests'
reference)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .data import SourceData
from .fit import active_mask
from .params import NAMES, SOURCES, TWO_PI
from .results import derived_parameters, inverse_information, jsonable
from .spectral import Spectral, information, spectrum


def source_information(
    data: SourceData, values: dict[str, dict[str, float]], rho: float = 0.0, kappa: float = 0.0
) -> dict[str, Any]:
    """Expected standard errors (Cramer-Rao bound of the Whittle likelihood) of the source parameters
    for a planned geometry: ``data`` holds the Jacobians (its misclosures are not used), ``values``
    the assumed ``{"r"|"phi"|"lam": {"sigma", "R", "H"}}``.  Returns :meth:`SourceFit.to_dict`-like
    ``sources`` entries with ``se`` and ``identified`` (by the rule of the module docstring)."""
    sp = Spectral.build(data, with_periodogram=False)
    th = np.zeros(len(NAMES))
    for k, s in enumerate(SOURCES):
        v = values[s]
        th[3 * k] = v["sigma"] ** 2 * (1 - v["R"])
        th[3 * k + 1] = v["sigma"] ** 2 * v["R"]
        th[3 * k + 2] = v["H"]
    th[9] = rho * math.sqrt(th[4] * th[7])
    th[10] = kappa
    no_cross = rho == 0.0
    active = active_mask("incidence" if kappa else "constant", {}, no_cross)
    for k in range(3):  # no flicker: H carries no information
        if th[3 * k + 1] == 0:
            active[3 * k + 2] = False
    S, D = spectrum(th, sp)
    cov = inverse_information(information(D[:, active], S))
    params, crs, _ = derived_parameters(th, cov, active, {}, no_cross, "constant")
    # as the fit does: the worst-determined unidentified angle is held at the prior, the rest judged
    # again, until every free source is identified or held
    held: list[int] = []
    act2 = active.copy()
    for _ in range(2):
        unid = [
            s for s in ("phi", "lam") if SOURCES.index(s) not in held and not params[s]["identified"]["sigma"]
        ]
        if not unid:
            break
        worst = max(unid, key=lambda s: params[s]["se"]["sigma"] / params[s]["sigma"])
        k = SOURCES.index(worst)
        held.append(k)
        act2[3 * k : 3 * k + 3] = False
        act2[9] = False
        p2, _, _ = derived_parameters(
            th, inverse_information(information(D[:, act2], S)), act2, {}, True, "constant"
        )
        for s in SOURCES:
            if SOURCES.index(s) not in held:
                params[s] = p2[s]
        crs = None
    return {
        "sources": jsonable(params),
        "cross": jsonable(crs),
        "n_points": data.m,
        "n_segments": int(data.lengths.size),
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
