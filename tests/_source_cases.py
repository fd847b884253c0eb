"""Shared by tests/test_sources.py and tests/test_missing.py: small source-model data sets drawn from
the exact model, and the check of the Whittle estimate against the exact Gaussian likelihood."""

from __future__ import annotations

import math

import numpy as np

from tlsnoise.noise import sources as S
from tlsnoise.noise.acvf import fgn_acvf

A = 1e-5  # angle noise [rad]


def _exact_values(theta):
    out = {}
    for k, s in enumerate(S.SOURCES):
        a, c, H = theta[3 * k : 3 * k + 3]
        out[s] = {"sigma": math.sqrt(a + c), "R": c / (a + c), "H": H}
    return out


SMALL = {"r": (0.3e-3, 0.5, 0.75), "phi": (A, 0.5, 0.75), "lam": (A, 0.5, 0.75)}


def _small_data(seed: int, k: int = 90, missing: float = 0.0) -> S.SourceData:
    """Segments with slowly varying Jacobians and misclosures drawn from the exact model
    (:data:`SMALL`: a moderate H, whose variance 128-sample segments determine); ``missing``: the
    share of samples then removed at random, kept as gaps inside the segments.  No plane is fitted to
    them (``projected=False``): the exact likelihood describes them as drawn."""
    rng = np.random.default_rng(seed)
    n = 128
    t = np.arange(n)
    ws, Bs = [], []
    for j in range(k):
        u = (j % 3) / 2  # three kinds of segment: range only, phi-sensitive, lam-sensitive
        B = np.stack(
            [
                0.9 + 0.05 * np.sin(t / n + j),
                (60.0 if j % 3 == 1 else 2.0) * (1 + 0.05 * u) + 1.0 * t / n,
                (60.0 if j % 3 == 2 else 2.0) + 1.0 * np.sin(t / n + j),
            ],
            axis=1,
        )
        w = np.zeros(n)
        for si, s in enumerate(S.SOURCES):
            sigma, R, H = SMALL[s]
            col = sigma**2 * R * fgn_acvf(H, t)
            col[0] += sigma**2 * (1 - R)
            C = col[np.abs(t[:, None] - t[None, :])]
            w += B[:, si] * (np.linalg.cholesky(C) @ rng.standard_normal(n))
        ws.append(w)
        Bs.append(B)
    cols = np.repeat(np.arange(k), n)
    rows = np.tile(t, k)
    if missing:
        keep = rng.random(cols.size) >= missing
        keep[rows == 0] = keep[rows == n - 1] = True  # the segments keep their span
        w, B = np.concatenate(ws)[keep], np.concatenate(Bs)[keep]
        return S.source_data(cols[keep], rows[keep], w, B, min_length=32, max_gap=3, projected=False)
    return S.source_data(cols, rows, np.concatenate(ws), np.concatenate(Bs), min_length=32, projected=False)


def _whittle_within_exact_region(data):
    """The fit's estimate inside the exact likelihood's 95 % confidence region, each sigma within one
    standard error of the exact maximum (the exact likelihood maximised from the fit, Powell)."""
    from scipy.optimize import minimize
    from scipy.stats import chi2

    fit = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A}, range_models="constant", cross=False)
    assert all(fit.params[s]["identified"]["sigma"] for s in S.SOURCES)
    th = fit.theta.copy()
    act = np.flatnonzero(np.diag(fit.cov) > 0)
    se = np.sqrt(np.diag(fit.cov)[act])

    def theta(z):
        t = th.copy()
        t[act] = th[act] + z * se
        return t

    def f(z):
        t = theta(z)
        if np.any(t[[0, 1, 3, 4, 6, 7]] <= 0) or np.any((t[[2, 5, 8]] <= 0.01) | (t[[2, 5, 8]] >= 0.99)):
            return 1e30
        return S.exact_neg2loglik(_exact_values(t), data)

    res = minimize(f, np.zeros(act.size), method="Powell", options={"xtol": 1e-2, "ftol": 1e-7})
    assert f(np.zeros(act.size)) - res.fun <= chi2.ppf(0.95, act.size)
    ex = _exact_values(theta(res.x))
    for s in S.SOURCES:
        assert abs(fit.params[s]["sigma"] - ex[s]["sigma"]) <= fit.params[s]["se"]["sigma"], s
