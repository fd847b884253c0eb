"""ASCII point exports as scanners and point-cloud software write them, read as they are.

What is recognised (``.txt``, ``.asc``, ``.xyz``, ``.pts``, ``.csv``):

* a header line naming the columns, plain or behind ``//`` (Z+F LaserControl, CloudCompare:
  ``//X Y Z R G B Intensity``) or ``#``; names in any case and order: ``x y z`` (or ``r``/``range``,
  ``phi``, ``lam`` when there are no ``x y z``), ``intensity`` (also ``i``, ``int``, ``reflectance``,
  ``amplitude``, ``scalar_intensity``), colours ``red green blue`` (``r g b`` beside ``x y z``),
  time (``time``, ``t``, ``gps_time``, ``timestamp``), and ``line``, ``row`` indices;
* no header: 3 columns ``x y z``, 4 ``x y z intensity``, 6 ``x y z red green blue``, 7 ``x y z
  intensity red green blue`` (Leica PTS); other counts need ``columns``;
* Leica PTS count lines (a line holding one integer before each scan's points): one scan per block;
* separators: comma, semicolon, tab or blanks;
* ``columns``: one name per column, ``_`` for a column to skip (as CloudCompare's ASCII import lets
  the user assign columns), overriding the header.

A file with ``line`` and ``row`` columns has its grid (:func:`tlsnoise.io.text.scan_from_columns`);
otherwise the points are taken in file order (by time where a time column exists) and the grid is
rebuilt by :func:`tlsnoise.io.grid.rebuild_grid`.  The coordinates' rounding step is found and
named in the notes, with its variance ``q^2 / 12``.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import cartesian_to_polar, polar_to_cartesian
from ..memory import check_grid
from ..scan import Scan, ScanMeta
from .checks import check_coordinates, time_stamps_or_note
from .grid import rebuild_grid

__all__ = ["ALIASES", "parse_columns", "read_ascii", "rounding_step", "write_ascii"]

ALIASES = {
    "x": "x", "y": "y", "z": "z",
    "range": "r", "distance": "r", "phi": "phi", "lam": "lam", "phi_deg": "phi_deg", "lam_deg": "lam_deg",
    "intensity": "intensity", "i": "intensity", "int": "intensity", "reflectance": "intensity",
    "amplitude": "intensity", "scalar_intensity": "intensity", "intensity_value": "intensity",
    "red": "red", "green": "green", "blue": "blue", "g": "green", "b": "blue",
    "time": "time", "t": "time", "gps_time": "time", "gpstime": "time", "timestamp": "time",
    "time_s": "time",
    "line": "line", "column": "line", "col": "line", "columnindex": "line",
    "row": "row", "rowindex": "row",
    "_": "_", "skip": "_",
}  # fmt: skip
_HEADERLESS = {
    3: ("x", "y", "z"),
    4: ("x", "y", "z", "intensity"),
    6: ("x", "y", "z", "red", "green", "blue"),
    7: ("x", "y", "z", "intensity", "red", "green", "blue"),
}
_SEPARATORS = re.compile(r"[,;\t ]+")


def _name(raw: str, has_xyz: bool) -> str | None:
    k = raw.strip().strip("'\"").strip().lower().lstrip("/").strip()
    if k == "r":  # beside x y z an R is red (Z+F: "X Y Z R G B"), otherwise the range
        return "red" if has_xyz else "r"
    return ALIASES.get(k)


def parse_columns(spec: str | list[str] | tuple[str, ...], field: str = "columns") -> list[str]:
    """Column names from ``"x,y,z,_,intensity"`` (or a list): each a known name (see the module
    docstring) or ``_`` to skip; x, y, z (or r, phi, lam) needed, each name at most once."""
    parts = spec.split(",") if isinstance(spec, str) else list(spec)
    raw = [str(p).strip() for p in parts]
    has_xyz = {"x", "y", "z"} <= {p.lower() for p in raw}
    names = []
    for i, p in enumerate(raw):
        nm = _name(p, has_xyz)
        if nm is None:
            known = ", ".join(sorted({v for v in ALIASES.values() if v != "_"}))
            raise TlsnoiseError(
                f"column {i + 1} is named {p!r}: expected one of {known}, or _ to skip it", field=field
            )
        names.append(nm)
    _check_names(names, field=field)
    return names


def _check_names(
    names: list[str], path: str | None = None, line: int | None = None, field: str = "columns"
) -> None:
    seen: dict[str, int] = {}
    for i, nm in enumerate(names):
        if nm != "_" and nm in seen:
            raise TlsnoiseError(
                f"column {nm!r} is named twice (columns {seen[nm] + 1} and {i + 1}); expected each once",
                path=path,
                line=line,
                field=field,
            )
        seen[nm] = i
    have = set(names)
    polar = "r" in have and have & {"phi", "phi_deg"} and have & {"lam", "lam_deg"}
    if not ({"x", "y", "z"} <= have or polar):
        raise TlsnoiseError(
            f"the columns {','.join(names)} hold no coordinates; expected x, y, z (or r, phi, lam)",
            path=path,
            line=line,
            field=field,
        )


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _tokens(line: str) -> list[str]:
    return [t for t in _SEPARATORS.split(line.strip()) if t]


def rounding_step(values: NDArray[np.float64]) -> float | None:
    """The step ``q`` [m] the coordinates were rounded to (all values multiples of it, as exports
    write them with a fixed number of decimals), or ``None`` when there is none of 0.01 to 1 mm."""
    v = np.asarray(values, float).ravel()
    v = v[np.isfinite(v)][:200_000]
    if v.size < 10:
        return None
    for q in (1e-3, 5e-4, 2.5e-4, 1e-4, 5e-5, 2.5e-5, 1e-5):  # the coarsest step they all fit
        k = v / q
        if np.max(np.abs(k - np.rint(k))) < 1e-3:
            return q
    return None


def read_ascii(
    path: str | Path,
    origin: ArrayLike | None = None,
    columns: str | list[str] | tuple[str, ...] | None = None,
) -> list[Scan]:
    """Read an ASCII point export (see the module docstring): one scan per PTS block.

    Parameters
    ----------
    path
        The export.
    origin
        The scanner position ``X, Y, Z`` [m] in the file's coordinates, subtracted from the points.
    columns
        One name per column (``"x,y,z,_,intensity"``), overriding the header.

    Returns
    -------
    list of Scan
    """
    path = str(path)
    given = parse_columns(columns) if columns is not None else None
    try:
        text = Path(path).read_bytes().decode("utf-8-sig", errors="replace")
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
    lines = text.splitlines()
    header: list[str] | None = None
    header_line = None
    blocks: list[tuple[int, list[str]]] = []  # (first line number, records)
    current: list[str] = []
    start = 0
    for i, ln in enumerate(lines):
        s = ln.strip()
        if not s:
            continue
        if s.startswith("//") or s.startswith("#"):
            body = s.lstrip("/#").strip()
            toks = _tokens(body)
            if header is None and not blocks and not current and toks and not all(map(_is_number, toks)):
                header, header_line = toks, i + 1
            continue
        toks = _tokens(s)
        if header is None and not blocks and not current and not all(map(_is_number, toks)):
            header, header_line = toks, i + 1
            continue
        if len(toks) == 1 and _is_number(toks[0]) and float(toks[0]).is_integer():  # a PTS count line
            if current:
                blocks.append((start, current))
            current, start = [], i + 2
            continue
        if not current:
            start = i + 1
        current.append(s)
    if current:
        blocks.append((start, current))
    if not blocks:
        raise TlsnoiseError("no point records in the file", path=path, line=(header_line or 0) + 1)
    n_fields = len(_tokens(blocks[0][1][0]))
    if given is not None:
        names = given
    elif header is not None:
        has_xyz = {"x", "y", "z"} <= {h.strip().strip("'\"").lower().lstrip("/") for h in header}
        names = []
        for j, h in enumerate(header):
            nm = _name(h, has_xyz)
            if nm is None:
                known = ", ".join(sorted({v for v in ALIASES.values() if v != "_"}))
                raise TlsnoiseError(
                    f"header column {j + 1} is {h!r}, which tlsnoise does not know; expected one of "
                    f"{known}, or name the columns with --columns (e.g. --columns x,y,z,_,intensity)",
                    path=path,
                    line=header_line,
                    field="columns",
                )
            names.append(nm)
        _check_names(names, path, header_line)
    elif n_fields in _HEADERLESS:
        names = list(_HEADERLESS[n_fields])
    else:
        raise TlsnoiseError(
            f"{n_fields} columns without a header: name them with --columns (e.g. --columns "
            f"x,y,z{',_' * max(0, n_fields - 3)}), or add a header line",
            path=path,
            line=blocks[0][0],
            field="columns",
        )
    if len(names) != n_fields:
        raise TlsnoiseError(
            f"{len(names)} column names ({','.join(names)}) for records of {n_fields} fields",
            path=path,
            line=header_line or blocks[0][0],
            field="columns",
        )
    scans = []
    for k, (first, records) in enumerate(blocks):
        data = _parse(records, n_fields, path, first)
        cols = {nm: data[:, j] for j, nm in enumerate(names) if nm != "_"}
        scans.append(_scan(cols, path, origin, k, len(blocks)))
    return scans


def _parse(records: list[str], n_fields: int, path: str, first: int) -> NDArray[np.float64]:
    body = "\n".join(_SEPARATORS.sub(" ", r) for r in records)
    try:
        data = np.loadtxt(io.StringIO(body), ndmin=2)
    except ValueError as exc:
        for j, r in enumerate(records):  # name the record
            toks = _tokens(r)
            if len(toks) != n_fields or not all(map(_is_number, toks)):
                raise TlsnoiseError(
                    f"malformed record: expected {n_fields} numbers, got {r[:80]!r}",
                    path=path,
                    line=first + j,
                ) from None
        raise TlsnoiseError(f"malformed records ({exc})", path=path, line=first) from None
    bad = ~np.isfinite(data)
    if bad.any():
        rec, c = np.argwhere(bad)[0]
        raise TlsnoiseError(f"non-finite value in field {c + 1}", path=path, line=first + int(rec))
    return data


def _scan(
    cols: dict[str, NDArray[np.float64]], path: str, origin: ArrayLike | None, k: int, n_blocks: int
) -> Scan:
    from .text import scan_from_columns

    if "line" in cols or "row" in cols:
        scan = scan_from_columns(cols, path, "text", origin)
        scan.meta.index = k
        return scan
    cartesian = {"x", "y", "z"} <= set(cols)
    if cartesian:
        xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=-1)
        q = rounding_step(xyz)
    else:
        phi = cols.get("phi", np.radians(cols["phi_deg"]) if "phi_deg" in cols else None)
        lam = cols.get("lam", np.radians(cols["lam_deg"]) if "lam_deg" in cols else None)
        if "r" not in cols or phi is None or lam is None:
            raise TlsnoiseError(
                f"expected columns x,y,z or r,phi,lam, found {sorted(cols)}", path=path, field="columns"
            )
        xyz = polar_to_cartesian(cols["r"], phi, lam)
        q = None
    xyz = check_coordinates(xyz, path, origin if cartesian else None, what="record")
    t = cols.get("time")
    inten = cols.get("intensity", np.full(xyz.shape[0], np.nan))
    rgb = None
    if {"red", "green", "blue"} <= set(cols):
        rgb = np.clip(np.stack([cols["red"], cols["green"], cols["blue"]], axis=-1), 0, 255).astype(np.uint8)
    if t is not None:
        order = np.argsort(t, kind="stable")
        xyz, t, inten = xyz[order], t[order], inten[order]
        rgb = rgb[order] if rgb is not None else None
    _r, phi, lam = cartesian_to_polar(xyz)
    g = rebuild_grid(phi, lam, t, path=path)
    check_grid(g.n_lines, g.n_rows, xyz.shape[0], path, "columns")
    flat = g.line * g.n_rows + g.row
    ok = g.placed
    n_cells = g.n_lines * g.n_rows
    g_xyz = np.zeros((n_cells, 3))
    g_valid = np.zeros(n_cells, bool)
    g_int = np.full(n_cells, np.nan)
    g_xyz[flat[ok]] = xyz[ok]
    g_valid[flat[ok]] = True
    g_int[flat[ok]] = inten[ok]
    meta = ScanMeta(source=path, format="text", index=k, structured=False, line_structure="reconstructed")
    meta.notes.extend(g.notes)
    if n_blocks > 1:
        meta.notes.append(f"scan {k} of {n_blocks} (PTS count lines)")
    if q is not None:
        meta.notes.append(
            f"coordinates rounded to {q * 1e3:g} mm: a rounding variance q^2/12 = "
            f"({q / np.sqrt(12) * 1e3:.3g} mm)^2 per coordinate in what the noise estimates see"
        )
    g_rgb = None
    if rgb is not None:
        g_rgb = np.zeros((n_cells, 3), np.uint8)
        g_rgb[flat[ok]] = rgb[ok]
        g_rgb = g_rgb.reshape(g.n_lines, g.n_rows, 3)
    if t is not None:
        g_ts = np.full(n_cells, np.nan)
        g_ts[flat[ok]] = t[ok]
        meta.time_stamps = time_stamps_or_note(g_ts.reshape(g.n_lines, g.n_rows), "time", meta.notes)
    return Scan(
        g_xyz.reshape(g.n_lines, g.n_rows, 3),
        g_valid.reshape(g.n_lines, g.n_rows),
        g_int.reshape(g.n_lines, g.n_rows),
        g_rgb,
        meta,
    )


def write_ascii(path: str | Path, scan: Scan, step: float = 1e-4) -> None:
    """Write a scan's valid points as Z+F LaserControl exports them: a ``//X Y Z R G B Intensity``
    header, the points line after line in scan order, no row or column indices, coordinates
    rounded to ``step`` [m] (grey colours from the intensity), atomically."""
    from .atomic import atomic_write

    if not (isinstance(step, float | int) and 1e-6 <= step <= 1e-2):
        raise TlsnoiseError(f"expected a rounding step of 0.001 to 10 mm, got {step!r} m", field="ascii")
    col, row = np.nonzero(scan.valid)
    xyz = np.round(scan.xyz[col, row] / step) * step
    inten = scan.intensity[col, row]
    inten = np.where(np.isfinite(inten), inten, 0.0)
    grey = np.clip(np.rint(255 * inten / max(float(inten.max(initial=0.0)), 1e-12)), 0, 255).astype(int)
    decimals = max(0, int(np.ceil(-np.log10(step) - 1e-9)))
    table = np.column_stack([xyz, grey, grey, grey, inten])
    with atomic_write(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write("//X Y Z R G B Intensity\n")
        np.savetxt(fh, table, fmt=[f"%.{decimals}f"] * 3 + ["%d"] * 3 + ["%.4f"], delimiter=" ")
