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
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import TlsnoiseError
from ..adequacy import low_band_p, milhoj_p
from ..spectra import fgn_basis, fgn_expected_periodogram, fgn_sd_and_dH, fourier_frequencies, periodogram
from ._base import Flag, WhittleFit

U = 1.0 / (2.0 * np.pi)  # white-noise shape: unit variance per rad/sample
MIN_LENGTH = 128  # recommended minimum series length (docs/method.md, step 5)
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
        [NDArray[np.float64], int, NDArray[np.float64], dict],
        tuple[NDArray[np.float64], NDArray[np.float64]],
    ]

    def values(
        self, w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``g_p(w)`` and ``d g_p / dp`` for parameters ``p`` of shape ``(k, 1)``.

        ``cache``: a dict that belongs to ``w``, where the parameter-free parts are kept between calls.
        """
        return self.fn(w, n, p, {} if cache is None else cache)


def _fgn_fast(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    if "fgn" not in cache:
        cache["fgn"] = fgn_basis(w)
    return fgn_sd_and_dH(w, p, cache["fgn"])


def _fgn_debiased(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    return fgn_expected_periodogram(n, p, deriv=True)


def _powerlaw(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    if "powerlaw" not in cache:
        cache["powerlaw"] = {"lg": np.log(np.abs(2.0 * np.sin(w / 2.0)))}
    lg = cache["powerlaw"]["lg"]
    g = U * np.exp(-2.0 * p * lg)
    return g, (-2.0 * lg) * g


def _start_grid(lo: float, hi: float, white: float) -> NDArray[np.float64]:
    """25 start values in ``[lo, hi]`` without the parameter at which the shape is white noise:
    there the mixture weight is not identified (every ``rho`` fits alike), a poor place to start."""
    grid = np.linspace(lo, hi, 25)
    return grid[np.abs(grid - white) > 1e-9 * max(1.0, abs(hi - lo))]


def fgn_shape(bounds: tuple[float, float] = (0.01, 0.99), debiased: bool = False) -> Shape:
    lo, hi = _check_bounds(bounds, 0.0, 1.0, "H")
    grid = _start_grid(lo, hi, 0.5)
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
    grid = _start_grid(lo, hi, 0.0)
    return Shape("powerlaw", "d", lo, hi, grid, _powerlaw)


def _check_bounds(b: tuple[float, float], lo: float, hi: float, name: str) -> tuple[float, float]:
    a, c = float(b[0]), float(b[1])
    if not (lo < a < c < hi):
        raise TlsnoiseError(f"bounds must satisfy {lo} < low < high < {hi}, got {b}", field=name)
    return a, c


# --------------------------------------------------------------------------- series handling
MIN_SERIES_LENGTH = 8  # samples: below this no estimator has frequencies enough to fit


def series_input(x: ArrayLike | Sequence[ArrayLike]) -> NDArray[np.float64] | list[NDArray[np.float64]]:
    """The series in ``x``: an ``(n_series, n)`` array, or a list of 1-D arrays of any lengths.

    ``x`` is one series (a 1-D array, or a list of numbers), a batch ``(n_series, n)``, or a list of
    series.  No series, a series shorter than :data:`MIN_SERIES_LENGTH`, a non-numeric or a
    non-finite value is a :class:`TlsnoiseError` (so every estimator treats input alike).
    """
    if isinstance(x, (list, tuple)) and len(x) and all(np.ndim(v) == 0 for v in x):
        x = np.asarray(x)  # a plain list of numbers is one series
    try:
        if isinstance(x, np.ndarray) or not isinstance(x, (list, tuple)):
            a = np.asarray(x, dtype=float)
            if a.ndim == 1:
                a = a[None, :]
            if a.ndim != 2:
                raise TlsnoiseError(f"expected a series or an (n_series, n) array, got shape {a.shape}")
            series: NDArray[np.float64] | list[NDArray[np.float64]] = a
            lengths = [a.shape[1]] * a.shape[0]
        else:
            series = [np.asarray(v, dtype=float).ravel() for v in x]
            lengths = [v.size for v in series]
    except (TypeError, ValueError) as exc:
        if isinstance(exc, TlsnoiseError):
            raise
        raise TlsnoiseError(f"expected numeric series ({exc})", field="series") from None
    if not lengths:
        raise TlsnoiseError("no series given; expected at least one series", field="series")
    if min(lengths) < MIN_SERIES_LENGTH:
        i = int(np.argmin(lengths))
        raise TlsnoiseError(
            f"series {i} has {lengths[i]} samples; expected at least {MIN_SERIES_LENGTH}", field="series"
        )
    return series


def as_groups(
    x: ArrayLike | Sequence[ArrayLike],
) -> tuple[int, list[tuple[NDArray[np.int64], NDArray[np.float64]]]]:
    """Split input into groups of equal length: ``(n_series, [(indices, (k, n) array), ...])``.

    ``x`` as :func:`series_input` takes it.
    """
    x = series_input(x)
    if isinstance(x, np.ndarray):
        a = x
        _check_finite(a)
        return a.shape[0], [(np.arange(a.shape[0]), a)]
    series = x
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


# --------------------------------------------------------------------------- batches of spectra
def bucket_width(m: int) -> int:
    """Padded number of Fourier frequencies for a series with ``m`` of them.

    ``m`` rounded up to a multiple of ``2^(floor(log2 m) - 3)`` (at least 8; ``m <= 16`` unchanged):
    series of different lengths share a batch with at most 1/8 of padding, and the width depends only
    on the series' own length, so its numbers never depend on the rest of the batch.
    """
    m = int(m)
    if m <= 16:
        return m
    step = 1 << max(3, m.bit_length() - 4)
    return -(-m // step) * step


@dataclass(frozen=True)
class Spectra:
    """Periodograms of a batch of series, each at its own Fourier frequencies.

    ``I`` is ``(B, M)``; a series with ``m < M`` frequencies is zero-padded (``mask`` 0 there, padded
    ``w`` = pi/2, any valid frequency).  ``w`` and ``mask`` are ``(M,)`` when all series have the same
    length (elementwise the same numbers as per series), and ``mask`` is ``None`` when none is
    padded.  Sums over frequencies are always taken over the full width ``M``, so the representation
    does not change a single bit of the results.  ``w_ref`` holds
    the frequencies of the start-grid table (the series' own for equal lengths, ``2 pi k / (2M + 1)``
    for a padded bucket).
    """

    n: NDArray[np.int64]
    m: NDArray[np.float64]
    I: NDArray[np.float64]
    w: NDArray[np.float64]
    mask: NDArray[np.float64] | None
    scale: NDArray[np.float64]
    w_ref: NDArray[np.float64]
    n_shared: int = 0  # the common length (0 if lengths differ): the debiased shape needs it
    cache: dict = field(default_factory=dict, compare=False, repr=False)  # parameter-free parts at w

    def take(self, idx: NDArray[np.int64]) -> Spectra:
        if self.w.ndim == 1:
            cache = self.cache  # shared frequencies: the cache holds for any subset
        else:
            cache = {
                k: d if k.startswith("shared:") else {a: v[..., idx, :] for a, v in d.items()}
                for k, d in self.cache.items()
            }
        return Spectra(
            self.n[idx],
            self.m[idx],
            self.I[idx],
            self.w if self.w.ndim == 1 else self.w[idx],
            self.mask if self.mask is None or self.mask.ndim == 1 else self.mask[idx],
            self.scale[idx],
            self.w_ref,
            self.n_shared,
            cache,
        )

    def masked(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        """``a`` with padded frequencies set to zero (last axis)."""
        if self.mask is None:
            return a
        return a * (self.mask if a.ndim == 2 or self.mask.ndim == 1 else self.mask[:, None, :])

    def fsum(self, a: NDArray[np.float64]) -> NDArray[np.float64]:
        """Sum over the valid frequencies (last axis)."""
        return self.masked(a).sum(axis=-1)


def shared_spectra(x: NDArray[np.float64], I: NDArray[np.float64]) -> Spectra:
    """:class:`Spectra` of an ``(B, n)`` batch of equal-length series and their periodograms."""
    B, n = x.shape
    w = fourier_frequencies(n)
    scale = np.max(np.abs(x), axis=-1) if n else np.zeros(B)
    return Spectra(np.full(B, n), np.full(B, float(w.size)), I, w, None, scale, w, n)


def pack_spectra(parts: list[tuple[NDArray[np.float64], NDArray[np.float64]]], width: int) -> Spectra:
    """One padded :class:`Spectra` of ``width`` frequencies from ``[(series (k, n), I (k, m)), ...]``."""
    B = sum(x.shape[0] for x, _ in parts)
    ns = np.concatenate([np.full(x.shape[0], x.shape[1]) for x, _ in parts]).astype(np.int64)
    w_ref = fourier_frequencies(2 * width + 1)
    if np.all(ns == ns[0]):
        # one length: frequencies (and mask) shared by the batch, the same numbers as per series
        x = np.concatenate([x for x, _ in parts])
        I = np.concatenate([i for _, i in parts])
        sp = shared_spectra(x, I)
        mk = I.shape[1]
        if mk == width:
            return Spectra(sp.n, sp.m, sp.I, sp.w, None, sp.scale, w_ref, 0)
        Ip = np.zeros((B, width))
        Ip[:, :mk] = I
        w = np.full(width, np.pi / 2)
        w[:mk] = sp.w
        mask = np.zeros(width)
        mask[:mk] = 1.0
        return Spectra(sp.n, sp.m, Ip, w, mask, sp.scale, w_ref, 0)
    I = np.zeros((B, width))
    w = np.full((B, width), np.pi / 2)
    mask = np.zeros((B, width))
    m = np.empty(B)
    scale = np.empty(B)
    r = 0
    for x, Ix in parts:
        k, mk = Ix.shape
        I[r : r + k, :mk] = Ix
        w[r : r + k, :mk] = fourier_frequencies(x.shape[1])
        mask[r : r + k, :mk] = 1.0
        m[r : r + k] = mk
        scale[r : r + k] = np.max(np.abs(x), axis=-1) if x.shape[1] else 0.0
        r += k
    return Spectra(ns, m, I, w, mask, scale, w_ref, 0)


def spectra_groups(
    x: ArrayLike | Sequence[ArrayLike], exact: bool = False, max_elements: int = 1 << 18
) -> tuple[int, list[tuple[NDArray[np.int64], Spectra]]]:
    """Periodograms of all series, batched: ``(n_series, [(indices, Spectra), ...])``.

    ``exact``: one batch per length (needed by shapes that depend on ``n``); otherwise one padded batch
    per :func:`bucket_width`, so that series of many lengths (residual runs of a real scan) are fitted
    in a few large batches.
    """
    total, groups = as_groups(x)
    out: list[tuple[NDArray[np.int64], Spectra]] = []
    by_width: dict[int, list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]] = {}
    for idx, arr in groups:
        _, I = periodogram(arr)
        if exact:
            out.append((idx, shared_spectra(arr, I)))
        else:
            by_width.setdefault(bucket_width(I.shape[1]), []).append((idx, arr, I))
    for width, parts in sorted(by_width.items()):
        idx = np.concatenate([p[0] for p in parts])
        S = pack_spectra([(a, i) for _, a, i in parts], width)
        # batches of at most ~max_elements periodogram ordinates (2 MB per array): memory stays
        # bounded, and each NumPy call is long enough that threads seldom wait for the GIL (two
        # threads against one for 2^15 and 2^18: python benchmarks/threads.py); every series is
        # fitted on its own, so the split changes no number
        rows = max(1, max_elements // max(width, 1))
        for a in range(0, idx.size, rows):
            sl = np.arange(a, min(idx.size, a + rows))
            out.append((idx[sl], S if sl.size == idx.size else S.take(sl)))
    return total, out


def spectra_flags(S: Spectra) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """SHORT and CONSTANT flags of a batch; returns ``(flags, usable)``."""
    flags = np.where(S.n < MIN_LENGTH, int(Flag.SHORT), 0).astype(np.int64)
    tot = S.I.sum(axis=-1)
    const = (S.m < 2) | ~(tot > (1e-28 * np.maximum(S.scale, 1e-300) ** 2) * S.n)
    flags[const] |= int(Flag.CONSTANT)
    return flags, ~const


def fit_white_spectra(S: Spectra) -> WhittleFit:
    """White noise on a batch of spectra: ``sigma^2 = 2 pi mean(I)``."""
    B = S.I.shape[0]
    flags, ok = spectra_flags(S)
    m = S.m
    with np.errstate(divide="ignore", invalid="ignore"):
        sig2 = np.where(ok, 2.0 * np.pi * S.I.sum(axis=-1) / m, np.nan)
        nll = m * np.log(sig2 * U) + m
    ones = np.ones(B)
    se_fac = 1.0 / np.sqrt(np.maximum(m, 1))
    est = {"sigma2": sig2, "rho": 0 * ones, "sigma2_wn": sig2, "sigma2_fn": 0 * ones, "R": 0 * ones}
    se = {"sigma2": sig2 * se_fac, "sigma2_wn": sig2 * se_fac, "R": 0 * ones}
    return WhittleFit(
        "wn", None, S.n.copy(), m.astype(np.int64), est, se, nll, 1, flags, np.zeros(B, np.int64)
    )


# --------------------------------------------------------------------------- coloured models
def _values(S: Spectra, shape: Shape, p: NDArray[np.float64]):
    return shape.values(S.w, S.n_shared, p[:, None], S.cache)


def _evaluate(S: Spectra, shape: Shape, rho, p):
    g, dg = _values(S, shape, p)
    s = (1.0 - rho)[:, None] * U + rho[:, None] * g
    q = S.I / s
    sig2 = q.sum(axis=-1) / S.m
    nll = S.m * np.log(sig2) + S.fsum(np.log(s)) + S.m
    return nll, sig2, g, dg, s, q


def _centred(S: Spectra, a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a`` minus its mean over the valid frequencies, zero on the padding (in place)."""
    if S.mask is None:
        a -= (a.sum(axis=-1) / S.m)[:, None]
        return a
    a *= S.mask  # the same products as S.masked, in place
    a -= (a.sum(axis=-1) / S.m)[:, None]
    a *= S.mask
    return a


def _dot(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.einsum("bm,bm->b", a, b)


def _scores(S: Spectra, g, dg, s, q, sig2, rho, mixture):
    """Gradient of the profile objective and reduced Fisher information for (rho, p).

    With ``D = d log s / d(rho, p)`` (``d_rho = (g - U)/s``, ``d_p = rho g'/s``) and its version
    ``Dc`` centred over the frequencies, the gradient is ``sum D (1 - q/sigma^2) = -sum Dc q / sigma^2``
    (the weights ``1 - q/sigma^2`` sum to zero) and ``F = sum Dc Dc^T``.
    """
    e = _centred(S, dg / s)  # d_p / rho, centred
    isig = 1.0 / sig2
    if not mixture:
        return (-rho * _dot(e, q) * isig)[:, None], (rho * rho * _dot(e, e))[:, None, None]
    d = _centred(S, (g - U) / s)
    B = g.shape[0]
    grad = np.empty((B, 2))
    grad[:, 0] = -_dot(d, q) * isig
    grad[:, 1] = -rho * _dot(e, q) * isig
    F = np.empty((B, 2, 2))
    F[:, 0, 0] = _dot(d, d)
    F[:, 0, 1] = F[:, 1, 0] = rho * _dot(d, e)
    F[:, 1, 1] = rho * rho * _dot(e, e)
    return grad, F


def fit_coloured(
    S: Spectra, shape: Shape, mixture: bool, tol: float = 1e-7, max_iter: int = 200
) -> WhittleFit:
    """Fit ``sigma^2 [(1-rho) U + rho g_p]`` (``mixture``) or ``sigma^2 g_p`` to a batch of spectra."""
    B = S.I.shape[0]
    flags, ok = spectra_flags(S)
    model = ("wn+" if mixture else "") + ("fgn" if shape.param == "H" else "powerlaw")
    nanv = np.full(B, np.nan)
    rho = np.where(ok, 1.0, np.nan)
    p = nanv.copy()
    iters = np.zeros(B, np.int64)
    idx_ok = np.flatnonzero(ok)
    if idx_ok.size:
        Su = S.take(idx_ok)
        r0, p0 = _grid_start(Su, shape, mixture)
        r1, p1, it, conv = _lm(Su, shape, mixture, r0, p0, tol, max_iter)
        rho[idx_ok], p[idx_ok], iters[idx_ok] = r1, p1, it
        flags[idx_ok[~conv]] |= int(Flag.NOT_CONVERGED)
    est, se, nll = _finish(S, shape, mixture, rho, p, ok, flags)
    return WhittleFit(
        model,
        shape.param,
        S.n.copy(),
        S.m.astype(np.int64),
        est,
        se,
        nll,
        3 if mixture else 2,
        flags,
        iters,
        {"shape": shape.name, "bounds": [shape.lo, shape.hi]},
    )


def _grid_start(S: Spectra, shape: Shape, mixture: bool, max_elements: int = 20_000_000):
    """Best point of the start grid for every series.

    The table of shapes is evaluated once per batch at ``S.w_ref``: exactly the series' frequencies
    for equal lengths, the frequencies of length ``2M + 1`` for a padded bucket (at most 1/8 apart
    from each series' own; the start only has to fall into the right basin, the refinement uses the
    exact frequencies).  ``sum_k log s_k`` over each series' ``m`` frequencies comes from a
    cumulative sum of the table.
    """
    P = shape.grid
    rhos = np.linspace(0.0, 1.0, 21) if mixture else np.array([1.0])
    M = S.w_ref.size
    K = rhos.size * P.size
    B = S.I.shape[0]
    L = np.empty((B, K))
    mi = S.m.astype(np.int64) - 1
    # the table is at the series' own frequencies (equal lengths, pooled): plain sums; a padded bucket
    # takes each series' partial sum of the table
    exact = S.w_ref is S.w and S.mask is None
    # objective at every grid point for all series: one matrix product per block of grid points,
    # blocks small enough that the (points x frequencies) table stays bounded (pooled fits are long)
    per = max(1, max_elements // max(M, 1))
    for ks, inv_sT, logs in _grid_table(S, shape, mixture, rhos, per, exact):
        logsum = logs[None, :] if exact else logs[:, mi].T
        L[:, ks] = S.m[:, None] * np.log((S.I @ inv_sT) / S.m[:, None]) + logsum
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
    return np.ones(B), P[best]


def _grid_table(S: Spectra, shape: Shape, mixture: bool, rhos, per: int, exact: bool):
    """Blocks ``(grid indices, (1/s)^T, sum or cumulative sum of log s)`` of the start-grid table.

    The table depends only on the shape and ``S.w_ref``; batches that share their frequencies share
    it through ``S.cache`` (when it is small), so it is built once per length, not once per batch.
    """
    key = f"shared:grid:{shape.name}:{shape.lo}:{shape.hi}:{int(mixture)}:{int(exact)}"
    if key in S.cache:
        return S.cache[key]
    P = shape.grid
    G, _ = shape.values(S.w_ref, S.n_shared, P[:, None])  # (n_p, M)
    K = rhos.size * P.size
    blocks = []
    for k0 in range(0, K, per):
        ks = np.arange(k0, min(K, k0 + per))
        ir, ip = np.divmod(ks, P.size)
        s = (1.0 - rhos[ir])[:, None] * U + rhos[ir][:, None] * G[ip]
        logs = np.log(s).sum(axis=-1) if exact else np.cumsum(np.log(s), axis=-1)
        blocks.append((ks, np.ascontiguousarray((1.0 / s).T), logs))
    if K * G.shape[-1] <= 1 << 21:
        S.cache[key] = blocks
    return blocks


def _lm(S: Spectra, shape: Shape, mixture: bool, rho, p, tol, max_iter):
    B = S.I.shape[0]
    k = 2 if mixture else 1
    lo = np.array([0.0, shape.lo])[-k:]
    hi = np.array([1.0, shape.hi])[-k:]
    theta = np.stack([rho, p], axis=1)[:, -k:].copy()
    mu = np.full(B, 1e-3)
    done = np.zeros(B, bool)
    iters = np.zeros(B, np.int64)

    def unpack(th):
        return (th[:, 0], th[:, 1]) if mixture else (np.ones(th.shape[0]), th[:, 0])

    nll, sig2, g, dg, s, q = _evaluate(S, shape, *unpack(theta))
    grad, F = _scores(S, g, dg, s, q, sig2, unpack(theta)[0], mixture)
    # the working set: series still iterating plus a few finished ones, compacted (one copy of their
    # spectra) once a twentieth of it (and at least 8) has finished; finished series are evaluated and
    # ignored until then
    W, SW = np.arange(B), S
    for _ in range(max_iter):
        live = ~done[W]
        if not live.any():
            break
        a = W
        iters[a[live]] += 1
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
        moved = np.max(np.abs(new - th), axis=1)
        # a step below the tolerance ends the series where it is, without evaluating the step
        tiny = live & (moved < tol)
        done[a[tiny]] = True
        live &= ~tiny
        n_live = np.count_nonzero(live)
        if n_live == 0:
            break
        if W.size - n_live >= max(8, W.size // 20):
            keep = np.flatnonzero(live)
            W, SW, live = W[keep], SW.take(keep), live[keep]
            a, th, new, moved = W, th[keep], new[keep], moved[keep]
        nll_n, sig2_n, g_n, dg_n, s_n, q_n = _evaluate(SW, shape, *unpack(new))
        acc = live & (nll_n <= nll[a] + 1e-13 * np.abs(nll[a]))
        gain = nll[a] - nll_n
        conv = acc & ((moved < tol) | (gain < 1e-12 * np.maximum(np.abs(nll[a]), 1.0)))
        stuck = live & ~acc & (mu[a] > 1e10)
        if acc.any():
            gr_n, F_n = _scores(SW, g_n, dg_n, s_n, q_n, sig2_n, unpack(new)[0], mixture)
            ai = a[acc]
            theta[ai] = new[acc]
            nll[ai] = nll_n[acc]
            grad[ai] = gr_n[acc]
            F[ai] = F_n[acc]
        mu[a] = np.where(acc, np.maximum(mu[a] / 5.0, 1e-12), np.where(live, mu[a] * 10.0, mu[a]))
        done[a[conv | stuck]] = True
    r1, p1 = unpack(theta)
    return r1.copy(), p1.copy(), iters, done


# goodness-of-fit entries of a coloured fit's estimates (no standard errors): Milhoj's statistic and
# its p-value, the low band's share of sum I/S and its p-value
GOF = ("gof_T", "gof_p", "gof_low_share", "gof_low_p")


def _finish(S: Spectra, shape: Shape, mixture: bool, rho, p, ok, flags):
    B = S.I.shape[0]
    names = ["sigma2", "rho", shape.param, "sigma2_wn", "sigma2_fn", "R"]
    if shape.param == "H":
        names.append("R_model")
    est = {k: np.full(B, np.nan) for k in [*names, *GOF]}
    se = {k: np.full(B, np.nan) for k in [*names, *GOF]}  # none for the tests' entries
    nll = np.full(B, np.nan)
    a = np.flatnonzero(ok)
    if a.size == 0:
        return est, se, nll
    Sa = S.take(a)
    m = Sa.m
    r, pp = rho[a], p[a]
    nl, sig2, g, dg, s, q = _evaluate(Sa, shape, r, pp)
    nll[a] = nl
    # goodness of fit on the standardised periodogram I / S (tlsnoise.noise.adequacy)
    z = q / sig2[:, None]
    est["gof_T"][a], est["gof_p"][a] = milhoj_p(z, Sa.mask)
    est["gof_low_share"][a], est["gof_low_p"][a] = low_band_p(z, Sa.m)
    d_p = r[:, None] * dg / s
    cols = [np.ones_like(s)]
    if mixture:
        cols.append((g - U) / s)
    cols.append(d_p)
    D = Sa.masked(np.stack(cols, axis=1))  # (b, k, M) for phi = (log sigma2, [rho], p)
    F = np.einsum("bkm,blm->bkl", D, D)
    ev = np.linalg.eigvalsh(F)
    singular = ev[:, 0] <= 1e-12 * ev[:, -1]
    cov = np.linalg.pinv(F, hermitian=True)
    Gs = Sa.fsum(g)
    Gd = Sa.fsum(dg)
    Ss = Sa.fsum(s)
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
    I = np.atleast_2d(np.asarray(I, float))
    B = I.shape[0]
    w = fourier_frequencies(n)
    S = Spectra(np.full(B, n), np.full(B, float(w.size)), I, w, None, np.ones(B), w, n)
    rho = np.broadcast_to(np.asarray(rho, float), (B,))
    p = np.broadcast_to(np.asarray(p, float), (B,))
    return _evaluate(S, shape, rho, p)[0]
