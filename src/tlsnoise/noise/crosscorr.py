"""Cross-correlation of the two angle residual series and its AR(1) coefficient r_c (Eq. 5).

``c(tau) = (1/n) sum_t v_phi(t) v_lam(t + tau)`` for ``tau = 0 .. L`` (``L = min(50, n // 4)``),
``rho(tau) = c(tau) / c(0)`` and ``r_c = argmin_{r in [0, 1]} sum_tau (rho(tau) - r^tau)^2``
(Kermarrec & Hartmann 2021, Eq. 5, fitting an AR(1) to the cross-covariance function).  Also
``sigma_phi_lam^2 = c(0)`` and the lag-0 correlation coefficient.

Missing samples (NaN, :mod:`tlsnoise.noise.missing`): the sums run over the pairs observed in both
series, centred on the observed means, and are scaled to the convention of the complete case,
``c(tau) = (n - tau) / (n N(tau)) sum_pairs``, ``N(tau)`` the number of observed pairs at lag
``tau`` (the same expectation ``(1 - tau/n) c(tau)``); the variances are means over the observed
samples.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.fft import next_fast_len

from ..errors import TlsnoiseError
from .estimators.batching import series_input
from .estimators.results import Flag, finite_or_none, flag_names
from .estimators.whittle_fgn import golden_section

__all__ = ["CrossResult", "cross_correlation", "cross_covariance", "mean_cross_correlation"]


def cross_covariance(a: ArrayLike, b: ArrayLike, max_lag: int) -> NDArray[np.float64]:
    """``c(tau) = (1/n) sum_{t=0}^{n-1-tau} a_t b_{t+tau}``, ``tau = 0..max_lag``, along the last axis.

    The series are used as given (centre them first).  Computed by FFT with zero padding to at
    least ``n + max_lag`` (the circular wrap-around then misses the lags asked for).
    """
    a = np.atleast_2d(np.asarray(a, float))
    b = np.atleast_2d(np.asarray(b, float))
    n = a.shape[-1]
    nfft = next_fast_len(n + max(int(max_lag), 0), real=True)
    fa = np.fft.rfft(a, nfft, axis=-1)
    fb = np.fft.rfft(b, nfft, axis=-1)
    c = np.fft.irfft(np.conj(fa) * fb, nfft, axis=-1)[:, : max_lag + 1]
    return c / n


def _centred_cov(
    A: NDArray[np.float64], B: NDArray[np.float64], L: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(c (k, L+1), var A, var B)`` of ``(k, n)`` pairs of series, centred on their (observed)
    means; rows with missing samples as the module docstring says."""
    gap = np.isnan(A).any(-1) | np.isnan(B).any(-1)
    k, n = A.shape
    c = np.empty((k, L + 1))
    va = np.empty(k)
    vb = np.empty(k)
    full = np.flatnonzero(~gap)
    if full.size:
        a = A[full] - A[full].mean(-1, keepdims=True)
        b = B[full] - B[full].mean(-1, keepdims=True)
        c[full] = cross_covariance(a, b, L)
        va[full] = (a * a).mean(-1)
        vb[full] = (b * b).mean(-1)
    part = np.flatnonzero(gap)
    if part.size:
        obs = ~(np.isnan(A[part]) | np.isnan(B[part]))
        cnt = obs.sum(-1, keepdims=True)
        a = np.where(obs, A[part], 0.0)
        b = np.where(obs, B[part], 0.0)
        a = np.where(obs, a - a.sum(-1, keepdims=True) / cnt, 0.0)
        b = np.where(obs, b - b.sum(-1, keepdims=True) / cnt, 0.0)
        pairs = np.rint(cross_covariance(obs.astype(float), obs.astype(float), L) * n)
        with np.errstate(divide="ignore", invalid="ignore"):
            c[part] = np.where(pairs > 0, cross_covariance(a, b, L) * (n - np.arange(L + 1)) / pairs, np.nan)
        va[part] = (a * a).sum(-1) / cnt[:, 0]
        vb[part] = (b * b).sum(-1) / cnt[:, 0]
    return c, va, vb


@dataclass(frozen=True)
class CrossResult:
    """r_c, sigma_phi_lam^2 = c(0) and the lag-0 correlation, one entry per pair of series."""

    n: NDArray[np.int64]
    r_c: NDArray[np.float64]
    sigma2: NDArray[np.float64]
    corr0: NDArray[np.float64]
    max_lag: NDArray[np.int64]
    flags: NDArray[np.int64]

    def row(self, i: int) -> dict:
        """The cross-correlation of series ``i`` as a JSON object."""
        f = finite_or_none
        return {
            "n": int(self.n[i]),
            "r_c": f(self.r_c[i]),
            "sigma2": f(self.sigma2[i]),
            "corr0": f(self.corr0[i]),
            "max_lag": int(self.max_lag[i]),
            "flags": flag_names(int(self.flags[i])),
        }


