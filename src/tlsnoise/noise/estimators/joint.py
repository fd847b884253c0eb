"""Joint white + coloured noise estimators (beyond the paper; docs/method.md, step 7).

``S(w) = sigma^2 [(1 - rho)/(2 pi) + rho g(w)]`` with ``g`` the unit-variance fGn spectrum (Hurst H) or
a power law ``|2 sin(w/2)|^(-2d) / (2 pi)``.  Reported: H (or d), the white and coloured variances,
and the flicker share of the spectrum over the observed frequencies,
``R = sum_k S_FN(w_k) / sum_k S(w_k)`` (a share of the sample variance by Parseval, finite even at
d = 1/2), each with a standard error.  For fGn ``R_model = rho`` is the share of the model variance.

White noise is fGn with H = 1/2 and a power law with d = 0, so by default the coloured part is
restricted to long memory, ``H in [0.5, 0.99]`` and ``d in [0, 1.49]``: otherwise white noise could be
split arbitrarily between the two components.  An estimate at the lower bound is flagged (the
"flicker" part is then white as well).

H and R trade off along a ridge; the fit starts from the best point of a 21 x 25 grid (evaluated for
all series in one matrix product) and refines by damped Fisher scoring with box constraints.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ...errors import TlsnoiseError
from ..spectra import fourier_frequencies, periodogram
from ._common import run_spectra
from .batching import Spectra
from .inference import finish_fit
from .optimiser import fit_coloured, grid_start, levenberg_marquardt
from .results import WhittleFit
from .shapes import MIN_LENGTH, Shape, fgn_shape, powerlaw_shape
from .whittle_powerlaw import with_alpha

__all__ = ["fit_pooled", "fit_wn_fgn", "fit_wn_powerlaw"]


def fit_wn_fgn(
    x: ArrayLike | Sequence[ArrayLike],
    *,
    bounds: tuple[float, float] = (0.5, 0.99),
    debiased: bool = False,
    gap_weights: bool = True,
) -> WhittleFit:
    """Joint Whittle fit of white noise + fGn to each series (debiased Whittle as an option);
    ``gap_weights`` as for :func:`~tlsnoise.noise.estimators.batching.spectra_groups`."""
    shape = fgn_shape(bounds, debiased)
    return run_spectra(
        x, lambda S: fit_coloured(S, shape, mixture=True), exact=debiased, gap_weights=gap_weights
    )


def fit_wn_powerlaw(
    x: ArrayLike | Sequence[ArrayLike], *, bounds: tuple[float, float] = (0.0, 1.49)
) -> WhittleFit:
    """Joint Whittle fit of white noise + power-law noise to each series; ``alpha = 2 d`` added."""
    shape = powerlaw_shape(bounds)
    return with_alpha(run_spectra(x, lambda S: fit_coloured(S, shape, mixture=True)))


def fit_pooled(
    series: Sequence[ArrayLike],
    model: str = "wn+fgn",
    bounds: tuple[float, float] | None = None,
    max_start_frequencies: int = 20_000,
    max_samples: int | None = 1_000_000,
    max_frequencies: int | None = 100_000,
    debiased: bool = False,
) -> WhittleFit:
    """One joint fit with parameters shared by all series (for example all lines of a scan).

    The Whittle objective is summed over the Fourier frequencies of every series,
    ``sum_j sum_k [log S(w_jk) + I_jk / S(w_jk)]`` with one ``(sigma^2, rho, H or d)``: the per-scan
    estimate used for the stochastic model file, far less affected by the short-line bias than an
    average of per-line estimates.  Returns a :class:`WhittleFit` with a single entry whose ``n`` is
    the total number of samples pooled.

    Cost bounds on large scans: when the series hold more than ``max_samples`` samples or more than
    ``max_frequencies`` Fourier frequencies, every k-th series is pooled (``k`` the smallest that
    brings the sum under the bounds; ``None`` lifts a bound; ``options["pooled_series"]`` and ``n`` say
    how many were used) — 100,000 frequencies give standard errors of H and R of a few thousandths;
    the start grid is evaluated on at most
    ``max_start_frequencies`` (an evenly strided subset of the pooled frequencies), the refinement
    on all of them.

    ``debiased`` (``wn+fgn`` only): the debiased Whittle likelihood (Sykulski et al. 2019,
    Biometrika 106, 251-266): each series' spectrum is replaced by the expected periodogram of its
    own length, ``sigma^2 [(1 - rho) U + rho E I_n(w; H)]``, which removes the bias of short
    series with H near 1 (the blurring and aliasing of the fGn spectrum by the finite length).
    Started from the standard pooled fit; ``options["debiased"]`` says which.
    """
    if model not in ("wn+fgn", "wn+powerlaw"):
        raise TlsnoiseError(f"pooled model must be 'wn+fgn' or 'wn+powerlaw', got {model!r}", field="model")
    if model == "wn+fgn":
        shape = fgn_shape(bounds or (0.5, 0.99))
    else:
        shape = powerlaw_shape(bounds or (0.0, 1.49))
    series = list(series)
    sizes = np.array([int(np.size(x)) for x in series])
    # pooled frequencies of a series of n samples: floor((n - 1) / 2)
    stride = 1
    for cap, per in ((max_samples, sizes), (max_frequencies, (sizes - 1) // 2)):
        if cap is None:
            continue
        step = max(1, -(-int(per.sum()) // cap))
        while step > 1 and int(per[::step].sum()) > cap:
            step += 1
        series, sizes = series[::step], sizes[::step]
        stride *= step
    Is, ns, tapers, _ = pooled_periodograms(series)
    if not Is:
        raise TlsnoiseError("no series of at least 8 samples to pool", field="series")
    n_total = int(sum(ns))
    ws = [fourier_frequencies(n) for n in ns]
    w = np.concatenate(ws)
    I = np.concatenate(Is)[None, :]
    if not np.sum(I) > 0:
        raise TlsnoiseError("the pooled series have no variance", field="series")
    # the objective of white noise (rho = 0) on the same frequencies: for the likelihood ratio of
    # flicker against white noise
    U = 1.0 / (2.0 * np.pi)
    white_nll = float(w.size * np.log(np.mean(I) / U) + w.size * np.log(U) + w.size)
    S = Spectra(np.array([n_total]), np.array([float(w.size)]), I, w, None, np.ones(1), w, 0)
    # the start grid needs the basin only: on many frequencies it runs on an evenly strided subset
    # (the grid costs 525 shape evaluations per frequency; the refinement uses every frequency)
    step = -(-w.size // max_start_frequencies)
    ws = w[::step]  # one array as frequencies and table frequencies: the grid then sums its table
    Ss = S if step == 1 else Spectra(S.n, np.array([float(ws.size)]), I[:, ::step], ws, None, S.scale, ws, 0)
    r0, p0 = grid_start(Ss, shape, True, max_elements=1 << 21)  # blocks of 16 MB: memory bounded
    if any(t is not None for t in tapers):
        # series with missing samples: their exact expected periodogram (tlsnoise.noise.missing)
        shape = _with_gaps(shape, ns, tapers)
    r1, p1, it, conv = levenberg_marquardt(S, shape, True, r0, p0, 1e-10, 300)
    flags = np.zeros(1, np.int64)
    if not conv[0]:
        from .results import Flag

        flags |= int(Flag.NOT_CONVERGED)
    if debiased and model == "wn+fgn":
        S, dshape = _debiased_pooled(Is, ns, tapers, shape)
        r1, p1, it2, conv = levenberg_marquardt(S, dshape, True, r1, p1, 1e-10, 300)
        it = it + it2
        if not conv[0]:
            from .results import Flag

            flags |= int(Flag.NOT_CONVERGED)
        shape = dshape
    est, se, nll = finish_fit(S, shape, True, r1, p1, np.ones(1, bool), flags)
    fit = WhittleFit(
        model,
        shape.param,
        np.array([n_total]),
        np.array([w.size]),
        est,
        se,
        nll,
        3,
        flags,
        it,
        {
            "pooled_series": len(ws),
            "pooled_stride": stride,  # every stride-th series was pooled
            "bounds": [shape.lo, shape.hi],
            "min_length_hint": MIN_LENGTH,
            "debiased": bool(debiased and model == "wn+fgn"),
            "white_neg_loglik": white_nll,
        },
    )
    return with_alpha(fit) if shape.param == "d" else fit


def pooled_periodograms(
    series: Sequence[ArrayLike],
) -> tuple[list[np.ndarray], list[int], list[Any], list[float]]:
    """The periodograms a pooled fit sums over, in input order: ``(I, n, masks, q)`` per series of
    at least 8 observed samples (the others left out), ``n`` its span, ``masks`` the
    :class:`~tlsnoise.noise.missing.MaskGroup` of a series with missing samples (NaN; ``None`` for a
    complete one) and ``q`` its missing share.

    A complete series is centred and transformed as before (:func:`~tlsnoise.noise.spectra.periodogram`);
    one with gaps gets its masked periodogram (:func:`~tlsnoise.noise.missing.masked_periodogram`)."""
    from ..missing import mask_group, masked_periodogram

    Is, ns, tapers, miss = [], [], [], []
    for x in series:
        a = np.asarray(x, float).ravel()
        if a.size < 8:
            continue
        nan = np.isnan(a)
        if nan.any():
            if a.size - nan.sum() < 8:
                continue
            _, I, _ = masked_periodogram(a)
            tapers.append(mask_group(~nan[None, :]))
            miss.append(float(nan.mean()))
        else:
            _, I = periodogram(a - a.mean())
            tapers.append(None)
            miss.append(0.0)
        Is.append(np.ravel(I))
        ns.append(a.size)
    return Is, ns, tapers, miss


def debiased_order(ns: Sequence[int], tapers: Sequence[Any]) -> np.ndarray:
    """The order of a debiased pooled fit: complete series by length (one expected periodogram per
    length), then the series with missing samples (one each)."""
    ns = np.asarray(ns)
    gap = np.array([t is not None for t in tapers], bool)
    full = np.flatnonzero(~gap)
    return np.concatenate([full[np.argsort(ns[full], kind="stable")], np.flatnonzero(gap)]).astype(np.int64)


MAX_GAP_WEIGHTS = 20_000_000  # weights (160 MB) at most for the gapped series of a pooled fit
SMALL_GROUP = 400_000  # weights of one length's series below which a product beats the FFTs


class GappedFgn:
    """The exact expected periodogram of unit fGn (and its H-derivative) at the Fourier frequencies
    of series with missing samples, one after the other (:mod:`tlsnoise.noise.missing`), for fits
    with one ``H`` for all of them.

    Series of a length that few series share (their weights at most :data:`SMALL_GROUP`): their
    linear maps from the autocovariance (:func:`~tlsnoise.noise.missing.periodogram_weights`) are
    stacked into one matrix, built once (at most :data:`MAX_GAP_WEIGHTS` weights), so that they cost
    one matrix product together; the others are evaluated by FFT, one call per length for all of its
    series (:func:`~tlsnoise.noise.missing.masked_expected_periodogram`).
    """

    def __init__(self, masks: Sequence[Any]) -> None:
        from ..missing import periodogram_weights, stack_groups

        self.nmax = max(g.n for g in masks)
        sizes = [(g.n - 1) // 2 for g in masks]
        self.size = int(sum(sizes))
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        by_n: dict[int, list[int]] = {}
        for i, g in enumerate(masks):
            by_n.setdefault(g.n, []).append(i)
        # a length with few series: its weights (a product costs less than the FFTs' overhead); a
        # length with many: by FFT, all of them at once
        small = [idx for n, idx in by_n.items() if len(idx) * ((n - 1) // 2) * n <= SMALL_GROUP]
        n_small = sum(sizes[i] for idx in small for i in idx)
        if n_small * self.nmax > MAX_GAP_WEIGHTS:
            small = []
        self.rows = np.concatenate(
            [np.arange(offs[i], offs[i + 1]) for idx in small for i in idx] or [np.zeros(0, np.int64)]
        )
        self.W = np.zeros((self.rows.size, self.nmax)) if small else None
        r = 0
        for idx in small:
            for i in idx:
                g = masks[i]
                self.W[r : r + sizes[i], : g.n] = periodogram_weights(g)[0]
                r += sizes[i]
        done = {i for idx in small for i in idx}
        self.parts: list[tuple[np.ndarray, Any]] = []
        for idx in by_n.values():
            if idx[0] in done:
                continue
            pos = np.concatenate([np.arange(offs[i], offs[i + 1]) for i in idx])
            self.parts.append((pos, stack_groups([masks[i] for i in idx])))

    def __call__(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(g, dg)`` of shape ``(k, size)`` for ``p`` of shape ``(k, 1)``."""
        from ..acvf import fgn_acvf, fgn_acvf_dH

        rows = np.atleast_2d(p)
        g = np.empty((rows.shape[0], self.size))
        dg = np.empty_like(g)
        if self.W is not None:
            lags = np.arange(self.nmax)
            g[:, self.rows] = fgn_acvf(rows, lags) @ self.W.T
            dg[:, self.rows] = fgn_acvf_dH(rows, lags) @ self.W.T
        for pos, grp in self.parts:
            g[:, pos], dg[:, pos] = _masked_fgn(grp, rows)
        return g, dg


