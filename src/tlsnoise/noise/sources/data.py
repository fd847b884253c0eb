"""The misclosures of one or several targets as segments (runs along the lines; a segment may hold
missing samples, gaps in time that its spectrum accounts for: :mod:`tlsnoise.noise.missing`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ...errors import TlsnoiseError
from .params import MAX_POINTS, MIN_SEGMENT


@dataclass(frozen=True)
class SourceData:
    """Misclosures and condition Jacobians of the inliers, by contiguous segment of a line.

    Attributes
    ----------
    w
        ``(m,)`` misclosures ``n^T P(l_i) - d`` [m], segment after segment, in time order.
    B
        ``(m, 3)`` condition Jacobian ``(B_r, B_phi, B_lam)`` [1, m/rad, m/rad].
    starts, lengths
        ``(k,)`` first index in ``w`` and number of samples of each segment.
    target
        ``(k,)`` target index of each segment.
    log_inc
        ``(m,)`` ``log(1 / cos alpha)`` of the incidence angle.
    log_int
        ``(m,)`` ``log I`` (raw; :func:`fit_sources` centres it on the median of all targets and
        leaves it out when it does not vary) or ``None`` when some point has no positive intensity.
    names
        One name per target.
    pos, spans
        With gaps: ``(m,)`` time index of every sample within its segment and ``(k,)`` the
        segments' lengths on the time axis (missing samples included); ``None`` when every segment
        is contiguous.
    col, row0
        ``(k,)`` line (column of the scan) and first row of every segment (``None``: every segment a
        line of its own, starting at row 0).
    scan, scan_keys
        ``(k,)`` index of the scan each segment lies in, into ``scan_keys`` (one key per scan: targets
        of the same scan share its lines).
    projected
        The misclosures are residuals of a plane fitted to the same points (its level and slope
        across the lines of each target are out of the line means; the likelihood allows for it).
    """

    w: NDArray[np.float64]
    B: NDArray[np.float64]
    starts: NDArray[np.int64]
    lengths: NDArray[np.int64]
    target: NDArray[np.int64]
    log_inc: NDArray[np.float64]
    log_int: NDArray[np.float64] | None
    names: tuple[str, ...] = ()
    pos: NDArray[np.int64] | None = None
    spans: NDArray[np.int64] | None = None
    col: NDArray[np.int64] | None = None
    row0: NDArray[np.int64] | None = None
    scan: NDArray[np.int64] | None = None
    scan_keys: tuple[str, ...] = ()
    projected: bool = True

    @property
    def m(self) -> int:
        return int(self.w.size)

    @property
    def span(self) -> NDArray[np.int64]:
        """Length of every segment on its time axis (``lengths`` when no segment has gaps)."""
        return self.lengths if self.spans is None else self.spans

    @property
    def lines(self) -> NDArray[np.int64]:
        """``(k,)`` line of every segment (its column; the segment's index without line numbers)."""
        return self.col if self.col is not None else np.arange(self.lengths.size, dtype=np.int64)

    @property
    def scans(self) -> NDArray[np.int64]:
        """``(k,)`` scan index of every segment (0 without scan indices)."""
        return self.scan if self.scan is not None else np.zeros(self.lengths.size, np.int64)

    @cached_property
    def line_id(self) -> NDArray[np.int64]:
        """``(k,)`` one integer per physical line (scan and column): segments of one line share it."""
        key = self.scans.astype(np.int64) * (int(self.lines.max(initial=0)) + 1) + self.lines
        return np.unique(key, return_inverse=True)[1].astype(np.int64)

    @cached_property
    def seg(self) -> NDArray[np.int64]:
        """Segment index of every sample (computed once: the fit's every evaluation uses it)."""
        return np.repeat(np.arange(self.lengths.size), self.lengths)

    @cached_property
    def B_r2(self) -> NDArray[np.float64]:
        """``B_r^2`` of every sample."""
        return self.B[:, 0] ** 2

    def subset(self, keep: NDArray[np.bool_]) -> SourceData:
        """The segments where ``keep`` is true."""
        idx = np.concatenate(
            [np.arange(a, a + n) for a, n in zip(self.starts[keep], self.lengths[keep], strict=True)]
        )
        lengths = self.lengths[keep]
        starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
        return SourceData(
            self.w[idx],
            self.B[idx],
            starts,
            lengths,
            self.target[keep],
            self.log_inc[idx],
            None if self.log_int is None else self.log_int[idx],
            self.names,
            None if self.pos is None else self.pos[idx],
            None if self.spans is None else self.spans[keep],
            None if self.col is None else self.col[keep],
            None if self.row0 is None else self.row0[keep],
            None if self.scan is None else self.scan[keep],
            self.scan_keys,
            self.projected,
        )


def source_data(
    cols: ArrayLike,
    rows: ArrayLike,
    w: ArrayLike,
    B: ArrayLike,
    intensity: ArrayLike | None = None,
    min_length: int = MIN_SEGMENT,
    name: str = "",
    max_gap: int = 0,
    scan_key: str | None = None,
    projected: bool = True,
) -> SourceData:
    """Cut the inliers of one target into segments of lines.

    Parameters
    ----------
    cols, rows
        Line (column) and row (time index) of each inlier, sorted by line, then row.
    w, B
        Misclosure and condition Jacobian of each inlier.
    intensity
        Intensity of each inlier (``None``, NaN or constant: no intensity model).
    min_length
        Fewest observed samples of a segment used (shorter runs carry too few frequencies).
    max_gap
        Longest run of missing rows kept inside a segment (0: contiguous segments); the residual
        series' ``--max-gap`` (:func:`tlsnoise.extraction.residuals.line_series_points`).
    scan_key
        Names the scan the target lies in: targets of one scan (the same key) share its lines
        (default: the target's own scan, ``name``).
    projected
        ``w`` are the misclosures at a plane fitted to these points (``False``: at a known plane).
    """
    cols = np.asarray(cols, np.int64)
    rows = np.asarray(rows, np.int64)
    w = np.asarray(w, float)
    B = np.asarray(B, float)
    if not (cols.shape == rows.shape == w.shape and B.shape == (w.size, 3)):
        raise TlsnoiseError("cols, rows, w must have one entry per point and B three", field="B")
    if min_length < 8:
        raise TlsnoiseError(f"min_length must be >= 8, got {min_length}", field="min_length")
    if max_gap < 0:
        raise TlsnoiseError(f"max_gap must be >= 0, got {max_gap}", field="max_gap")
    brk = np.flatnonzero((np.diff(cols) != 0) | (np.diff(rows) > int(max_gap) + 1)) + 1
    a = np.r_[0, brk].astype(np.int64)
    n = np.diff(np.r_[a, w.size]).astype(np.int64)
    keep = n >= min_length
    if not keep.any():
        raise TlsnoiseError(
            f"no run of at least {min_length} samples along a line (gaps of at most {max_gap} missing "
            "samples inside it): the source model needs whole lines of the target (enlarge the region)",
            field="min_length",
        )
    idx = np.concatenate([np.arange(s, s + k) for s, k in zip(a[keep], n[keep], strict=True)])
    lengths = n[keep]
    first = np.repeat(rows[a[keep]], lengths)
    pos = rows[idx] - first
    spans = rows[a[keep] + lengths - 1] - rows[a[keep]] + 1
    gapped = bool(np.any(spans != lengths))
    starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
    Bk = B[idx]
    cosa = np.clip(np.abs(Bk[:, 0]), 1e-6, 1.0)
    log_int = None  # raw log intensities: centred and judged over all targets (normalise_intensity)
    if intensity is not None:
        inten = np.asarray(intensity, float)[idx]
        if np.all(np.isfinite(inten)) and np.all(inten > 0):
            log_int = np.log(inten)
    return SourceData(
        w[idx],
        Bk,
        starts,
        lengths,
        np.zeros(lengths.size, np.int64),
        -np.log(cosa),
        log_int,
        (name,),
        pos if gapped else None,
        spans.astype(np.int64) if gapped else None,
        cols[a[keep]],
        rows[a[keep]],
        np.zeros(lengths.size, np.int64),
        (name if scan_key is None else scan_key,),
        projected,
    )


def plane_source_data(
    plane: Any,
    min_length: int = MIN_SEGMENT,
    name: str = "",
    max_gap: int = 0,
    scan_key: str | None = None,
) -> SourceData:
    """The misclosures of a :class:`~tlsnoise.extraction.target.PlaneAnalysis` as segments for the
    source model (:func:`source_data`)."""
    mc = plane.misclosures
    if mc is None:
        raise TlsnoiseError("this plane analysis kept no misclosures", field="sources")
    return source_data(mc.cols, mc.rows, mc.w, mc.B, mc.intensity, min_length, name, max_gap, scan_key)


def combine(parts: list[SourceData]) -> SourceData:
    """The segments of several targets in one data set (one instrument model for all); targets whose
    scans have the same key (:func:`source_data`) share that scan's lines."""
    if not parts:
        raise TlsnoiseError("no target", field="targets")
    offs = np.cumsum([0] + [p.m for p in parts])
    keys: list[str] = []
    scans = []
    for j, p in enumerate(parts):
        own = p.scan_keys or (f"#{j}",)
        for k in own:
            if k not in keys:
                keys.append(k)
        scans.append(np.array([keys.index(k) for k in own], np.int64)[p.scans])
    has_int = all(p.log_int is not None for p in parts)
    gapped = any(p.pos is not None for p in parts)
    return SourceData(
        np.concatenate([p.w for p in parts]),
        np.concatenate([p.B for p in parts]),
        np.concatenate([p.starts + o for p, o in zip(parts, offs[:-1], strict=True)]),
        np.concatenate([p.lengths for p in parts]),
        np.concatenate([p.target + sum(len(q.names) for q in parts[:i]) for i, p in enumerate(parts)]),
        np.concatenate([p.log_inc for p in parts]),
        np.concatenate([p.log_int for p in parts]) if has_int else None,
        tuple(nm for p in parts for nm in p.names),
        np.concatenate([p.pos if p.pos is not None else _contiguous_pos(p) for p in parts])
        if gapped
        else None,
        np.concatenate([p.span for p in parts]) if gapped else None,
        np.concatenate([p.lines for p in parts]),
        np.concatenate([p.row0 if p.row0 is not None else np.zeros(p.lengths.size, np.int64) for p in parts]),
        np.concatenate(scans),
        tuple(keys),
        all(p.projected for p in parts),
    )


def _contiguous_pos(p: SourceData) -> NDArray[np.int64]:
    """Time index of every sample within its segment for contiguous segments."""
    return np.arange(p.m) - np.repeat(p.starts, p.lengths)


def normalise_intensity(data: SourceData, spread_min: float = 0.01) -> SourceData:
    """``log_int`` as ``log(I / I_median)`` over all targets, or ``None`` when the intensities do not
    vary (SD of ``log I`` at most ``spread_min``) or some target has none."""
    from dataclasses import replace

    if data.log_int is None:
        return data
    li = data.log_int - np.median(data.log_int)
    return replace(data, log_int=li if float(np.std(li)) > spread_min else None)


def thin(data: SourceData, max_points: int = MAX_POINTS) -> SourceData:
    """At most ``max_points`` samples: whole segments, evenly spread over the data."""
    if data.m <= max_points:
        return data
    k = data.lengths.size
    step = data.m / max_points
    keep = np.zeros(k, bool)
    keep[np.unique(np.floor(np.arange(0, k, step)).astype(int))] = True
    return data.subset(keep)
