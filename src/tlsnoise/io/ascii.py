"""ASCII point exports as scanners and point-cloud software write them, read as they are.

What is recognised (``.txt``, ``.asc``, ``.xyz``, ``.pts``, ``.csv``):

* a header line naming the columns, plain or behind ``//`` (Z+F LaserControl, CloudCompare:
  ``//X Y Z R G B Intensity``) or ``#``; names in any case and order: ``x y z`` (or ``r``/``range``,
  ``phi``, ``lam`` when there are no ``x y z``), ``intensity`` (also ``i``, ``int``, ``reflectance``,
  ``amplitude``, ``scalar_intensity``), colours ``red green blue`` (``r g b`` beside ``x y z``),
  time (``time``, ``t``, ``gps_time``, ``timestamp``), and ``line``, ``row`` indices;
* no header: 3 columns ``x y z``, 4 ``x y z intensity``, 6 ``x y z red green blue``, 7 ``x y z
  intensity red green blue`` (Leica PTS); other counts need ``columns``;
* Leica PTS count lines (a line holding one integer before each scan's points): one scan per block,
  each count checked against its block; PTS's intensities ``-2048 .. 2047`` (integers, negatives among
  them) shifted by ``+2048`` (the dark/bright classes and the intensity range model need them > 0);
* UTF-8 (with or without a byte-order mark) or UTF-16 with its byte-order mark; a binary file refused;
* separators: comma, semicolon, tab or blanks; a number in double quotes is the number; decimal
  commas beside semicolons, tabs or blanks (``4,9997;-0,2496;0,2496``, as European locales write);
* ``columns``: one name per column, ``_`` for a column to skip (as CloudCompare's ASCII import lets
  the user assign columns), overriding the header.

A file with ``line`` and ``row`` columns has its grid (:func:`tlsnoise.io.text.scan_from_columns`);
otherwise the points are taken in file order (by time where a time column exists) and the grid is
rebuilt by :func:`tlsnoise.io.grid.rebuild_grid`.  The coordinates' rounding step is found and
named in the notes, with its variance ``q^2 / 12``.
"""

from __future__ import annotations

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


def _known_share(toks: list[str]) -> float:
    """The share of ``toks`` that are column names tlsnoise knows."""
    has_xyz = {"x", "y", "z"} <= {t.strip().strip("'\"").lower() for t in toks}
    return sum(_name(t, has_xyz) is not None for t in toks) / len(toks)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _tokens(line: str) -> list[str]:
    """The words of a header line (any separators)."""
    return [t for t in _SEPARATORS.split(line.strip()) if t]


def _separator(record: str) -> str | None:
    """The records' separator from the first: comma, semicolon or tab, else blanks (``None``)."""
    return next((c for c in (",", ";", "\t") if c in record), None)


_DECIMAL_COMMA = re.compile(r"[-+]?\d*,\d+(?:[eE][-+]?\d+)?|[-+]?\d+")


def _decimal_comma(record: str, sep: str | None) -> tuple[str | None, bool]:
    """The separator and whether the numbers have decimal commas (a record without a point): beside
    semicolons or tabs (a comma between two digits), or between blanks (every blank-separated word a
    number with at most one comma, three or more of them)."""
    if "." in record:  # decimal points: the commas separate
        return sep, False
    if sep == ",":  # commas beside semicolons or tabs are decimal commas, or no separator at all
        sep = next((c for c in (";", "\t") if c in record), sep)
    if sep in (";", "\t"):
        return sep, re.search(r"\d,\d", record) is not None
    words = record.split()
    if sep == "," and len(words) >= 3 and all(_DECIMAL_COMMA.fullmatch(w) for w in words):
        return None, True
    return sep, False


