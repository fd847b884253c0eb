"""Batching of series for the profile-Whittle engine: input checks, groups of series of similar
length, their periodograms packed into one zero-padded array (:class:`Spectra`) whose width depends
only on each series' own number of frequencies (:func:`bucket_width`), so that every series' numbers
are the same whatever else is in the batch; merging the fits of the groups back into input order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import TlsnoiseError
from ..missing import MaskGroup, mask_group, masked_periodogram
from ..spectra import fourier_frequencies
from .results import Flag, WhittleFit
from .shapes import MIN_LENGTH

# --------------------------------------------------------------------------- series handling
MIN_SERIES_LENGTH = 8  # samples: below this no estimator has frequencies enough to fit


def series_input(x: ArrayLike | Sequence[ArrayLike]) -> NDArray[np.float64] | list[NDArray[np.float64]]:
    """The series in ``x``: an ``(n_series, n)`` array, or a list of 1-D arrays of any lengths.

    ``x`` is one series (a 1-D array, or a list of numbers), a batch ``(n_series, n)``, or a list of
    series.  ``NaN`` is a missing sample (a gap in time inside the series,
    :mod:`tlsnoise.noise.missing`).  No series, a series shorter than :data:`MIN_SERIES_LENGTH`, a
    non-numeric or an infinite value is a :class:`TlsnoiseError` (so every estimator treats input
    alike); so is a series with fewer than :data:`MIN_SERIES_LENGTH` observed samples (checked where
    the series are grouped, :func:`as_groups`).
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
        _check_values(a)
        return a.shape[0], [(np.arange(a.shape[0]), a)]
    series = x
    lengths = np.array([s.size for s in series])
    groups = []
    for n in np.unique(lengths):
        idx = np.flatnonzero(lengths == n)
        arr = np.stack([series[i] for i in idx]) if n > 0 else np.zeros((idx.size, 0))
        _check_values(arr, idx)
        groups.append((idx, arr))
    return len(series), groups


def _check_values(a: NDArray[np.float64], idx: NDArray[np.int64] | None = None) -> None:
    """Infinite values are errors; NaN marks a missing sample, and every series needs at least
    :data:`MIN_SERIES_LENGTH` observed ones.  ``idx``: the input index of each row (for messages)."""
    if np.isinf(a).any():
        bad = np.argwhere(np.isinf(a))[0]
        i = int(bad[0] if idx is None else idx[bad[0]])
        raise TlsnoiseError(
            f"series {i} has an infinite value at sample {bad[1]}; expected finite residuals (NaN "
            "marks a missing sample)",
            field="series",
        )
    n_obs = a.shape[-1] - np.isnan(a).sum(axis=-1)
    if a.size and n_obs.min() < MIN_SERIES_LENGTH:
        j = int(np.argmin(n_obs))
        i = int(j if idx is None else idx[j])
        raise TlsnoiseError(
            f"series {i} has {int(n_obs[j])} observed samples (the others NaN, missing); expected at "
            f"least {MIN_SERIES_LENGTH}",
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
    ``w`` = pi/2, any valid frequency).  Series with missing samples (:mod:`tlsnoise.noise.missing`)
    have the periodogram of their masked series; ``miss`` holds every series' missing share (``None``
    when no series of the batch has a gap) and ``gaps`` the masks of those series, ``(rows, group)``
    per length (:class:`tlsnoise.noise.missing.MaskGroup`), for their expected periodograms.
    ``w`` and ``mask`` are ``(M,)`` when all series have the same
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
    miss: NDArray[np.float64] | None = None  # (B,) missing share of each series, None: no gaps
    gaps: tuple[tuple[NDArray[np.int64], MaskGroup], ...] | None = None  # (rows, masks) per length
    cache: dict = field(default_factory=dict, compare=False, repr=False)  # parameter-free parts at w

    def take(self, idx: NDArray[np.int64]) -> Spectra:
        """The sub-batch of the series at ``idx`` (shared caches kept)."""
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
            None if self.miss is None else self.miss[idx],
            None if self.gaps is None else _take_gaps(self.gaps, idx),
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


def _scale(x: NDArray[np.float64]) -> NDArray[np.float64]:
    """Largest absolute observed value of each series."""
    if not x.shape[-1]:
        return np.zeros(x.shape[0])
    if np.isnan(x).any():
        return np.max(np.abs(np.where(np.isnan(x), 0.0, x)), axis=-1)
    return np.max(np.abs(x), axis=-1)


GAP_WEIGHTS_BUDGET = 1 << 22  # periodogram weights (32 MB) at most per call of spectra_groups


