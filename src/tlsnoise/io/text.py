"""Plain text / CSV / NPZ scans with line and row indices (other ASCII exports:
:mod:`tlsnoise.io.ascii`): polar or Cartesian columns plus line and row indices.

Columns (named in a header line for text, as array names for NPZ):
``line, row`` and either ``x, y, z`` [m] or ``r, phi, lam`` (angles in radians; ``phi_deg`` and
``lam_deg`` are accepted in degrees), optionally ``intensity``.  ``line`` numbers the scanning lines
(any integers, sorted), ``row`` is the time index within a line (non-negative integers).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError, one_line
from ..geometry.polar import cartesian_to_polar, polar_to_cartesian
from ..memory import check_grid
from ..scan import Scan, ScanMeta
from .atomic import atomic_write
from .checks import check_coordinates

__all__ = ["read_npz", "read_text", "scan_from_columns", "write_text"]

HEAD_BYTES = 1 << 20  # the head of a text file read to find its header line


def scan_from_columns(
    cols: dict[str, NDArray[np.float64]], path: str, fmt: str, origin: ArrayLike | None = None
) -> Scan:
    """Build a :class:`Scan` from named columns (see module docstring); ``origin`` (the scanner
    position in the file's coordinates) is subtracted from Cartesian coordinates."""
    names = set(cols)
    for need in ("line", "row"):
        if need not in names:
            raise TlsnoiseError(
                f"missing column '{need}'; expected line, row and x,y,z or r,phi,lam",
                path=path,
                field=need,
            )
    n = cols["line"].shape[0]
    for k, v in cols.items():
        if v.shape != (n,):
            raise TlsnoiseError(f"column has {v.shape[0]} values, expected {n}", path=path, field=k)
        if not np.isfinite(v).all():
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise TlsnoiseError(f"non-finite value in record {bad + 1}", path=path, field=k)
    cartesian = {"x", "y", "z"} <= names
    if cartesian:
        xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=-1)
    else:
        phi = cols.get("phi", np.radians(cols["phi_deg"]) if "phi_deg" in cols else None)
        lam = cols.get("lam", np.radians(cols["lam_deg"]) if "lam_deg" in cols else None)
        if "r" not in cols or phi is None or lam is None:
            raise TlsnoiseError(
                f"expected columns x,y,z or r,phi,lam (or phi_deg, lam_deg), found {sorted(names)}",
                path=path,
            )
        xyz = polar_to_cartesian(cols["r"], phi, lam)
    xyz = check_coordinates(xyz, path, origin if cartesian else None, what="record")
    for k in ("line", "row"):
        v = cols[k]
        if np.any(v != np.round(v)):
            raise TlsnoiseError("expected integer indices", path=path, field=k)
    row = cols["row"].astype(np.int64)
    if row.size and row.min() < 0:
        raise TlsnoiseError("expected non-negative row indices", path=path, field="row")
    line_ids, col = np.unique(cols["line"].astype(np.int64), return_inverse=True)
    n_cols = int(line_ids.size)
    n_rows = int(row.max()) + 1 if n else 0
    check_grid(n_cols, n_rows, n, path, "row")
    flat = col * n_rows + row
    if np.unique(flat).size != flat.size:
        raise TlsnoiseError("several records share one (line, row) cell", path=path, field="row")
    g_xyz = np.zeros((n_cols * n_rows, 3))
    g_valid = np.zeros(n_cols * n_rows, bool)
    g_int = np.full(n_cols * n_rows, np.nan)
    g_xyz[flat] = xyz
    g_valid[flat] = True
    if "intensity" in cols:
        g_int[flat] = cols["intensity"]
    meta = ScanMeta(source=path, format=fmt)
    meta.notes.append(f"line ids {int(line_ids[0]) if n else 0}..{int(line_ids[-1]) if n else 0}")
    return Scan(
        g_xyz.reshape(n_cols, n_rows, 3),
        g_valid.reshape(n_cols, n_rows),
        g_int.reshape(n_cols, n_rows),
        None,
        meta,
    )


COLUMNS = ("line", "row", "x", "y", "z", "r", "phi", "lam", "phi_deg", "lam_deg", "intensity")


def _header_names(header: str, delim: str | None, path: str, line: int) -> list[str]:
    """Column names of a header line: quotes stripped, lower case; a repeated name is an error."""
    raw = header.split(",") if delim else header.split()
    names = [h.strip().strip("'\"").strip().lower() for h in raw]
    seen: dict[str, int] = {}
    for i, nm in enumerate(names):
        if nm in seen:
            raise TlsnoiseError(
                f"column {nm!r} appears twice in the header (fields {seen[nm] + 1} and {i + 1}); "
                "expected each column once",
                path=path,
                line=line,
                field=nm,
            )
        seen[nm] = i
    return names


