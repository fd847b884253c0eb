"""Exact Gaussian noise generators, batched over series (last axis = time).

Davies & Harte (1987) circulant embedding: with ``c = (g_0 .. g_n, g_{n-1} .. g_1)`` of length
``m = 2n`` and eigenvalues ``l = FFT(c)``, ``Y = FFT(sqrt(l/m) * (a + i b))`` has real and imaginary
parts that are two independent exact samples with autocovariance ``g`` (Wood & Chan 1994).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from .acvf import fgn_acvf, hosking_acvf, williams_filter

__all__ = ["davies_harte", "fgn", "mixed_noise", "powerlaw_noise"]


def davies_harte(acvf: NDArray[np.float64], size: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """``size`` exact Gaussian series of length ``n``, shape ``(size, n)``.

    ``acvf`` holds the autocovariance at lags ``0 .. n`` (``n + 1`` values; lag ``n`` closes the
    circulant of length ``2n``).  Raises if the embedding is not non-negative definite.
    """
    g = np.asarray(acvf, float)
    n = g.size - 1
    if n < 1:
        raise TlsnoiseError("davies_harte needs the autocovariance at lags 0..n with n >= 1")
    c = np.concatenate([g, g[-2:0:-1]])  # length 2n
    m = c.size
    lam = np.fft.fft(c).real
    if lam.min() < -1e-10 * lam.max():
        raise TlsnoiseError("circulant embedding is not non-negative definite for this model")
    lam = np.clip(lam, 0.0, None)
    k = (size + 1) // 2
    xi = rng.standard_normal((k, m)) + 1j * rng.standard_normal((k, m))
    y = np.fft.fft(np.sqrt(lam / m) * xi, axis=-1)[:, :n]
    return np.ascontiguousarray(np.concatenate([y.real, y.imag], axis=0)[:size])


def fgn(H: float, n: int, size: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Exact unit-variance fractional Gaussian noise, shape ``(size, n)`` (Davies-Harte)."""
    if not 0.0 < H < 1.0:
        raise TlsnoiseError(f"the Hurst exponent must lie in (0, 1), got {H}", field="H")
    if n < 1:
        raise TlsnoiseError(f"series length must be >= 1, got {n}", field="n")
    if n == 1:
        return rng.standard_normal((size, 1))
    return davies_harte(fgn_acvf(H, np.arange(n + 1)), size, rng)


def powerlaw_noise(d: float, n: int, size: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Power-law noise ``(1 - B)^(-d)`` eps, shape ``(size, n)``.

    For ``-1/2 < d < 1/2`` exact stationary ARFIMA(0, d, 0) by Davies-Harte, scaled to unit variance.
    For ``d >= 1/2`` the non-stationary filter of Williams (2003) started at zero, scaled so that the
    mean variance over the series is 1.
    """
    if n < 1:
        raise TlsnoiseError(f"series length must be >= 1, got {n}", field="n")
    if -0.5 < d < 0.5:
        g = hosking_acvf(d, n + 1)
        return davies_harte(g / g[0], size, rng)
    if d >= 0.5:
        h = williams_filter(d, n)
        eps = rng.standard_normal((size, n))
        nfft = 1 << int(np.ceil(np.log2(2 * n)))
        x = np.fft.irfft(np.fft.rfft(eps, nfft) * np.fft.rfft(h, nfft), nfft)[:, :n]
        mean_var = float(np.mean(np.cumsum(h * h)))
        return x / np.sqrt(mean_var)
    raise TlsnoiseError(f"the power-law exponent needs d > -0.5, got {d}", field="d")


def mixed_noise(
    sigma: float,
    R: float,
    n: int,
    size: int,
    rng: np.random.Generator,
    H: float | None = 0.95,
    d: float | None = None,
    fn: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``sigma * (sqrt(R) FN + sqrt(1 - R) WN)``, FN exact fGn(H) or power law(d), docs/guide.md, simulate.

    ``fn`` may pass a ready unit-variance FN part (used to correlate two channels).
    """
    if not 0.0 <= R <= 1.0:
        raise TlsnoiseError(f"the flicker-noise share must lie in [0, 1], got {R}", field="R")
    if sigma < 0:
        raise TlsnoiseError(f"sigma must be >= 0, got {sigma}", field="sigma")
    wn = rng.standard_normal((size, n))
    if R == 0.0:
        return sigma * wn
    if fn is None:
        fn = fgn(H, n, size, rng) if d is None else powerlaw_noise(d, n, size, rng)
    return sigma * (np.sqrt(R) * fn + np.sqrt(1.0 - R) * wn)
