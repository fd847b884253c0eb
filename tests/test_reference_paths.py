"""Every fast batched path against its slow per-series SciPy reference (tlsnoise.noise._reference),
on small seeded sets: the paper's separation, the joint white + fGn fit, r_c."""

from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.noise._reference import naive_joint, naive_joint_objective, naive_paper, naive_rc, naive_slope
from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.crosscorr import cross_correlation
from tlsnoise.noise.estimators import fit_wn_fgn
from tlsnoise.simulation import fgn


@pytest.fixture(scope="module")
def series():
    rng = np.random.default_rng(0)
    n, k = 400, 6
    X = {
        c: np.sqrt(0.6) * fgn(0.95, n, k, rng) + np.sqrt(0.4) * rng.standard_normal((k, n))
        for c in ("phi", "lam")
    }
    X["lam"] = 0.5 * X["phi"] + np.sqrt(0.75) * X["lam"]
    return X


@pytest.mark.parametrize(("method", "tol_R", "tol_fc"), [("time", 2e-3, 1e-4), ("frequency", 0.5, 0.02)])
def test_paper_separation_equals_the_filter_loop(series, method, tol_R, tol_fc):
    """Batched Butterworth search against lfilter + bisection per series: the default time-domain
    path (each trial's filtered series from the series' DFT) is the same computation (measured
    3.6e-4 points, 1e-5 in fc); the frequency-domain fast path filters the periodogram instead, an
    approximation (measured up to 0.11 points here)."""
    x = series["phi"]
    fast = paper_separation(x, method=method)
    for i in range(x.shape[0]):
        R, fc = naive_paper(x[i])
        assert fast.R_fn_tot[i] == pytest.approx(R, abs=tol_R), i
        assert fast.fc_cycles_per_sample[i] == pytest.approx(fc, rel=tol_fc), i


def test_joint_fit_equals_lbfgsb(series):
    """Batched Levenberg-Marquardt with a grid start against L-BFGS-B from two starts per series.

    What both guarantee is a minimum of the same objective up to their stopping rules, so the test
    compares objectives: the batched fit's is never worse than L-BFGS-B's by more than 1e-4 (a
    likelihood difference far below any that matters), and where both minima agree in the objective
    the estimates agree within a small fraction of their standard error (L-BFGS-B stops earlier on
    flat objectives: one series of this set sits at H = 0.99 for the batched fit, 0.988 for
    L-BFGS-B, 0.013 SE apart, with a better objective for the batched fit)."""
    x = series["lam"]
    fast = fit_wn_fgn(x)
    for i in range(x.shape[0]):
        _, H, rho, fun = naive_joint(x[i], full=True)
        obj = naive_joint_objective(x[i])
        f_fast = obj((fast["R_model"][i], fast["H"][i]))
        assert f_fast <= fun + 1e-4, i
        assert abs(fast["H"][i] - H) <= 0.05 * fast.se["H"][i], i
        assert abs(fast["R_model"][i] - rho) <= 0.05 * fast.se["R_model"][i], i


def test_rc_equals_the_lag_loop(series):
    fast = cross_correlation(series["phi"], series["lam"], max_lag=50)
    for i in range(series["phi"].shape[0]):
        assert fast.r_c[i] == pytest.approx(naive_rc(series["phi"][i], series["lam"][i]), abs=1e-5), i


def test_reference_slope_on_exact_cases():
    """The reference itself: white noise has slope 0, a random walk slope 2 (within their SEs)."""
    rng = np.random.default_rng(1)
    w = rng.standard_normal(4096)
    assert abs(naive_slope(w)) < 0.1
    assert abs(naive_slope(np.cumsum(w)) - 2.0) < 0.15
