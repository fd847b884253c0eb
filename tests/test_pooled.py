"""fit_pooled (the residual statistics of model.json): one joint white + fGn Whittle fit over many
series, against a slow reference (the summed Whittle objective minimised by SciPy), the per-series
fit on one series, and seeded truth within 3 standard errors."""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from tlsnoise.noise.estimators import fit_pooled, fit_wn_fgn
from tlsnoise.noise.spectra import fgn_sd, periodogram
from tlsnoise.simulation import fgn


def _series(seed: int, k: int, n: int, R: float = 0.6, H: float = 0.9, ragged: bool = False):
    rng = np.random.default_rng(seed)
    X = np.sqrt(R) * fgn(H, n, k, rng) + np.sqrt(1 - R) * rng.standard_normal((k, n))
    if not ragged:
        return list(X)
    cut = rng.integers(n // 2, n + 1, k)
    return [x[:c] for x, c in zip(X, cut, strict=True)]


def _reference(series):
    """Minimise sum_j sum_k [log S + I / S] over (log s2_wn, log s2_fn, H) with SciPy."""
    pg = [periodogram(x) for x in series]

    def obj(p):
        a, c, H = np.exp(p[0]), np.exp(p[1]), p[2]
        if not 0.5 <= H <= 0.99:
            return 1e30
        tot = 0.0
        for w, I in pg:
            S = a / (2 * np.pi) + fgn_sd(w, H, c)
            tot += float(np.sum(np.log(S) + I / S))
        return tot

    best = None
    for H0 in (0.7, 0.85, 0.95):
        r = minimize(
            obj,
            [np.log(0.5), np.log(0.5), H0],
            method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-9, "maxiter": 4000},
        )
        if best is None or r.fun < best.fun:
            best = r
    a, c, H = np.exp(best.x[0]), np.exp(best.x[1]), best.x[2]
    return a, c, H


def test_pooled_fit_equals_the_summed_whittle_minimum():
    series = _series(3, 12, 300, ragged=True)
    pf = fit_pooled(series, "wn+fgn")
    a, c, H = _reference(series)
    # the same minimum to the optimisers' precision (measured differences about 1e-8)
    assert abs(float(pf["H"][0]) - H) < 1e-5
    assert abs(float(pf["sigma2_wn"][0]) / a - 1) < 1e-5
    assert abs(float(pf["sigma2_fn"][0]) / c - 1) < 1e-5


def test_pooled_fit_of_one_series_is_the_per_series_fit():
    x = _series(4, 1, 1000)[0]
    pf = fit_pooled([x], "wn+fgn")
    one = fit_wn_fgn(x[None, :])
    assert abs(float(pf["H"][0]) - float(one["H"][0])) < 1e-6
    assert abs(float(pf["R_model"][0]) - float(one["R_model"][0])) < 1e-6


def test_pooled_fit_recovers_the_truth_within_three_se():
    pf = fit_pooled(_series(5, 200, 256), "wn+fgn")
    for name, truth in (("H", 0.9), ("R_model", 0.6)):
        est, se = float(pf[name][0]), float(pf.se[name][0])
        assert abs(est - truth) <= 3 * se, (name, est, se)
    var = float(pf["sigma2_wn"][0] + pf["sigma2_fn"][0])
    se_var = float(np.hypot(pf.se["sigma2_wn"][0], pf.se["sigma2_fn"][0]))
    assert abs(var - 1.0) <= 3 * se_var, (var, se_var)


def test_debiased_pooled_fit_of_one_series_is_the_per_series_debiased_fit():
    """The pooled debiased shape (expected periodogram per length) against the engine's own
    debiased per-series fit, an independent path to the same likelihood."""
    x = _series(6, 1, 300)[0]
    pf = fit_pooled([x], "wn+fgn", debiased=True)
    one = fit_wn_fgn(x[None, :], debiased=True)
    assert pf.options["debiased"] is True
    assert abs(float(pf["H"][0]) - float(one["H"][0])) < 1e-5
    assert abs(float(pf["R_model"][0]) - float(one["R_model"][0])) < 1e-5


def test_debiased_pooled_fit_removes_the_short_line_bias():
    """R = 0.5, H = 0.95 on 276 ragged lines of 128-311 samples, 8 seeded replications: the standard
    pooled Whittle fit overstates R (0.60 in 16 replications, 5 SE of the mean), the debiased one
    is within 3 SE of the mean of the truth for R and H."""
    from tlsnoise.simulation import mixed_noise

    rng = np.random.default_rng(11)
    est = {False: [], True: []}
    for _ in range(8):
        lens = rng.integers(128, 312, 276)
        xs = [mixed_noise(1.0, 0.5, int(n), 1, rng, H=0.95)[0] for n in lens]
        for d in (False, True):
            f = fit_pooled(xs, "wn+fgn", debiased=d)
            est[d].append((float(f["R_model"][0]), float(f["H"][0])))
    deb, std = np.array(est[True]), np.array(est[False])
    for k, truth in ((0, 0.5), (1, 0.95)):
        sem = deb[:, k].std(ddof=1) / np.sqrt(len(deb))
        assert abs(deb[:, k].mean() - truth) < 3 * sem, (k, deb[:, k].mean(), sem)
    assert std[:, 0].mean() - 0.5 > 3 * std[:, 0].std(ddof=1) / np.sqrt(len(std))  # the bias it removes
