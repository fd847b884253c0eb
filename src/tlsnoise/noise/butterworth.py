"""The paper's separation of flicker and white noise (Kermarrec & Hartmann 2021, Sec. 2.2.2-2.2.4).

Low-pass the residual series with a first-order Butterworth filter, adapt the cut-off ``fc``
[cycles/sample] by bisection on ``log fc`` in ``[2/n, 0.5)`` until the Whittle power-law slope of the
low-passed series equals the target ``alpha = 1`` (flicker noise), then (Eq. 4)

    R_FN/tot = 100 var(low-passed) / var(series).

If the raw series already has a slope at or above the target, ``R = 100`` (flag); if even the lowest
cut-off leaves the slope below it, ``R = 0`` (flag).  The filter is causal (``scipy.signal.lfilter``)
by default or zero-phase (``filtfilt``).  For the causal filter each trial's periodogram of the
low-passed series is computed exactly from the series' DFT (see :func:`_paper_causal`), without
filtering the series again.  ``method="frequency"`` is a fast path that filters the
periodogram, ``|H(e^{iw})|^2 I(w)``, instead of the series (circular filtering: no start-up transient).

Known property (docs/method.md, step 7): on WN + fGn(H = 0.95) with a true FN share of 40 % (70 %) this method
returns about 61 % (80 %).  It is reproduced faithfully; see :mod:`tlsnoise.noise.estimators.joint` for
an estimator without that bias.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from .estimators.batching import as_groups, bucket_width
from .estimators.results import Flag, finite_or_none, flag_names
from .estimators.shapes import MIN_LENGTH
from .estimators.whittle_powerlaw import centred_log_frequencies, powerlaw_slope
from .missing import fill_missing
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
    """Direct form II transposed, like scipy: ``y_t = b0 x_t + z``, ``z = b1 x_t - a1 y_t`` (last axis)."""
    xT = np.ascontiguousarray(np.asarray(x, float).T)
    return np.ascontiguousarray(_causal_tm(xT, k, a1, zi).T)


_BLOCK = 32  # time steps per block of the blocked recursion (fixed: results do not depend on n)


def _causal_tm(xT, k, a1, zi=None):
    """:func:`_causal` on time-major data ``(n, b)``, as a blocked linear recurrence.

    With ``c = -a1`` and ``v_t = b0 x_t + b1 x_{t-1}`` (``v_0 = b0 x_0 + zi``) the filter is
    ``y_t = v_t + c y_{t-1}``.  Time is cut into blocks of :data:`_BLOCK` steps from ``t = 0``; the
    recurrence runs inside all blocks at once (one ufunc call per step within a block, for every
    block and series), then the block ends are carried forward (one call per block), and the carry
    ``c^(j+1) y_end`` is added to each block.  About 130 array operations for 1000 steps instead of
    3000 small ones, so threads seldom wait for the GIL; a sample's value depends only on the input
    up to it (zero padding at the end changes nothing).  Agrees with ``scipy.signal.lfilter`` to
    rounding (tested).
    """
    n, b = xT.shape
    L = _BLOCK
    nb = -(-n // L)
    N = nb * L
    k = np.ascontiguousarray(np.broadcast_to(k, (b,)), float)
    c = -np.ascontiguousarray(np.broadcast_to(a1, (b,)), float)
    v, Y = np.empty((N, b)), np.empty((N, b))
    np.add(xT[1:], xT[:-1], out=v[1:n])
    v[0] = xT[0]
    v[:n] *= k
    v[n:] = 0.0
    if zi is not None:
        v[0] += np.asarray(zi, float)
    V, W = v.reshape(nb, L, b), Y.reshape(nb, L, b)
    W[:, 0] = V[:, 0]
    tmp = np.empty((nb, b))
    for j in range(1, L):
        np.multiply(c, W[:, j - 1], out=tmp)
        np.add(V[:, j], tmp, out=W[:, j])
    if nb > 1:
        cL = c**L
        E = W[:, L - 1].copy()  # y at the end of each block
        for blk in range(1, nb):
            np.multiply(cL, E[blk - 1], out=tmp[0])
            E[blk] += tmp[0]
        P = c[None, :] ** np.arange(1, L + 1)[:, None]  # c^(j+1), (L, b)
        W[1:] += P[None, :, :] * E[:-1, None, :]
    return Y[:n]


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
        """The paper's method for series ``i`` as a JSON object (``result.json`` lines)."""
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


def _padded(I: NDArray[np.float64], width: int) -> NDArray[np.float64]:
    out = np.zeros((I.shape[0], width))
    out[:, : I.shape[1]] = I
    return out


