"""Slow, per-series SciPy versions of the fast batched estimators: the references the tests compare
the fast paths with (tests/test_reference_paths.py) and the baseline the benchmarks time
(benchmarks/run.py, section a).  Written for clarity, one series at a time, with SciPy's generic
optimisers and filters; nothing in the package calls them.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, signal

from .spectra import fgn_sd, fourier_frequencies

__all__ = ["naive_joint", "naive_joint_objective", "naive_paper", "naive_rc", "naive_slope"]


def naive_slope(y: np.ndarray) -> float:
    """The spectral slope ``alpha = 2 d`` of a series by the Whittle likelihood of the fractional
    difference spectrum ``|2 sin(w/2)|^(-2d)`` (docs/method.md, step 7), by bounded scalar search."""
    n = y.size
    w = fourier_frequencies(n)
    f = np.fft.rfft(y)[1 : w.size + 1]
    I = np.abs(f) ** 2 / (2 * np.pi * n)
    L = np.log(np.abs(2 * np.sin(w / 2)))

    def obj(d):
        return w.size * np.log(np.mean(I * np.exp(2 * d * L))) - 2 * d * L.sum()

    return 2 * optimize.minimize_scalar(obj, bounds=(-2, 4), method="bounded", options={"xatol": 1e-9}).x


def naive_paper(x: np.ndarray) -> tuple[float, float]:
    """The paper's separation (Eq. 4) of one series: ``(R_FN/tot [%], cut-off [cycles/sample])``.

    A first-order Butterworth low-pass (``scipy.signal.butter`` + ``lfilter``) whose cut-off is
    bisected on a log scale until the filtered series has spectral slope 1 (flicker); R_FN/tot is the
    variance share the filter passes."""
    xc = x - x.mean()
    n = xc.size
    if naive_slope(xc) >= 1:
        return 100.0, 0.5
    lo, hi = np.log(2 / n), np.log(0.5 * (1 - 1e-9))
    b, a = signal.butter(1, 2 * np.exp(lo))
    if naive_slope(signal.lfilter(b, a, xc)) < 1:
        return 0.0, np.exp(lo)
    while hi - lo > 2e-5:
        mid = 0.5 * (lo + hi)
        b, a = signal.butter(1, 2 * np.exp(mid))
        if naive_slope(signal.lfilter(b, a, xc)) >= 1:
            lo = mid
        else:
            hi = mid
    fc = np.exp(0.5 * (lo + hi))
    b, a = signal.butter(1, 2 * fc)
    return 100 * signal.lfilter(b, a, xc).var() / xc.var(), fc


def naive_joint_objective(x: np.ndarray):
    """The profile Whittle objective of white + fGn of one series, ``obj((rho, H))`` (the white
    and fGn variances in the shares ``1 - rho`` and ``rho``, the scale profiled out)."""
    n = x.size
    w = fourier_frequencies(n)
    I = np.abs(np.fft.rfft(x)[1 : w.size + 1]) ** 2 / (2 * np.pi * n)

    def obj(p):
        rho, H = p
        s = (1 - rho) / (2 * np.pi) + rho * fgn_sd(w, H)
        return w.size * np.log(np.mean(I / s)) + np.log(s).sum()

    return obj


def naive_joint(x: np.ndarray, full: bool = False):
    """The joint white + fGn Whittle fit of one series: ``(R [%] of the observed spectrum, H)``,
    by L-BFGS-B from two starts (H in [0.5, 0.99]); ``full``: also ``rho`` (the model's flicker
    share) and the objective's minimum (:func:`naive_joint_objective`)."""
    obj = naive_joint_objective(x)
    best = min(
        (
            optimize.minimize(obj, x0, method="L-BFGS-B", bounds=[(0, 1), (0.5, 0.99)])
            for x0 in ((0.5, 0.75), (0.9, 0.95))
        ),
        key=lambda r: r.fun,
    )
    rho, H = best.x
    w = fourier_frequencies(x.size)
    g = fgn_sd(w, H)
    s = (1 - rho) / (2 * np.pi) + rho * g
    R = 100 * rho * g.sum() / s.sum()
    return (R, H, rho, float(best.fun)) if full else (R, H)


def naive_rc(a: np.ndarray, b: np.ndarray) -> float:
    """r_c (Eq. 5) of one pair of series: the AR(1) coefficient ``r`` whose ``r^tau`` fits the
    normalised cross-covariance at lags 0 .. min(50, n/4) best in least squares."""
    a, b = a - a.mean(), b - b.mean()
    n, L = a.size, min(50, a.size // 4)
    c = np.array([np.sum(a[: n - t] * b[t:]) / n for t in range(L + 1)])
    rho = c / c[0]
    tau = np.arange(L + 1)
    return optimize.minimize_scalar(lambda r: np.sum((rho - r**tau) ** 2), bounds=(0, 1), method="bounded").x
