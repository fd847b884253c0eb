"""Autocovariances of the noise models (unit variance unless stated).

- fractional Gaussian noise (Mandelbrot & Van Ness 1968):
  ``gamma(t) = 0.5 (|t+1|^2H - 2|t|^2H + |t-1|^2H)`` (corrected Eq. 7 of Kermarrec & Hartmann 2021);
- fractionally integrated / power-law noise (Hosking 1981) for ``d < 1/2``:
  ``gamma(0) = Gamma(1-2d) / Gamma(1-d)^2``, ``gamma(k) = gamma(k-1) (k-1+d) / (k-d)``;
- the non-stationary power-law filter of Williams (2003): ``h_0 = 1``, ``h_k = h_{k-1} (d+k-1)/k``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaln

from ..errors import TlsnoiseError

__all__ = ["fgn_acvf", "fgn_acvf_dH", "hosking_acvf", "williams_filter"]


# from this lag on the second difference of t^2H is summed as its binomial series (below it the
# three powers are differenced directly); the cancellation of the direct form loses a relative
# eps t^2: 1e-10 at lag 1,000, 1e-3 at 8 million, where a Toeplitz matrix of the acvf was no longer
# positive definite
SERIES_LAG = 64
SERIES_TERMS = 6  # t^-2m, m = 1..6: at lag 64 the first term left out is 1e-22 of the sum


def _binom_terms(a: NDArray[np.float64]) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """``C(a, 2m)`` and ``dC(a, 2m)/da`` for ``m = 1..SERIES_TERMS`` (products, no division by ``a - i``)."""
    coef, dcoef = [], []
    fact = 1.0
    prod = np.ones_like(a)  # prod_{i<j} (a - i)
    dprod = np.zeros_like(a)  # its derivative in a
    for j in range(1, 2 * SERIES_TERMS + 1):
        dprod = dprod * (a - (j - 1)) + prod
        prod = prod * (a - (j - 1))
        fact *= j
        if j % 2 == 0:
            coef.append(prod / fact)
            dcoef.append(dprod / fact)
    return coef, dcoef


def _second_difference_series(a: NDArray[np.float64], t: NDArray[np.float64], derivative: bool):
    """``0.5 [(t+1)^a - 2 t^a + (t-1)^a] = t^a sum_m C(a, 2m) t^-2m`` (``t >= 1``), or its derivative in
    ``a`` when ``derivative``."""
    coef, dcoef = _binom_terms(a)
    inv2 = 1.0 / (t * t)
    s = np.zeros(np.broadcast(a, t).shape)
    ds = np.zeros_like(s)
    p = np.ones_like(inv2)
    for c, dc in zip(coef, dcoef, strict=True):
        p = p * inv2
        s = s + c * p
        ds = ds + dc * p
    ta = t**a
    if not derivative:
        return ta * s
    return ta * (np.log(t) * s + ds)


def fgn_acvf(H: ArrayLike, lags: ArrayLike) -> NDArray[np.float64]:
    """Unit-variance fGn autocovariance at integer ``lags`` (broadcast against ``H``).

    ``0.5 (|t+1|^2H - 2|t|^2H + |t-1|^2H)`` below lag :data:`SERIES_LAG`, its binomial series from
    there on (the same value without the cancellation of three nearly equal powers).
    """
    H = np.asarray(H, float)
    t = np.abs(np.asarray(lags, float))
    h2 = 2.0 * H
    direct = 0.5 * (np.abs(t + 1) ** h2 - 2.0 * t**h2 + np.abs(t - 1) ** h2)
    far = t >= SERIES_LAG
    if not np.any(far):
        return direct
    ts = np.where(far, t, SERIES_LAG)
    return np.where(far, _second_difference_series(h2, ts, False), direct)


def fgn_acvf_dH(H: ArrayLike, lags: ArrayLike) -> NDArray[np.float64]:
    """Derivative of :func:`fgn_acvf` with respect to ``H`` (the binomial series from lag
    :data:`SERIES_LAG` on, as there)."""
    H = np.asarray(H, float)
    t = np.abs(np.asarray(lags, float))
    h2 = 2.0 * H

    def term(a: NDArray[np.float64]) -> NDArray[np.float64]:
        with np.errstate(divide="ignore", invalid="ignore"):
            out = 2.0 * np.log(a) * a**h2
        return np.where(a > 0, out, 0.0)

    direct = 0.5 * (term(np.abs(t + 1)) - 2.0 * term(t) + term(np.abs(t - 1)))
    far = t >= SERIES_LAG
    if not np.any(far):
        return direct
    ts = np.where(far, t, SERIES_LAG)
    # d/dH = 2 d/da
    return np.where(far, 2.0 * _second_difference_series(h2, ts, True), direct)


def hosking_acvf(d: float, n: int) -> NDArray[np.float64]:
    """Autocovariance of ARFIMA(0, d, 0) with unit innovation variance, lags ``0 .. n-1``.

    Valid for ``-1/2 < d < 1/2`` (Hosking 1981, Theorem 1).
    """
    if not -0.5 < d < 0.5:
        raise TlsnoiseError(f"the stationary power law needs -0.5 < d < 0.5, got {d}", field="d")
    g = np.empty(n)
    g[0] = np.exp(gammaln(1 - 2 * d) - 2 * gammaln(1 - d))
    if n > 1:
        k = np.arange(1, n, dtype=float)
        g[1:] = g[0] * np.cumprod((k - 1 + d) / (k - d))
    return g


def williams_filter(d: float, n: int) -> NDArray[np.float64]:
    """Impulse response ``h_k`` of the fractional integration ``(1 - B)^(-d)`` (Williams 2003)."""
    k = np.arange(1, n, dtype=float)
    return np.concatenate([[1.0], np.cumprod((d + k - 1) / k)])
