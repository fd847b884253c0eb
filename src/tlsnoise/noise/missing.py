"""Missing samples inside a series: gaps in time that stay gaps (docs/method.md, step 5).

A missing sample is ``NaN``.  The series keeps its time axis, so its Fourier frequencies are those of
its whole span ``n``; the periodogram is taken of the series centred on the mean of its observed
samples with the missing ones set to zero (the "modulated" series ``g_t x_t`` of Sykulski et al.
2019, Sec. 5, with the mask ``g_t`` in {0, 1}), normalised by the number of observed samples
``n_o = sum g_t``:

    I_g(w) = |sum_t g_t (x_t - xbar) exp(-i w t)|^2 / (2 pi n_o).

Its expectation for a stationary series with autocovariance ``c(tau)`` is

    E I_g(w) = (1 / 2 pi n_o) a^H Gamma a,   a = g o (e_w - (G(w) / n_o) 1),   G(w) = sum_t g_t exp(-i w t),

(``Gamma`` the Toeplitz covariance, ``e_w`` the Fourier vector, ``o`` the elementwise product): without
the centring it is ``(1 / 2 pi) [c(0) + 2 sum_{tau=1}^{n-1} c_g(tau) c(tau) cos(w tau)]`` with
``c_g(tau) = sum_t g_t g_{t+tau} / n_o`` the mask's autocorrelation (Sykulski et al. 2019, Sec. 5;
for a complete series ``c_g(tau) = 1 - tau / n`` and ``G(w_k) = 0``, their Eq. 7), and the centring
adds ``[|G|^2 / n_o^2  g^T Gamma g - 2 Re(G / n_o  conj(h))] / (2 pi n_o)``, ``h(w) = sum_t g_t
(Gamma g)_t exp(-i w t)``.  The centring term is not small for long memory: at ``n = 40`` with four
missing samples and ``H = 0.9`` it changes the expectation by up to 28 % (docs/validation_gaps.md).
:func:`masked_expected_periodogram` computes the whole expression with four FFTs per series (the
Toeplitz product by circulant embedding), exactly (tested against the quadratic form), and
:func:`periodogram_weights` the same as linear weights on the autocovariance.

Who uses it: the pooled fit and its profile bounds, the source model and the debiased per-line
fit take a gapped series' exact expectation; the standard per-line fit takes its first order for
isolated gaps, ``(1 - q) S(w) + q c(0) / (2 pi)`` with ``q = 1 - n_o / n``
(:func:`tlsnoise.noise.estimators.shapes.gapped_values`; docs/validation_gaps.md compares the two).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.fft import next_fast_len

from .spectra import TWO_PI, expected_periodogram, fourier_frequencies

__all__ = [
    "MaskGroup",
    "fill_missing",
    "mask_autocorrelation",
    "mask_group",
    "masked_expected_periodogram",
    "masked_periodogram",
    "periodogram_weights",
    "stack_groups",
]


def fill_missing(x: ArrayLike) -> NDArray[np.float64]:
    """The series centred on the mean of its observed samples, missing samples set to zero (last
    axis; a series without missing samples is returned centred).  For estimators that need a
    complete time axis (filters): a zero adds nothing to sums of products, and the gaps then only
    lower the series' variance by the missing share, in numerator and denominator alike."""
    a = np.asarray(x, float)
    obs = ~np.isnan(a)
    mean = np.where(obs, a, 0.0).sum(axis=-1, keepdims=True) / np.maximum(obs.sum(axis=-1, keepdims=True), 1)
    return np.where(obs, a - mean, 0.0)