@dataclass
class GapBudget:
    """What is left of the periodogram weights the gapped series of one set may keep: they cost
    ``m n`` numbers a series but make each evaluation one product; the series beyond the budget
    are evaluated by FFT (the same expectation; the two differ in the last bits)."""

    left: int = GAP_WEIGHTS_BUDGET

    def take(self, k: int, n: int) -> bool:
        """Whether ``k`` series of length ``n`` keep their weights (and the budget is charged)."""
        need = k * ((n - 1) // 2) * n
        if need > self.left:
            return False
        self.left -= need
        return True


def _gaps(x: NDArray[np.float64], offset: int = 0, budget: GapBudget | None = None):
    """``(miss, ((rows, MaskGroup),) or ())`` of ``(k, n)`` series (rows from ``offset``); ``miss`` is
    ``None`` without missing samples; the masks keep their periodogram weights while ``budget``
    allows (:func:`tlsnoise.noise.missing.mask_group`)."""
    nan = np.isnan(x)
    if not nan.any():
        return None, ()
    miss = nan.sum(axis=-1) / x.shape[-1]
    rows = np.flatnonzero(miss > 0)
    keep = budget is not None and budget.take(rows.size, x.shape[-1])
    return miss, ((rows + offset, mask_group(~nan[rows], weights=keep)),)


def _take_gaps(gaps, idx: NDArray[np.int64]):
    """The mask groups of the sub-batch ``idx`` (rows renumbered; groups left empty dropped)."""
    out = []
    for rows, grp in gaps:
        sel = np.flatnonzero(np.isin(idx, rows))
        if sel.size:
            out.append((sel, grp.take(np.searchsorted(rows, idx[sel]))))
    return tuple(out) or None


def shared_spectra(
    x: NDArray[np.float64], I: NDArray[np.float64], budget: GapBudget | None = None
) -> Spectra:
    """:class:`Spectra` of an ``(B, n)`` batch of equal-length series and their periodograms;
    ``budget``: for the weights of series with missing samples (:class:`GapBudget`)."""
    B, n = x.shape
    w = fourier_frequencies(n)
    miss, gaps = _gaps(x, 0, budget)
    return Spectra(np.full(B, n), np.full(B, float(w.size)), I, w, None, _scale(x), w, n, miss, gaps or None)


def pack_spectra(
    parts: list[tuple[NDArray[np.float64], NDArray[np.float64]]], width: int, budget: GapBudget | None = None
) -> Spectra:
    """One padded :class:`Spectra` of ``width`` frequencies from ``[(series (k, n), I (k, m)), ...]``."""
    B = sum(x.shape[0] for x, _ in parts)
    ns = np.concatenate([np.full(x.shape[0], x.shape[1]) for x, _ in parts]).astype(np.int64)
    w_ref = fourier_frequencies(2 * width + 1)
    if np.all(ns == ns[0]):
        # one length: frequencies (and mask) shared by the batch, the same numbers as per series
        x = np.concatenate([x for x, _ in parts])
        I = np.concatenate([i for _, i in parts])
        sp = shared_spectra(x, I, budget)
        mk = I.shape[1]
        if mk == width:
            return Spectra(sp.n, sp.m, sp.I, sp.w, None, sp.scale, w_ref, 0, sp.miss, sp.gaps)
        Ip = np.zeros((B, width))
        Ip[:, :mk] = I
        w = np.full(width, np.pi / 2)
        w[:mk] = sp.w
        mask = np.zeros(width)
        mask[:mk] = 1.0
        return Spectra(sp.n, sp.m, Ip, w, mask, sp.scale, w_ref, 0, sp.miss, sp.gaps)
    I = np.zeros((B, width))
    w = np.full((B, width), np.pi / 2)
    mask = np.zeros((B, width))
    m = np.empty(B)
    scale = np.empty(B)
    miss = np.zeros(B)
    gaps: list = []
    r = 0
    for x, Ix in parts:
        k, mk = Ix.shape
        I[r : r + k, :mk] = Ix
        w[r : r + k, :mk] = fourier_frequencies(x.shape[1])
        mask[r : r + k, :mk] = 1.0
        m[r : r + k] = mk
        scale[r : r + k] = _scale(x)
        q, gx = _gaps(x, r, budget)
        if q is not None:
            miss[r : r + k] = q
            gaps.extend(gx)
        r += k
    return Spectra(ns, m, I, w, mask, scale, w_ref, 0, miss if miss.any() else None, tuple(gaps) or None)


def spectra_groups(
    x: ArrayLike | Sequence[ArrayLike],
    exact: bool = False,
    max_elements: int = 1 << 18,
    gap_weights: bool = True,
) -> tuple[int, list[tuple[NDArray[np.int64], Spectra]]]:
    """Periodograms of all series, batched: ``(n_series, [(indices, Spectra), ...])``.

    ``exact``: one batch per length (needed by shapes that depend on ``n``); otherwise one padded batch
    per :func:`bucket_width`, so that series of many lengths (residual runs of a real scan) are fitted
    in a few large batches.  ``gap_weights``: series with missing samples keep the weights of their
    expected periodogram, in input order up to :data:`GAP_WEIGHTS_BUDGET` numbers (built once per
    series: worth it for the gapped lines of a scan, of many lengths; not for many simulated lines of
    one length, which the FFT path takes together).  The budget bounds the memory; it makes the last
    bits of a gapped series' numbers depend on which series share its call (the executors share
    their chunks, so they agree).
    """
    budget = GapBudget() if gap_weights else None
    total, groups = as_groups(x)
    out: list[tuple[NDArray[np.int64], Spectra]] = []
    by_width: dict[int, list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]]] = {}
    for idx, arr in groups:
        _, I, _ = masked_periodogram(arr)
        if exact:
            out.append((idx, shared_spectra(arr, I, budget)))
        else:
            by_width.setdefault(bucket_width(I.shape[1]), []).append((idx, arr, I))
    for width, parts in sorted(by_width.items()):
        idx = np.concatenate([p[0] for p in parts])
        S = pack_spectra([(a, i) for _, a, i in parts], width, budget)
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