def read_text(
    path: str | Path, origin: ArrayLike | None = None, columns: str | list[str] | None = None
) -> list[Scan]:
    """Read a text/CSV scan.  A header naming ``line`` and ``row`` columns (a UTF-8 byte-order mark
    and quoted names are accepted) gives the grid; every other ASCII export (no header, ``//``
    headers, PTS count lines, no indices, ``columns`` given) is read by
    :func:`tlsnoise.io.ascii.read_ascii`, which rebuilds the grid from the point order."""
    path = str(path)
    try:
        with open(path, "rb") as fh:  # the head decides (an ASCII export is not read twice)
            raw = fh.read(HEAD_BYTES)
            whole = len(raw) < HEAD_BYTES
            lines = raw.decode("utf-8-sig", errors="replace").splitlines()[: None if whole else -1]
            hdr_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")), None)
            if not whole and hdr_i is None:
                raw += fh.read()
                whole = True
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
    if whole:
        lines = raw.decode("utf-8-sig", errors="replace").splitlines()
        hdr_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")), None)
    if hdr_i is None:
        raise TlsnoiseError("empty file; expected a header line naming the columns", path=path, line=1)
    first = lines[hdr_i].strip().strip("\ufeff")
    named = [
        h.strip().strip("'\"").strip().lower() for h in (first.split(",") if "," in first else first.split())
    ]
    if columns is not None or first.startswith("//") or not ({"line", "row"} & set(named)):
        from .ascii import read_ascii

        return read_ascii(path, origin, columns)
    if not whole:  # a file with line and row columns: all of it
        try:
            raw = Path(path).read_bytes()
        except OSError as exc:
            raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
        lines = raw.decode("utf-8-sig", errors="replace").splitlines()
    header = lines[hdr_i]
    delim = "," if "," in header else None
    names = _header_names(header, delim, path, hdr_i + 1)
    body = "\n".join(ln for ln in lines[hdr_i + 1 :] if ln.strip() and not ln.startswith("#"))
    if not body:
        raise TlsnoiseError("no records after the header", path=path, line=hdr_i + 2)
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=delim, ndmin=2, comments="#")
    except ValueError as exc:
        raise TlsnoiseError(f"malformed record ({exc})", path=path) from None
    if data.shape[0] == 0:
        raise TlsnoiseError("no records after the header", path=path, line=hdr_i + 2)
    if data.shape[1] != len(names):
        raise TlsnoiseError(
            f"the header names {len(names)} columns but the records have {data.shape[1]}",
            path=path,
            line=hdr_i + 1,
        )
    bad = ~np.isfinite(data)
    if bad.any():
        rec, c = np.argwhere(bad)[0]
        raise TlsnoiseError(f"non-finite value in record {rec + 1}", path=path, field=names[c])
    return [scan_from_columns({k: data[:, i] for i, k in enumerate(names)}, path, "text", origin)]


def read_npz(path: str | Path, origin: ArrayLike | None = None) -> list[Scan]:
    """Read an NPZ scan whose arrays are named like the text columns (other arrays, such as the
    simulator's grids, are ignored)."""
    import zipfile

    path = str(path)
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise TlsnoiseError(f"not a readable NPZ file ({one_line(str(exc), 120)})", path=path) from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise TlsnoiseError(
            "holds a single .npy array, not an NPZ archive of named columns (line, row, x, y, z ...)",
            path=path,
        )
    try:
        with z:
            names = [k for k in z.files if k.lower() in COLUMNS]
            cols = {}
            for k in names:
                a = z[k]
                if a.dtype.kind not in "biuf":
                    raise TlsnoiseError(f"expected numbers, found dtype {a.dtype}", path=path, field=k)
                cols[k.lower()] = np.asarray(a, float).ravel()
    except TlsnoiseError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise TlsnoiseError(f"not a readable NPZ file ({one_line(str(exc), 120)})", path=path) from None
    return [scan_from_columns(cols, path, "npz", origin)]


def write_text(path: str | Path, scan: Scan, polar: bool = False) -> None:
    """Write the valid cells of a scan as CSV (``line,row,x,y,z,intensity`` or polar), atomically."""
    col, row = np.nonzero(scan.valid)
    pts = scan.xyz[col, row]
    if polar:
        r, phi, lam = cartesian_to_polar(pts)
        names, vals = "line,row,r,phi,lam,intensity", [r, phi, lam]
    else:
        names, vals = "line,row,x,y,z,intensity", [pts[:, 0], pts[:, 1], pts[:, 2]]
    table = np.column_stack([col, row, *vals, scan.intensity[col, row]])
    with atomic_write(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(names + "\n")
        np.savetxt(fh, table, fmt=["%d", "%d", "%.10g", "%.10g", "%.10g", "%.6g"], delimiter=",")