def debiased_fgn_values(lengths: ArrayLike, tapers: Sequence[Any] | None = None):
    """``(w, n, p, cache) -> (g, dg)``: the expected periodogram of unit fGn (and its H-derivative)
    at the Fourier frequencies of series of the given ``lengths``, one after the other, for
    parameters ``p`` of shape ``(k, 1)`` (the debiased Whittle shape of a pooled fit).  Complete
    series of one length must follow each other and the series with missing samples come last
    (:func:`debiased_order`); ``tapers``: per series the
    :class:`~tlsnoise.noise.missing.MaskGroup` of its gaps or ``None``."""
    from ..spectra import fgn_expected_periodogram

    lengths = np.asarray(lengths, np.int64)
    tapers = list(tapers) if tapers is not None else [None] * lengths.size
    blocks: list[tuple[int, int]] = []  # (n, count) of the complete series
    gapped = [t for t in tapers if t is not None]
    for n, t in zip(lengths.tolist(), tapers, strict=True):
        if t is not None:
            continue
        if blocks and blocks[-1][0] == n:
            blocks[-1] = (n, blocks[-1][1] + 1)
        else:
            blocks.append((n, 1))
    tail = GappedFgn(gapped) if gapped else None

    def values(_w, _n, p, _cache):
        g, dg = [], []
        for n, k in blocks:
            gj, dgj = fgn_expected_periodogram(n, p, deriv=True)
            g.append(np.tile(gj, k))
            dg.append(np.tile(dgj, k))
        if tail is not None:
            gj, dgj = tail(p)
            g.append(gj)
            dg.append(dgj)
        return np.concatenate(g, axis=-1), np.concatenate(dg, axis=-1)

    return values


