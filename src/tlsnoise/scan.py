"""The scan model: a grid of scanning lines (columns) x rows (docs/method.md, step 1).

Arrays are stored line-major, ``(n_cols, n_rows)``, so that the last axis is time within a line and
everything downstream can work with ``axis=-1``.  Column ``j`` is one vertical scanning line; row ``i``
is the time index of a cell within its line (invalid cells keep their place, so gaps in time are real
gaps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import TlsnoiseError
from .geometry.polar import cartesian_to_polar

__all__ = ["Scan", "ScanMeta"]


@dataclass
class ScanMeta:
    """Where a scan comes from and how it was taken.

    Attributes
    ----------
    source
        Path of the file it was read from (or a description).
    format
        ``"ptx"``, ``"e57"``, ``"las"``, ``"text"``, ``"npz"`` or ``"simulated"``.
    index
        Index of the scan inside a multi-scan file.
    scanner_position, scanner_axes, transform
        Pose from the file header: position (3,), axes (3, 3) as rows X, Y, Z, and the 4x4 matrix mapping
        scanner-frame points to the registered frame (column-vector convention, translation in the last
        column).
    f_laser_hz, preset
        Laser measuring frequency and preset key, when known.
    structured
        False when the file had no grid and the reader had to build one.
    line_structure
        ``"file"`` (scan lines from the file's grid), ``"reconstructed"`` (from time stamps and angle
        jumps, LAS) or ``"lost"`` (no way to know the lines: points kept in file order).
    notes
        Human-readable remarks from the reader (e.g. swapped header lines detected).
    time_stamps
        Optional per-cell time [s], ``(n_cols, n_rows)``, NaN where unknown.
    """

    source: str = ""
    format: str = ""
    index: int = 0
    scanner_position: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    scanner_axes: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    transform: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    f_laser_hz: float | None = None
    preset: str | None = None
    structured: bool = True
    line_structure: str = "file"
    notes: list[str] = field(default_factory=list)
    time_stamps: NDArray[np.float64] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The metadata as plain JSON values."""
        return {
            "source": self.source,
            "format": self.format,
            "index": self.index,
            "scanner_position": self.scanner_position.tolist(),
            "scanner_axes": self.scanner_axes.tolist(),
            "transform": self.transform.tolist(),
            "f_laser_hz": self.f_laser_hz,
            "preset": self.preset,
            "structured": self.structured,
            "line_structure": self.line_structure,
            "notes": list(self.notes),
        }


