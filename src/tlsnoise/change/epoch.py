"""An epoch's points as change detection needs them: coordinates in the common (registered) frame,
the polar observations in the scanner's frame, each point's scanning line and time index, and the
pose's rotation (:mod:`tlsnoise.model.cartesian`); core points on a grid."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..scan import Scan

__all__ = ["EpochPoints", "check_lines", "epoch_points", "grid_corepoints", "line_samples", "read_corepoints"]


@dataclass(frozen=True)
class EpochPoints:
    """The valid points of one scan.

    Attributes
    ----------
    xyz
        ``(m, 3)`` coordinates in the registered frame (the file's pose applied) [m].
    r, phi, lam
        ``(m,)`` polar observations in the scanner's own frame [m, rad].
    line, row
        ``(m,)`` scanning line (column of the grid) and time index within it (row).
    intensity
        ``(m,)`` intensity as in the file (NaN where unknown).
    rotation, origin
        The pose: ``(3, 3)`` rotation and ``(3,)`` scanner position in the registered frame.
    source
        Where the scan comes from (file name).
    """

    xyz: NDArray[np.float64]
    r: NDArray[np.float64]
    phi: NDArray[np.float64]
    lam: NDArray[np.float64]
    line: NDArray[np.int64]
    row: NDArray[np.int64]
    intensity: NDArray[np.float64]
    rotation: NDArray[np.float64]
    origin: NDArray[np.float64]
    source: str = ""

    @property
    def m(self) -> int:
        return int(self.r.size)


def epoch_points(scan: Scan) -> EpochPoints:
    """The valid points of ``scan`` in its registered frame (``meta.transform``)."""
    if not isinstance(scan, Scan):
        raise TlsnoiseError(
            f"expected a Scan (tlsnoise.io.read_scan(path)), got {type(scan).__name__}", field="scan"
        )
    if scan.n_valid < 3:
        raise TlsnoiseError("the scan holds fewer than 3 valid points", path=scan.meta.source, field="scan")
    T = np.asarray(scan.meta.transform, float)
    R, t = T[:3, :3], T[:3, 3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
        raise TlsnoiseError(
            "the scan's pose is not a rotation and a translation (its 3 x 3 part is not orthonormal)",
            path=scan.meta.source,
            field="transform",
        )
    v = scan.valid
    line, row = np.nonzero(v)  # the order of the boolean selections below: line after line
    p = scan.xyz[v]
    return EpochPoints(
        p if _identity(R, t) else p @ R.T + t,
        scan.r[v],
        scan.phi[v],
        scan.lam[v],
        line.astype(np.int64),
        row.astype(np.int64),
        scan.intensity[v],
        R,
        t.copy(),
        scan.meta.source,
    )


def _identity(R: NDArray[np.float64], t: NDArray[np.float64]) -> bool:
    return bool(np.array_equal(R, np.eye(3)) and not np.any(t))


def grid_corepoints(xyz: NDArray[np.float64], spacing: float) -> NDArray[np.float64]:
    """Core points on a grid: the centroid of the points in each cube of edge ``spacing`` [m] that
    holds at least two (in the order of the cubes; deterministic).  Such a centroid is not itself a
    point of the cloud, so no point lies exactly on the boundary of two of py4dgeo's cylinder slabs
    (:mod:`tlsnoise.change.cylinders`)."""
    if not (np.isfinite(spacing) and spacing > 0):
        raise TlsnoiseError(
            f"the core-point spacing must be a number > 0 [m], got {spacing}", field="spacing"
        )
    lo = xyz.min(axis=0)
    cell = np.floor((xyz - lo) / spacing)
    if not np.all(cell < 2.0**62):  # a spacing far below the points' extent: no cube of two points
        cell = np.zeros((0, 3))
    cell = cell.astype(np.int64)
    _, inverse, counts = np.unique(cell, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    out = np.zeros((counts.size, 3))
    for k in range(3):
        out[:, k] = np.bincount(inverse, xyz[:, k], minlength=counts.size)
    if not np.any(counts > 1):
        raise TlsnoiseError(
            f"no cube of {spacing:g} m holds two points of the first epoch: no core point; expected a "
            "core-point spacing of at least the point spacing",
            field="spacing",
        )
    return (out / counts[:, None])[counts > 1]  # a cube of one point: its centroid is that point


def read_corepoints(path: str) -> NDArray[np.float64]:
    """Core points from a file: ``.npz`` (an ``xyz`` array ``(k, 3)`` or ``x``, ``y``, ``z``),
    ``.las``/``.laz`` (their coordinates) or text: columns separated by spaces, tabs, commas or
    semicolons (with semicolons a comma is the decimal mark), lines starting with ``#`` or ``//``
    skipped; a first line of names picks the columns ``x``, ``y``, ``z`` (any case), else the
    first three columns are x, y, z."""
    import os
    from pathlib import Path

    from ..io import check_file

    if not isinstance(path, str | bytes | os.PathLike):
        raise TlsnoiseError(f"expected a file name, got {type(path).__name__}", field="corepoints")
    path = os.fsdecode(path)
    check_file(path, "a core-point file")
    ext = Path(path).suffix.lower()
    try:
        if ext == ".npz":
            with np.load(path) as z:
                if "xyz" in z:
                    p = np.asarray(z["xyz"], float)
                elif all(k in z for k in "xyz"):
                    p = np.stack([np.asarray(z[k], float).ravel() for k in "xyz"], axis=1)
                else:
                    raise TlsnoiseError(
                        "expected an array 'xyz' (k, 3) or arrays x, y, z", path=path, field="xyz"
                    )
        elif ext in (".las", ".laz"):
            import laspy

            las = laspy.read(path)
            p = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
        else:
            p = _text_corepoints(path)
    except TlsnoiseError:
        raise
    except Exception as e:  # NumPy's and laspy's readers raise their own (BadZipFile, LaspyException)
        raise TlsnoiseError(f"cannot read the core points ({type(e).__name__}: {e})", path=path) from None
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0 or not np.isfinite(p).all():
        raise TlsnoiseError(
            f"expected at least one core point of three finite coordinates, got shape {p.shape}",
            path=path,
            field="xyz",
        )
    return p


def _text_corepoints(path: str) -> NDArray[np.float64]:
    """The x, y, z columns of a text file of core points (:func:`read_corepoints`)."""
    rows: list[list[float]] = []
    cols = (0, 1, 2)
    with open(path, encoding="utf-8", errors="replace") as fh:
        for no, text in enumerate(fh, 1):
            t = text.strip()
            if not t or t.startswith(("#", "//")):
                continue
            if ";" in t:  # semicolons: a comma is the decimal mark
                parts = t.replace(",", ".").split(";")
            else:
                parts = t.replace(",", " ").split()
            parts = [x.strip() for x in parts]
            try:
                vals = [float(x) for x in parts]
            except ValueError:
                if rows:  # text after the numbers
                    raise TlsnoiseError(
                        f"line {no}: expected numbers, got {t[:60]!r}", path=path, field="xyz"
                    ) from None
                names = [x.lower() for x in parts]
                if all(k in names for k in "xyz"):
                    cols = tuple(names.index(k) for k in "xyz")
                continue  # a header line of names
            if len(vals) <= max(cols):
                raise TlsnoiseError(
                    f"line {no}: expected the columns x y z, got {t[:60]!r}", path=path, field="xyz"
                )
            rows.append([vals[c] for c in cols])
    return np.array(rows, float).reshape(-1, 3)


def line_samples(scan: Scan, preset: str | None = None, step: float | None = None) -> tuple[float, str]:
    """``(P, source)``: the laser samples from one scanning line of ``scan`` to the next (one mirror
    revolution), as :func:`tlsnoise.extraction.timing.line_timing` finds it: the preset's mirror
    speed and laser frequency, the file's time stamps with its laser frequency, or the angular
    step (``2 pi / step``: the samples of one revolution, whatever the laser frequency); ``step``
    the scan's vertical angular step where it is known already."""
    import math

    from ..extraction.timing import line_timing
    from ..presets import get_preset

    step = scan.angular_steps()[0] if step is None else step
    f = get_preset(preset).f_laser_hz if preset else scan.meta.f_laser_hz
    t = line_timing(f, preset=preset, vertical_step=step, stamps=scan.meta.time_stamps)
    if t.samples_per_line is not None and t.source != "angular_step":
        return t.samples_per_line, t.source
    if math.isfinite(step) and step > 0:
        return 2.0 * math.pi / step, "angular_step"
    raise TlsnoiseError(
        "the samples of one line period are unknown (no preset, time stamps or angular step): give "
        "--preset, or --time-model lines_independent",
        path=scan.meta.source,
        field="preset",
    )


def check_lines(scan: Scan, samples_per_line: float | None) -> None:
    """Refuse a scan whose lines are not known (the LoD needs each point's line and time within it)
    and a line period shorter than the scan's lines (lines overlapping in time)."""
    if scan.meta.line_structure == "lost":
        raise TlsnoiseError(
            "the file gives no scanning lines (no grid, no time stamps): the level of detection needs "
            "each point's line and its time within it",
            path=scan.meta.source,
            field="line_structure",
        )
    if samples_per_line is not None and samples_per_line < scan.n_rows:
        raise TlsnoiseError(
            f"one line period of {samples_per_line:g} samples is shorter than the scan's lines of "
            f"{scan.n_rows} rows: the model's time (samples_per_line) or the preset does not fit this scan",
            path=scan.meta.source,
            field="samples_per_line",
        )
