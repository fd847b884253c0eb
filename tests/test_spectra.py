from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from tlsnoise.noise.acvf import fgn_acvf
from tlsnoise.noise.spectra import (
    expected_periodogram,
    fgn_log_sd_and_dH,
    fgn_sd,
    fgn_sd_and_dH,
    fourier_frequencies,
    periodogram,
    powerlaw_sd,
    welch,
    white_sd,
)


def test_impulse_periodogram_is_flat():
    for n in (64, 101):
        x = np.zeros(n)
        x[5] = 3.0
        w, I = periodogram(x)
        assert w.size == (n - 1) // 2
        np.testing.assert_allclose(I, 9.0 / (2 * np.pi * n), rtol=1e-12)
        np.testing.assert_allclose(w, 2 * np.pi * np.arange(1, w.size + 1) / n)


def test_cosine_periodogram_exact():
    n, k = 128, 7
    t = np.arange(n)
    x = 2.0 * np.cos(2 * np.pi * k * t / n)
    _, I = periodogram(x)
    expect = np.zeros((n - 1) // 2)
    expect[k - 1] = (2.0 * n / 2) ** 2 / (2 * np.pi * n)
    np.testing.assert_allclose(I, expect, atol=1e-12)


def test_white_noise_periodogram_mean(rng):
    x = rng.normal(0, 2.0, (4000, 256))
    _, I = periodogram(x)
    # E I = sigma^2 / (2 pi); each ordinate is exponential, so sd of the mean is mean / sqrt(N)
    m = I.mean(axis=0)
    assert np.all(np.abs(m / (4.0 / (2 * np.pi)) - 1) < 5 / np.sqrt(4000))
    np.testing.assert_allclose(white_sd(np.ones(3), 4.0), 4.0 / (2 * np.pi))


def test_batched_equals_single_and_axis(rng):
    x = rng.standard_normal((5, 99))
    _, I = periodogram(x)
    for i in range(5):
        np.testing.assert_allclose(periodogram(x[i])[1], I[i], rtol=1e-13)
    np.testing.assert_allclose(periodogram(x.T, axis=0)[1], I, rtol=1e-13)


@pytest.mark.parametrize("H", [0.001, 0.01, 0.1, 0.3, 0.5, 0.7, 0.9, 0.95, 0.99, 0.999])
def test_fast_fgn_density_equals_zeta_form(H):
    """The Chebyshev table of the zeta pair reproduces scipy.special.zeta to ~1e-15."""
    for n in (3, 10, 200, 1000, 4001):
        w = fourier_frequencies(n)
        exact = fgn_sd(w, H, method="zeta")
        fast = fgn_sd(w, H, method="fast")
        assert np.max(np.abs(fast / exact - 1)) < 1e-13


def test_fgn_density_needs_H_inside_0_1():
    w = fourier_frequencies(50)
    for H in (0.0, 1.0, 1.2, -0.1, np.nan):
        with pytest.raises(ValueError, match="Hurst exponent"):
            fgn_sd(w, H)


def test_fast_fgn_density_batched_shapes_agree():
    w = fourier_frequencies(301)
    H = np.linspace(0.05, 0.95, 7)[:, None]
    g, dg = fgn_sd_and_dH(w, H)  # shared frequencies: (7, 150) by a matrix product
    W = np.broadcast_to(w, (7, w.size)).copy()
    g2, dg2 = fgn_sd_and_dH(W, H)  # per-series frequencies
    for i, h in enumerate(H[:, 0]):
        gi, dgi = fgn_sd_and_dH(w, h)  # scalar H: generic broadcasting
        np.testing.assert_allclose(g[i], gi, rtol=1e-14)
        np.testing.assert_allclose(dg[i], dgi, rtol=1e-13)
    np.testing.assert_allclose(g2, g, rtol=1e-14)
    np.testing.assert_allclose(dg2, dg, rtol=1e-13)


def test_fgn_density_integrates_to_variance():
    from scipy.integrate import quad

    for H in (0.3, 0.8):
        val, _ = quad(lambda w, H=H: fgn_sd(w, H, 2.5, method="zeta"), 0.0, np.pi, limit=200)
        assert 2 * val == pytest.approx(2.5, rel=1e-6)
        # and the lag-1 autocovariance: int S(w) cos(w) dw = gamma(1)
        val1, _ = quad(lambda w, H=H: fgn_sd(w, H, 1.0, method="zeta") * np.cos(w), 0.0, np.pi, limit=200)
        assert 2 * val1 == pytest.approx(fgn_acvf(H, 1), rel=1e-6)


def test_white_noise_is_fgn_half():
    w = fourier_frequencies(100)
    np.testing.assert_allclose(fgn_sd(w, 0.5, method="zeta"), 1 / (2 * np.pi), rtol=1e-10)
    np.testing.assert_allclose(powerlaw_sd(w, 0.0), 1 / (2 * np.pi), rtol=1e-14)


def test_log_derivative_matches_finite_difference():
    """d log g / dH against a Richardson-extrapolated central difference of the zeta form (its own
    error: truncation ~h^4, rounding ~1e-16 |log g| / h, about 1e-10 here)."""
    w = fourier_frequencies(500)

    def central(H, h):
        return (np.log(fgn_sd(w, H + h, method="zeta")) - np.log(fgn_sd(w, H - h, method="zeta"))) / (2 * h)

    for H in (0.02, 0.2, 0.6, 0.95):
        _, dl = fgn_log_sd_and_dH(w, H)
        h = 1e-5
        num = (4 * central(H, h / 2) - central(H, h)) / 3
        np.testing.assert_allclose(dl, num, rtol=0, atol=2e-9)


@pytest.mark.parametrize("H", [0.3, 0.9])
def test_expected_periodogram_equals_brute_force(H):
    n = 50
    c = fgn_acvf(H, np.arange(n))
    w = fourier_frequencies(n)
    brute = np.array(
        [(c[0] + 2 * sum((1 - t / n) * c[t] * np.cos(wk * t) for t in range(1, n))) / (2 * np.pi) for wk in w]
    )
    np.testing.assert_allclose(expected_periodogram(c), brute, rtol=1e-12)


def test_expected_periodogram_is_mean_periodogram(rng):
    from tlsnoise.simulation import fgn

    n = 64
    x = fgn(0.85, n, 20000, rng)
    _, I = periodogram(x)
    eb = expected_periodogram(fgn_acvf(0.85, np.arange(n)))
    se = I.std(axis=0) / np.sqrt(I.shape[0])
    assert np.all(np.abs(I.mean(axis=0) - eb) < 4.5 * se)


def test_welch_white_level(rng):
    x = rng.normal(0, 1.0, (20, 4096))
    w, p = welch(x, nperseg=256)
    assert w[0] > 0 and w[-1] == pytest.approx(np.pi)
    assert np.median(p) == pytest.approx(1 / (2 * np.pi), rel=0.05)
    _f, q = signal.welch(x[0], nperseg=256)
    np.testing.assert_allclose(welch(x[0], nperseg=256)[1], q[1:] / (4 * np.pi))


def test_fgn_acvf_at_long_lags_against_high_precision_arithmetic():
    """The second difference of t^2H cancels three nearly equal powers: directly computed it lost a
    relative eps t^2 (7e-3 at lag 8 million), and a Toeplitz matrix of 2^20 lags with H 0.99 was no
    longer positive definite (``vcm --n 8388608`` refused a valid model).  Reference: the same formula
    in 60-digit decimal arithmetic."""
    from decimal import Decimal, getcontext

    from tlsnoise.noise.acvf import fgn_acvf, fgn_acvf_dH

    getcontext().prec = 60

    def pw(x, a):
        return Decimal(x) ** a if x > 0 else Decimal(0)

    def ln(x):
        return Decimal(x).ln()

    for H in (0.5, 0.55, 0.75, 0.95, 0.99):
        a = Decimal(2 * H)
        for t in (1, 2, 63, 64, 65, 1000, 10**5, 8 * 10**6):
            ex = (pw(t + 1, a) - 2 * pw(t, a) + pw(t - 1, a)) / 2
            dex = ln(t + 1) * pw(t + 1, a) - 2 * ln(t) * pw(t, a) + (ln(t - 1) * pw(t - 1, a) if t > 1 else 0)
            v, dv = float(fgn_acvf(H, t)), float(fgn_acvf_dH(H, t))
            # eps t^2 below lag 64 (4e-13), the series' own rounding beyond
            assert abs(Decimal(v) - ex) <= Decimal("1e-11") * abs(ex) + Decimal("1e-300"), (H, t)
            if dex != 0:
                assert abs(Decimal(dv) - dex) <= Decimal("1e-10") * abs(dex), (H, t)
    # T. Chan's circulant of the Toeplitz matrix: eigenvalues are Rayleigh quotients, so positive
    n = 1 << 20
    g = fgn_acvf(0.99, np.arange(n))
    k = np.arange(n)
    ev = np.fft.fft(((n - k) * g + k * np.r_[g[:1], g[:0:-1]]) / n).real
    assert ev.min() > 0.01
