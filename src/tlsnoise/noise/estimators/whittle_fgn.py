"""Whittle estimator of fractional Gaussian noise (one shape parameter, the Hurst exponent H).

Default objective: the profile Whittle likelihood on the exact fGn spectrum (variance profiled out).
``objective="longmemo"`` reproduces R's ``longmemo::WhittleEst(x, model = "fGn")`` (Beran 1994,
Sec. 6.1; Maechler's implementation), which minimises
``Q(H) = sum_j I_j / (f_H(w_j) / theta(H))``, ``theta(H) = exp((2/n) sum_j log f_H(w_j))``
over ``H`` in [0.1, 0.99]; because the normaliser uses ``2/n`` instead of ``1/m``, this differs slightly
from the profile likelihood (both are Whittle estimators, asymptotically equal).
``debiased=True`` uses the expected periodogram (Sykulski et al. 2019).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import TlsnoiseError
from ..spectra import fgn_log_sd_and_dH, fourier_frequencies
from ._common import run_grouped, run_spectra
from .batching import shared_spectra, spectra_flags
from .optimiser import fit_coloured
from .results import Flag, WhittleFit
from .shapes import fgn_shape

__all__ = ["fit_whittle_fgn", "golden_section"]


def fit_whittle_fgn(
    x: ArrayLike | Sequence[ArrayLike],
    *,
    bounds: tuple[float, float] = (0.01, 0.99),
    debiased: bool = False,
    objective: str = "whittle",
) -> WhittleFit:
    """Fit fGn with Hurst exponent ``H`` to each series.

    Parameters
    ----------
    x
        One series, an ``(n_series, n)`` array, or a list of series of any lengths.
    bounds
        Search interval for H (default [0.01, 0.99]); an estimate at a bound is flagged.
    debiased
        Use the debiased Whittle likelihood (expected periodogram instead of the spectrum).
    objective
        ``"whittle"`` (profile likelihood) or ``"longmemo"`` (WhittleEst's objective; bounds
        [0.1, 0.99] unless given).

    Returns
    -------
    WhittleFit
        ``estimates["H"]``, ``se["H"]`` (Whittle Fisher information), ``sigma2``, flags.
    """
    if objective == "whittle":
        shape = fgn_shape(bounds, debiased)
        return run_spectra(x, lambda S: fit_coloured(S, shape, mixture=False), exact=debiased)
    if objective == "longmemo":
        if debiased:
            raise TlsnoiseError("the longmemo objective has no debiased form", field="objective")
        b = (0.1, 0.99) if bounds == (0.01, 0.99) else bounds
        return run_grouped(x, lambda a, I: _fit_longmemo(a, I, b))
    raise TlsnoiseError(f"objective must be 'whittle' or 'longmemo', got {objective!r}", field="objective")


def golden_section(f, lo: NDArray[np.float64], hi: NDArray[np.float64], iters: int = 60):
    """Batched golden-section minimisation of ``f(p) -> (k,)`` on per-series brackets."""
    gr = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.copy(), hi.copy()
    c = b - gr * (b - a)
    d = a + gr * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        left = fc < fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        c_new = b - gr * (b - a)
        d_new = a + gr * (b - a)
        c, d = np.where(left, c_new, d), np.where(left, c, d_new)
        # one new evaluation per series: at c where we moved left, at d otherwise
        newp = np.where(left, c, d)
        fn = f(newp)
        fc, fd = np.where(left, fn, fd), np.where(left, fc, fn)
    return (a + b) / 2.0


def _fit_longmemo(x: NDArray[np.float64], I: NDArray[np.float64], bounds) -> WhittleFit:
    B, n = x.shape
    m = I.shape[-1]
    w = fourier_frequencies(n)
    flags, ok = spectra_flags(shared_spectra(x, I))
    lo, hi = bounds

    def Q(H):
        g, _ = fgn_log_sd_and_dH(w, H[:, None])
        theta = np.exp(2.0 / n * np.log(g).sum(axis=-1))
        return (I[sel] / (g / theta[:, None])).sum(axis=-1)

    H = np.full(B, np.nan)
    sel = np.flatnonzero(ok)
    if sel.size:
        grid = np.linspace(lo, hi, 90)
        gg, _ = fgn_log_sd_and_dH(w, grid[:, None])
        th = np.exp(2.0 / n * np.log(gg).sum(axis=-1))
        vals = I[sel] @ (th[:, None] / gg).T
        j = np.argmin(vals, axis=1)
        a = grid[np.maximum(j - 1, 0)]
        b = grid[np.minimum(j + 1, grid.size - 1)]
        H[sel] = golden_section(Q, a, b)
    g, dl = fgn_log_sd_and_dH(w, np.where(ok, H, 0.5)[:, None])
    sig2 = np.where(ok, (I / g).mean(axis=-1), np.nan)
    nll = m * np.log(sig2) + np.log(g).sum(axis=-1) + m
    dc = dl - dl.mean(axis=-1, keepdims=True)
    H_se = 1.0 / np.sqrt((dc * dc).sum(axis=-1))
    flags |= np.where(H <= lo + 1e-4, int(Flag.AT_LOWER), 0)
    flags |= np.where(H >= hi - 1e-4, int(Flag.AT_UPPER), 0)
    ones = np.ones(B)
    est = {
        "sigma2": sig2,
        "rho": ones,
        "H": H,
        "sigma2_wn": 0 * ones,
        "sigma2_fn": sig2,
        "R": ones,
        "R_model": ones,
    }
    se = {"H": np.where(ok, H_se, np.nan)}
    return WhittleFit(
        "fgn",
        "H",
        np.full(B, n),
        np.full(B, m),
        est,
        se,
        nll,
        2,
        flags,
        np.full(B, 60),
        {"objective": "longmemo", "bounds": list(bounds)},
    )
