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

from ..errors import TlsnoiseError, one_line
from ..geometry.polar import polar_to_cartesian
from ..memory import check_allocation, check_grid
from ..scan import Scan, ScanMeta
from .checks import check_coordinates, time_stamps_or_note

__all__ = ["read_e57"]


def _import_pye57() -> Any:
    try:
        import pye57
    except ImportError:  # pragma: no cover - depends on the environment
        raise TlsnoiseError("reading E57 needs pye57: pip install 'tlsnoise[e57]'", field="format") from None
    return pye57


def read_e57(path: str | Path, require_grid: bool = False, origin: Any = None) -> list[Scan]:
    """Read every scan of an E57 file.

    Parameters
    ----------
    path
        The E57 file (opened read-only).
    require_grid
        If True, a scan without ``rowIndex`` / ``columnIndex`` is an error; otherwise its points are
        kept in file order as a single line and ``meta.structured`` is False (with a note).
    origin
        Scanner position ``(X, Y, Z)`` in the file's coordinates, subtracted from every point.
    """
    pye57 = _import_pye57()
    path = str(path)
    if not Path(path).is_file():
        raise TlsnoiseError("no such file", path=path)
    try:
        e = pye57.E57(path, mode="r")
    except Exception as exc:  # libE57 raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else exc.__class__.__name__
        raise TlsnoiseError(f"not a readable E57 file ({one_line(first, 160)})", path=path) from None
    scans = []
    try:
        for i in range(e.scan_count):
            scans.append(_read_one(e, i, path, require_grid, origin))
    finally:
        e.close()
    if not scans:
        raise TlsnoiseError("the E57 file holds no scan (data3D is empty)", path=path)
    return scans


UINT16_MAX = 65535  # pye57 reads rowIndex/columnIndex into 16-bit buffers
TIME_FIELDS = ("timeStamp", "isTimeStampInvalid")  # read by tlsnoise itself (pye57 leaves them out)


def _read_raw(e: Any, header: Any, n: int) -> tuple[dict[str, np.ndarray], list[str]]:
    """Every field pye57 supports, with ``rowIndex``/``columnIndex`` in float64 buffers where the file
    declares values above 65535 (pye57's own 16-bit buffers cannot hold them: it fails or wraps)."""
    from pye57 import libe57
    from pye57.e57 import SUPPORTED_POINT_FIELDS

    proto = libe57.StructureNode(header.points.prototype())
    wide = []
    for name in ("rowIndex", "columnIndex"):
        if proto.isDefined(name):
            node = proto.get(name)
            if node.type() == libe57.E57_INTEGER and libe57.IntegerNode(node).maximum() > UINT16_MAX:
                wide.append(name)
    data = {}
    bufs = libe57.VectorSourceDestBuffer()
    for name in header.point_fields:
        # timeStamp is not among pye57's fields: read into a float64 buffer of its own
        if name not in SUPPORTED_POINT_FIELDS and name not in TIME_FIELDS:
            continue
        if name in wide or name in TIME_FIELDS:
            arr = np.zeros(n, np.float64)
            buf = libe57.SourceDestBuffer(e.image_file, name, arr, n, True, True)
        else:
            arr, buf = e.make_buffer(name, n)
        data[name] = arr
        bufs.append(buf)
    header.points.reader(bufs).read()
    return data, wide


def _read_one(e: Any, i: int, path: str, require_grid: bool, origin: Any = None) -> Scan:
    try:
        header = e.get_header(i)
        fields = set(header.point_fields)
        n = int(header.point_count)
        check_allocation(n * 80, f"scan {i} of {n} points", "split the file", path, "points")
        raw, wide = _read_raw(e, header, n)
    except TlsnoiseError:
        raise
    except Exception as exc:
        raise TlsnoiseError(f"scan {i}: cannot read points ({one_line(str(exc), 160)})", path=path) from None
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
    xyz = check_coordinates(xyz, path, origin, valid=valid)
    inten = np.asarray(raw["intensity"], float) if "intensity" in raw else np.full(n, np.nan)
    rgb = None
    if {"colorRed", "colorGreen", "colorBlue"} <= fields:
        rgb = np.stack([raw["colorRed"], raw["colorGreen"], raw["colorBlue"]], axis=-1)
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    ts = np.asarray(raw["timeStamp"], float) if "timeStamp" in raw else None
    if ts is not None and "isTimeStampInvalid" in raw:
        ts = np.where(np.asarray(raw["isTimeStampInvalid"]) == 0, ts, np.nan)

    meta = ScanMeta(source=path, format="e57", index=i)
    try:
        meta.transform[:3, :3] = np.asarray(header.rotation_matrix, float)
        meta.transform[:3, 3] = np.asarray(header.translation, float)
        meta.scanner_position = meta.transform[:3, 3].copy()
        meta.scanner_axes = meta.transform[:3, :3].T.copy()
    except Exception:  # no pose in the file: identity
        pass

    if "rowIndex" in raw and "columnIndex" in raw:
        for k in ("rowIndex", "columnIndex"):
            if k in wide:
                meta.notes.append(f"scan {i}: {k} declared up to 65535+ and read with 64-bit buffers")
        row = np.asarray(raw["rowIndex"], np.int64)
        col = np.asarray(raw["columnIndex"], np.int64)
        if row.size and (row.min() < 0 or col.min() < 0):
            raise TlsnoiseError(f"scan {i}: negative rowIndex/columnIndex", path=path, field="rowIndex")
        n_rows = int(row.max()) + 1 if n else 0
        n_cols = int(col.max()) + 1 if n else 0
        check_grid(n_cols, n_rows, n, path, "rowIndex")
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
        meta.time_stamps = time_stamps_or_note(g_ts.reshape(n_cols, n_rows), "timeStamp", meta.notes)
    return Scan(
        g_xyz.reshape(n_cols, n_rows, 3),
        g_valid.reshape(n_cols, n_rows),
        g_int.reshape(n_cols, n_rows),
        g_rgb,
        meta,
    )
