"""The paper's Butterworth separation (Eq. 4) and the r_c cross-correlation (Eq. 5)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from tlsnoise.errors import TlsnoiseError
from tlsnoise.noise.butterworth import butter1, filter1, paper_separation
from tlsnoise.noise.crosscorr import cross_correlation, cross_covariance
from tlsnoise.noise.estimators import Flag
from tlsnoise.simulation import fgn, powerlaw_noise


@pytest.mark.parametrize("fc", [0.004, 0.05, 0.25, 0.49])
def test_butter1_and_filters_equal_scipy(fc, rng):
    b, a = signal.butter(1, fc / 0.5)
    k, a1 = butter1(fc)
    np.testing.assert_allclose([k, k], b, rtol=1e-13)
    np.testing.assert_allclose([1.0, a1], a, rtol=1e-13, atol=1e-15)
    x = rng.standard_normal((3, 257))
    np.testing.assert_allclose(filter1(x, fc), signal.lfilter(b, a, x), atol=1e-12)
    np.testing.assert_allclose(filter1(x, fc, zero_phase=True), signal.filtfilt(b, a, x), atol=1e-11)


def test_per_series_cutoffs(rng):
    x = rng.standard_normal((2, 100))
    y = filter1(x, [0.05, 0.3])
    for i, fc in enumerate([0.05, 0.3]):
        b, a = signal.butter(1, 2 * fc)
        np.testing.assert_allclose(y[i], signal.lfilter(b, a, x[i]), atol=1e-12)


def mixture(R, H, n, B, seed):
    rng = np.random.default_rng(seed)
    return np.sqrt(R) * fgn(H, n, B, rng) + np.sqrt(1 - R) * rng.standard_normal((B, n))


@pytest.mark.parametrize(("R", "expected"), [(0.4, 61.0), (0.7, 80.0)])
def test_reproduces_known_bias_of_the_paper_method(R, expected):
    """docs/method.md, step 7: on WN + fGn(H = 0.95) with a true FN share of 40 % (70 %) the paper's method
    returns about 61 % (80 %)."""
    res = paper_separation(mixture(R, 0.95, 1000, 200, int(R * 10)), 273_438)
    assert np.all(res.flags == 0)
    np.testing.assert_allclose(res.alpha_final, 1.0, atol=1e-4)
    se = res.R_fn_tot.std() / np.sqrt(200)
    assert abs(res.R_fn_tot.mean() - expected) <= max(4 * se, 2.0)
    np.testing.assert_allclose(res.fc_hz, res.fc_cycles_per_sample * 273_438)
    np.testing.assert_allclose(res.fc_rad_per_sample, 2 * np.pi * res.fc_cycles_per_sample)


def test_cutoff_definition_is_what_it_says():
    """At the reported cut-off, the low-passed series has slope 1 and holds R % of the variance."""
    from tlsnoise.noise.estimators import fit_whittle_powerlaw

    x = mixture(0.5, 0.9, 800, 3, 4)
    res = paper_separation(x)
    y = filter1(x - x.mean(1, keepdims=True), res.fc_cycles_per_sample)
    slope = fit_whittle_powerlaw(y, bounds=(-2, 3))["alpha"]
    np.testing.assert_allclose(slope, 1.0, atol=1e-4)
    np.testing.assert_allclose(res.R_fn_tot, 100 * y.var(1) / x.var(1), rtol=1e-5)


@pytest.mark.parametrize("n", [5, 6, 127, 128, 1001])
def test_causal_trials_equal_the_filtered_series(n, rng):
    """Each trial of the causal search takes the periodogram of the low-passed series from the series'
    own DFT (no filtering): slope and R equal those of scipy.signal.lfilter's output."""
    from tlsnoise.noise.butterworth import _CausalSpectra
    from tlsnoise.noise.estimators.batching import bucket_width
    from tlsnoise.noise.estimators.whittle_powerlaw import powerlaw_slope
    from tlsnoise.noise.spectra import periodogram

    x = rng.standard_normal((4, n))
    xc = x - x.mean(1, keepdims=True)
    fc = np.array([2.0 / n, 0.01, 0.25, 0.45])
    sp = _CausalSpectra([(np.arange(4), xc)], bucket_width((n - 1) // 2))
    alpha, R = sp.measure(fc, np.arange(4), np.zeros(4), True)
    for i in range(4):
        b, a = signal.butter(1, 2 * fc[i])
        y = signal.lfilter(b, a, xc[i])
        w, I = periodogram(y)
        assert alpha[i] == pytest.approx(2 * powerlaw_slope(I[None], w)[0], abs=1e-9)
        assert R[i] == pytest.approx(100 * y.var() / xc[i].var(), rel=1e-11)


def test_causal_spectra_of_mixed_lengths_are_bit_identical():
    """Lengths that share a padded width are stored per series; the numbers do not change a bit."""
    from tlsnoise.noise.butterworth import _CausalSpectra

    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((2, 1000)), rng.standard_normal((3, 1001))
    a -= a.mean(1, keepdims=True)
    b -= b.mean(1, keepdims=True)
    mixed = _CausalSpectra([(np.arange(2), a), (np.arange(2, 5), b)], 512)
    fc = np.array([0.003, 0.2, 0.01, 0.3, 0.45])
    am, Rm = mixed.measure(fc, np.arange(5), np.full(5, 0.5), True)
    a1, R1 = _CausalSpectra([(np.arange(2), a)], 512).measure(fc[:2], np.arange(2), np.full(2, 0.5), True)
    b1, S1 = _CausalSpectra([(np.arange(3), b)], 512).measure(fc[2:], np.arange(3), np.full(3, 0.5), True)
    np.testing.assert_array_equal(am, np.concatenate([a1, b1]))
    np.testing.assert_array_equal(Rm, np.concatenate([R1, S1]))


def test_frequency_fast_path_agrees_with_time_domain():
    x = mixture(0.6, 0.95, 1000, 200, 8)
    t = paper_separation(x)
    f = paper_separation(x, method="frequency")
    dfc = np.abs(f.fc_cycles_per_sample / t.fc_cycles_per_sample - 1)
    dR = np.abs(f.R_fn_tot - t.R_fn_tot)
    # the fast path's tolerance:
    # fc within 2 %, R within 0.5 points (the causal filter's start-up transient is the rest)
    assert np.quantile(dfc, 0.95) < 0.02 and np.quantile(dR, 0.95) < 0.5
    assert dfc.max() < 0.05 and dR.max() < 1.0


def test_flags_at_both_ends(rng):
    steep = powerlaw_noise(0.7, 1000, 3, rng)  # slope 1.4 > 1 already
    res = paper_separation(steep)
    assert np.all(res.R_fn_tot == 100) and np.all(res.flags & Flag.RAW_ABOVE_TARGET)
    white = rng.standard_normal((3, 1000))
    res = paper_separation(white, target=3.5)  # a first-order filter cannot reach slope 3.5
    assert np.all(res.R_fn_tot == 0) and np.all(res.flags & Flag.TARGET_NOT_REACHED)
    res = paper_separation(np.ones((2, 200)))
    assert np.all(res.flags & Flag.CONSTANT) and np.all(np.isnan(res.R_fn_tot))
    assert paper_separation(rng.standard_normal(64)).flags[0] & Flag.SHORT


# --------------------------------------------------------------------------- r_c, Eq. (5)
def test_cross_covariance_by_definition(rng):
    a, b = rng.standard_normal((2, 40))
    c = cross_covariance(a, b, 5)[0]
    expect = [np.sum(a[: 40 - t] * b[t:]) / 40 for t in range(6)]
    np.testing.assert_allclose(c, expect, atol=1e-13)


def test_r_c_recovers_ar1_cross_structure():
    # lam_t = r lam_{t-1} + e_t and phi_t = e_t give rho(tau) = r^tau exactly
    rng = np.random.default_rng(3)
    r_true = 0.6
    e = rng.standard_normal((200, 1000))
    lam = signal.lfilter([1.0], [1.0, -r_true], e, axis=-1)
    res = cross_correlation(e, lam)
    assert abs(np.median(res.r_c) - r_true) < 0.02
    assert np.all(res.max_lag == 50)
    np.testing.assert_allclose(res.corr0, [np.corrcoef(e[i], lam[i])[0, 1] for i in range(200)], rtol=1e-10)
    ec, lc = e - e.mean(1, keepdims=True), lam - lam.mean(1, keepdims=True)
    np.testing.assert_allclose(res.sigma2, (ec * lc).mean(1), rtol=1e-10)


def test_r_c_undefined_and_bounds(rng):
    a = rng.standard_normal((2, 200))
    res = cross_correlation(a, np.zeros((2, 200)))
    assert np.all(np.isnan(res.r_c)) and np.all(res.flags & Flag.UNDEFINED)
    res = cross_correlation(a, a)  # identical series: rho(tau) is their autocorrelation, ~ 0
    assert np.all((res.r_c >= 0) & (res.r_c <= 1))
    short = cross_correlation(a[:, :40], a[:, :40])
    assert np.all(short.max_lag == 10)  # L = min(50, n // 4)


def test_ragged_batch_equals_per_length_groups():
    """Series of many lengths are searched in one padded pass; the numbers equal the per-length path."""
    from tlsnoise.noise.butterworth import _paper_group

    rng = np.random.default_rng(11)
    lengths = rng.integers(100, 400, 40)
    series = [
        np.sqrt(0.6) * fgn(0.95, int(n), 1, rng)[0] + np.sqrt(0.4) * rng.standard_normal(int(n))
        for n in lengths
    ]
    series.append(np.ones(150))  # constant
    res = paper_separation(series)
    for i, s in enumerate(series):
        one = _paper_group(s[None, :], 1.0, False, "time", 2e-5, 60, "anderson-bjorck")
        for a, b in (
            (res.R_fn_tot[i], one["R"][0]),
            (res.fc_cycles_per_sample[i], one["fc"][0]),
            (res.alpha_final[i], one["afin"][0]),
        ):
            assert (np.isnan(a) and np.isnan(b)) or a == b
        assert res.flags[i] == one["flags"][0]


@pytest.mark.parametrize("root", ["anderson-bjorck", "illinois"])
def test_regula_falsi_and_bisection_find_the_same_cut_off(root):
    """All root finders stop on a bracket of width tol in log fc: their cut-offs agree to tol."""
    rng = np.random.default_rng(12)
    x = np.sqrt(0.6) * fgn(0.95, 600, 30, rng) + np.sqrt(0.4) * rng.standard_normal((30, 600))
    a = paper_separation(x, root=root)
    b = paper_separation(x, root="bisection")
    assert np.array_equal(a.flags, b.flags)
    assert np.max(np.abs(np.log(a.fc_cycles_per_sample / b.fc_cycles_per_sample))) <= 2e-5
    assert np.max(np.abs(a.R_fn_tot - b.R_fn_tot)) < 0.01
    assert a.iterations.mean() < 0.5 * b.iterations.mean()
    with pytest.raises(TlsnoiseError, match="root"):
        paper_separation(x, root="newton")
