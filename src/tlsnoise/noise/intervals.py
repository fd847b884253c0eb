"""One-sided profile-likelihood bounds for the joint white + fGn model where an estimate sits at a
bound of its parameter space: ``R <= x`` when no flicker is detected (R at 0), ``H >= x`` when H
runs to its upper bound.

A Wald interval ``estimate +- 1.96 SE`` means nothing there: the estimate is the bound, and the
Fisher information at the bound is singular or describes a parameter that is not identified.  The
profile likelihood does not need the information: with the Whittle objective ``l(rho, H)`` (the
scale profiled out, :func:`tlsnoise.noise.estimators.fit_pooled`'s objective) and ``l_min`` its
minimum, the one-sided 95 % bound is where the profile ``min_H l(rho, H)`` (or ``min_rho l(rho, H)``)
rises ``chi^2_1(0.90) / 2 = 1.353`` above ``l_min`` (the signed root of the likelihood ratio is
approximately normal; Pawitan 2001, *In All Likelihood*, Sec. 2.5 and 3.4).  ``rho`` is the flicker
share of the model variance (``R_model``).  R's bound comes from the profile on a grid of R (it
need not be monotone), H's from steps outward from the estimate; both are interpolated linearly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["LR_ONE_SIDED_95", "edge_bounds", "profile_bound", "whittle_objective"]

LR_ONE_SIDED_95 = 2.7055  # chi^2(1) at 0.90: a one-sided 95 % bound
U = 1.0 / (2.0 * np.pi)
H_BOUNDS = (0.5, 0.99)
# R is bounded over flicker with H in [0.75, 0.99]: at H = 0.5 fGn is white noise and any R fits
H_FLICKER = (0.75, 0.99)


def _pooled_spectrum(
    series: ArrayLike | Sequence[ArrayLike],
) -> tuple[NDArray, NDArray, NDArray, list]:
    """Periodogram ordinates, Fourier frequencies, lengths and gap tapers of every series, in the
    order of the debiased pooled fit (:func:`tlsnoise.noise.estimators.joint.debiased_order`)."""
    from .estimators.joint import debiased_order, pooled_periodograms
    from .spectra import fourier_frequencies

    if isinstance(series, np.ndarray):
        items = [series] if series.ndim == 1 else list(series)
    else:
        items = list(series)
    Is, ns, tapers, _ = pooled_periodograms(items)
    if not Is:
        from ..errors import TlsnoiseError

        raise TlsnoiseError("no series of at least 8 samples", field="series")
    order = debiased_order(ns, tapers)
    ws = [fourier_frequencies(ns[i]) for i in order]
    return (
        np.concatenate([Is[i] for i in order]),
        np.concatenate(ws),
        np.array([ns[i] for i in order]),
        [tapers[i] for i in order],
    )


def _shape_fn(w: NDArray, lengths: NDArray, debiased: bool, tapers: list | None = None):
    """``H -> g_H`` at the pooled frequencies: the fGn spectral density, or (``debiased``) the
    expected periodogram of each series' length and gaps (Sykulski et al. 2019)."""
    from .estimators.joint import debiased_fgn_values
    from .spectra import fgn_basis

    if not debiased:
        basis = fgn_basis(w)
        if not tapers or all(t is None for t in tapers):
            return lambda h: _fgn(w, h, basis)
        # series with missing samples: their exact expected periodogram, as fit_pooled takes it
        from .estimators.joint import gapped_frequencies

        pos, gapped = gapped_frequencies(lengths, tapers)

        def shape(h: float) -> NDArray:
            g = _fgn(w, h, basis)
            g[pos] = gapped(np.array([[h]]))[0][0]
            return g

        return shape
    values = debiased_fgn_values(lengths, tapers)
    return lambda h: values(w, 0, np.array([[h]]), None)[0][0]


def whittle_objective(I: NDArray, w: NDArray, rho: float, H: float, basis: Any) -> float:
    """``M log(mean(I/s)) + sum log s + M`` with ``s = (1 - rho) U + rho g_H`` (the pooled Whittle
    objective of :func:`tlsnoise.noise.estimators.fit_pooled`, the scale profiled out)."""
    return _objective(I, _fgn(w, H, basis), rho)


def _fgn(w: NDArray, H: float, basis: Any) -> NDArray:
    from .spectra import fgn_sd_and_dH

    return fgn_sd_and_dH(w, np.array([[H]]), basis)[0][0]


def _objective(I: NDArray, g: NDArray, rho: float) -> float:
    s = (1.0 - rho) * U + rho * g
    M = g.size
    return float(M * np.log(np.mean(I / s)) + np.sum(np.log(s)) + M)


def _minimise(f, lo: float, hi: float, n_grid: int = 9, iters: int = 30) -> float:
    """Minimum of ``f`` on ``[lo, hi]``: the best of a coarse grid, then golden section around it."""
    xs = np.linspace(lo, hi, n_grid)
    vals = [f(x) for x in xs]
    k = int(np.argmin(vals))
    a, b = xs[max(k - 1, 0)], xs[min(k + 1, n_grid - 1)]
    best = vals[k]
    g = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return min(best, fc, fd)


