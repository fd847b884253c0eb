"""The paper's separation of flicker and white noise (Kermarrec & Hartmann 2021, Sec. 2.2.2-2.2.4).

Low-pass the residual series with a first-order Butterworth filter, adapt the cut-off ``fc``
[cycles/sample] by bisection on ``log fc`` in ``[2/n, 0.5)`` until the Whittle power-law slope of the
low-passed series equals the target ``alpha = 1`` (flicker noise), then (Eq. 4)

    R_FN/tot = 100 var(low-passed) / var(series).

If the raw series already has a slope at or above the target, ``R = 100`` (flag); if even the lowest
cut-off leaves the slope below it, ``R = 0`` (flag).  The filter is causal (``scipy.signal.lfilter``)
by default or zero-phase (``filtfilt``).  ``method="frequency"`` is a fast path that filters the
periodogram, ``|H(e^{iw})|^2 I(w)``, instead of the series (circular filtering: no start-up transient).

Known property (SPEC section 4): on WN + fGn(H = 0.95) with a true FN share of 40 % (70 %) this method
returns about 61 % (80 %).  It is reproduced faithfully; see :mod:`tlsnoise.noise.estimators.joint` for
an estimator without that bias.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from .estimators._base import Flag, finite_or_none, flag_names
from .estimators._engine import MIN_LENGTH, as_groups
from .estimators.whittle_powerlaw import powerlaw_slope
from .spectra import fourier_frequencies

__all__ = ["PaperResult", "butter1", "filter1", "paper_separation"]


def butter1(fc: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coefficients of ``scipy.signal.butter(1, fc / 0.5)`` for every cut-off ``fc`` [cycles/sample].

    Bilinear transform of ``1 / (1 + s / wc)`` with pre-warping ``wc = tan(pi fc)``:
    ``b = k (1, 1)``, ``a = (1, a1)``, ``k = wc / (1 + wc)``, ``a1 = (wc - 1) / (wc + 1)``.
    Returns ``(k, a1)``.
    """
    wc = np.tan(np.pi * np.asarray(fc, float))
    return wc / (1.0 + wc), (wc - 1.0) / (wc + 1.0)


def filter1(x: ArrayLike, fc: ArrayLike, zero_phase: bool = False) -> NDArray[np.float64]:
    """First-order Butterworth low pass of each series (last axis) with its own cut-off.

    Causal: equals ``scipy.signal.lfilter(b, a, x)``; zero-phase: equals
    ``scipy.signal.filtfilt(b, a, x)`` (odd padding of 6 samples, steady-state initial conditions).
    """
    x = np.atleast_2d(np.asarray(x, float))
    fc = np.broadcast_to(np.asarray(fc, float), (x.shape[0],))
    k, a1 = butter1(fc)
    if not zero_phase:
        return _causal(x, k, a1)
    pad = 6
    if x.shape[-1] <= pad:
        raise TlsnoiseError(f"zero-phase filtering needs more than {pad} samples", field="series")
    left = 2 * x[:, :1] - x[:, pad:0:-1]
    right = 2 * x[:, -1:] - x[:, -2 : -pad - 2 : -1]
    ext = np.concatenate([left, x, right], axis=1)
    zi = _zi(k, a1)
    y = _causal(ext, k, a1, zi * ext[:, 0])
    y = _causal(y[:, ::-1], k, a1, zi * y[:, -1])[:, ::-1]
    return y[:, pad:-pad]


def _zi(k: NDArray[np.float64], a1: NDArray[np.float64]) -> NDArray[np.float64]:
    """``scipy.signal.lfilter_zi`` for ``b = (k, k)``, ``a = (1, a1)``: ``zi = (b1 - a1 b0)/(1 + a1)``."""
    return (k - a1 * k) / (1.0 + a1)