def _fields(record: str, sep: str | None) -> list[str]:
    """The fields of a record: between separators (an empty field stays, and is malformed)."""
    if sep is None:
        return [t.strip('"') for t in record.split()]
    r = record.rstrip()
    fields = (r[:-1] if r.endswith(sep) else r).split(sep)  # one trailing separator allowed
    return [t.strip().strip('"') for t in fields]  # a quoted number ("1.5") is the number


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
        raw = Path(path).read_bytes()
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
    utf16 = raw[:2] in (b"\xff\xfe", b"\xfe\xff")  # Windows' "Unicode" (PowerShell's > writes it)
    nul = -1 if utf16 else raw.find(b"\x00", 0, 1 << 16)
    if nul >= 0:  # not text (a zip, LAS or E57 renamed): no PTS count line or header to look for
        raise TlsnoiseError(
            f"holds binary data (a NUL byte at offset {nul}); expected an ASCII point export (text): "
            "is it a binary file (LAS, E57, NPZ) with a text file's extension?",
            path=path,
        )
    text = raw.decode("utf-16" if utf16 else "utf-8-sig", errors="replace")
    del raw
    lines = text.splitlines()
    header: list[str] | None = None
    header_line = None
    comments: list[tuple[list[str], int]] = []  # comment lines that may name the columns
    i = 0
    while i < len(lines):  # the leading lines: blank, comments, the header
        s = lines[i].strip()
        if s and not s.startswith(("//", "#")):
            toks = _tokens(s)
            if header is not None or all(map(_is_number, toks)):
                break
            header, header_line = toks, i + 1  # a plain header line
        elif s.startswith(("//", "#")):
            toks = _tokens(s.lstrip("/#").strip())
            if toks and not all(map(_is_number, toks)):
                comments.append((toks, i + 1))
        i += 1
    if header is None and comments:  # the comment that names most columns ("// exported by ..." not)
        header, header_line = max(reversed(comments), key=lambda c: _known_share(c[0]))
    # the records, split into blocks at PTS count lines (one integer alone); blank and comment lines
    # skipped; each record with its line number (1-based) for the errors
    stripped = [ln.strip() for ln in lines[i:]]
    blocks: list[tuple[list[int], list[str]]] = []
    nums: list[int] = []
    recs: list[str] = []
    count: tuple[int, int] | None = None  # the block's PTS count and its line
    for j, s in enumerate([*stripped, "0"]):  # a last count line closes the last block
        if not s or s[0] in "#/":
            continue
        if s.isdigit():
            if count is not None and count[0] != len(recs):
                raise TlsnoiseError(
                    f"the PTS count line says {count[0]} points, but {len(recs)} records follow"
                    + (f" (lines {nums[0]} to {nums[-1]})" if recs else "")
                    + "; expected the count of the records up to the next count line or the end",
                    path=path,
                    line=count[1],
                )
            if recs:
                blocks.append((nums, recs))
            nums, recs, count = [], [], (int(s), i + j + 1)
            continue
        nums.append(i + j + 1)
        recs.append(s)
    if not blocks:
        raise TlsnoiseError("no point records in the file", path=path, line=(header_line or 0) + 1)
    sep = _separator(blocks[0][1][0])
    sep, decimal_comma = _decimal_comma(blocks[0][1][0], sep)
    if decimal_comma:  # "4,9997;-0,2496" (European CSV) or "4,9997 -0,2496": the commas are points
        blocks = [(nums, [r.replace(",", ".") for r in recs]) for nums, recs in blocks]
    n_fields = len(_fields(blocks[0][1][0], sep))
    first_line = blocks[0][0][0]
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
            line=first_line,
            field="columns",
        )
    if len(names) != n_fields:
        raise TlsnoiseError(
            f"{len(names)} column names ({','.join(names)}) for records of {n_fields} fields",
            path=path,
            line=header_line or first_line,
            field="columns",
        )
    datas = [_parse(records, n_fields, path, numbers, sep) for numbers, records in blocks]
    shift = _pts_intensity_shift(
        [d[:, names.index("intensity")] for d in datas] if "intensity" in names else []
    )
    scans = []
    for k, data in enumerate(datas):
        cols = {nm: data[:, j] for j, nm in enumerate(names) if nm != "_"}
        if shift:
            cols["intensity"] = cols["intensity"] + shift
        scans.append(_scan(cols, path, origin, k, len(blocks)))
        if shift:
            scans[-1].meta.notes.append(
                "intensities are Leica PTS's -2048 .. 2047: shifted by +2048 to 0 .. 4095 (the dark and "
                "bright fields and the range's intensity model need positive intensities)"
            )
    return scans


def _pts_intensity_shift(values: list[NDArray[np.float64]]) -> float:
    """2048 where the intensities are Leica PTS's integers -2048 .. 2047 with negatives among them
    (otherwise the dark fields, all negative, would be left out of the intensity classes), else 0."""
    v = np.concatenate(values) if values else np.zeros(0)
    if v.size == 0 or not (v.min() < 0 and v.min() >= -2048 and v.max() <= 2047):
        return 0.0
    return 2048.0 if np.array_equal(v, np.rint(v)) else 0.0


_TO_BLANK = str.maketrans({",": " ", ";": " ", "\t": " ", '"': " "})  # quoted numbers too


def _parse(
    records: list[str], n_fields: int, path: str, numbers: list[int], sep: str | None
) -> NDArray[np.float64]:
    """The records as an ``(n, n_fields)`` array: NumPy's parser on the whole block, and record by
    record (to name the line) only where the count of numbers does not fit."""
    import warnings

    raw = "\n".join(records)
    body = raw.translate(_TO_BLANK)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a malformed record: counted below and named
        try:
            flat = np.fromstring(body, sep=" ")  # the text mode (not the deprecated binary one)
        except ValueError:  # NumPy >= 2.3 raises on a word that is no number: named below
            flat = np.zeros(0)
    # an empty field between two separators (or before the first) would shift the columns silently
    doubled = sep is not None and re.search(rf"(^[ ]*{sep})|({sep}[ ]*{sep})", raw, re.MULTILINE) is not None
    if flat.size != len(records) * n_fields or doubled:
        for r, ln in zip(records, numbers, strict=True):  # name the record
            toks = _fields(r, sep)
            if len(toks) != n_fields or not all(map(_is_number, toks)):
                raise TlsnoiseError(
                    f"malformed record: expected {n_fields} numbers, got {r[:80]!r}", path=path, line=ln
                )
        raise TlsnoiseError(
            f"malformed records (expected {n_fields} numbers each)", path=path, line=numbers[0]
        )
    data = flat.reshape(len(records), n_fields)
    bad = ~np.isfinite(data)
    if bad.any():
        rec, c = np.argwhere(bad)[0]
        raise TlsnoiseError(f"non-finite value in field {c + 1}", path=path, line=numbers[int(rec)])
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
        if origin is not None:  # it would be ignored: the angles are the scanner's own
            raise TlsnoiseError(
                "--origin is the scanner position in a file's x, y, z; this file's columns are polar "
                "(r, phi, lam), already measured from the scanner: leave --origin out",
                path=path,
                field="origin",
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
    # the decimals that write a multiple of the step exactly (0.25 mm: 5, not 4, which rounded again)
    decimals = next(d for d in range(12) if abs(step * 10**d - round(step * 10**d)) < 1e-6 or d == 11)
    table = np.column_stack([xyz, grey, grey, grey, inten])
    with atomic_write(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write("//X Y Z R G B Intensity\n")
        np.savetxt(fh, table, fmt=[f"%.{decimals}f"] * 3 + ["%d"] * 3 + ["%.4f"], delimiter=" ")