def profile_bound(
    series: ArrayLike | Sequence[ArrayLike],
    which: str,
    estimate: dict[str, float],
    step: float | None = None,
    debiased: bool = False,
) -> dict[str, Any]:
    """The one-sided 95 % profile bound of ``which`` for the (pooled) joint white + fGn fit.

    Parameters
    ----------
    series
        One series or several (pooled: one ``sigma^2, rho, H`` for all, as ``fit_pooled``).
    which
        ``"R_upper"`` (flicker share of the model variance at or near 0: the largest R the data
        allow for flicker with H in ``H_FLICKER`` = [0.75, 0.99]; at H = 0.5 fGn is white noise and
        R is not defined) or ``"H_lower"`` (H at or near its upper bound 0.99: the smallest H the data allow).
    estimate
        The fit's ``{"rho": ..., "H": ...}`` (where the search starts).
    debiased
        The debiased Whittle objective (the fit's, when it was debiased).
    step
        Grid step of R (default 0.02; the profile at every step) or search step of H (default
        0.005, outward from the estimate).

    Returns
    -------
    dict
        ``{"bound": float | None, "kind": "R <=" | "H >=", "level": 0.95, "method": ...}``; ``bound``
        is None when the profile stays within the threshold over the whole range (the data do not
        bound the parameter: R <= 1 or H >= 0.5 is all that can be said).
    """
    I, w, lengths, tapers = _pooled_spectrum(series)
    shape = _shape_fn(w, lengths, debiased, tapers)
    lo_h, hi_h = H_BOUNDS
    rho0 = float(np.clip(estimate.get("rho", 0.0), 0.0, 1.0))
    H0 = float(np.clip(estimate.get("H", hi_h), lo_h, hi_h))
    cache: dict[float, NDArray] = {}

    def g_of(h: float) -> NDArray:
        if h not in cache:
            cache[h] = shape(h)
        return cache[h]

    l_min = _objective(I, g_of(H0), rho0)
    half = LR_ONE_SIDED_95 / 2.0
    if which == "R_upper":
        # the profile on a grid of R from 0 (white noise) to 1: the bound is the largest R whose
        # profile lies within the threshold of the lowest point (the profile need not be monotone)
        st = step or 0.02
        rs = np.linspace(0.0, 1.0, round(1.0 / st) + 1)
        prof = np.array(
            [_minimise(lambda h, r=r: _objective(I, g_of(h), r), *H_FLICKER, iters=20) for r in rs]
        )
        low = min(l_min, float(prof.min()))
        inside = np.flatnonzero(prof - low <= half)
        k = int(inside.max())
        if k == rs.size - 1:
            return {"bound": None, "kind": "R <=", "level": 0.95, "method": _METHOD}
        d0, d1 = prof[k] - low, prof[k + 1] - low
        b = rs[k] + (rs[k + 1] - rs[k]) * (half - d0) / max(d1 - d0, 1e-12)
        return {"bound": float(b), "kind": "R <=", "level": 0.95, "method": _METHOD}
    if which == "H_lower":
        st = step or 0.005

        def prof(h: float) -> float:
            g = g_of(h)
            return _minimise(lambda r: _objective(I, g, r), 0.0, 1.0)

        x, lx = H0, 0.0
        while x > lo_h:
            nx = max(lo_h, x - st)
            d = prof(nx) - l_min
            if d >= half:
                b = x - (x - nx) * (half - lx) / max(d - lx, 1e-12)
                return {"bound": float(b), "kind": "H >=", "level": 0.95, "method": _METHOD}
            x, lx = nx, max(d, 0.0)
        return {"bound": None, "kind": "H >=", "level": 0.95, "method": _METHOD}
    raise ValueError(f"which must be 'R_upper' or 'H_lower', got {which!r}")


_METHOD = "one-sided profile likelihood (Whittle), 95 %: 2 (l_profile - l_min) = chi^2_1(0.90) = 2.706"


def edge_bounds(
    series: ArrayLike | Sequence[ArrayLike],
    rho: float,
    H: float,
    at_upper: bool,
    flicker_lr: float,
    debiased: bool = False,
) -> dict[str, Any]:
    """The profile bounds a joint white + fGn fit needs: ``R_upper`` when the likelihood-ratio test
    does not detect flicker (``flicker_lr`` below chi^2(2) at 95 %; R and H are then not
    estimated), ``H_lower`` when H sits at its upper bound (``at_upper``).  ``{}`` otherwise."""
    from .adequacy import LR_WHITE_95

    out: dict[str, Any] = {}
    est = {"rho": rho, "H": H}
    if not (flicker_lr > LR_WHITE_95):
        out["R_upper"] = profile_bound(series, "R_upper", est, debiased=debiased)
    elif at_upper:
        out["H_lower"] = profile_bound(series, "H_lower", est, debiased=debiased)
    return out
