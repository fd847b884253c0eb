"""Batched profile-Whittle engine shared by all spectral estimators.

Model: ``S(w) = sigma^2 s(w)``, ``s = (1 - rho) / (2 pi) + rho g_p(w)`` where ``g_p`` is a coloured
shape (fGn with Hurst ``H``, its expected periodogram for the debiased Whittle likelihood, or a power
law with exponent ``d``).  ``sigma^2`` is profiled out in closed form,
``sigma^2(rho, p) = mean_k I_k / s_k``, leaving the Whittle objective

    l(rho, p) = m log sigma^2 + sum_k log s_k + m,   m = number of Fourier frequencies,

which equals ``sum_k [log S_k + I_k / S_k]`` at the profiled scale.  It is minimised for all series at
once: a grid search (one matrix product against a precomputed table of shapes, so the start is the
global optimum of the grid) and then Levenberg-Marquardt-damped Fisher scoring with box constraints,
each step computed for every unfinished series in one vectorised pass.  Standard errors come from the
Whittle Fisher information ``F = sum_k D_k D_k^T``, ``D = d log S / d(log sigma^2, rho, p)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import TlsnoiseError
from ..spectra import fgn_expected_periodogram, fgn_log_sd_and_dH, fourier_frequencies
from ._base import Flag, WhittleFit

U = 1.0 / (2.0 * np.pi)  # white-noise shape: unit variance per rad/sample
MIN_LENGTH = 128  # recommended minimum series length (SPEC section 3)
_EDGE = 1e-6


@dataclass(frozen=True)
class Shape:
    """A family ``g_p(w)`` of coloured spectra with its parameter box and start grid."""

    name: str
    param: str
    lo: float
    hi: float
    grid: NDArray[np.float64]
    fn: Callable[
        [NDArray[np.float64], int, NDArray[np.float64]],
        tuple[NDArray[np.float64], NDArray[np.float64]],
    ]

    def values(
        self, w: NDArray[np.float64], n: int, p: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``g_p(w)`` and ``d log g_p / dp`` for parameters ``p`` of shape ``(k, 1)``."""
        return self.fn(w, n, p)


def _fgn_fast(w: NDArray[np.float64], n: int, p: NDArray[np.float64]):
    return fgn_log_sd_and_dH(w, p)


def _fgn_debiased(w: NDArray[np.float64], n: int, p: NDArray[np.float64]):
    ib, dib = fgn_expected_periodogram(n, p, deriv=True)
    return ib, dib / ib


def _powerlaw(w: NDArray[np.float64], n: int, p: NDArray[np.float64]):
    lg = np.log(np.abs(2.0 * np.sin(w / 2.0)))
    g = U * np.exp(-2.0 * p * lg)
    return g, np.broadcast_to(-2.0 * lg, g.shape)


def fgn_shape(bounds: tuple[float, float] = (0.01, 0.99), debiased: bool = False) -> Shape:
    lo, hi = _check_bounds(bounds, 0.0, 1.0, "H")
    grid = np.linspace(lo, hi, 25)
    return Shape(
        "fgn_debiased" if debiased else "fgn",
        "H",
        lo,
        hi,
        grid,
        _fgn_debiased if debiased else _fgn_fast,
    )


def powerlaw_shape(bounds: tuple[float, float] = (-0.49, 1.49)) -> Shape:
    lo, hi = _check_bounds(bounds, -np.inf, np.inf, "d")
    grid = np.linspace(lo, hi, 25)
    return Shape("powerlaw", "d", lo, hi, grid, _powerlaw)


def _check_bounds(b: tuple[float, float], lo: float, hi: float, name: str) -> tuple[float, float]:
    a, c = float(b[0]), float(b[1])
    if not (lo < a < c < hi):
        raise TlsnoiseError(f"bounds must satisfy {lo} < low < high < {hi}, got {b}", field=name)
    return a, c


