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


def fgn_acvf(H: ArrayLike, lags: ArrayLike) -> NDArray[np.float64]:
    """Unit-variance fGn autocovariance at integer ``lags`` (broadcast against ``H``)."""
    H = np.asarray(H, float)
    t = np.abs(np.asarray(lags, float))
    h2 = 2.0 * H
    return 0.5 * (np.abs(t + 1) ** h2 - 2.0 * t**h2 + np.abs(t - 1) ** h2)


def fgn_acvf_dH(H: ArrayLike, lags: ArrayLike) -> NDArray[np.float64]:
    """Derivative of :func:`fgn_acvf` with respect to ``H``."""
    H = np.asarray(H, float)
    t = np.abs(np.asarray(lags, float))
    h2 = 2.0 * H

    def term(a: NDArray[np.float64]) -> NDArray[np.float64]:
        with np.errstate(divide="ignore", invalid="ignore"):
            out = 2.0 * np.log(a) * a**h2
        return np.where(a > 0, out, 0.0)

    return 0.5 * (term(np.abs(t + 1)) - 2.0 * term(t) + term(np.abs(t - 1)))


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