def _slope(I: NDArray[np.float64], Lc: NDArray[np.float64], d0) -> NDArray[np.float64]:
    """Spectral slope ``alpha = 2 d`` of periodograms zero-padded to the width of ``Lc``."""
    return 2.0 * powerlaw_slope(_padded(I, Lc.shape[-1]), None, d0, Lc=Lc)


def _slope_time(x, fc, zero_phase, w, Lc, d0):
    y = filter1(x, fc, zero_phase)
    f = np.fft.rfft(y, axis=-1)[:, 1 : w.size + 1]
    return _slope(f.real**2 + f.imag**2, Lc, d0), y


def _gain2(w: NDArray[np.float64], fc: NDArray[np.float64], zero_phase: bool) -> NDArray[np.float64]:
    """``|H(e^{iw})|^2`` of the first-order Butterworth low pass (bilinear)."""
    wc = np.tan(np.pi * fc)[:, None]
    g = wc * wc / (wc * wc + np.tan(w / 2.0) ** 2)
    return g * g if zero_phase else g


def _filled(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    """``arr`` with its rows that have missing samples filled (:func:`~tlsnoise.noise.missing.fill_missing`);
    the other rows untouched, so that their numbers do not depend on their neighbours."""
    gap = np.isnan(arr).any(axis=-1)
    if not gap.any():
        return arr
    out = arr.copy()
    out[gap] = fill_missing(arr[gap])
    return out


def paper_separation(
    x: ArrayLike | Sequence[ArrayLike],
    f_laser: float | None = None,
    *,
    target: float = 1.0,
    zero_phase: bool = False,
    method: str = "time",
    tol: float = 2e-5,
    max_iter: int = 60,
    root: str = "anderson-bjorck",
) -> PaperResult:
    """R_FN/tot and the Butterworth cut-off of each series (Eq. 4; docs/method.md, step 7).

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
        Relative tolerance on ``fc`` (width of the final bracket in ``log fc``).
    root
        How the trial cut-offs are placed in the bracket: ``"anderson-bjorck"`` (default) or
        ``"illinois"`` (regula falsi with the weighting of an end kept twice by Anderson & Bjorck
        1973, BIT 13, or by Dowell & Jarratt 1971, BIT 11) or ``"bisection"`` (the paper's wording);
        all stop on the same bracket width, so they agree to ``tol``.

    Missing samples (NaN, :mod:`tlsnoise.noise.missing`): the paper's method filters a complete time
    axis, so a series with gaps is centred on its observed mean and its missing samples set to zero
    (:func:`~tlsnoise.noise.missing.fill_missing`); a zero adds no power to either variance of
    Eq. (4), whose ratio the gaps then change only through the filter's memory across them.
    """
    if root not in ("illinois", "anderson-bjorck", "bisection"):
        raise TlsnoiseError(
            f"root must be 'illinois', 'anderson-bjorck' or 'bisection', got {root!r}", field="root"
        )
    if method not in ("time", "frequency"):
        raise TlsnoiseError(f"method must be 'time' or 'frequency', got {method!r}", field="method")
    total, groups = as_groups(x)
    groups = [(idx, _filled(arr)) for idx, arr in groups]
    keys = ("n", "R", "fc", "araw", "afin", "flags", "it")
    out = {k: np.full(total, np.nan) for k in keys}
    if method == "time" and not zero_phase:
        out = _paper_causal(groups, total, target, tol, max_iter, root)
    else:
        for idx, arr in groups:
            res = _paper_group(arr, target, zero_phase, method, tol, max_iter, root)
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
        options={
            "target": target,
            "zero_phase": zero_phase,
            "method": method,
            "f_laser": f_laser,
            "root": root,
        },
    )