def _causal(x, k, a1, zi=None):
    """Direct form II transposed, like scipy: ``y_t = b0 x_t + z``, ``z = b1 x_t - a1 y_t``."""
    n = x.shape[-1]
    y = np.empty_like(x)
    z = np.zeros(x.shape[0]) if zi is None else np.asarray(zi, float).copy()
    for t in range(n):
        xt = x[:, t]
        yt = k * xt + z
        z = k * xt - a1 * yt
        y[:, t] = yt
    return y


@dataclass(frozen=True)
class PaperResult:
    """Result of the paper's method, one entry per series.

    Attributes
    ----------
    R_fn_tot
        Flicker share in percent, Eq. (4).
    fc_cycles_per_sample, fc_rad_per_sample, fc_hz
        The cut-off; ``fc_hz = fc * f_laser`` (NaN when ``f_laser`` is unknown).
    alpha_raw
        Whittle power-law slope of the raw series.
    alpha_final
        Slope of the low-passed series at the cut-off (equals the target unless flagged).
    flags
        Bit masks of :class:`~tlsnoise.noise.estimators.Flag`.
    """

    n: NDArray[np.int64]
    R_fn_tot: NDArray[np.float64]
    fc_cycles_per_sample: NDArray[np.float64]
    fc_rad_per_sample: NDArray[np.float64]
    fc_hz: NDArray[np.float64]
    alpha_raw: NDArray[np.float64]
    alpha_final: NDArray[np.float64]
    flags: NDArray[np.int64]
    iterations: NDArray[np.int64]
    options: dict

    def row(self, i: int) -> dict:
        f = finite_or_none
        return {
            "n": int(self.n[i]),
            "R_fn_tot": f(self.R_fn_tot[i]),
            "fc_cycles_per_sample": f(self.fc_cycles_per_sample[i]),
            "fc_rad_per_sample": f(self.fc_rad_per_sample[i]),
            "fc_hz": f(self.fc_hz[i]),
            "alpha_raw": f(self.alpha_raw[i]),
            "alpha_final": f(self.alpha_final[i]),
            "flags": flag_names(int(self.flags[i])),
        }


def _slope_time(x, fc, zero_phase, w, d0):
    y = filter1(x, fc, zero_phase)
    f = np.fft.rfft(y, axis=-1)[:, 1 : w.size + 1]
    I = f.real**2 + f.imag**2
    return 2.0 * powerlaw_slope(I, w, d0), y


def _gain2(w: NDArray[np.float64], fc: NDArray[np.float64], zero_phase: bool) -> NDArray[np.float64]:
    """``|H(e^{iw})|^2`` of the first-order Butterworth low pass (bilinear)."""
    wc = np.tan(np.pi * fc)[:, None]
    g = wc * wc / (wc * wc + np.tan(w / 2.0) ** 2)
    return g * g if zero_phase else g


def paper_separation(
    x: ArrayLike | Sequence[ArrayLike],
    f_laser: float | None = None,
    *,
    target: float = 1.0,
    zero_phase: bool = False,
    method: str = "time",
    tol: float = 2e-5,
    max_iter: int = 60,
) -> PaperResult:
    """R_FN/tot and the Butterworth cut-off of each series (Eq. 4; SPEC section 4).

    Parameters
    ----------
    x
        One series, an ``(n_series, n)`` array or a list of series (grouped by length internally).
    f_laser
        Laser measuring frequency [Hz], to report the cut-off in Hz.
    target
        Target spectral slope of the low-passed series (1 = flicker noise).
    zero_phase
        Zero-phase filtering (``filtfilt``) instead of the causal filter.
    method
        ``"time"`` (filter the series, the paper's way) or ``"frequency"`` (filter the periodogram).
    tol
        Relative tolerance on ``fc``.
    """
    if method not in ("time", "frequency"):
        raise TlsnoiseError(f"method must be 'time' or 'frequency', got {method!r}", field="method")
    total, groups = as_groups(x)
    keys = ("n", "R", "fc", "araw", "afin", "flags", "it")
    out = {k: np.full(total, np.nan) for k in keys}
    if method == "time" and not zero_phase and len(groups) > 1:
        out = _paper_ragged(groups, total, target, tol, max_iter)
    else:
        for idx, arr in groups:
            res = _paper_group(arr, target, zero_phase, method, tol, max_iter)
            for k in keys:
                out[k][idx] = res[k]
    fc = out["fc"]
    return PaperResult(
        n=out["n"].astype(np.int64),
        R_fn_tot=out["R"],
        fc_cycles_per_sample=fc,
        fc_rad_per_sample=2.0 * np.pi * fc,
        fc_hz=fc * f_laser if f_laser is not None else np.full(total, np.nan),
        alpha_raw=out["araw"],
        alpha_final=out["afin"],
        flags=out["flags"].astype(np.int64),
        iterations=out["it"].astype(np.int64),
        options={"target": target, "zero_phase": zero_phase, "method": method, "f_laser": f_laser},
    )


