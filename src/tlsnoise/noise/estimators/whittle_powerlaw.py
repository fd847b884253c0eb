"""Whittle estimator of power-law noise ``S(w) = sigma^2/(2 pi) |2 sin(w/2)|^(-2d)`` (Hosking 1981).

The spectral slope is ``alpha = 2 d``; flicker noise is ``d = 1/2`` and ``H = (alpha + 1)/2``
(Kermarrec & Hartmann 2021, Sec. 2.2.3).  With the variance profiled out the objective is convex in
``d``, so :func:`powerlaw_slope` (used by the paper's Butterworth method) runs plain Newton steps.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._common import run_spectra
from .optimiser import fit_coloured
from .results import WhittleFit
from .shapes import powerlaw_shape

__all__ = ["centred_log_frequencies", "fit_whittle_powerlaw", "powerlaw_slope"]


def fit_whittle_powerlaw(
    x: ArrayLike | Sequence[ArrayLike], *, bounds: tuple[float, float] = (-0.49, 1.49)
) -> WhittleFit:
    """Fit power-law noise with exponent ``d`` to each series; ``alpha = 2 d`` is added."""
    shape = powerlaw_shape(bounds)
    return with_alpha(run_spectra(x, lambda S: fit_coloured(S, shape, mixture=False)))


def with_alpha(fit: WhittleFit) -> WhittleFit:
    """Add the spectral slope ``alpha = 2 d`` (and its standard error) to a power-law fit."""
    fit.estimates["alpha"] = 2.0 * fit.estimates["d"]
    fit.se["alpha"] = 2.0 * fit.se["d"]
    return fit


def powerlaw_slope(
    I: NDArray[np.float64],
    w: NDArray[np.float64],
    d0: NDArray[np.float64] | None = None,
    iters: int = 50,
    tol: float = 1e-10,
    *,
    Lc: NDArray[np.float64] | None = None,
    block_elements: int = 1 << 17,
) -> NDArray[np.float64]:
    """Whittle power-law exponent ``d`` of periodograms ``I`` (``(k, m)``), unbounded Newton.

    The profile objective ``l(d) = m log mean(I e^{2 d L}) - 2 d sum L``, ``L = log|2 sin(w/2)|``,
    has ``l'' = 4 m Var_u(L) >= 0`` (variance of ``L`` under weights ``u = I e^{2dL}``): convex.
    ``Lc`` (``(M,)`` or ``(k, M)``, instead of ``w``) gives the centred ``L`` directly: series of
    different lengths are then passed zero-padded to a common width, with ``Lc = 0`` and ``I = 0`` on
    the padding (see :func:`centred_log_frequencies`).
    """
    if Lc is None:
        Lc = centred_log_frequencies(w)
    B, M = I.shape
    d = np.zeros(B) if d0 is None else np.asarray(d0, float).copy()
    L2, LL = 2.0 * Lc, Lc * Lc
    # blocks of about block_elements ordinates: a bounded work buffer, NumPy calls long enough that
    # threads seldom wait for the GIL (2^15 against 2^17: python benchmarks/threads.py); every row
    # is fitted on its own, so the blocks change no number
    rows = max(1, block_elements // max(M, 1))
    buf = np.empty((min(rows, B), M))
    for r0 in range(0, B, rows):
        sl = slice(r0, min(B, r0 + rows))
        if Lc.ndim == 1:
            d[sl] = _newton(I[sl], d[sl], Lc, L2, LL, iters, tol, buf)
        else:
            d[sl] = _newton(I[sl], d[sl], Lc[sl], L2[sl], LL[sl], iters, tol, buf)
    return d


def _newton(I, d, Lc, L2, LL, iters, tol, buf):
    """Newton steps of :func:`powerlaw_slope` on one block of rows (``d`` is updated in place)."""
    B = I.shape[0]
    sub = "km,m->k" if Lc.ndim == 1 else "km,km->k"  # row by row: the same bits in any batch
    active = np.arange(B)
    # each series stops on its own tolerance, so its result does not depend on the rest of the batch
    for _ in range(iters):
        if active.size == 0:
            break
        full = active.size == B
        if Lc.ndim == 1 or full:
            La, L2a, LLa = Lc, L2, LL
        else:
            La, L2a, LLa = Lc[active], L2[active], LL[active]
        u = np.multiply(d[active, None], L2a, out=buf[: active.size])  # 2 d L
        np.exp(u, out=u)
        u *= I if full else I[active]
        su = u.sum(axis=-1)
        mL = np.einsum(sub, u, La) / su
        vL = np.einsum(sub, u, LLa) / su - mL * mL
        step = np.clip(-mL / (2.0 * np.maximum(vL, 1e-300)), -1.0, 1.0)  # l'/l'' = 2m mL / 4m vL
        d[active] += step
        active = active[np.abs(step) >= tol]
    return d


def centred_log_frequencies(w: NDArray[np.float64], width: int | None = None) -> NDArray[np.float64]:
    """``L - mean(L)``, ``L = log|2 sin(w/2)|``, zero-padded to ``width`` (default: no padding)."""
    L = np.log(np.abs(2.0 * np.sin(w / 2.0)))
    Lc = np.zeros(w.size if width is None else width)
    Lc[: w.size] = L - L.sum() / max(w.size, 1)
    return Lc