def _search(res, flags, rows, n, target, tol, max_iter, measure, root="anderson-bjorck", lo_shift=1.0):
    """The cut-off search of Eq. (4) for the series ``rows`` (indices into ``res`` and ``flags``).

    ``res["araw"]`` holds the raw slopes; ``measure(fc, rows, d0, need_R)`` returns the Whittle slope
    and (if ``need_R``, else anything) R_FN/tot of the low-passed series. R = 100 when the raw slope is
    already at the target, R = 0 when even the lowest cut-off ``2/n`` leaves it below; otherwise
    bisection on ``log fc`` in ``[2/n, 0.5)``, every series on its own bracket and its own tolerance (so
    its numbers do not depend on the rest of the batch). ``root="anderson-bjorck"`` (default) places the
    trial cut-offs by the Anderson-Bjorck variant of regula falsi inside the same bracket (about 5 trial
    cut-offs instead of 19 for the same stopping rule, bracket width <= ``tol`` in ``log fc``);
    ``"illinois"`` weights the end kept twice by 1/2, ``"bisection"`` halves the bracket.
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
        # start of the slope fit at the lowest cut-off: the filter adds ``lo_shift`` to d above it
        a_lo, _ = measure(lo, todo, res["araw"][todo] / 2 + lo_shift, False)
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
    # bracket values of g = alpha - target: at the lowest cut-off (measured above) and at the top,
    # where the filter passes the series unchanged (the raw slope)
    g_lo = a_lo[~never] - target
    g_hi = res["araw"][todo] - target
    side = np.zeros(todo.size, np.int8)  # which end moved last (+1 low, -1 high)
    d0 = np.full(todo.size, target / 2)
    # the slopes measured at the bracket ends (unscaled): the start of the next slope fit is their
    # linear interpolation at the trial cut-off
    s_lo, s_hi = a_lo[~never].copy(), res["araw"][todo].copy()
    it = np.zeros(todo.size)
    active = np.flatnonzero(lhi - llo > tol)
    while active.size:
        a, b = llo[active], lhi[active]
        if root == "bisection":
            mid = 0.5 * (a + b)
        else:
            # regula falsi on the bracket; a step that would land within tol/2 of an end is pushed
            # tol/2 inside, so the bracket closes on both sides of the root
            fa, fb = g_lo[active], g_hi[active]
            mid = (a * fb - b * fa) / (fb - fa)
            bad = ~np.isfinite(mid) | (mid <= a) | (mid >= b)
            mid = np.where(bad, 0.5 * (a + b), mid)
            mid = np.clip(mid, a + 0.5 * tol, b - 0.5 * tol)
        sl, sh = s_lo[active], s_hi[active]
        d_start = 0.5 * (sl + (sh - sl) * (mid - a) / (b - a))
        a_mid, _ = measure(np.exp(mid), todo[active], d_start, False)
        d0[active] = a_mid / 2
        up = a_mid >= target  # slope still steep enough: the cut-off can rise
        g = a_mid - target
        llo[active] = np.where(up, mid, a)
        lhi[active] = np.where(up, b, mid)
        s_lo[active] = np.where(up, a_mid, sl)
        s_hi[active] = np.where(up, sh, a_mid)
        if root == "anderson-bjorck":
            # the end kept twice is scaled by m = 1 - g / g(replaced end), or 1/2 if m <= 0
            with np.errstate(divide="ignore", invalid="ignore"):
                m_lo = 1.0 - g / g_hi[active]  # new point on the high side, low end kept
                m_hi = 1.0 - g / g_lo[active]
            h_lo = np.where(np.isfinite(m_lo) & (m_lo > 0), m_lo, 0.5)
            h_hi = np.where(np.isfinite(m_hi) & (m_hi > 0), m_hi, 0.5)
        else:
            h_lo = h_hi = np.full(active.size, 0.5)
        g_lo[active] = np.where(up, g, g_lo[active] * np.where(side[active] == -1, h_lo, 1.0))
        g_hi[active] = np.where(up, g_hi[active] * np.where(side[active] == 1, h_hi, 1.0), g)
        side[active] = np.where(up, 1, -1)
        it[active] += 1
        active = active[(lhi[active] - llo[active] > tol) & (it[active] < max_iter)]
    fc = np.exp(0.5 * (llo + lhi))
    a_fin, R = measure(fc, todo, d0, True)
    res["fc"][todo] = fc
    res["R"][todo] = R
    res["afin"][todo] = a_fin
    res["it"][todo] = it
    flags[todo[lhi - llo > tol]] |= int(Flag.NOT_CONVERGED)


def _paper_causal(groups, total, target, tol, max_iter, root):
    """The causal time-domain search, every trial periodogram taken from the series' own DFT.

    For ``y = lfilter((k, k), (1, -c), x)`` with zero initial state (``c = -a1``) the DFT at
    ``w_j = 2 pi j / n`` is, exactly,

        Y_j = (k P_j - beta) / (1 - c z_j),   z_j = exp(-i w_j),   P_j = (1 + z_j) X_j,
        beta = k x_{n-1} + c y_{n-1}

    (the DFT of the recursion ``y_t = k (x_t + x_{t-1}) + c y_{t-1}``; the wrap-around terms are the
    last input and output samples).  The inverse DFT at ``t = n - 1`` gives the last output,
    ``y_{n-1} (1 + c G) = (k/n) sum_j Re[P_j (z_j - c)] / |1 - c z_j|^2 - k x_{n-1} G`` over the full
    circle, ``G = c^(n-1) / (1 - c^n)``.  So each trial cut-off costs about a dozen array operations
    on the ``n/2`` frequencies and no filtering, FFT or transposition; R_FN/tot (Eq. 4) follows from
    Parseval.  The periodograms equal those of the filtered series to rounding (tested against
    ``scipy.signal.lfilter``).

    Series are kept in groups by :func:`~tlsnoise.noise.estimators.batching.bucket_width` of their
    number of Fourier frequencies (arrays zero-padded to a width set by each series' own length; sums
    over the full width), so every series' numbers are the same bit for bit whatever else is in the
    batch.
    """
    n = np.zeros(total, np.int64)
    for idx, arr in groups:
        n[idx] = arr.shape[1]
    var_x = np.zeros(total)
    res = {k: np.full(total, np.nan) for k in ("R", "fc", "araw", "afin")}
    res["n"] = n.astype(float)
    res["it"] = np.zeros(total)
    flags = np.where(n < MIN_LENGTH, int(Flag.SHORT), 0).astype(np.int64)
    m_of = (n - 1) // 2
    Wm = np.array([bucket_width(int(k)) if k > 0 else 0 for k in m_of])
    key_rows: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for idx, arr in groups:
        xc = arr - arr.mean(axis=-1, keepdims=True)
        var_x[idx] = xc.var(axis=-1) if arr.shape[1] else 0.0
        if arr.shape[1] >= 5:  # at least 2 Fourier frequencies
            key_rows.setdefault(int(Wm[idx[0]]), []).append((idx, xc))
    ok = var_x > 0
    flags[~ok] |= int(Flag.CONSTANT)
    spectra = {W: _CausalSpectra(parts, W) for W, parts in key_rows.items()}
    where = np.full(total, -1, np.int64)  # position of each series in its group
    for sp in spectra.values():
        where[sp.rows] = np.arange(sp.rows.size)

    def measure(fc, rows, d0, need_R=True):
        alpha = np.empty(rows.size)
        R = np.empty(rows.size)
        Wr = Wm[rows]
        for W in np.unique(Wr):
            sel = np.flatnonzero(Wr == W)
            sp = spectra[int(W)]
            a, r = sp.measure(None if fc is None else fc[sel], where[rows[sel]], d0[sel], need_R)
            alpha[sel] = a
            if need_R:
                R[sel] = r
        return alpha, R

    rows = np.flatnonzero(ok & (n >= 5))
    res["araw"][rows], _ = measure(None, rows, np.zeros(rows.size), False)
    _search(res, flags, rows, n, target, tol, max_iter, measure, root)
    res["flags"] = flags
    return res


def _circle_weights(n: int) -> NDArray[np.float64]:
    """Weights of the rfft ordinates ``j = 0 .. n//2`` in a sum over the full circle of the DFT
    (``j`` and ``n - j`` count twice; zero frequency and, for even ``n``, Nyquist once)."""
    j = np.arange(n // 2 + 1)
    return np.where((j == 0) | ((n % 2 == 0) & (j == n // 2)), 1.0, 2.0)


class _CausalSpectra:
    """DFT-derived quantities of a group of centred series whose Fourier frequencies share the padded
    width ``W`` (see :func:`_paper_causal`); ordinates ``j = 0 .. n//2`` are stored at width ``W + 2``
    (zero beyond), per-series arrays are 1-D when the group has one length."""

    def __init__(self, parts: list[tuple[np.ndarray, np.ndarray]], W: int):
        self.rows = np.concatenate([idx for idx, _ in parts])
        self.W = W
        Wf = W + 2
        B = self.rows.size
        lengths = {xc.shape[1] for _, xc in parts}
        one = len(lengths) == 1
        self.n = np.concatenate([np.full(xc.shape[0], xc.shape[1], float) for _, xc in parts])
        self.Pr, self.Pi2, self.Q, self.X2 = (np.zeros((B, Wf)) for _ in range(4))
        shape = (Wf,) if one else (B, Wf)
        self.cw, self.wt = np.zeros(shape), np.zeros(shape)
        self.nm = np.zeros((W,) if one else (B, W))  # 1 at the series' Fourier frequencies 1..m
        self.Lc = np.zeros((W,) if one else (B, W))
        self.xlast = np.concatenate([xc[:, -1] for _, xc in parts])
        r = 0
        for _, xc in parts:
            b, nn = xc.shape
            h = nn // 2 + 1
            j = np.arange(h)
            w = 2.0 * np.pi * j / nn
            cw, sw = np.cos(w), np.sin(w)
            X = np.fft.rfft(xc, axis=-1)
            Xr, Xi = X.real, X.imag
            Pr = (1.0 + cw) * Xr + sw * Xi
            Pi = (1.0 + cw) * Xi - sw * Xr
            self.Pr[r : r + b, :h] = Pr
            self.Pi2[r : r + b, :h] = Pi * Pi
            self.Q[r : r + b, :h] = Pr * cw + Pi * sw
            self.X2[r : r + b, :h] = Xr * Xr + Xi * Xi
            wt = _circle_weights(nn)
            m = (nn - 1) // 2
            Lc = centred_log_frequencies(fourier_frequencies(nn), W)
            nm = np.zeros(W)
            nm[:m] = 1.0
            if one:
                self.cw[:h], self.wt[:h], self.nm[:], self.Lc[:] = cw, wt, nm, Lc
            else:
                self.cw[r : r + b, :h] = cw
                self.wt[r : r + b, :h] = wt
                self.nm[r : r + b] = nm
                self.Lc[r : r + b] = Lc
            r += b
        wr = self.wt.copy()
        wr[..., 0] = 0.0  # Parseval without the mean
        self.wr = wr
        self.sxx = np.einsum("bj,j->b" if one else "bj,bj->b", self.X2, wr)
        self.sub = "bj,j->b" if one else "bj,bj->b"

    def _rows(self, a, p):
        return a if a.ndim == 1 else a[p]

    def measure(self, fc, p, d0, need_R):
        """Slopes (and R_FN/tot) of the series at positions ``p`` low-passed at ``fc`` (``None``: raw)."""
        W = self.W
        if p.size == self.rows.size and np.array_equal(p, np.arange(p.size)):
            p = slice(None)  # every series of the group: views, no copies
        nm, Lc = self._rows(self.nm, p), self._rows(self.Lc, p)
        if fc is None:
            I = self.X2[p]
        else:
            k, a1 = butter1(fc)
            c = -a1
            cw = self._rows(self.cw, p)
            den = (1.0 + c * c)[:, None] - (2.0 * c)[:, None] * cw  # |1 - c z|^2
            num = self.Q[p] - c[:, None] * self.Pr[p]
            num /= den
            nn = self.n[p]
            with np.errstate(divide="ignore", invalid="ignore"):
                G = np.where(c == 0.0, 0.0, c ** (nn - 1.0) / (1.0 - c**nn))
            S = np.einsum(self.sub, num, self._rows(self.wt, p))
            xl = self.xlast[p]
            y_last = (k * S / nn - k * xl * G) / (1.0 + c * G)
            beta = k * xl + c * y_last
            ar = k[:, None] * self.Pr[p] - beta[:, None]
            I = ar * ar
            I += (k * k)[:, None] * self.Pi2[p]
            I /= den
        In = I[:, 1 : W + 1] * nm
        alpha = 2.0 * powerlaw_slope(In, None, d0, Lc=Lc)
        R = None
        if need_R and fc is not None:
            R = 100.0 * np.einsum(self.sub, I, self._rows(self.wr, p)) / self.sxx[p]
        return alpha, R


def _paper_group(x, target, zero_phase, method, tol, max_iter, root):
    B, n = x.shape
    if method == "time" and not zero_phase:
        return _paper_causal([(np.arange(B), x)], B, target, tol, max_iter, root)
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
    Lc = centred_log_frequencies(w, bucket_width(w.size))
    araw = _slope(I, Lc, np.zeros(B))
    res["araw"] = araw
    wk_all = 2.0 * np.pi * np.arange(I_all.shape[1]) / n
    weight = _circle_weights(n)
    weight[0] = 0.0  # Parseval without the mean

    def slope_and_R(fc, sel, d0, need_R=True):
        if method == "time":  # zero-phase: filter the series (the causal filter: _paper_causal)
            a, y = _slope_time(xc[sel], fc, zero_phase, w, Lc, d0)
            R = 100.0 * y.var(axis=-1) / var_x[sel] if need_R else None
            return a, R
        g2 = _gain2(w, fc, zero_phase)
        a = _slope(g2 * I[sel], Lc, d0)
        if not need_R:
            return a, None
        G = _gain2(wk_all[1:], fc, zero_phase)
        R = 100.0 * (weight[1:] * G * I_all[sel, 1:]).sum(-1) / (weight[1:] * I_all[sel, 1:]).sum(-1)
        return a, R

    _search(
        res,
        flags,
        np.flatnonzero(ok),
        np.full(B, n),
        target,
        tol,
        max_iter,
        slope_and_R,
        root,
        2.0 if zero_phase else 1.0,
    )
    res["flags"] = flags
    return res
