"""The scan grid rebuilt from points in scan order (exports without row and column indices).

Many exports (Z+F LaserControl and Leica ASCII, CloudCompare, LAS) keep the points in the order the
scanner measured them but drop the grid.  The scanning lines and the time index within each line
are recovered here from that order and the angles alone:

1. **Lines.**  Within a line the vertical angle ``phi`` moves one vertical step per measurement in
   the scanning direction; a new line starts where it falls back by more than 2.5 steps (the mirror
   starts the next revolution), where the horizontal angle ``lam`` jumps by more than half a step,
   or (with time stamps) where the time between two points exceeds ``gap_factor`` times the usual.
2. **Rows within a line** by counting steps: each point lies ``rint(d phi / step)`` rows (at least
   one) after the one before it, so a missing point leaves a gap.  The vertical step is refined as
   ``sum(phi_last - phi_first) / sum(row_last - row_first)`` over the lines, and each line is placed
   on the common row axis by the median of ``phi - step row`` (robust to the coordinates' rounding,
   the encoder's noise and outliers).
   A line scanned the other way (a mirror that swings, lines alternately up and down) counts its
   steps the other way: its rows then run against time (which leaves the noise's autocovariance
   as it is).
3. **Columns** count the horizontal steps between the lines' median ``lam`` (at least one), so a
   line that was not exported leaves an empty column: columns stay one mirror revolution apart.

Each point then takes the row nearest its own angle after its line's phase (so a miscounted step
moves no other point).  A point on a cell already taken (a doubled point, or noise of more than half
a step) is not placed; how many, and the steps found, go into the scan's notes (``tlsnoise info``).
A scanner whose vertical axis is tilted from the file's z has its angles taken about that axis
(:func:`_level`).  Lines of a full-circle profile that pass the zenith stay one line each (their
far side unfolded, see :func:`_unfold_zenith`).  Where more than :data:`MAX_UNPLACED` of the points
would not be placed, or the lines hold fewer than :data:`MIN_PER_LINE` points on average, the
points are not in scan order (shuffled, sorted by coordinate, or several scans merged): refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError

__all__ = ["MAX_UNPLACED", "MIN_PER_LINE", "RebuiltGrid", "rebuild_grid"]

MAX_UNPLACED = 0.1  # more points than this share on cells already taken: not in scan order (refused)
MIN_PER_LINE = 4  # fewer points than this per line on average: not in scan order (refused)
LEVEL_TILT = np.radians(0.5)  # a scanner's axis tilted by more than this (and 5 SE): angles about it


@dataclass(frozen=True)
class RebuiltGrid:
    """Where each point of a scan-ordered stream goes: ``line`` (column of the grid) and ``row``
    (time index within the line), ``-1`` for a point that could not be placed; ``step`` and
    ``line_step`` the vertical and horizontal angular steps [rad]; ``notes`` say how."""

    line: NDArray[np.int64]
    row: NDArray[np.int64]
    step: float
    line_step: float
    n_lines: int
    n_rows: int
    unplaced: int
    notes: list[str] = field(default_factory=list)

    @property
    def placed(self) -> NDArray[np.bool_]:
        """Points with a cell."""
        return self.row >= 0


def _segment_starts(brk: NDArray[np.bool_], n: int) -> NDArray[np.int64]:
    return np.concatenate([[0], np.flatnonzero(brk) + 1]).astype(np.int64) if n else np.zeros(0, np.int64)


def _median_by_group(
    values: NDArray[np.float64], group: NDArray[np.int64], n_groups: int
) -> NDArray[np.float64]:
    """The median of ``values`` in each group ``0 .. n_groups - 1`` (every group non-empty)."""
    order = np.lexsort((values, group))
    counts = np.bincount(group, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    lo = values[order][starts + (counts - 1) // 2]
    hi = values[order][starts + counts // 2]
    return 0.5 * (lo + hi)


def _circular_mean(x: NDArray[np.float64], period: float) -> float:
    """The mean of ``x`` modulo ``period``, as an angle on the circle of that period."""
    a = 2 * np.pi * x / period
    return float(np.angle(np.mean(np.exp(1j * a))) * period / (2 * np.pi))


def _lam_jumps(lam: NDArray[np.float64], tol: float, k: int = 5) -> NDArray[np.bool_]:
    """Where the horizontal angle moves on between point ``i`` and ``i + 1``: the median of the ``k``
    points from ``i + 1`` on differs from that of the ``k`` points up to ``i`` by more than ``tol``
    (the angle encoder's noise, a good part of a step on fine resolutions, is averaged down), or the
    single step itself exceeds ``5 tol``."""
    from numpy.lib.stride_tricks import sliding_window_view

    u = np.unwrap(lam)
    n = u.size
    if n > 2 * k:  # reflected about the ends, so that a drift goes on into the padding
        pad = np.concatenate([2 * u[0] - u[2 * k : 0 : -1], u, 2 * u[-1] - u[-2 : -2 * k - 2 : -1]])
    else:
        pad = np.concatenate([np.full(2 * k, u[0]), u, np.full(2 * k, u[-1])])
    med = np.median(sliding_window_view(pad, k), axis=-1)  # med[a + 2k] = median of u[a .. a+k-1]
    before2 = med[1:n]  # u[i-2k+1 .. i-k]
    before = med[k + 1 : k + n]  # u[i-k+1 .. i]
    after = med[2 * k + 1 : 2 * k + n]  # u[i+1 .. i+k]
    after2 = med[3 * k + 1 : 3 * k + n]  # u[i+k+1 .. i+2k]
    # a tilted scanner's lines drift in lam along the line (by up to a good part of a step per k
    # points): the jump also has to stand out of the drift over k points shown by the windows before
    # and by those after (each: the other may straddle a line's end)
    jump = after - before
    out_of_drift = np.minimum(np.abs(jump - (before - before2)), np.abs(jump - (after2 - after))) > tol
    d = np.abs(np.diff(u))
    raw = (np.abs(jump) > tol) | (d > 5 * tol)
    flag = raw & (out_of_drift | (d > 5 * tol))
    if not flag.any():
        return flag
    # the windows of one jump overlap: of flags closer than k points, the largest single step wins
    # (among those within k - 1 of a jump standing out of the drift: its own step may not, by noise)
    m = flag.size  # flag dilated by k - 1 on each side (a convolution would outgrow short inputs)
    c = np.concatenate([[0], np.cumsum(flag)])
    at = np.arange(m)
    near = (c[np.minimum(at + k, m)] - c[np.maximum(at - (k - 1), 0)]) > 0
    idx = np.flatnonzero(raw & near)
    run = np.concatenate([[0], np.cumsum(np.diff(idx) > k - 1)])
    order = np.lexsort((-d[idx], run))
    first = np.concatenate([[True], np.diff(run[order]) > 0])
    out = np.zeros_like(flag)
    out[idx[order][first]] = True
    return out


def _level(
    phi: NDArray[np.float64], lam: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """The angles about the scanner's own vertical axis, where it is tilted by more than
    :data:`LEVEL_TILT` from the file's z (a scanner not levelled, a registered scan): every scanning
    line lies in a plane through the scanner that holds that axis, so the axis is the direction
    normal to all the lines' planes (the smallest eigenvector of the sum of their normals' outer
    products; lines split where ``phi`` falls back, at least 8 points, planar to 1 % of their extent).
    Returns ``(phi, lam, tilt)``, unchanged with ``tilt = 0`` where the axis is not tilted by more
    than 5 of its standard errors, or not determined (fewer than two planar lines, or all of them in
    nearly one plane)."""
    n = phi.size
    dphi = np.diff(phi)
    fwd = dphi * (float(np.sign(np.median(dphi))) or 1.0)
    moving = fwd[fwd > 0]
    if moving.size == 0:
        return phi, lam, 0.0
    starts = _segment_starts(fwd < -2.5 * float(np.median(moving)), n)
    every = np.arange(0, n, n // 200_000 + 1)  # the planes from at most ~200,000 of the points
    seg = np.repeat(np.arange(starts.size), np.diff(np.concatenate([starts, [n]])))[every]
    counts = np.bincount(seg, minlength=starts.size)
    sp = np.sin(phi[every])
    u = np.stack([sp * np.cos(lam[every]), sp * np.sin(lam[every]), np.cos(phi[every])], axis=-1)
    S = np.empty((starts.size, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            S[:, i, j] = S[:, j, i] = np.bincount(seg, weights=u[:, i] * u[:, j], minlength=starts.size)
    S = S[counts >= 8]
    if S.shape[0] < 2:
        return phi, lam, 0.0
    w, v = np.linalg.eigh(S)
    planar = w[:, 0] < 1e-4 * w[:, 1]  # off-plane rms below 1 % of the line's extent across it
    normals = v[planar][:, :, 0]
    if normals.shape[0] < 2:
        return phi, lam, 0.0
    wa, va = np.linalg.eigh(normals.T @ normals)
    if not wa[0] < 1e-2 * wa[1]:  # the lines' planes do not fan out about one axis
        return phi, lam, 0.0
    a = va[:, 0] if va[2, 0] >= 0 else -va[:, 0]
    tilt = float(np.arccos(np.clip(a[2], -1.0, 1.0)))
    # the axis' standard error across the fan of the planes: their normals' scatter off it over the
    # fan's spread (a narrow target's lines, their angles' flicker tilting each plane, leave it large)
    se = float(np.sqrt(max(wa[0], 0.0) / (wa[1] * normals.shape[0])))
    if tilt < max(LEVEL_TILT, 5 * se):
        return phi, lam, 0.0
    k = np.cross(a, [0.0, 0.0, 1.0])
    k /= np.linalg.norm(k)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(tilt) * K + (1 - np.cos(tilt)) * (K @ K)  # Rodrigues: a onto z
    sp = np.sin(phi)
    u = np.stack([sp * np.cos(lam), sp * np.sin(lam), np.cos(phi)], axis=-1) @ R.T
    return np.arctan2(np.hypot(u[:, 0], u[:, 1]), u[:, 2]), np.arctan2(u[:, 1], u[:, 0]), tilt


def _base_step(moving: NDArray[np.float64], share: float = 0.03, most: int = 8) -> float:
    """The vertical step from the forward moves between consecutive points: their median, unless
    that is a multiple of the step (most points missing, as in a random subsample: one move in two
    or more spans several steps); then the smallest step ``median / m`` (``m <= most``) about which
    at least ``share`` of the moves cluster (within a quarter of it), refined as their median."""
    s = float(np.median(moving))
    for m in range(most, 1, -1):
        near = np.abs(moving - s / m) < 0.25 * s / m
        if near.mean() >= share:
            return float(np.median(moving[near]))
    return s


def _unfold_zenith(
    phi: NDArray[np.float64], lam: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """A full-circle profile passes the zenith: there the horizontal angle turns by 180 deg and the
    vertical one, from the zenith, goes back up.  Where the points do so (a half-turn of ``lam``
    between two points above the horizon: the sky about the zenith may have left no points), the
    far side of every line (after each half-turn of ``lam``, up to the next) is unfolded: ``phi ->
    -phi``, ``lam -> lam - pi``, so that each revolution stays one line with its rows in time order;
    returns the count of crossings."""
    dl = np.mod(np.diff(lam) + np.pi, 2 * np.pi) - np.pi
    half = np.abs(dl) > 0.5 * np.pi
    zenith = half & (phi[:-1] + phi[1:] < np.pi)
    if not zenith.any():
        return phi, lam, 0
    far = np.concatenate([[0], np.cumsum(half)]) % 2 == 1
    return np.where(far, -phi, phi), np.where(far, lam - np.pi, lam), int(zenith.sum())


def rebuild_grid(
    phi: ArrayLike,
    lam: ArrayLike,
    t: ArrayLike | None = None,
    *,
    lam_tol: float | None = None,
    gap_factor: float = 3.0,
    path: str | None = None,
) -> RebuiltGrid:
    """Scanning lines and rows of points given in scan order (see the module docstring).

    Parameters
    ----------
    phi, lam
        Vertical angle from the zenith and horizontal angle [rad] of each point, in the order the
        scanner measured them (file order, or sorted by time).
    t
        Time stamps [s] in the same order, or ``None``.
    lam_tol
        The horizontal jump [rad] that starts a new line (default: half the vertical step).
    gap_factor
        A time step longer than this many times the median time step starts a new line.
    path
        The file, for error messages.

    Returns
    -------
    RebuiltGrid
    """
    phi = np.asarray(phi, float)
    lam = np.asarray(lam, float)
    n = phi.size
    if n < 3:
        raise TlsnoiseError(f"only {n} point(s); expected a scan of lines to rebuild the grid", path=path)
    phi, lam, tilt = _level(phi, lam)
    phi, lam, n_zenith = _unfold_zenith(phi, lam)
    dphi = np.diff(phi)
    direction = float(np.sign(np.median(dphi))) or 1.0
    fwd = dphi * direction
    moving = fwd[fwd > 0]
    if moving.size == 0:
        raise TlsnoiseError(
            "cannot find a vertical angular step between consecutive points; expected the points in "
            "scan order (line after line, as the scanner measured them)",
            path=path,
        )
    step0 = _base_step(moving)
    tol = 0.5 * step0 if lam_tol is None else float(lam_tol)
    brk = fwd < -2.5 * step0
    brk |= _lam_jumps(lam, tol)
    if t is not None:
        dt = np.diff(np.asarray(t, float))
        dt_med = float(np.median(dt))
        if dt_med > 0:
            brk |= dt > gap_factor * dt_med
    starts = _segment_starts(brk, n)
    n_lines = starts.size
    seg = np.repeat(np.arange(n_lines), np.diff(np.concatenate([starts, [n]])))
    key = direction * phi
    ends = np.concatenate([starts[1:], [n]]) - 1
    # each line's own direction: a scanner whose mirror swings (lines alternately up and down)
    sgn = np.where(key[ends] < key[starts], -1.0, 1.0)
    step = step0
    for _ in range(4):  # steps counted with the step, the step refined from them: a first step some
        # % off (points missing at random: the moves' median between one and two steps) would count
        # long gaps wrong
        inc = np.maximum(1, np.rint(np.abs(fwd) / step)).astype(np.int64)
        inc = np.where(brk, 0, inc)
        cum = np.concatenate([[0], np.cumsum(inc)])
        local = cum - cum[starts][seg]  # steps counted from the first point of each line
        span_rows = local[ends].sum()
        new = float((sgn * (key[ends] - key[starts])).sum() / span_rows) if span_rows > 0 else step0
        if not (new > 0 and 0.5 * step0 < new < 2.0 * step0):
            new = step0
        if new == step:
            break
        step = new
    ref = float(key.min())
    # each line's phase on the common row axis, robustly from its counted rows, taken within half a
    # step of the lines' circular mean (the encoders' noise moves whole lines by a sizeable part of
    # a step on fine resolutions: wrapped about zero, a line near half a step would flip by a row);
    # then every point takes the row nearest its own angle: one miscounted step moves no other point
    phase = _median_by_group(key - ref - sgn[seg] * step * local, seg, n_lines)
    mean = _circular_mean(phase, step)
    phase = mean + (phase - mean) - step * np.rint((phase - mean) / step)
    row = np.rint((key - ref - phase[seg]) / step).astype(np.int64)
    row -= row.min()
    # columns: horizontal steps counted between the lines' median lam (one revolution each; a step
    # of 2 or more leaves the missing lines' columns empty)
    lam_line = _median_by_group(np.unwrap(lam), seg, n_lines)
    if n_lines > 1:
        dl = np.abs(np.diff(lam_line))
        line_step = float(np.median(dl))
        inc_col = np.maximum(1, np.rint(dl / line_step)) if line_step > 0 else np.ones(dl.size)
        col = np.concatenate([[0], np.cumsum(inc_col)]).astype(np.int64)
    else:
        line_step, col = 0.0, np.zeros(1, np.int64)
    line = col[seg].astype(np.int64)
    n_cols = int(col.max()) + 1
    n_rows = int(row.max()) + 1
    # one point per cell: a later point on an occupied cell is not placed
    flat = line * n_rows + row
    _, first = np.unique(flat, return_index=True)
    keep = np.zeros(n, bool)
    keep[first] = True
    unplaced = int(n - keep.sum())
    # not a scan's order: the cells taken twice would drop the points, or the lines are mere pieces
    if unplaced > MAX_UNPLACED * n or (n_lines > 1 and n < MIN_PER_LINE * n_lines):
        raise TlsnoiseError(
            f"{unplaced} of {n} points ({100 * unplaced / n:.0f} %) fall on grid cells already taken, "
            f"on {n_lines} lines of {n / n_lines:.1f} points on average: expected the points in scan order "
            "(line after line, as the scanner measured them; sorted by a time column where there is one), "
            "each line of several points (a single row, a horizontal profile, shows no vertical step), "
            "or row and column indices (columns row, line)",
            path=path,
        )
    row_out = np.where(keep, row, -1)
    line_out = np.where(keep, line, -1)
    empty = n_cols - n_lines
    notes = [
        f"grid rebuilt from the point order: {n_lines} lines (a new line where the vertical angle falls "
        f"back{', the time jumps' if t is not None else ''} or the horizontal angle jumps), "
        f"{n_rows} rows, vertical step {np.degrees(step):.6f} deg, horizontal step "
        f"{np.degrees(line_step):.6f} deg"
        + (f", {empty} empty column(s) where lines are missing" if empty else "")
        + f"; {unplaced} point(s) could not be placed"
        + (
            f"; the scanner's vertical axis is tilted by {np.degrees(tilt):.3f} deg from the file's z "
            "(the axis all the lines' planes hold): the angles taken about it"
            if tilt
            else ""
        )
        + (
            f"; {n_zenith} line(s) pass the zenith: each one line, its far side's vertical angle counted "
            "on past the zenith (the horizontal angle 180 deg on)"
            if n_zenith
            else ""
        )
    ]
    return RebuiltGrid(line_out, row_out, step, line_step, n_cols, n_rows, unplaced, notes)
