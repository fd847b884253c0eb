"""E57 reader (ASTM E2807) through pye57 (optional extra ``tlsnoise[e57]``).

Structured scans are rebuilt on their grid from ``rowIndex`` / ``columnIndex``.  Cartesian or spherical
fields are accepted (``sphericalElevation`` is measured from the horizontal plane, so
``phi = pi/2 - elevation``).  Invalid-state fields mark cells without a return; ``timeStamp`` is kept
when present.  Within a column the file's point order is the time order; when the row index runs
against it, the rows are flipped so that the row index is the time index (and the reader says so).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..geometry.polar import polar_to_cartesian
from ..scan import Scan, ScanMeta

__all__ = ["read_e57"]


def _import_pye57() -> Any:
    try:
        import pye57
    except ImportError:  # pragma: no cover - depends on the environment
        raise TlsnoiseError("reading E57 needs pye57: pip install 'tlsnoise[e57]'", field="format") from None
    return pye57


def read_e57(path: str | Path, require_grid: bool = False) -> list[Scan]:
    """Read every scan of an E57 file.

    Parameters
    ----------
    path
        The E57 file (opened read-only).
    require_grid
        If True, a scan without ``rowIndex`` / ``columnIndex`` is an error; otherwise its points are
        kept in file order as a single line and ``meta.structured`` is False (with a note).
    """
    pye57 = _import_pye57()
    path = str(path)
    if not Path(path).is_file():
        raise TlsnoiseError("no such file", path=path)
    try:
        e = pye57.E57(path, mode="r")
    except Exception as exc:  # libE57 raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise TlsnoiseError(f"not a readable E57 file ({first})", path=path) from None
    scans = []
    try:
        for i in range(e.scan_count):
            scans.append(_read_one(e, i, path, require_grid))
    finally:
        e.close()
    if not scans:
        raise TlsnoiseError("the E57 file holds no scan (data3D is empty)", path=path)
    return scans


def _read_one(e: Any, i: int, path: str, require_grid: bool) -> Scan:
    try:
        header = e.get_header(i)
        fields = set(header.point_fields)
        raw = e.read_scan_raw(i)
    except Exception as exc:
        raise TlsnoiseError(f"scan {i}: cannot read points ({exc})", path=path) from None
    n = int(header.point_count)
    if {"cartesianX", "cartesianY", "cartesianZ"} <= fields:
        xyz = np.stack([raw["cartesianX"], raw["cartesianY"], raw["cartesianZ"]], axis=-1)
        inv_field = "cartesianInvalidState"
    elif {"sphericalRange", "sphericalAzimuth", "sphericalElevation"} <= fields:
        phi = np.pi / 2 - np.asarray(raw["sphericalElevation"], float)
        xyz = polar_to_cartesian(raw["sphericalRange"], phi, raw["sphericalAzimuth"])
        inv_field = "sphericalInvalidState"
    else:
        raise TlsnoiseError(
            f"scan {i}: expected cartesianX/Y/Z or sphericalRange/Azimuth/Elevation fields, "
            f"found {sorted(fields)}",
            path=path,
            field="points",
        )
    xyz = np.asarray(xyz, float)
    valid = np.ones(n, bool)
    if inv_field in raw:
        valid = np.asarray(raw[inv_field]) == 0
    valid &= np.all(np.isfinite(xyz), axis=-1)
    inten = np.asarray(raw["intensity"], float) if "intensity" in raw else np.full(n, np.nan)
    rgb = None
    if {"colorRed", "colorGreen", "colorBlue"} <= fields:
        rgb = np.stack([raw["colorRed"], raw["colorGreen"], raw["colorBlue"]], axis=-1)
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    ts = np.asarray(raw["timeStamp"], float) if "timeStamp" in raw else None

    meta = ScanMeta(source=path, format="e57", index=i)
    try:
        meta.transform[:3, :3] = np.asarray(header.rotation_matrix, float)
        meta.transform[:3, 3] = np.asarray(header.translation, float)
        meta.scanner_position = meta.transform[:3, 3].copy()
        meta.scanner_axes = meta.transform[:3, :3].T.copy()
    except Exception:  # no pose in the file: identity
        pass

    if "rowIndex" in raw and "columnIndex" in raw:
        row = np.asarray(raw["rowIndex"], np.int64)
        col = np.asarray(raw["columnIndex"], np.int64)
        if row.size and (row.min() < 0 or col.min() < 0):
            raise TlsnoiseError(f"scan {i}: negative rowIndex/columnIndex", path=path, field="rowIndex")
        n_rows = int(row.max()) + 1 if n else 0
        n_cols = int(col.max()) + 1 if n else 0
        flat = col * n_rows + row
        if np.unique(flat).size != flat.size:
            raise TlsnoiseError(
                f"scan {i}: several points share one (rowIndex, columnIndex) cell",
                path=path,
                field="rowIndex",
            )
        # Time order within a line is the file order; flip rows if the row index runs against it.
        same_col = np.diff(col) == 0
        drow = np.diff(row)[same_col]
        flip = drow.size > 0 and np.count_nonzero(drow < 0) > np.count_nonzero(drow > 0)
        if flip:
            row = n_rows - 1 - row
            flat = col * n_rows + row
            meta.notes.append(
                f"scan {i}: rowIndex decreases in file order; rows flipped so that row = time index"
            )
    else:
        if require_grid:
            raise TlsnoiseError(
                f"scan {i}: no structured grid (rowIndex/columnIndex fields are missing); "
                "expected a structured scan",
                path=path,
                field="rowIndex",
            )
        n_rows, n_cols = n, 1
        flat = np.arange(n)
        meta.structured = False
        meta.line_structure = "lost"
        meta.notes.append(
            f"scan {i}: no rowIndex/columnIndex in the file; the scan-line structure is lost and the "
            f"{n} points are kept in file order as one line"
        )

    g_xyz = np.zeros((n_cols * n_rows, 3))
    g_valid = np.zeros(n_cols * n_rows, bool)
    g_int = np.full(n_cols * n_rows, np.nan)
    g_xyz[flat] = np.where(valid[:, None], xyz, 0.0)
    g_valid[flat] = valid
    g_int[flat] = inten
    g_rgb = None
    if rgb is not None:
        g_rgb = np.zeros((n_cols * n_rows, 3), np.uint8)
        g_rgb[flat] = rgb
        g_rgb = g_rgb.reshape(n_cols, n_rows, 3)
    if ts is not None:
        g_ts = np.full(n_cols * n_rows, np.nan)
        g_ts[flat] = ts
        meta.time_stamps = g_ts.reshape(n_cols, n_rows)
    return Scan(
        g_xyz.reshape(n_cols, n_rows, 3),
        g_valid.reshape(n_cols, n_rows),
        g_int.reshape(n_cols, n_rows),
        g_rgb,
        meta,
    )
