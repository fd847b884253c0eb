"""Polar residuals and residual series per scanning line (docs/method.md, steps 2-5).

Residuals in polar coordinates: with polar observations the Gauss-Helmert model gives
``v_r, v_phi, v_lam`` directly; with Cartesian observations they are back-transformed by the
corrected Eq. (3) of Kermarrec & Hartmann (2021), see :func:`cartesian_to_polar_residuals`.

Per line: the inlier residuals of each channel in time order.  Gap policies: ``keep`` (default): a
series runs along the line as long as no more than ``max_gap`` consecutive samples are missing; the
missing samples inside it stay gaps in time (NaN), which the estimators handle
(:mod:`tlsnoise.noise.missing`), so an isolated outlier or drop-out no longer cuts a line in two;
``split``: contiguous runs, each analysed on its own; ``concat``: all inliers of the line joined in
time order (the gaps then hide in the series).  Series need at least ``min_length`` observed samples.
Each series is centred (or linearly detrended) over its observed samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import cartesian_to_polar, wrap_angle

__all__ = [
    "CHANNELS",
    "MAX_GAP",
    "POLICIES",
    "LineSegment",
    "LineSeries",
    "cartesian_to_polar_residuals",
    "detrend",
    "line_series",
    "line_series_points",
]

from ..observations import CHANNELS

POLICIES = ("keep", "split", "concat")
MAX_GAP = 3  # samples: a longer run of missing samples ends a series (policy "keep")


def detrend(x: ArrayLike, kind: str = "constant", name: str | None = None) -> NDArray[np.float64]:
    """Remove the mean (``"constant"``) or a least-squares straight line (``"linear"``), last axis.

    Missing samples (NaN) stay NaN; the mean and the line are fitted to the observed ones."""
    x = np.asarray(x, float)
    if x.shape[-1] < 2:
        raise TlsnoiseError(f"a series needs at least 2 samples, got {x.shape[-1]}", field=name)
    if np.isnan(x).any():
        return _detrend_observed(x, kind)
    if kind == "constant":
        return x - x.mean(axis=-1, keepdims=True)
    if kind == "linear":
        n = x.shape[-1]
        t = np.arange(n) - (n - 1) / 2.0
        xc = x - x.mean(axis=-1, keepdims=True)
        slope = (xc * t).sum(axis=-1, keepdims=True) / (t * t).sum()
        return xc - slope * t
    raise TlsnoiseError(f"detrend must be 'constant' or 'linear', got {kind!r}", field="detrend")


def _detrend_observed(x: NDArray[np.float64], kind: str) -> NDArray[np.float64]:
    """:func:`detrend` over the observed samples of series with NaN."""
    obs = ~np.isnan(x)
    k = np.maximum(obs.sum(axis=-1, keepdims=True), 1)
    xc = x - np.where(obs, x, 0.0).sum(axis=-1, keepdims=True) / k
    if kind == "constant":
        return xc
    if kind == "linear":
        t = np.broadcast_to(np.arange(x.shape[-1], dtype=float), x.shape)
        tc = np.where(obs, t - np.where(obs, t, 0.0).sum(axis=-1, keepdims=True) / k, 0.0)
        num = (np.where(obs, xc, 0.0) * tc).sum(axis=-1, keepdims=True)
        slope = num / np.maximum((tc * tc).sum(axis=-1, keepdims=True), 1e-300)
        return xc - slope * tc
    raise TlsnoiseError(f"detrend must be 'constant' or 'linear', got {kind!r}", field="detrend")


def cartesian_to_polar_residuals(xyz: ArrayLike, v: ArrayLike) -> NDArray[np.float64]:
    """Polar residuals from Cartesian points and residuals, corrected Eq. (3) (docs/method.md, steps 2-6).

    ``v_lam = wrap(atan2(y + v_y, x + v_x) - atan2(y, x))``,
    ``v_phi = atan2(|(x+v_x, y+v_y)|, z + v_z) - atan2(|(x, y)|, z)``, ``v_r = |P + v| - |P|``.
    Returns ``(..., 3)`` as ``(v_r, v_phi, v_lam)``.
    """
    p = np.asarray(xyz, float)
    q = p + np.asarray(v, float)
    r0, phi0, lam0 = cartesian_to_polar(p)
    r1, phi1, lam1 = cartesian_to_polar(q)
    return np.stack([r1 - r0, phi1 - phi0, wrap_angle(lam1 - lam0)], axis=-1)


@dataclass(frozen=True)
class LineSegment:
    """One residual series: a run of inliers of one scanning line.

    ``rows`` are the rows of its observed samples; ``values`` hold one value per row of
    ``row_start .. row_stop - 1`` for the ``keep`` policy (NaN where a sample is missing), one per
    observed sample otherwise."""

    column: int
    segment: int
    row_start: int
    row_stop: int  # exclusive
    rows: NDArray[np.int64]
    values: dict[str, NDArray[np.float64]]

    @property
    def n(self) -> int:
        """Observed samples."""
        return int(self.rows.size)

    @property
    def length(self) -> int:
        """Samples of the series on its time axis (with the missing ones)."""
        return int(next(iter(self.values.values())).size) if self.values else self.n

    @property
    def n_missing(self) -> int:
        """Missing samples inside the series."""
        return self.length - self.n


@dataclass(frozen=True)
class LineSeries:
    """All residual series of a scan, with what was skipped."""

    segments: list[LineSegment]
    policy: str
    min_length: int
    detrend: str
    n_lines: int
    skipped: dict[str, int] = field(default_factory=dict)
    max_gap: int = MAX_GAP

    def channel(self, name: str) -> list[NDArray[np.float64]]:
        """The series of one channel, in segment order."""
        return [s.values[name] for s in self.segments]

    @property
    def lengths(self) -> NDArray[np.int64]:
        """Samples of each series on its time axis (missing ones included: what the estimators'
        frequencies depend on)."""
        return np.array([s.length for s in self.segments], np.int64)

    @property
    def n_missing(self) -> NDArray[np.int64]:
        """Missing samples inside each series."""
        return np.array([s.n_missing for s in self.segments], np.int64)

    @property
    def columns(self) -> NDArray[np.int64]:
        return np.array([s.column for s in self.segments], np.int64)

    def summary(self) -> dict:
        """Counts and lengths of the series, the gap policy and the skipped lines (``result.json``
        ``series``)."""
        lens = self.lengths
        miss = self.n_missing
        return {
            "policy": self.policy,
            "max_gap": self.max_gap if self.policy == "keep" else None,
            "min_length": self.min_length,
            "detrend": self.detrend,
            "n_lines": self.n_lines,
            "n_lines_used": int(np.unique(self.columns).size) if lens.size else 0,
            "n_segments": int(lens.size),
            "length_min": int(lens.min()) if lens.size else 0,
            "length_median": float(np.median(lens)) if lens.size else 0.0,
            "length_max": int(lens.max()) if lens.size else 0,
            "n_missing": int(miss.sum()),
            "n_segments_with_gaps": int((miss > 0).sum()),
            "skipped": dict(self.skipped),
        }


def line_series(
    residuals: dict[str, NDArray[np.float64]],
    inliers: NDArray[np.bool_],
    policy: str = "keep",
    min_length: int = 128,
    detrend_kind: str = "constant",
    max_gap: int = MAX_GAP,
) -> LineSeries:
    """Residual series per line from residual grids ``{channel: (n_cols, n_rows)}`` and the inlier mask.

    Parameters
    ----------
    residuals
        Grids of residuals per channel (values outside ``inliers`` are ignored).
    inliers
        ``(n_cols, n_rows)`` cells that take part.
    policy, min_length, detrend_kind, max_gap
        See :func:`line_series_points`.
    """
    inliers = np.asarray(inliers, bool)
    cols, rows = np.nonzero(inliers)
    values = {ch: g[cols, rows] for ch, g in residuals.items()}
    return line_series_points(cols, rows, values, inliers.shape[0], policy, min_length, detrend_kind, max_gap)


AUTO_LENGTHS = (128, 64, 32)  # the shortest series length chosen from the data: one of these


def choose_min_length(lengths: NDArray[np.int64], n: NDArray[np.int64], share: float = 0.8) -> int:
    """The shortest series length for ``min_length="auto"``: the largest of 128, 64, 32 that keeps
    at least ``share`` of the observed samples (series of ``lengths`` on their time axis holding
    ``n`` observed samples each; from the series of at least 32), 32 where none does.  128 samples
    give every estimator its full band; real target exports hold ~100-point lines at 20 m, and the
    source model needs 32 (its mean and 15 frequencies)."""
    lengths, n = np.asarray(lengths), np.asarray(n)
    total = float(n.sum())
    for c in AUTO_LENGTHS:
        if total > 0 and float(n[lengths >= c].sum()) >= share * total:
            return c
    return AUTO_LENGTHS[-1]


def line_series_points(
    cols: NDArray[np.integer],
    rows: NDArray[np.integer],
    values: dict[str, NDArray[np.float64]],
    n_cols: int,
    policy: str = "keep",
    min_length: int = 128,
    detrend_kind: str = "constant",
    max_gap: int = MAX_GAP,
) -> LineSeries:
    """Residual series per line from compact inliers: grid cells sorted by column, then row.

    Parameters
    ----------
    cols, rows
        Grid cell of each inlier, in line-major (time) order.
    values
        ``{channel: (m,) residuals}`` of the inliers.
    n_cols
        Number of lines of the scan (for the count of lines without inliers).
    policy
        ``"keep"``: runs along a line with at most ``max_gap`` consecutive missing rows between two
        inliers; the missing rows stay in the series as NaN (gaps in time, handled by the
        estimators: :mod:`tlsnoise.noise.missing`).  ``"split"``: contiguous runs.  ``"concat"``:
        all inliers of the line joined (gaps then hide in the series; the time index is not
        uniform).
    min_length
        Fewest observed samples of a series kept; shorter runs and lines are skipped and counted.
    detrend_kind
        ``"constant"`` (centre) or ``"linear"``, over the observed samples.
    max_gap
        Longest run of missing samples kept inside a series (``keep``); a longer one ends it.
    """
    if policy not in POLICIES:
        raise TlsnoiseError(f"gap policy must be one of {', '.join(POLICIES)}; got {policy!r}", field="gaps")
    if min_length < 8:
        raise TlsnoiseError(f"min_length must be >= 8, got {min_length}", field="min_length")
    if not 0 <= int(max_gap):
        raise TlsnoiseError(f"max_gap must be >= 0, got {max_gap}", field="max_gap")
    cols = np.asarray(cols, np.int64)
    rows = np.asarray(rows, np.int64)
    m = cols.size
    if m > 1 and np.any((np.diff(cols) < 0) | ((np.diff(cols) == 0) & (np.diff(rows) <= 0))):
        raise TlsnoiseError("inliers must be sorted by column, then row", field="rows")
    new_line = np.flatnonzero(np.diff(cols) != 0) + 1
    line_start = np.concatenate([[0], new_line]) if m else np.zeros(0, np.int64)
    line_stop = np.concatenate([new_line, [m]]) if m else np.zeros(0, np.int64)
    n_lines = int(line_start.size)
    segs: list[LineSegment] = []
    skipped = {"lines_without_inliers": int(n_cols - n_lines), "short_runs": 0, "short_lines": 0}
    if policy in ("split", "keep"):
        step = 1 if policy == "split" else int(max_gap) + 1
        brk = np.flatnonzero((np.diff(cols) != 0) | (np.diff(rows) > step)) + 1
        starts = np.concatenate([[0], brk]) if m else np.zeros(0, np.int64)
        stops = np.concatenate([brk, [m]]) if m else np.zeros(0, np.int64)
        long = (stops - starts) >= min_length
        skipped["short_runs"] = int((~long).sum())
        used = np.unique(cols[starts[long]])
        skipped["short_lines"] = n_lines - int(used.size)
        seg_no: dict[int, int] = {}
        for a, b in zip(starts[long].tolist(), stops[long].tolist(), strict=True):
            c = int(cols[a])
            k = seg_no.get(c, 0)
            seg_no[c] = k + 1
            r0, r1 = int(rows[a]), int(rows[b - 1]) + 1
            if r1 - r0 == b - a:  # no sample missing
                vals = {ch: detrend(v[a:b], detrend_kind, ch) for ch, v in values.items()}
                segs.append(LineSegment(c, k, r0, r1, np.arange(r0, r1), vals))
                continue
            at = rows[a:b] - r0
            vals = {}
            for ch, v in values.items():
                full = np.full(r1 - r0, np.nan)
                full[at] = v[a:b]
                vals[ch] = detrend(full, detrend_kind, ch)
            segs.append(LineSegment(c, k, r0, r1, rows[a:b].copy(), vals))
    else:
        for a, b in zip(line_start.tolist(), line_stop.tolist(), strict=True):
            if b - a < min_length:
                skipped["short_lines"] += 1
                continue
            vals = {ch: detrend(v[a:b], detrend_kind, ch) for ch, v in values.items()}
            segs.append(
                LineSegment(int(cols[a]), 0, int(rows[a]), int(rows[b - 1]) + 1, rows[a:b].copy(), vals)
            )
    return LineSeries(segs, policy, int(min_length), detrend_kind, n_lines, skipped, int(max_gap))