def _search(res, flags, rows, n, target, tol, max_iter, measure):
    """The cut-off search of Eq. (4) for the series ``rows`` (indices into ``res`` and ``flags``).

    ``res["araw"]`` holds the raw slopes; ``measure(fc, rows, d0)`` returns the Whittle slope and
    R_FN/tot of the low-passed series.  R = 100 when the raw slope is already at the target, R = 0 when
    even the lowest cut-off ``2/n`` leaves it below; otherwise bisection on ``log fc`` in
    ``[2/n, 0.5)``, every series on its own bracket and its own tolerance (so its numbers do not depend
    on the rest of the batch).
    """
    araw = res["araw"][rows]
    above = rows[araw >= target]
    res["R"][above] = 100.0
    res["fc"][above] = 0.5
    res["afin"][above] = res["araw"][above]
    flags[above] |= int(Flag.RAW_ABOVE_TARGET)
    todo = rows[araw < target]
    if todo.size:
        lo = 2.0 / n[todo]
        a_lo, _ = measure(lo, todo, res["araw"][todo] / 2)
        never = a_lo < target
        nv = todo[never]
        res["R"][nv] = 0.0
        res["fc"][nv] = lo[never]
        res["afin"][nv] = a_lo[never]
        flags[nv] |= int(Flag.TARGET_NOT_REACHED)
        todo = todo[~never]
    if not todo.size:
        return
    llo = np.log(2.0 / n[todo])
    lhi = np.full(todo.size, np.log(0.5 * (1.0 - 1e-9)))
    d0 = np.full(todo.size, target / 2)
    it = np.zeros(todo.size)
    active = np.flatnonzero(lhi - llo > tol)
    while active.size:
        mid = 0.5 * (llo[active] + lhi[active])
        a_mid, _ = measure(np.exp(mid), todo[active], d0[active])
        d0[active] = a_mid / 2
        up = a_mid >= target  # slope still steep enough: the cut-off can rise
        llo[active] = np.where(up, mid, llo[active])
        lhi[active] = np.where(up, lhi[active], mid)
        it[active] += 1
        active = active[(lhi[active] - llo[active] > tol) & (it[active] < max_iter)]
    fc = np.exp(0.5 * (llo + lhi))
    a_fin, R = measure(fc, todo, d0)
    res["fc"][todo] = fc
    res["R"][todo] = R
    res["afin"][todo] = a_fin
    res["it"][todo] = it
    flags[todo[lhi - llo > tol]] |= int(Flag.NOT_CONVERGED)


