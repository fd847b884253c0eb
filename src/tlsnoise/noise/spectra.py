"""Periodogram and spectral densities on Fourier frequencies (docs/method.md, step 7).

All densities are per rad/sample, with ``integral_{-pi}^{pi} S(w) dw = variance``.  Frequencies are
``w_k = 2 pi k / n`` for ``k = 1 .. floor((n - 1) / 2)``; every function works along the last axis and
broadcasts parameters given with a trailing axis of length 1 (one value per series).
"""

from __future__ import annotations

import numpy as np
from numpy.polynomial import chebyshev as cheb
from numpy.typing import ArrayLike, NDArray
from scipy.special import gammaln, psi, zeta

from .acvf import fgn_acvf, fgn_acvf_dH

__all__ = [
    "binned_periodogram",
    "expected_periodogram",
    "fgn_basis",
    "fgn_log_sd_and_dH",
    "fgn_sd",
    "fgn_sd_and_dH",
    "fourier_frequencies",
    "periodogram",
    "powerlaw_sd",
    "welch",
    "white_sd",
]

TWO_PI = 2.0 * np.pi
LOG_TWO_PI = np.log(TWO_PI)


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
    from scipy import signal  # imported here: scipy.signal costs about a second to import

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


def _zeta_pair_table(nq: int = 16, ns: int = 20) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Chebyshev coefficients of ``F(q, s) = zeta(s, 1+q) + zeta(s, 1-q) - 2/(s-1)``.

    ``F`` is analytic in ``s`` (the pole at ``s = 1`` removed) and even and analytic in ``q`` for
    ``|q| < 1``, so a tensor Chebyshev series in ``x = 8 q^2 - 1`` (``q`` in ``[0, 1/2]``) and
    ``y = s - 2`` (``s`` in ``[1, 3]``) of ``16 x 20`` terms reproduces it to about 1e-15 relative to
    ``zeta(s, 1+q) + zeta(s, 1-q)`` (the coefficients of both last terms are below 1e-14; tested
    against :func:`scipy.special.zeta` on a grid).  Built once from ``scipy.special.zeta`` at the
    Chebyshev points of the first kind (the one closest to ``s = 1`` is ``s = 1.003``).
    Returns the coefficients ``C[i, j]`` and those of ``dF/ds``.
    """
    xn, yn = cheb.chebpts1(nq), cheb.chebpts1(ns)
    q, s = np.sqrt((xn + 1.0) / 8.0)[:, None], (yn + 2.0)[None, :]
    F = zeta(s, 1.0 + q) + zeta(s, 1.0 - q) - 2.0 / (s - 1.0)
    Vx, Vy = cheb.chebvander(xn, nq - 1), cheb.chebvander(yn, ns - 1)
    C = np.linalg.solve(Vx, np.linalg.solve(Vy, F.T).T)
    return C, cheb.chebder(C, axis=1)


_ZC, _ZC_DS = _zeta_pair_table()


def fgn_basis(w: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """The H-independent parts of the fGn density at frequencies ``w`` (any shape).

    ``cw = 2 (1 - cos w)``, ``logw = log w`` and ``T``: the Chebyshev polynomials ``T_i(x)``,
    ``x = 2 (w / pi)^2 - 1``, stacked on a leading axis.  Batched fits compute them once and evaluate
    many ``H`` (see :func:`fgn_sd_and_dH`).
    """
    w = np.asarray(w, float)
    x = 2.0 * (w / np.pi) ** 2 - 1.0
    T = np.moveaxis(cheb.chebvander(x, _ZC.shape[0] - 1), -1, 0)
    return {"cw": 2.0 * (1.0 - np.cos(w)), "logw": np.log(w), "T": np.ascontiguousarray(T)}


def _contract(c: NDArray[np.float64], T: NDArray[np.float64]) -> NDArray[np.float64]:
    """``sum_i c[..., i] T[i]``, for ``c`` of shape ``(k, 1, N)`` one ``einsum``.

    Not a BLAS matrix product: its rounding depends on the number of rows (blocking), and every
    series' numbers must not depend on the rest of its batch; ``einsum`` sums each row on its own.
    """
    if c.ndim == 3 and c.shape[1] == 1:
        if T.ndim == 2:
            return np.einsum("ki,im->km", c[:, 0, :], T)
        if T.ndim == 3 and T.shape[1] == c.shape[0]:
            return np.einsum("ki,ikm->km", c[:, 0, :], T)
    out = c[..., 0] * T[0]
    for i in range(1, T.shape[0]):
        out = out + c[..., i] * T[i]
    return out


_JS = np.arange(_ZC.shape[1])


def fgn_sd_and_dH(
    w: ArrayLike,
    H: ArrayLike,
    basis: dict[str, NDArray[np.float64]] | None = None,
    deriv: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Unit-variance fGn density ``g_H(w)`` and its derivative ``dg/dH`` (fast form).

    ``g = c_H 2 (1 - cos w) B``, ``B = sum_j |w + 2 pi j|^(-s)``, ``s = 2H + 1``, with
    ``B = w^(-s) + (2 pi)^(-s) [zeta(s, 1+q) + zeta(s, 1-q)]``, ``q = w / (2 pi)``, and the bracket
    ``F(q, s) + 2/(s-1)`` taken from its Chebyshev table (:func:`_zeta_pair_table`).  The
    ``H``-dependent Chebyshev coefficients are combined per series, so an evaluation costs one
    exponential and two short matrix products per frequency; agrees with the Hurwitz zeta form to
    about 1e-14 (tested).  ``d log c_H / dH = 2 psi(2H+1) + pi cot(pi H)``.
    ``basis``: :func:`fgn_basis` of ``w`` (computed when not given).  ``H`` in ``[0, 1]``.
    """
    w = np.asarray(w, float)
    H = np.asarray(H, float)
    bs = basis if basis is not None else fgn_basis(w)
    s = 2.0 * H + 1.0
    Ty = np.cos(np.arccos(2.0 * H - 1.0)[..., None] * _JS)  # T_j(s - 2)
    logc = _log_c(H)
    with np.errstate(divide="ignore"):
        r = 2.0 / (s - 1.0)
    p = np.exp(logc - LOG_TWO_PI * s)  # c_H (2 pi)^-s
    c = Ty @ _ZC.T
    # c_H B = A + sum_i c1_i T_i,  A = c_H w^-s,  c1 = p (c + r e_0)
    c1 = p[..., None] * c
    c1[..., 0] += p * r
    A = np.multiply(s, bs["logw"])
    np.subtract(logc, A, out=A)
    np.exp(A, out=A)
    g = _contract(c1, bs["T"])
    g += A
    if deriv:
        # d(c_H B)/dH = dlogc c_H B + c_H dB/dH,
        # c_H dB/dH = -2 log(w) A + 2 p [dF/ds - log(2 pi) (F + r) - r^2 / 2]
        dlogc = 2.0 * psi(s) + np.pi / np.tan(np.pi * H)
        dc = Ty[..., :-1] @ _ZC_DS.T
        c2 = dlogc[..., None] * c1 + (2.0 * p)[..., None] * (dc - LOG_TWO_PI * c)
        c2[..., 0] -= 2.0 * p * (LOG_TWO_PI * r + 0.5 * r * r)
        dg = dlogc - 2.0 * bs["logw"]
        dg *= A
        dg += _contract(c2, bs["T"])
        dg *= bs["cw"]
    g *= bs["cw"]
    return g, (dg if deriv else None)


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
        ``"fast"``: the same sum from a Chebyshev table of the Hurwitz zeta pair (one exponential
        per frequency; agrees with ``"zeta"`` to about 1e-14, tested).
    """
    w = np.asarray(w, float)
    H = np.asarray(H, float)
    if not np.all((H > 0.0) & (H < 1.0)):
        raise ValueError(f"the Hurst exponent of fGn must be in (0, 1), got {H.min()} .. {H.max()}")
    if method == "zeta":
        B = _fgn_b_zeta(w, H)
        return np.asarray(sigma2, float) * np.exp(_log_c(H)) * 2.0 * (1.0 - np.cos(w)) * B
    if method == "fast":
        return np.asarray(sigma2, float) * fgn_sd_and_dH(w, H, deriv=False)[0]
    raise ValueError(f"method must be 'zeta' or 'fast', got {method!r}")


def fgn_log_sd_and_dH(
    w: ArrayLike, H: ArrayLike, basis: dict[str, NDArray[np.float64]] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit-variance fGn density ``g_H(w)`` and ``d log g_H / dH`` (see :func:`fgn_sd_and_dH`)."""
    g, dg = fgn_sd_and_dH(w, H, basis)
    return g, dg / g


