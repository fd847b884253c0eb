"""Plain text / CSV / NPZ scans: polar or Cartesian columns plus line and row indices.

Columns (named in a header line for text, as array names for NPZ):
``line, row`` and either ``x, y, z`` [m] or ``r, phi, lam`` (angles in radians; ``phi_deg`` and
``lam_deg`` are accepted in degrees), optionally ``intensity``.  ``line`` numbers the scanning lines
(any integers, sorted), ``row`` is the time index within a line (non-negative integers).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import cartesian_to_polar, polar_to_cartesian
from ..scan import Scan, ScanMeta
from .atomic import atomic_write

__all__ = ["read_npz", "read_text", "scan_from_columns", "write_text"]


def scan_from_columns(cols: dict[str, NDArray[np.float64]], path: str, fmt: str) -> Scan:
    """Build a :class:`Scan` from named columns (see module docstring)."""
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
    if {"x", "y", "z"} <= names:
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
    if np.abs(xyz).max(initial=0.0) > 1e7:
        bad = int(np.argwhere(np.abs(xyz) > 1e7)[0][0])
        raise TlsnoiseError(f"coordinates of record {bad + 1} exceed 1e7 m", path=path)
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


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_text(path: str | Path) -> list[Scan]:
    """Read a text/CSV scan with a header line naming the columns."""
    path = str(path)
    try:
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
    text = raw.decode("utf-8", errors="replace")
    lines = text.splitlines()
    hdr_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")), None)
    if hdr_i is None:
        raise TlsnoiseError("empty file; expected a header line naming the columns", path=path, line=1)
    header = lines[hdr_i]
    delim = "," if "," in header else None
    names = [h.strip().lower() for h in (header.split(",") if delim else header.split())]
    if all(_is_number(h) for h in names):
        raise TlsnoiseError(
            "the first line holds numbers; expected a header naming the columns (e.g. 'line,row,x,y,z')",
            path=path,
            line=hdr_i + 1,
        )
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
    return [scan_from_columns({k: data[:, i] for i, k in enumerate(names)}, path, "text")]


def read_npz(path: str | Path) -> list[Scan]:
    """Read an NPZ scan whose arrays are named like the text columns."""
    path = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            cols = {k.lower(): np.asarray(z[k], float).ravel() for k in z.files}
    except (OSError, ValueError) as exc:
        raise TlsnoiseError(f"not a readable NPZ file ({exc})", path=path) from None
    return [scan_from_columns(cols, path, "npz")]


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