def _masked_fgn(masks: Any, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The exact expected periodograms of unit fGn under the gaps of every series of ``masks``,
    one after the other, and their H-derivative, for ``p`` of shape ``(k, 1)``: ``(k, n_masks * m)``
    (:func:`tlsnoise.noise.missing.masked_expected_periodogram`)."""
    from ..acvf import fgn_acvf, fgn_acvf_dH
    from ..missing import masked_expected_periodogram

    lags = np.arange(masks.n)
    rows = np.atleast_2d(p)
    g = [masked_expected_periodogram(masks, fgn_acvf(r[None, :], lags)).ravel() for r in rows]
    dg = [masked_expected_periodogram(masks, fgn_acvf_dH(r[None, :], lags)).ravel() for r in rows]
    return np.stack(g), np.stack(dg)


def gapped_frequencies(ns: Sequence[int], tapers: Sequence[Any]) -> tuple[np.ndarray, GappedFgn]:
    """Where the series with missing samples sit among the pooled frequencies of series of lengths
    ``ns`` (one after the other), and their :class:`GappedFgn`; ``tapers`` as
    :func:`pooled_periodograms` gives them (at least one not ``None``)."""
    offs = np.concatenate([[0], np.cumsum([(int(n) - 1) // 2 for n in ns])]).astype(np.int64)
    idx = [i for i, t in enumerate(tapers) if t is not None]
    pos = np.concatenate([np.arange(offs[i], offs[i + 1]) for i in idx])
    return pos, GappedFgn([tapers[i] for i in idx])


def _with_gaps(shape: Shape, ns: Sequence[int], tapers: Sequence[Any]) -> Shape:
    """``shape`` at the pooled frequencies (input order) with the frequencies of every series that
    has missing samples given its exact expected periodogram (:class:`GappedFgn`)."""
    pos, gapped = gapped_frequencies(ns, tapers)

    def fn(w, n, p, cache):
        g, dg = shape.fn(w, n, p, cache)
        g, dg = g.copy(), dg.copy()
        g[..., pos], dg[..., pos] = gapped(p)
        return g, dg

    return Shape(shape.name + "_gaps", shape.param, shape.lo, shape.hi, shape.grid, fn, "none")


def _debiased_pooled(Is: list, ns: list, tapers: list, shape: Shape) -> tuple[Spectra, Shape]:
    """The pooled spectra in :func:`debiased_order`, and the fGn shape whose values at each series'
    frequencies are the expected periodogram of its length and gaps (debiased Whittle)."""
    order = debiased_order(ns, tapers)
    lengths = np.asarray(ns)[order]
    I = np.concatenate([Is[i] for i in order])[None, :]
    w = np.concatenate([fourier_frequencies(int(n)) for n in lengths])
    values = debiased_fgn_values(lengths, [tapers[i] for i in order])

    S = Spectra(np.array([int(lengths.sum())]), np.array([float(w.size)]), I, w, None, np.ones(1), w, 0)
    return S, Shape("fgn_pooled_debiased", "H", shape.lo, shape.hi, shape.grid, values)
