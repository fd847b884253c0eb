"""Periodogram and spectral densities on Fourier frequencies (SPEC section 4).

All densities are per rad/sample, with ``integral_{-pi}^{pi} S(w) dw = variance``.  Frequencies are
``w_k = 2 pi k / n`` for ``k = 1 .. floor((n - 1) / 2)``; every function works along the last axis and
broadcasts parameters given with a trailing axis of length 1 (one value per series).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal
from scipy.special import gammaln, psi, zeta

from .acvf import fgn_acvf, fgn_acvf_dH

__all__ = [
    "binned_periodogram",
    "expected_periodogram",
    "fgn_basis",
    "fgn_log_sd_and_dH",
    "fgn_sd",
    "fourier_frequencies",
    "periodogram",
    "powerlaw_sd",
    "welch",
    "white_sd",
]

TWO_PI = 2.0 * np.pi


def fourier_frequencies(n: int) -> NDArray[np.float64]:
    """``w_k = 2 pi k / n``, ``k = 1 .. floor((n - 1) / 2)`` [rad/sample]."""
    return TWO_PI * np.arange(1, (n - 1) // 2 + 1) / n


def periodogram(x: ArrayLike, axis: int = -1) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Periodogram ``I(w_k) = |sum_t x_t exp(-i w_k t)|^2 / (2 pi n)`` at the Fourier frequencies.

    The zero frequency and (for even ``n``) the Nyquist frequency are left out, so the mean of the
    series does not matter.

    Parameters
    ----------
    x
        Series along ``axis`` (any leading shape: many scan lines at once).

    Returns
    -------
    w : ndarray, shape ``(m,)``
        Frequencies [rad/sample], ``m = floor((n - 1) / 2)``.
    I : ndarray, shape ``(..., m)``
        Periodogram ordinates (moved to the last axis).
    """
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    n = x.shape[-1]
    m = (n - 1) // 2
    f = np.fft.rfft(x, axis=-1)[..., 1 : m + 1]
    return fourier_frequencies(n), (f.real**2 + f.imag**2) / (TWO_PI * n)