def _fit_r(rho: NDArray[np.float64]) -> NDArray[np.float64]:
    """``argmin_{r in [0,1]} sum_tau (rho_tau - r^tau)^2`` for each row (grid + golden section)."""
    L = rho.shape[-1] - 1
    tau = np.arange(L + 1)
    grid = np.linspace(0.0, 1.0, 201)
    G = grid[:, None] ** tau  # (201, L + 1)
    # sum (rho - g^tau)^2 without the term that does not depend on g; einsum sums each row alone
    sse = (G * G).sum(-1)[None, :] - 2.0 * np.einsum("bt,gt->bg", rho, G)
    j = np.argmin(sse, axis=1)
    lo = grid[np.maximum(j - 1, 0)]
    hi = grid[np.minimum(j + 1, grid.size - 1)]

    def f(r):
        return ((rho - r[:, None] ** tau) ** 2).sum(-1)

    r = golden_section(f, lo, hi, iters=50)
    # the bracket edges themselves (r = 0 or 1 exactly) are candidates too
    for edge in (0.0, 1.0):
        e = np.full_like(r, edge)
        r = np.where(f(e) <= f(r), e, r)
    return r


def cross_correlation(
    v_phi: ArrayLike | Sequence[ArrayLike],
    v_lam: ArrayLike | Sequence[ArrayLike],
    max_lag: int = 50,
    negligible: float = 1e-10,
) -> CrossResult:
    """r_c of each pair of series (Eq. 5); pairs may come as arrays or lists of unequal lengths.

    Undefined (NaN and the ``undefined`` flag) when ``|c(0)|`` is below ``negligible`` times
    ``sqrt(c_phi(0) c_lam(0))``.
    """
    a_list = _as_list(v_phi)
    b_list = _as_list(v_lam)
    if len(a_list) != len(b_list):
        raise TlsnoiseError("phi and lam need the same number of series", field="series")
    total = len(a_list)
    out = {k: np.full(total, np.nan) for k in ("r", "s2", "c0")}
    nn = np.zeros(total, np.int64)
    lags = np.zeros(total, np.int64)
    flags = np.zeros(total, np.int64)
    lengths = np.array([a.size for a in a_list])
    for i, (a, b) in enumerate(zip(a_list, b_list, strict=True)):
        if a.size != b.size:
            raise TlsnoiseError(f"pair {i}: phi has {a.size} samples, lam {b.size}", field="series")
    pending: dict[int, list[tuple[NDArray[np.int64], NDArray[np.float64]]]] = {}
    for n in np.unique(lengths):
        idx = np.flatnonzero(lengths == n)
        A = np.stack([a_list[i] for i in idx])
        Bm = np.stack([b_list[i] for i in idx])
        if np.isinf(A).any() or np.isinf(Bm).any():
            raise TlsnoiseError("infinite value in a phi/lam series", field="series")
        L = int(min(max_lag, n // 4))
        nn[idx] = n
        lags[idx] = L
        if n < 2:
            flags[idx] |= int(Flag.UNDEFINED)
            continue
        c, va, vb = _centred_cov(A, Bm, L)
        scale = np.sqrt(va * vb)
        c0 = c[:, 0]
        ok = (scale > 0) & (np.abs(c0) > negligible * scale)
        corr = np.where(scale > 0, c0 / np.where(scale > 0, scale, 1.0), np.nan)
        out["s2"][idx] = c0
        out["c0"][idx] = corr
        flags[idx[~ok]] |= int(Flag.UNDEFINED)
        if ok.any() and L >= 1:
            pending.setdefault(L, []).append((idx[ok], c[ok] / c0[ok, None]))
    # one fit per number of lags (series of any length with L lags together; each row on its own)
    for parts in pending.values():
        out["r"][np.concatenate([i for i, _ in parts])] = _fit_r(np.concatenate([r for _, r in parts]))
    return CrossResult(nn, out["r"], out["s2"], out["c0"], lags, flags)


def _as_list(x: ArrayLike | Sequence[ArrayLike]) -> list[NDArray[np.float64]]:
    return list(series_input(x))


def mean_cross_correlation(
    v_phi: Sequence[ArrayLike], v_lam: Sequence[ArrayLike], max_lag: int = 50
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Length-weighted mean of ``rho(tau) = c(tau) / c(0)`` over pairs of series (for plots).

    Pairs whose ``c(0)`` is zero are left out; lags ``0 .. min(max_lag, shortest n // 4)``.
    """
    a_list = _as_list(v_phi)
    b_list = _as_list(v_lam)
    L = int(min(max_lag, min(a.size for a in a_list) // 4))
    lengths = np.array([a.size for a in a_list])
    acc = np.zeros(L + 1)
    wsum = 0.0
    for n in np.unique(lengths):
        idx = np.flatnonzero(lengths == n)
        A = np.stack([a_list[i] for i in idx])
        B = np.stack([b_list[i] for i in idx])
        c, _, _ = _centred_cov(A, B, L)
        ok = (np.abs(c[:, 0]) > 0) & np.isfinite(c).all(-1)
        acc += n * (c[ok] / c[ok, :1]).sum(axis=0)
        wsum += n * ok.sum()
    return np.arange(L + 1), acc / wsum if wsum > 0 else np.full(L + 1, np.nan)
