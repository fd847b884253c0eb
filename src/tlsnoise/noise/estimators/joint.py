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
) -> WhittleFit:
    """Joint Whittle fit of white noise + fGn to each series (debiased Whittle as an option)."""
    shape = fgn_shape(bounds, debiased)
    return run_spectra(x, lambda S: fit_coloured(S, shape, mixture=True), exact=debiased)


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
    ws, Is, ns = [], [], []
    n_total = 0
    for x in series:
        a = np.asarray(x, float).ravel()
        if a.size < 8:
            continue
        _, I = periodogram(a - a.mean())
        ws.append(fourier_frequencies(a.size))
        Is.append(np.ravel(I))
        ns.append(a.size)
        n_total += a.size
    if not ws:
        raise TlsnoiseError("no series of at least 8 samples to pool", field="series")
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
    r1, p1, it, conv = levenberg_marquardt(S, shape, True, r0, p0, 1e-10, 300)
    flags = np.zeros(1, np.int64)
    if not conv[0]:
        from .results import Flag

        flags |= int(Flag.NOT_CONVERGED)
    if debiased and model == "wn+fgn":
        S, dshape = _debiased_pooled(Is, ns, shape)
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


def debiased_fgn_values(lengths: ArrayLike):
    """``(w, n, p, cache) -> (g, dg)``: the expected periodogram of unit fGn (and its H-derivative)
    at the Fourier frequencies of series of the given ``lengths`` (sorted), one after the other, for
    parameters ``p`` of shape ``(k, 1)`` (the debiased Whittle shape of a pooled fit)."""
    from ..spectra import fgn_expected_periodogram

    blocks = [
        (int(n), int(k)) for n, k in zip(*np.unique(np.asarray(lengths), return_counts=True), strict=True)
    ]

    def values(_w, _n, p, _cache):
        g, dg = [], []
        for n, k in blocks:
            gj, dgj = fgn_expected_periodogram(n, p, deriv=True)
            g.append(np.tile(gj, k))
            dg.append(np.tile(dgj, k))
        return np.concatenate(g, axis=-1), np.concatenate(dg, axis=-1)

    return values


def _debiased_pooled(Is: list, ns: list, shape: Shape) -> tuple[Spectra, Shape]:
    """The pooled spectra sorted by series length, and the fGn shape whose values at each series'
    frequencies are the expected periodogram of that length (debiased Whittle)."""
    order = np.argsort(np.asarray(ns), kind="stable")
    lengths = np.asarray(ns)[order]
    I = np.concatenate([Is[i] for i in order])[None, :]
    w = np.concatenate([fourier_frequencies(int(n)) for n in lengths])
    values = debiased_fgn_values(lengths)

    S = Spectra(np.array([int(lengths.sum())]), np.array([float(w.size)]), I, w, None, np.ones(1), w, 0)
    return S, Shape("fgn_pooled_debiased", "H", shape.lo, shape.hi, shape.grid, values)