def welch(
    x: ArrayLike, nperseg: int = 256, axis: int = -1
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Welch-averaged spectrum for plots, in the same units as :func:`periodogram`.

    Returns frequencies [rad/sample] (zero left out) and the density per rad/sample (one-sided
    densities of :func:`scipy.signal.welch` divided by ``4 pi``, so that white noise of variance
    ``s^2`` sits at ``s^2 / (2 pi)``).
    """
    x = np.moveaxis(np.asarray(x, dtype=float), axis, -1)
    nper = min(nperseg, x.shape[-1])
    f, p = signal.welch(x, fs=1.0, nperseg=nper, axis=-1, detrend="constant")
    return TWO_PI * f[1:], p[..., 1:] / (2.0 * TWO_PI)


def white_sd(w: ArrayLike, sigma2: ArrayLike = 1.0) -> NDArray[np.float64]:
    """White noise: ``S(w) = sigma^2 / (2 pi)``."""
    w = np.asarray(w, float)
    return np.broadcast_to(
        np.asarray(sigma2, float) / TWO_PI, np.broadcast_shapes(np.shape(sigma2), w.shape)
    ).copy()


def powerlaw_sd(w: ArrayLike, d: ArrayLike, sigma2: ArrayLike = 1.0) -> NDArray[np.float64]:
    """Power-law noise (Hosking 1981): ``S(w) = sigma^2 / (2 pi) |2 sin(w/2)|^(-2d)``.

    ``sigma^2`` is the innovation variance; the spectral slope is ``alpha = 2 d`` (flicker: d = 1/2).
    """
    w = np.asarray(w, float)
    d = np.asarray(d, float)
    return np.asarray(sigma2, float) / TWO_PI * np.exp(-2.0 * d * np.log(np.abs(2.0 * np.sin(w / 2))))


def _fgn_b_zeta(w: NDArray[np.float64], H: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum_j |w + 2 pi j|^(-2H-1)`` through the Hurwitz zeta function (exact)."""
    s = 2.0 * H + 1.0
    q = w / TWO_PI
    return TWO_PI ** (-s) * (zeta(s, q) + zeta(s, 1.0 - q))


def _log_c(H: NDArray[np.float64]) -> NDArray[np.float64]:
    """``log c_H``, ``c_H = Gamma(2H+1) sin(pi H) / (2 pi)``."""
    return gammaln(2.0 * H + 1.0) + np.log(np.sin(np.pi * H)) - np.log(TWO_PI)


def fgn_basis(w: NDArray[np.float64], K: int = 3) -> dict[str, NDArray[np.float64]]:
    """The H-independent parts of the fast fGn density at frequencies ``w`` (any shape).

    ``cw = 2 (1 - cos w)``, ``logs = [log w, log(2 pi j + w), log(2 pi j - w), j = 1..K]`` stacked on a
    leading axis, and for the tail ``a = 2 pi K +- w``, ``1/a``, ``1/a^3`` (leading axis of 2); batched
    fits compute them once and evaluate many ``H`` (see :func:`_fgn_b_em`).
    """
    w = np.asarray(w, float)
    logs = [np.log(w)]
    for j in range(1, K + 1):
        for sgn in (1.0, -1.0):
            logs.append(np.log(TWO_PI * j + sgn * w))
    a = np.stack([TWO_PI * K + w, TWO_PI * K - w])
    ia = 1.0 / a
    return {"cw": 2.0 * (1.0 - np.cos(w)), "logs": np.stack(logs), "a": a, "ia": ia, "ia3": ia**3}


def _fgn_b_em(
    w: NDArray[np.float64],
    H: NDArray[np.float64],
    deriv: bool = False,
    K: int = 3,
    basis: dict[str, NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """``B = sum_j |w + 2 pi j|^(-2H-1)`` by ``K`` terms each side plus an Euler-Maclaurin tail.

    The tail ``sum_{j > K} f(j)`` with ``f(x) = (2 pi x +- w)^d``, ``d = -2H-1``, is
    ``int_K^inf f - f(K)/2 - f'(K)/12 + f'''(K)/720``
    ``= a^d [a / (4 pi H) - 1/2 - (2 pi / 12) d / a + ((2 pi)^3 / 720) d (d-1) (d-2) / a^3]``,
    ``a = 2 pi K +- w``.  Relative error < 1e-5 for H in (0, 1) (tested against the zeta form); like
    Paxson (1997), but accurate for small H as well.  Returns ``B`` and, if ``deriv``, ``dB/dH``.
    ``basis``: :func:`fgn_basis` of ``w`` (computed when not given).
    """
    bs = basis if basis is not None and basis["logs"].shape[0] == 2 * K + 1 else fgn_basis(w, K)
    logs = bs["logs"]
    d = -2.0 * H - 1.0
    B = np.exp(d * logs[0])
    S = logs[0] * B if deriv else None  # sum of la * t; dB/dH = -2 S + d(tail)/dH
    last = []
    for i in range(1, 2 * K + 1):
        la = logs[i]
        t = np.exp(d * la)
        B += t
        if deriv:
            S += la * t
        if i > 2 * K - 2:
            last.append((la, t))  # the K-th terms: log a and a^d of the tail
    c1 = TWO_PI / 12.0
    c3 = TWO_PI**3 / 720.0
    p = d * (d - 1.0) * (d - 2.0)
    h1 = 1.0 / (4.0 * np.pi * H)
    c1d, c3p = c1 * d, c3 * p
    dB = -2.0 * S if deriv else None
    if deriv:
        dp = -2.0 * ((d - 1.0) * (d - 2.0) + d * (d - 2.0) + d * (d - 1.0))
        c3dp, two_c1, ah = c3 * dp, 2.0 * c1, 1.0 / H
    for s in range(2):
        la, ad = last[s]
        a, ia, ia3 = bs["a"][s], bs["ia"][s], bs["ia3"][s]
        ah1 = a * h1
        B += ad * (ah1 - 0.5 - c1d * ia + c3p * ia3)
        if deriv:
            # d/dH of the tail:
            # a^d [la (1 - 2 a h1) - a h1 / H + 2 c1 (1 + d la) / a + c3 (dp - 2 p la) / a^3]
            dB += ad * (
                la * (1.0 - 2.0 * ah1)
                - ah1 * ah
                + two_c1 * ia * (1.0 + d * la)
                + ia3 * (c3dp - 2.0 * c3p * la)
            )
    return B, dB


def fgn_sd(w: ArrayLike, H: ArrayLike, sigma2: ArrayLike = 1.0, method: str = "fast") -> NDArray[np.float64]:
    """Spectral density of fractional Gaussian noise.

    ``S(w) = s^2 c_H 2 (1 - cos w) sum_j |w + 2 pi j|^(-2H-1)``, ``c_H = Gamma(2H+1) sin(pi H)/(2 pi)``
    (Sinai 1976; Beran 1994, Eq. 2.17).

    Parameters
    ----------
    w
        Frequencies in (0, pi] [rad/sample].
    H
        Hurst exponent(s) in (0, 1); broadcast against ``w``.
    sigma2
        Variance of the process.
    method
        ``"zeta"``: exact, through the Hurwitz zeta function (``scipy.special.zeta``);
        ``"fast"``: three terms each side plus an Euler-Maclaurin tail (relative error < 1e-5).
    """
    w = np.asarray(w, float)
    H = np.asarray(H, float)
    if method == "zeta":
        B = _fgn_b_zeta(w, H)
    elif method == "fast":
        B, _ = _fgn_b_em(w, H)
    else:
        raise ValueError(f"method must be 'zeta' or 'fast', got {method!r}")
    return np.asarray(sigma2, float) * np.exp(_log_c(H)) * 2.0 * (1.0 - np.cos(w)) * B


def fgn_log_sd_and_dH(
    w: ArrayLike, H: ArrayLike, basis: dict[str, NDArray[np.float64]] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit-variance fGn density ``g_H(w)`` and ``d log g_H / dH`` (fast form).

    ``d log c_H / dH = 2 psi(2H+1) + pi cot(pi H)``; ``basis``: :func:`fgn_basis` of ``w``.
    """
    w = np.asarray(w, float)
    H = np.asarray(H, float)
    basis = basis if basis is not None else fgn_basis(w)
    B, dB = _fgn_b_em(w, H, deriv=True, basis=basis)
    g = np.exp(_log_c(H)) * basis["cw"] * B
    dlog = 2.0 * psi(2.0 * H + 1.0) + np.pi / np.tan(np.pi * H) + dB / B
    return g, dlog


def expected_periodogram(acvf: ArrayLike, axis: int = -1) -> NDArray[np.float64]:
    """Expected periodogram of a stationary series of length ``n`` with autocovariance ``acvf``.

    ``Ibar(w_k) = (1/2pi) [c(0) + 2 sum_{tau=1}^{n-1} (1 - tau/n) c(tau) cos(w_k tau)]``
    (Sykulski et al. 2019, Eq. 7), computed by one FFT; ``acvf`` holds lags ``0 .. n-1`` along
    ``axis``.  Returns the values at ``k = 1 .. floor((n-1)/2)``.
    """
    c = np.moveaxis(np.asarray(acvf, float), axis, -1)
    n = c.shape[-1]
    a = c * (1.0 - np.arange(n) / n)
    f = np.fft.rfft(a, axis=-1)[..., 1 : (n - 1) // 2 + 1]
    return (2.0 * f.real - c[..., :1]) / TWO_PI


def fgn_expected_periodogram(
    n: int, H: ArrayLike, deriv: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Expected periodogram of unit-variance fGn of length ``n`` (and its H-derivative)."""
    H = np.asarray(H, float)
    lags = np.arange(n)
    ib = expected_periodogram(fgn_acvf(H, lags))
    if not deriv:
        return ib, None
    return ib, expected_periodogram(fgn_acvf_dH(H, lags))


def binned_periodogram(
    series: list[NDArray[np.float64]], n_bins: int = 40
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Mean periodogram of many series of any lengths on log-spaced frequency bins (for plots).

    Returns bin centres [rad/sample] (geometric mean of the frequencies in the bin), the mean of the
    ordinates in each bin and their count; empty bins are dropped.
    """
    lengths = np.array([s.size for s in series])
    w_min = TWO_PI / lengths.max()
    edges = np.geomspace(w_min * 0.999, np.pi * 1.001, n_bins + 1)
    s_I = np.zeros(n_bins)
    s_lw = np.zeros(n_bins)
    cnt = np.zeros(n_bins, np.int64)
    order = np.argsort(lengths, kind="stable")
    uniq, starts = np.unique(lengths[order], return_index=True)
    for n, a, b in zip(uniq.tolist(), starts.tolist(), [*starts[1:].tolist(), order.size], strict=True):
        if n < 4:
            continue
        X = np.stack([series[i] for i in order[a:b]])
        w, I = periodogram(X)
        b = np.clip(np.searchsorted(edges, w) - 1, 0, n_bins - 1)
        s_I += np.bincount(b, I.sum(axis=0), minlength=n_bins)
        s_lw += np.bincount(b, np.log(w) * X.shape[0], minlength=n_bins)
        cnt += np.bincount(b, minlength=n_bins) * X.shape[0]
    ok = cnt > 0
    return np.exp(s_lw[ok] / cnt[ok]), s_I[ok] / cnt[ok], cnt[ok]