def _paper_ragged(groups, total, target, tol, max_iter):
    """The causal time-domain search for series of many lengths at once.

    A causal filter's output up to sample ``t`` depends only on the input up to ``t``, so all series are
    filtered together, zero-padded to the longest; the periodogram and the slope are then taken per
    length group on each series' own samples.  Every series keeps its own bracket and stops on its own
    tolerance, so the numbers equal those of :func:`_paper_group` on each length group alone.
    """
    n_max = max(arr.shape[1] for _, arr in groups)
    X = np.zeros((total, n_max))
    n = np.zeros(total, np.int64)
    for idx, arr in groups:
        X[idx, : arr.shape[1]] = arr - arr.mean(axis=-1, keepdims=True)
        n[idx] = arr.shape[1]
    res = {k: np.full(total, np.nan) for k in ("R", "fc", "araw", "afin")}
    res["n"] = n.astype(float)
    res["it"] = np.zeros(total)
    flags = np.where(n < MIN_LENGTH, int(Flag.SHORT), 0).astype(np.int64)
    var_x = np.empty(total)
    order = [(idx, int(arr.shape[1]), fourier_frequencies(int(arr.shape[1]))) for idx, arr in groups]
    for idx, m, _ in order:
        var_x[idx] = X[idx, :m].var(axis=-1)
    ok = var_x > 0
    flags[~ok] |= int(Flag.CONSTANT)
    usable = ok & (n >= 5)  # at least 2 Fourier frequencies

    def measure(fc: np.ndarray, rows: np.ndarray, d0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter the series ``rows`` together (padded; ``fc=None``: unfiltered), then slope and R
        per length group."""
        Y = X[rows, : n[rows].max()]
        if fc is not None:
            Y = _causal(Y, *butter1(fc))
        alpha = np.empty(rows.size)
        R = np.empty(rows.size)
        for idx, m, w in order:
            sel = np.flatnonzero(np.isin(rows, idx))
            if sel.size:
                f = np.fft.rfft(Y[sel, :m], axis=-1)[:, 1 : w.size + 1]
                alpha[sel] = 2.0 * powerlaw_slope(f.real**2 + f.imag**2, w, d0[sel])
                R[sel] = 100.0 * Y[sel, :m].var(axis=-1) / var_x[rows[sel]]
        return alpha, R

    rows = np.flatnonzero(usable)
    res["araw"][rows], _ = measure(None, rows, np.zeros(rows.size))
    _search(res, flags, rows, n, target, tol, max_iter, measure)
    res["flags"] = flags
    return res


def _paper_group(x, target, zero_phase, method, tol, max_iter):
    B, n = x.shape
    flags = np.zeros(B, np.int64)
    if n < MIN_LENGTH:
        flags |= int(Flag.SHORT)
    xc = x - x.mean(axis=-1, keepdims=True)
    var_x = xc.var(axis=-1)
    w = fourier_frequencies(n)
    res = {k: np.full(B, np.nan) for k in ("R", "fc", "araw", "afin")}
    res["n"] = np.full(B, n)
    res["it"] = np.zeros(B)
    ok = var_x > 0
    flags[~ok] |= int(Flag.CONSTANT)
    if w.size < 2 or not ok.any():
        res["flags"] = flags
        return res
    f_all = np.fft.rfft(xc, axis=-1)
    I_all = f_all.real**2 + f_all.imag**2  # k = 0 .. n//2
    I = I_all[:, 1 : w.size + 1]
    araw = 2.0 * powerlaw_slope(I, w)
    res["araw"] = araw
    # full-circle weights for Parseval (k and n-k, Nyquist once)
    k_all = np.arange(I_all.shape[1])
    wk_all = 2.0 * np.pi * k_all / n
    weight = np.where((k_all == 0) | ((n % 2 == 0) & (k_all == n // 2)), 1.0, 2.0)
    weight[0] = 0.0

    def slope_and_R(fc, sel, d0):
        if method == "time":
            a, y = _slope_time(xc[sel], fc, zero_phase, w, d0)
            R = 100.0 * y.var(axis=-1) / var_x[sel]
            return a, R
        g2 = _gain2(w, fc, zero_phase)
        a = 2.0 * powerlaw_slope(g2 * I[sel], w, d0)
        G = _gain2(wk_all[1:], fc, zero_phase)
        R = 100.0 * (weight[1:] * G * I_all[sel, 1:]).sum(-1) / (weight[1:] * I_all[sel, 1:]).sum(-1)
        return a, R

    _search(res, flags, np.flatnonzero(ok), np.full(B, n), target, tol, max_iter, slope_and_R)
    res["flags"] = flags
    return res
