"""LAS/LAZ reader through laspy (optional extra ``tlsnoise[las]``).

LAS has no grid.  Points are put in scan order by ``gps_time`` and the grid is rebuilt from that
order and the angles (:func:`tlsnoise.io.grid.rebuild_grid`): a new scanning line where the vertical
angle falls back (the mirror starts a new line), the horizontal angle jumps, or the time between two
points is much longer than usual (a panel-only export); rows count the vertical steps, so time runs
with the row index and gaps stay gaps, and the coordinates' rounding moves no point to another row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import TlsnoiseError
from ..geometry.polar import cartesian_to_polar, wrap_angle
from ..memory import check_grid
from ..scan import Scan, ScanMeta
from .checks import check_coordinates, time_stamps_or_note
from .grid import rebuild_grid

__all__ = ["read_las", "split_lines"]


def _import_laspy() -> Any:
    try:
        import laspy
    except ImportError:  # pragma: no cover - depends on the environment
        raise TlsnoiseError(
            "reading LAS/LAZ needs laspy: pip install 'tlsnoise[las]'", field="format"
        ) from None
    return laspy


def split_lines(
    t: ArrayLike,
    phi: ArrayLike,
    lam: ArrayLike,
    lam_tol: float | None = None,
    gap_factor: float = 3.0,
) -> np.ndarray:
    """Line number of each point of a time-ordered point stream.

    A new line starts where ``|wrap(d lam)| > lam_tol`` (default half the vertical step), where the
    vertical angle jumps by more than 5 steps against the scanning direction, or where the time step
    exceeds ``gap_factor`` times the median time step.
    """
    t, phi, lam = (np.asarray(a, float) for a in (t, phi, lam))
    if t.size < 2:
        return np.zeros(t.size, np.int64)
    dphi = np.diff(phi)
    step = float(np.median(np.abs(dphi)))
    direction = np.sign(np.median(dphi)) or 1.0
    tol = 0.5 * step if lam_tol is None else float(lam_tol)
    dt = np.diff(t)
    dt_med = float(np.median(dt))
    brk = np.abs(wrap_angle(np.diff(lam))) > tol
    brk |= (dphi * direction) < -5 * step
    if dt_med > 0:
        brk |= dt > gap_factor * dt_med
    return np.concatenate([[0], np.cumsum(brk)])


def read_las(path: str | Path, origin: ArrayLike | None = None, lam_tol: float | None = None) -> list[Scan]:
    """Read a LAS/LAZ file as one scan of lines.

    Parameters
    ----------
    path
        LAS or LAZ file with a ``gps_time`` dimension.
    origin
        Scanner position in the file's coordinates (points are taken relative to it); needed for
        georeferenced files (see :func:`tlsnoise.io.checks.check_coordinates`).
    lam_tol
        Horizontal-angle jump [rad] that starts a new line (default: half the vertical step).
    """
    laspy = _import_laspy()
    path = str(path)
    try:
        las = laspy.read(path)
    except FileNotFoundError:
        raise TlsnoiseError("no such file", path=path) from None
    except Exception as exc:
        raise TlsnoiseError(f"not a readable LAS/LAZ file ({exc})", path=path) from None
    names = set(las.point_format.dimension_names)
    if "gps_time" not in names:
        raise TlsnoiseError(
            f"no gps_time dimension (point format {las.point_format.id}); expected time-stamped "
            "points to recover the scan order",
            path=path,
            field="gps_time",
        )
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=-1)
    t = np.asarray(las.gps_time, float)
    inten = np.asarray(las.intensity, float) if "intensity" in names else np.full(t.size, np.nan)
    notes = []
    if "return_number" in names and t.size:
        ret = np.asarray(las.return_number)
        if ret.max() > 1:
            first = ret <= 1
            notes.append(
                f"{int((~first).sum())} later returns (echoes 2+) left out: one return per pulse "
                "keeps one point per time step"
            )
            xyz, t, inten = xyz[first], t[first], inten[first]
    if xyz.shape[0] < 2:
        raise TlsnoiseError(f"only {xyz.shape[0]} point(s); expected a scan", path=path)
    if not np.isfinite(t).all():
        raise TlsnoiseError("non-finite gps_time", path=path, field="gps_time")
    xyz = check_coordinates(xyz, path, origin)
    order = np.argsort(t, kind="stable")
    xyz, t, inten = xyz[order], t[order], inten[order]
    _r, phi, lam = cartesian_to_polar(xyz)
    g = rebuild_grid(phi, lam, t, lam_tol=lam_tol, path=path)
    n_cols, n_rows = g.n_lines, g.n_rows
    check_grid(n_cols, n_rows, int(t.size), path, "gps_time")
    keep = g.placed
    flat = g.line * n_rows + g.row
    meta = ScanMeta(source=path, format="las", structured=False, line_structure="reconstructed")
    meta.notes.append("LAS has no grid: the points in gps_time order")
    meta.notes.extend(g.notes)
    meta.notes.extend(notes)
    try:
        q = float(max(las.header.scales))
    except Exception:  # pragma: no cover - laspy always has scales
        q = 0.0
    if 1e-5 <= q <= 1e-3:
        meta.notes.append(
            f"coordinates stored in steps of {q * 1e3:g} mm: a rounding variance q^2/12 = "
            f"({q / np.sqrt(12) * 1e3:.3g} mm)^2 per coordinate in what the noise estimates see"
        )
    g_xyz = np.zeros((n_cols * n_rows, 3))
    g_valid = np.zeros(n_cols * n_rows, bool)
    g_int = np.full(n_cols * n_rows, np.nan)
    g_ts = np.full(n_cols * n_rows, np.nan)
    g_xyz[flat[keep]] = xyz[keep]
    g_valid[flat[keep]] = True
    g_int[flat[keep]] = inten[keep]
    g_ts[flat[keep]] = t[keep]
    meta.time_stamps = time_stamps_or_note(g_ts.reshape(n_cols, n_rows), "gps_time", meta.notes)
    return [
        Scan(
            g_xyz.reshape(n_cols, n_rows, 3),
            g_valid.reshape(n_cols, n_rows),
            g_int.reshape(n_cols, n_rows),
            None,
            meta,
        )
    ]