@dataclass
class Scan:
    """A structured TLS scan.

    Parameters
    ----------
    xyz
        ``(n_cols, n_rows, 3)`` Cartesian coordinates in the scanner frame [m]; ignored where invalid.
    valid
        ``(n_cols, n_rows)`` bool, False where the scanner recorded no return.
    intensity
        ``(n_cols, n_rows)`` intensity (as in the file), NaN where unknown.
    rgb
        Optional ``(n_cols, n_rows, 3)`` uint8 colours.
    meta
        :class:`ScanMeta`.
    """

    xyz: NDArray[np.float64]
    valid: NDArray[np.bool_]
    intensity: NDArray[np.float64]
    rgb: NDArray[np.uint8] | None = None
    meta: ScanMeta = field(default_factory=ScanMeta)

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz, dtype=float)
        self.valid = np.asarray(self.valid, dtype=bool)
        self.intensity = np.asarray(self.intensity, dtype=float)
        if self.xyz.ndim != 3 or self.xyz.shape[-1] != 3:
            raise TlsnoiseError(f"xyz must have shape (n_cols, n_rows, 3), got {self.xyz.shape}")
        if self.valid.shape != self.xyz.shape[:2] or self.intensity.shape != self.xyz.shape[:2]:
            raise TlsnoiseError("valid and intensity must have shape (n_cols, n_rows)")
        if self.rgb is not None:
            self.rgb = np.asarray(self.rgb, dtype=np.uint8)
            if self.rgb.shape != self.xyz.shape:
                raise TlsnoiseError("rgb must have shape (n_cols, n_rows, 3)")

    # -- shape -----------------------------------------------------------------------------------
    @property
    def n_cols(self) -> int:
        """Number of scanning lines."""
        return int(self.xyz.shape[0])

    @property
    def n_rows(self) -> int:
        """Number of cells per line."""
        return int(self.xyz.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_cols, self.n_rows)

    @property
    def n_valid(self) -> int:
        return int(self.valid.sum())

    # -- derived observations --------------------------------------------------------------------
    @cached_property
    def _polar(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        r, phi, lam = cartesian_to_polar(self.xyz)
        inv = ~self.valid
        for a in (r, phi, lam):
            a[inv] = np.nan
        return r, phi, lam

    @property
    def r(self) -> NDArray[np.float64]:
        """Range [m], NaN where invalid."""
        return self._polar[0]

    @property
    def phi(self) -> NDArray[np.float64]:
        """Vertical angle from the zenith [rad], NaN where invalid."""
        return self._polar[1]

    @property
    def lam(self) -> NDArray[np.float64]:
        """Horizontal angle [rad], NaN where invalid."""
        return self._polar[2]

    @property
    def time_index(self) -> NDArray[np.int64]:
        """Time index of each cell within its line (its row index), ``(n_cols, n_rows)``."""
        return np.broadcast_to(np.arange(self.n_rows), self.shape)

    def time(self) -> NDArray[np.float64] | None:
        """Time of each cell within its line [s] (row index / f_laser), or the file's time stamps."""
        if self.meta.time_stamps is not None:
            return self.meta.time_stamps
        if self.meta.f_laser_hz is None:
            return None
        return self.time_index / self.meta.f_laser_hz

    # -- summaries -------------------------------------------------------------------------------
    def angular_steps(self) -> tuple[float, float]:
        """Median vertical and horizontal angular step [rad] between neighbouring valid cells."""
        phi, lam = self.phi, self.lam
        dv = np.abs(np.diff(phi, axis=1))
        dh = np.abs(np.angle(np.exp(1j * np.diff(lam, axis=0))))
        v = float(np.nanmedian(dv)) if np.isfinite(dv).any() else float("nan")
        h = float(np.nanmedian(dh)) if np.isfinite(dh).any() else float("nan")
        return v, h

    def points(self) -> NDArray[np.float64]:
        """The valid points, ``(n_valid, 3)``, in line-major (time) order."""
        return self.xyz[self.valid]

    def subset(self, cols: slice | None = None, rows: slice | None = None) -> Scan:
        """A window of columns and rows (copies the arrays)."""
        cols = cols or slice(None)
        rows = rows or slice(None)
        ts = self.meta.time_stamps
        meta = ScanMeta(**{**self.meta.__dict__, "notes": list(self.meta.notes)})
        meta.time_stamps = None if ts is None else ts[cols, rows].copy()
        return Scan(
            self.xyz[cols, rows].copy(),
            self.valid[cols, rows].copy(),
            self.intensity[cols, rows].copy(),
            None if self.rgb is None else self.rgb[cols, rows].copy(),
            meta,
        )


def summarize(scan: Scan) -> dict[str, Any]:
    """What ``tlsnoise info`` prints: format, grid, valid points, steps, ranges, likely preset, time."""
    v_step, h_step = scan.angular_steps()
    r = scan.r[scan.valid]
    rng = (float(r.min()), float(r.max())) if r.size else (None, None)
    out = summary_dict(scan.meta, scan.n_cols, scan.n_rows, scan.n_valid, v_step, h_step, rng)
    out.update(extent_dict(extents(scan)))
    return out


def extents(scan: Scan) -> NDArray[np.float64] | None:
    """``(2, 5)``: minima (row 0) and maxima (row 1) of x, y, z [m], phi and lam [rad] over the
    valid cells, or None without any."""
    if not scan.valid.any():
        return None
    p = scan.xyz[scan.valid]
    phi, lam = scan.phi[scan.valid], scan.lam[scan.valid]
    lo = np.array([*p.min(axis=0), phi.min(), lam.min()])
    hi = np.array([*p.max(axis=0), phi.max(), lam.max()])
    return np.stack([lo, hi])


def merge_extents(a: NDArray[np.float64] | None, b: NDArray[np.float64] | None) -> NDArray[np.float64] | None:
    """The extents of two parts of a scan together (blocks of a streamed file)."""
    if a is None or b is None:
        return b if a is None else a
    return np.stack([np.minimum(a[0], b[0]), np.maximum(a[1], b[1])])


def extent_dict(e: NDArray[np.float64] | None) -> dict[str, Any]:
    """The extents as summary fields (to choose a region: ``--box`` in metres, ``--lam``/``--phi``)."""
    if e is None:
        return {}
    lo, hi = e
    return {
        "xyz_min_m": lo[:3].tolist(),
        "xyz_max_m": hi[:3].tolist(),
        "phi_range_rad": [float(lo[3]), float(hi[3])],
        "lam_range_rad": [float(lo[4]), float(hi[4])],
    }


def summary_dict(
    meta: ScanMeta,
    n_cols: int,
    n_rows: int,
    n_valid: int,
    v_step: float,
    h_step: float,
    range_min_max: tuple[float | None, float | None],
) -> dict[str, Any]:
    """The summary of :func:`summarize` from its ingredients (a streamed file has no grid in memory)."""
    from .presets import guess_preset

    preset = None
    f_laser = meta.f_laser_hz
    if meta.preset:
        preset = meta.preset
    else:
        g = guess_preset(v_step)
        if g is not None:
            preset = g.key
            f_laser = f_laser or g.f_laser_hz
    ts = meta.time_stamps
    if ts is not None and np.isfinite(ts).any():
        time_span = float(np.nanmax(ts) - np.nanmin(ts))
        time_source = "time stamps"
    elif f_laser:
        time_span = (n_rows - 1) / f_laser
        time_source = "rows / f_laser (per line)"
    else:
        time_span, time_source = None, None
    return {
        "source": meta.source,
        "format": meta.format,
        "index": meta.index,
        "n_cols": n_cols,
        "n_rows": n_rows,
        "n_cells": n_cols * n_rows,
        "n_valid": n_valid,
        "structured": meta.structured,
        "line_structure": meta.line_structure,
        "vertical_step_rad": v_step,
        "horizontal_step_rad": h_step,
        "range_min_m": range_min_max[0],
        "range_max_m": range_min_max[1],
        "likely_preset": preset,
        "f_laser_hz": f_laser,
        "time_span_s": time_span,
        "time_source": time_source,
        "notes": list(meta.notes),
    }