def expected_periodogram(
    acvf: ArrayLike, axis: int = -1, taper: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Expected periodogram of a stationary series of length ``n`` with autocovariance ``acvf``.

    ``Ibar(w_k) = (1/2pi) [c(0) + 2 sum_{tau=1}^{n-1} (1 - tau/n) c(tau) cos(w_k tau)]``
    (Sykulski et al. 2019, Eq. 7), computed by one FFT; ``acvf`` holds lags ``0 .. n-1`` along
    ``axis``.  ``taper``: the weights of the lags in place of ``1 - tau/n`` (lags ``0 .. n-1`` on the
    last axis, broadcast against ``acvf``; ``taper[0] = 1``), e.g. the mask autocorrelation of a series
    with missing samples (:func:`tlsnoise.noise.missing.mask_autocorrelation`).
    Returns the values at ``k = 1 .. floor((n-1)/2)``.
    """
    c = np.moveaxis(np.asarray(acvf, float), axis, -1)
    n = c.shape[-1]
    a = c * (1.0 - np.arange(n) / n) if taper is None else c * np.asarray(taper, float)
    f = np.fft.rfft(a, axis=-1)[..., 1 : (n - 1) // 2 + 1]
    return (2.0 * f.real - c[..., :1]) / TWO_PI


def fgn_expected_periodogram(
    n: int, H: ArrayLike, deriv: bool = False, taper: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Expected periodogram of unit-variance fGn of length ``n`` (and its H-derivative);
    ``taper`` as for :func:`expected_periodogram` (the mask autocorrelation of a gapped series)."""
    H = np.asarray(H, float)
    lags = np.arange(n)
    ib = expected_periodogram(fgn_acvf(H, lags), taper=taper)
    if not deriv:
        return ib, None
    return ib, expected_periodogram(fgn_acvf_dH(H, lags), taper=taper)


def binned_periodogram(
    series: list[NDArray[np.float64]], n_bins: int = 40
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Mean periodogram of many series of any lengths on log-spaced frequency bins (for plots).

    Returns bin centres [rad/sample] (geometric mean of the frequencies in the bin), the mean of the
    ordinates in each bin and their count; empty bins are dropped.  Series with missing samples
    (NaN) enter with their masked periodogram (:func:`tlsnoise.noise.missing.masked_periodogram`).
    """
    from .missing import masked_periodogram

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
        w, I, _ = masked_periodogram(X)
        b = np.clip(np.searchsorted(edges, w) - 1, 0, n_bins - 1)
        s_I += np.bincount(b, I.sum(axis=0), minlength=n_bins)
        s_lw += np.bincount(b, np.log(w) * X.shape[0], minlength=n_bins)
        cnt += np.bincount(b, minlength=n_bins) * X.shape[0]
    ok = cnt > 0
    return np.exp(s_lw[ok] / cnt[ok]), s_I[ok] / cnt[ok], cnt[ok]