# --------------------------------------------------------------------------- series handling
def as_groups(
    x: ArrayLike | Sequence[ArrayLike],
) -> tuple[int, list[tuple[NDArray[np.int64], NDArray[np.float64]]]]:
    """Split input into groups of equal length: ``(n_series, [(indices, (k, n) array), ...])``.

    ``x`` is one series ``(n,)``, a batch ``(n_series, n)`` or a list of series of any lengths.
    """
    if isinstance(x, np.ndarray) or (not isinstance(x, (list, tuple))):
        a = np.asarray(x, dtype=float)
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2:
            raise TlsnoiseError(f"expected a series or an (n_series, n) array, got shape {a.shape}")
        _check_finite(a)
        return a.shape[0], [(np.arange(a.shape[0]), a)]
    series = [np.asarray(s, dtype=float).ravel() for s in x]
    lengths = np.array([s.size for s in series])
    groups = []
    for n in np.unique(lengths):
        idx = np.flatnonzero(lengths == n)
        arr = np.stack([series[i] for i in idx]) if n > 0 else np.zeros((idx.size, 0))
        _check_finite(arr)
        groups.append((idx, arr))
    return len(series), groups


def _check_finite(a: NDArray[np.float64]) -> None:
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise TlsnoiseError(
            f"series {bad[0]} has a non-finite value at sample {bad[1]}; expected finite residuals",
            field="series",
        )


def merge(fits: list[tuple[NDArray[np.int64], WhittleFit]], total: int) -> WhittleFit:
    """Scatter per-group fits back into one result of ``total`` series."""
    if len(fits) == 1 and fits[0][0].size == total and np.all(fits[0][0] == np.arange(total)):
        return fits[0][1]
    first = fits[0][1]

    def scatter(get: Callable[[WhittleFit], NDArray], dtype, fill) -> NDArray:
        out = np.full(total, fill, dtype=dtype)
        for idx, f in fits:
            out[idx] = get(f)
        return out

    est = {k: scatter(lambda f, k=k: f.estimates[k], float, np.nan) for k in first.estimates}
    se = {k: scatter(lambda f, k=k: f.se[k], float, np.nan) for k in first.se}
    return WhittleFit(
        model=first.model,
        param=first.param,
        n=scatter(lambda f: f.n, np.int64, 0),
        n_freq=scatter(lambda f: f.n_freq, np.int64, 0),
        estimates=est,
        se=se,
        neg_loglik=scatter(lambda f: f.neg_loglik, float, np.nan),
        k_params=first.k_params,
        flags=scatter(lambda f: f.flags, np.int64, 0),
        iterations=scatter(lambda f: f.iterations, np.int64, 0),
        options=first.options,
    )