def masked_periodogram(x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Periodogram of series with missing samples (NaN) at the Fourier frequencies of their span.

    ``I_g(w_k) = |sum_t g_t (x_t - xbar_o) exp(-i w_k t)|^2 / (2 pi n_o)`` (module docstring).  A
    series without missing samples gets exactly :func:`tlsnoise.noise.spectra.periodogram` (the
    same operations, not centred: the mean does not reach the Fourier frequencies then).

    Returns
    -------
    w : ndarray, shape ``(m,)``
        ``2 pi k / n``, ``k = 1 .. floor((n - 1) / 2)``.
    I : ndarray, shape ``(..., m)``
    n_obs : ndarray, shape ``(...)``
        Observed samples of each series.
    """
    x = np.asarray(x, float)
    lead, n = x.shape[:-1], x.shape[-1]
    a = x.reshape(-1, n)
    m = (n - 1) // 2
    miss = np.isnan(a)
    gap = miss.any(axis=-1)
    n_obs = np.full(a.shape[0], float(n))
    if gap.any():
        a = a.copy()
        a[gap] = fill_missing(a[gap])
        n_obs[gap] = n - miss[gap].sum(axis=-1)
    f = np.fft.rfft(a, axis=-1)[:, 1 : m + 1]
    I = (f.real**2 + f.imag**2) / (TWO_PI * n)
    if gap.any():
        I[gap] = (f[gap].real ** 2 + f[gap].imag ** 2) / (TWO_PI * n_obs[gap][:, None])
    return fourier_frequencies(n), I.reshape(*lead, m), n_obs.reshape(lead)


def mask_autocorrelation(observed: ArrayLike) -> NDArray[np.float64]:
    """``c_g(tau) = sum_t g_t g_{t+tau} / sum_t g_t``, ``tau = 0 .. n-1``, of masks ``g`` (last axis;
    true or 1 where a sample is observed), by FFT with zero padding to ``2n``.  A complete series
    gives ``1 - tau / n``."""
    g = np.asarray(observed, float)
    n = g.shape[-1]
    nfft = next_fast_len(2 * n, real=True)
    f = np.fft.rfft(g, nfft, axis=-1)
    c = np.fft.irfft(f.real**2 + f.imag**2, nfft, axis=-1)[..., :n]
    c = np.rint(c)  # counts of pairs: integers (the FFT's rounding removed)
    return c / np.maximum(c[..., :1], 1.0)


@dataclass
class MaskGroup:
    """``k`` masks of one length ``n`` and the parameter-free parts of
    :func:`masked_expected_periodogram`: their autocorrelations, observed counts, the DFT of each
    mask at the Fourier frequencies, its FFT for the Toeplitz products and, with ``keep_weights``,
    the :func:`periodogram_weights` (when a series has at most :data:`W_MAX` of them).  The parts are
    computed when first used (a fit that takes the first-order form needs none of them) and kept."""

    obs: NDArray[np.float64]  # (k, n) 1 observed, 0 missing
    keep_weights: bool = False

    @property
    def n(self) -> int:
        return int(self.obs.shape[-1])

    @property
    def nfft(self) -> int:
        return next_fast_len(2 * self.n, real=True)

    @cached_property
    def taper(self) -> NDArray[np.float64]:
        """``(k, n)`` mask autocorrelations."""
        return mask_autocorrelation(self.obs)

    @cached_property
    def n_obs(self) -> NDArray[np.float64]:
        return self.obs.sum(axis=-1)

    @cached_property
    def G(self) -> NDArray[np.complex128]:
        """``(k, m)`` ``sum_t g_t exp(-i w_j t)``."""
        return np.fft.rfft(self.obs, axis=-1)[:, 1 : (self.n - 1) // 2 + 1]

    @cached_property
    def Fg(self) -> NDArray[np.complex128]:
        """``(k, nfft // 2 + 1)`` rfft of the masks, padded to ``nfft``."""
        return np.fft.rfft(self.obs, self.nfft, axis=-1)

    @cached_property
    def W(self) -> NDArray[np.float64] | None:
        """``(k, m, n)`` periodogram weights, or ``None`` (not kept, or too many)."""
        if not self.keep_weights or ((self.n - 1) // 2) * self.n > W_MAX:
            return None
        return periodogram_weights(self)

    def take(self, idx: NDArray[np.int64]) -> MaskGroup:
        """The masks at ``idx`` (the parts computed so far, sliced)."""
        out = MaskGroup(self.obs[idx], self.keep_weights)
        for name in ("taper", "n_obs", "G", "Fg", "W"):
            if name in self.__dict__:
                v = self.__dict__[name]
                out.__dict__[name] = None if v is None else v[idx]
        return out

    def expected(self, acvf: ArrayLike) -> NDArray[np.float64]:
        """:func:`masked_expected_periodogram` of ``acvf`` ``(..., k, n)``: by the weights when the
        group keeps them (one product per row), else by FFT."""
        if self.W is None:
            return masked_expected_periodogram(self, acvf)
        return np.einsum("kmn,...kn->...km", self.W, np.asarray(acvf, float))


W_MAX = 1 << 19  # weights per series (4 MB, n up to about 1000) up to which a series keeps them


def mask_group(observed: ArrayLike, weights: bool = False) -> MaskGroup:
    """:class:`MaskGroup` of ``(k, n)`` masks (true or 1 where a sample is observed); ``weights``:
    it keeps their :func:`periodogram_weights` once used (a series with at most :data:`W_MAX`)."""
    return MaskGroup(np.atleast_2d(np.asarray(observed, float)), weights)


def periodogram_weights(group: MaskGroup) -> NDArray[np.float64]:
    """The weights ``W (k, m, n)`` with ``E I_g(w_j) = sum_tau W[., j, tau] c(tau)`` for every mask of
    ``group`` (the expectation of :func:`masked_expected_periodogram` is linear in the
    autocovariance): ``W[j, tau] = (2 - [tau = 0]) Re R_j(tau) / (2 pi n_o)``, ``R_j`` the
    autocorrelation of the centred masked Fourier vector ``a_j = g o (e_j - G_j / n_o)``.  Built once,
    they turn every later evaluation into a matrix product (fits with one parameter value for many
    series: the pooled and the source fits); ``k m n`` numbers.  A mask's weights are kept (up to
    :data:`WEIGHTS_CACHE` numbers in all), since the three channels of a line share its mask."""
    out = np.empty((group.obs.shape[0], (group.n - 1) // 2, group.n))
    for i in range(group.obs.shape[0]):
        out[i] = _weights_of(group.obs[i].astype(bool).tobytes(), group.n)
    return out


WEIGHTS_CACHE = 1 << 23  # numbers (64 MB) of periodogram weights kept between calls
_weights_kept: dict[tuple[bytes, int], NDArray[np.float64]] = {}
_weights_size = [0]  # numbers held by _weights_kept


def _weights_of(key: bytes, n: int) -> NDArray[np.float64]:
    """The weights of one mask (``key``: its bytes), from the cache or computed."""
    w = _weights_kept.get((key, n))
    if w is not None:
        return w
    w = _mask_weights(np.frombuffer(key, bool).astype(float), n)
    if w.size <= WEIGHTS_CACHE:
        while _weights_kept and _weights_size[0] + w.size > WEIGHTS_CACHE:
            _weights_size[0] -= _weights_kept.pop(next(iter(_weights_kept))).size  # the oldest first
        w.flags.writeable = False
        _weights_kept[(key, n)] = w
        _weights_size[0] += w.size
    return w


def _mask_weights(g: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """:func:`periodogram_weights` of one mask ``g`` ``(n,)``."""
    m = (n - 1) // 2
    fac = np.full(n, 2.0)
    fac[0] = 1.0
    nfft = next_fast_len(2 * n)
    # the Fourier vectors exp(-2 pi i j t / n) from the n-th roots of unity
    roots = np.exp(-1j * TWO_PI * np.arange(n) / n)
    E = roots[np.outer(np.arange(1, m + 1), np.arange(n)) % n]
    n_obs = g.sum()
    beta = (E @ g) / n_obs
    a = g * (E - beta[:, None])
    A = np.fft.fft(a, nfft, axis=-1)
    R = np.fft.ifft(A.real**2 + A.imag**2, axis=-1)[:, :n].real
    return R * fac / (TWO_PI * n_obs)


def stack_groups(groups: list[MaskGroup]) -> MaskGroup:
    """One :class:`MaskGroup` of the masks of several groups of one length."""
    if len({g.n for g in groups}) != 1:
        raise ValueError("mask groups of different lengths cannot be stacked")
    return MaskGroup(np.concatenate([g.obs for g in groups]), all(g.keep_weights for g in groups))


def masked_expected_periodogram(group: MaskGroup, acvf: ArrayLike) -> NDArray[np.float64]:
    """``E I_g(w_k)``, ``k = 1 .. floor((n-1)/2)``, of the centred masked series (module docstring)
    for autocovariances ``acvf`` ``(..., k, n)`` (lags ``0 .. n-1``, one row per mask of ``group``;
    leading axes, e.g. an autocovariance and its derivative, share the masks).
    Linear in ``acvf``: the derivative in a parameter is this function of the derivative of ``acvf``."""
    c = np.asarray(acvf, float)
    n, nfft = group.n, group.nfft
    m = (n - 1) // 2
    ep = expected_periodogram(c, taper=group.taper)
    # v = Gamma g by circulant embedding: first column (c_0 .. c_{n-1}, 0 .., c_{n-1} .. c_1)
    circ = np.zeros((*c.shape[:-1], nfft))
    circ[..., :n] = c
    circ[..., nfft - n + 1 :] = c[..., :0:-1]
    v = np.fft.irfft(np.fft.rfft(circ, axis=-1) * group.Fg, nfft, axis=-1)[..., :n]
    gv = group.obs * v
    h = np.fft.rfft(gv, axis=-1)[..., 1 : m + 1]
    beta = group.G / group.n_obs[:, None]
    q = gv.sum(axis=-1)[..., None]
    corr = (np.abs(beta) ** 2 * q - 2.0 * (beta * np.conj(h)).real) / (TWO_PI * group.n_obs[:, None])
    return ep + corr