def base_flags(x: NDArray[np.float64], I: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """SHORT and CONSTANT flags; returns ``(flags, usable)``."""
    n = x.shape[-1]
    flags = np.zeros(x.shape[0], np.int64)
    if n < MIN_LENGTH:
        flags |= int(Flag.SHORT)
    scale = np.max(np.abs(x), axis=-1) if n else np.zeros(x.shape[0])
    const = (I.shape[-1] < 2) | ~(np.sum(I, axis=-1) > (1e-28 * np.maximum(scale, 1e-300) ** 2) * n)
    flags[const] |= int(Flag.CONSTANT)
    return flags, ~const


# --------------------------------------------------------------------------- white noise
def fit_white_group(x: NDArray[np.float64], I: NDArray[np.float64]) -> WhittleFit:
    n = x.shape[-1]
    m = I.shape[-1]
    flags, ok = base_flags(x, I)
    sig2 = np.where(ok, 2.0 * np.pi * np.mean(I, axis=-1) if m else np.nan, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        nll = m * np.log(sig2 * U) + m
    ones = np.ones_like(sig2)
    est = {"sigma2": sig2, "rho": 0 * ones, "sigma2_wn": sig2, "sigma2_fn": 0 * ones, "R": 0 * ones}
    se = {
        "sigma2": sig2 / np.sqrt(max(m, 1)),
        "sigma2_wn": sig2 / np.sqrt(max(m, 1)),
        "R": 0 * ones,
    }
    return WhittleFit(
        "wn",
        None,
        np.full(x.shape[0], n),
        np.full(x.shape[0], m),
        est,
        se,
        nll,
        1,
        flags,
        np.zeros(x.shape[0], np.int64),
    )


# --------------------------------------------------------------------------- coloured models
def _evaluate(I, w, n, shape, rho, p):
    g, dl = shape.values(w, n, p[:, None])
    s = (1.0 - rho)[:, None] * U + rho[:, None] * g
    m = I.shape[-1]
    q = I / s
    sig2 = q.mean(axis=-1)
    nll = m * np.log(sig2) + np.log(s).sum(axis=-1) + m
    return nll, sig2, g, dl, s, q


def _scores(I, g, dl, s, q, sig2, rho, mixture):
    """Gradient of the profile objective and reduced Fisher information for (rho, p)."""
    r = 1.0 - q / sig2[:, None]
    d_p = rho[:, None] * g * dl / s
    if mixture:
        d_r = (g - U) / s
        D = np.stack([d_r, d_p], axis=1)  # (B, 2, m)
    else:
        D = d_p[:, None, :]
    grad = np.einsum("bkm,bm->bk", D, r)
    Dc = D - D.mean(axis=-1, keepdims=True)
    F = np.einsum("bkm,blm->bkl", Dc, Dc)
    return grad, F, D


def fit_coloured_group(
    x: NDArray[np.float64],
    I: NDArray[np.float64],
    shape: Shape,
    mixture: bool,
    tol: float = 1e-7,
    max_iter: int = 200,
) -> WhittleFit:
    """Fit ``sigma^2 [(1-rho) U + rho g_p]`` (``mixture``) or ``sigma^2 g_p`` to one length group."""
    B, n = x.shape
    m = I.shape[-1]
    w = fourier_frequencies(n)
    flags, ok = base_flags(x, I)
    model = ("wn+" if mixture else "") + ("fgn" if shape.param == "H" else "powerlaw")
    nanv = np.full(B, np.nan)
    rho = np.where(ok, 1.0, np.nan)
    p = nanv.copy()
    iters = np.zeros(B, np.int64)
    idx_ok = np.flatnonzero(ok)
    if idx_ok.size:
        Iu = I[idx_ok]
        r0, p0 = _grid_start(Iu, w, n, shape, mixture)
        r1, p1, it, conv = _lm(Iu, w, n, shape, mixture, r0, p0, tol, max_iter)
        rho[idx_ok], p[idx_ok], iters[idx_ok] = r1, p1, it
        flags[idx_ok[~conv]] |= int(Flag.NOT_CONVERGED)
    est, se, nll = _finish(I, w, n, shape, mixture, rho, p, ok, flags)
    return WhittleFit(
        model,
        shape.param,
        np.full(B, n),
        np.full(B, m),
        est,
        se,
        nll,
        3 if mixture else 2,
        flags,
        iters,
        {"shape": shape.name, "bounds": [shape.lo, shape.hi]},
    )


def _grid_start(I, w, n, shape, mixture, max_elements: int = 20_000_000):
    P = shape.grid
    G, _ = shape.values(w, n, P[:, None])  # (n_p, m)
    rhos = np.linspace(0.0, 1.0, 21) if mixture else np.array([1.0])
    m = G.shape[-1]
    K = rhos.size * P.size
    L = np.empty((I.shape[0], K))
    # objective at every grid point for all series: one matrix product per block of grid points,
    # blocks small enough that the (points x frequencies) table stays bounded (pooled fits are long)
    per = max(1, max_elements // max(m, 1))
    for k0 in range(0, K, per):
        ks = np.arange(k0, min(K, k0 + per))
        ir, ip = np.divmod(ks, P.size)
        s = (1.0 - rhos[ir])[:, None] * U + rhos[ir][:, None] * G[ip]
        L[:, ks] = m * np.log((I @ (1.0 / s).T) / m) + np.log(s).sum(axis=-1)[None, :]
    if mixture:
        # at rho = 0 the shape parameter is free; start from the best p at the next rho instead
        npar = P.size
        best = np.argmin(L, axis=1)
        ir, ip = np.divmod(best, npar)
        at0 = ir == 0
        if at0.any():
            ip[at0] = np.argmin(L[at0, npar : 2 * npar], axis=1)
            ir[at0] = 1
        return rhos[ir], P[ip]
    best = np.argmin(L, axis=1)
    return np.ones(I.shape[0]), P[best]


def _lm(I, w, n, shape, mixture, rho, p, tol, max_iter):
    B = I.shape[0]
    k = 2 if mixture else 1
    lo = np.array([0.0, shape.lo])[-k:]
    hi = np.array([1.0, shape.hi])[-k:]
    theta = np.stack([rho, p], axis=1)[:, -k:].copy()
    mu = np.full(B, 1e-3)
    done = np.zeros(B, bool)
    iters = np.zeros(B, np.int64)

    def unpack(th):
        return (th[:, 0], th[:, 1]) if mixture else (np.ones(th.shape[0]), th[:, 0])

    nll, sig2, g, dl, s, q = _evaluate(I, w, n, shape, *unpack(theta))
    grad, F, _ = _scores(I, g, dl, s, q, sig2, unpack(theta)[0], mixture)
    for _ in range(max_iter):
        a = np.flatnonzero(~done)
        if a.size == 0:
            break
        iters[a] += 1
        th = theta[a]
        gr = grad[a].copy()
        Fa = F[a].copy()
        active = ((th <= lo + 1e-12) & (gr > 0)) | ((th >= hi - 1e-12) & (gr < 0))
        gr[active] = 0.0
        for j in range(k):
            aj = active[:, j]
            Fa[aj, j, :] = 0.0
            Fa[aj, :, j] = 0.0
            Fa[aj, j, j] = 1.0
        diag = np.einsum("bkk->bk", Fa)
        A = Fa + (mu[a][:, None] * (diag + 1e-12 * diag.max(axis=1, keepdims=True) + 1e-300))[
            :, :, None
        ] * np.eye(k)
        step = -np.linalg.solve(A, gr[:, :, None])[:, :, 0]
        new = np.clip(th + step, lo, hi)
        nll_n, sig2_n, g_n, dl_n, s_n, q_n = _evaluate(I[a], w, n, shape, *unpack(new))
        acc = nll_n <= nll[a] + 1e-13 * np.abs(nll[a])
        moved = np.max(np.abs(new - th), axis=1)
        gain = nll[a] - nll_n
        conv = acc & ((moved < tol) | (gain < 1e-12 * np.maximum(np.abs(nll[a]), 1.0)))
        stuck = ~acc & (mu[a] > 1e10)
        ai = a[acc]
        if ai.size:
            theta[ai] = new[acc]
            nll[ai] = nll_n[acc]
            gr_n, F_n, _ = _scores(
                I[ai],
                g_n[acc],
                dl_n[acc],
                s_n[acc],
                q_n[acc],
                sig2_n[acc],
                unpack(new[acc])[0],
                mixture,
            )
            grad[ai] = gr_n
            F[ai] = F_n
        mu[a] = np.where(acc, np.maximum(mu[a] / 5.0, 1e-12), mu[a] * 10.0)
        done[a[conv | stuck]] = True
    r1, p1 = unpack(theta)
    return r1.copy(), p1.copy(), iters, done


def _finish(I, w, n, shape, mixture, rho, p, ok, flags):
    B = I.shape[0]
    m = I.shape[-1]
    names = ["sigma2", "rho", shape.param, "sigma2_wn", "sigma2_fn", "R"]
    if shape.param == "H":
        names.append("R_model")
    est = {k: np.full(B, np.nan) for k in names}
    se = {k: np.full(B, np.nan) for k in names}
    nll = np.full(B, np.nan)
    a = np.flatnonzero(ok)
    if a.size == 0:
        return est, se, nll
    r, pp = rho[a], p[a]
    nl, sig2, g, dl, s, _q = _evaluate(I[a], w, n, shape, r, pp)
    nll[a] = nl
    d_p = r[:, None] * g * dl / s
    cols = [np.ones_like(s)]
    if mixture:
        cols.append((g - U) / s)
    cols.append(d_p)
    D = np.stack(cols, axis=1)  # (b, k, m) for phi = (log sigma2, [rho], p)
    F = np.einsum("bkm,blm->bkl", D, D)
    ev = np.linalg.eigvalsh(F)
    singular = ev[:, 0] <= 1e-12 * ev[:, -1]
    cov = np.linalg.pinv(F, hermitian=True)
    Gs = g.sum(axis=-1)
    Gd = (g * dl).sum(axis=-1)
    Ss = s.sum(axis=-1)
    R = r * Gs / Ss
    zero = np.zeros_like(sig2)
    if mixture:
        grads = {
            "sigma2": np.stack([sig2, zero, zero], 1),
            "rho": np.stack([zero, 1 + zero, zero], 1),
            shape.param: np.stack([zero, zero, 1 + zero], 1),
            "sigma2_wn": np.stack([sig2 * (1 - r), -sig2, zero], 1),
            "sigma2_fn": np.stack([sig2 * r, sig2, zero], 1),
            "R": np.stack([zero, Gs * m * U / Ss**2, r * (1 - r) * m * U * Gd / Ss**2], 1),
        }
    else:
        grads = {
            "sigma2": np.stack([sig2, zero], 1),
            "rho": np.stack([zero, zero], 1),
            shape.param: np.stack([zero, 1 + zero], 1),
            "sigma2_wn": np.stack([zero, zero], 1),
            "sigma2_fn": np.stack([sig2, zero], 1),
            "R": np.stack([zero, zero], 1),
        }
    if shape.param == "H":
        grads["R_model"] = grads["rho"]
    vals = {
        "sigma2": sig2,
        "rho": r,
        shape.param: pp,
        "sigma2_wn": sig2 * (1 - r),
        "sigma2_fn": sig2 * r,
        "R": R,
        "R_model": r,
    }
    for k in names:
        est[k][a] = vals[k]
        gk = grads[k]
        var = np.einsum("bk,bkl,bl->b", gk, cov, gk)
        se[k][a] = np.sqrt(np.maximum(var, 0.0))
    # where the information is singular the shape parameter is not identified
    sing = a[singular]
    se[shape.param][sing] = np.nan
    flags[sing] |= int(Flag.SINGULAR)
    f = flags[a]
    f |= np.where(pp <= shape.lo + _EDGE, int(Flag.AT_LOWER), 0)
    f |= np.where(pp >= shape.hi - _EDGE, int(Flag.AT_UPPER), 0)
    if mixture:
        f |= np.where(r <= _EDGE, int(Flag.R_AT_ZERO), 0)
        f |= np.where(r >= 1 - _EDGE, int(Flag.R_AT_ONE), 0)
    flags[a] = f
    return est, se, nll


def profile_objective(
    I: NDArray[np.float64], n: int, shape: Shape, rho: ArrayLike, p: ArrayLike
) -> NDArray[np.float64]:
    """The profile Whittle objective ``l(rho, p)`` for every series at the given parameters."""
    w = fourier_frequencies(n)
    rho = np.broadcast_to(np.asarray(rho, float), (I.shape[0],))
    p = np.broadcast_to(np.asarray(p, float), (I.shape[0],))
    return _evaluate(I, w, n, shape, rho, p)[0]
