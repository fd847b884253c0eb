"""Scan readers and writers.  :func:`read_scans` dispatches on the file extension."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..scan import Scan
from .atomic import atomic_write, write_json
from .checks import check_coordinates
from .ptx import iter_ptx_columns, read_ptx, write_ptx

__all__ = [
    "FORMATS",
    "atomic_write",
    "check_file",
    "detect_format",
    "file_state",
    "iter_ptx_columns",
    "read_scan",
    "read_scans",
    "unchanged_while_read",
    "write_json",
    "write_ptx",
]

FORMATS = {
    ".ptx": "ptx",
    ".e57": "e57",
    ".las": "las",
    ".laz": "las",
    ".txt": "text",
    ".csv": "text",
    ".xyz": "text",
    ".asc": "text",
    ".pts": "text",
    ".npz": "npz",
}


def detect_format(path: str | Path) -> str:
    """Format name from the file extension."""
    ext = Path(path).suffix.lower()
    try:
        return FORMATS[ext]
    except KeyError:
        known = ", ".join(sorted(FORMATS))
        raise TlsnoiseError(f"unknown file extension '{ext}' (known: {known})", path=path) from None


def check_file(path: str | Path, what: str = "a scan file") -> None:
    """A clear error for a missing path, a folder, a FIFO or device, an unreadable or an empty file."""
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise TlsnoiseError("no such file", path=path) from None
    except OSError as exc:
        raise TlsnoiseError(f"cannot read ({exc.strerror})", path=path) from None
    if stat.S_ISDIR(st.st_mode):
        raise TlsnoiseError(f"is a folder; expected {what}", path=path)
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "not a regular file"
        raise TlsnoiseError(f"is {kind}; expected {what} on disk", path=path)
    if not os.access(path, os.R_OK):
        raise TlsnoiseError("cannot read (permission denied)", path=path)
    if st.st_size == 0:
        raise TlsnoiseError("empty file", path=path)


def read_scans(
    path: str | Path, format: str | None = None, origin: Any = None, columns: Any = None
) -> list[Scan]:
    """Read every scan of a file (PTX, E57, LAS/LAZ, ASCII/CSV, NPZ).

    ``origin``: the scanner position ``X, Y, Z`` in the file's coordinates, subtracted from every
    point (for georeferenced files; see :func:`tlsnoise.io.checks.check_coordinates`).
    ``columns``: the names of an ASCII export's columns (``"x,y,z,_,intensity"``, see
    :mod:`tlsnoise.io.ascii`); an error for other formats."""
    path = Path(path)
    fmt = format or detect_format(path)
    check_file(path)
    if columns is not None and fmt != "text":
        raise TlsnoiseError(
            f"--columns names the columns of an ASCII export; this is a {fmt.upper()} file",
            path=path,
            field="columns",
        )
    if fmt == "ptx":
        _check_ptx_grid(path)
        scans = read_ptx(path)
        if origin is not None:
            for s in scans:
                s.xyz[...] = np.where(
                    s.valid[..., None], check_coordinates(s.xyz, str(path), origin, valid=s.valid), 0.0
                )
        return scans
    if fmt == "e57":
        from .e57 import read_e57

        return read_e57(path, origin=origin)
    if fmt == "las":
        from .las import read_las

        return read_las(path, origin=origin)
    if fmt == "text":
        from .text import read_text

        return read_text(path, origin, columns)
    if fmt == "npz":
        from .text import read_npz

        return read_npz(path, origin)
    raise TlsnoiseError(f"unknown format '{fmt}'", path=path, field="format")


def _check_ptx_grid(path: Path) -> None:
    """The grid of a PTX file's first scan (its header: columns, rows) against the memory budget,
    before the whole file is read into memory (``analyze`` without ``--scene`` streams PTX files)."""
    from ..memory import BYTES_PER_CELL, check_allocation

    try:
        with open(path, "rb") as fh:
            head = [ln.strip() for ln in fh.read(256).splitlines() if ln.strip()][:2]
        n_cols, n_rows = (int(x) for x in head)
    except (OSError, ValueError):
        return  # the reader names what is wrong with the header
    if n_cols > 0 and n_rows > 0:
        check_allocation(
            n_cols * n_rows * BYTES_PER_CELL,
            f"reading the scan's grid of {n_cols} x {n_rows} cells into memory",
            "raise --max-memory (analyze without --scene streams a PTX; --scene, info, preview, adjust and "
            "deform read it whole)",
            str(path),
            "max-memory",
        )


def file_state(path: str | Path) -> tuple[int, int, int]:
    """``(size, modification time [ns], inode)`` of a file: what changes when it is written."""
    st = os.stat(path)
    return st.st_size, st.st_mtime_ns, st.st_ino


@contextmanager
def unchanged_while_read(path: str | Path) -> Iterator[None]:
    """Raise on leaving when the file's size, modification time or inode changed inside: another
    program wrote it while it was read, and the points read may mix two versions."""
    before = file_state(path)
    yield
    try:
        after = file_state(path)
    except OSError:
        after = None
    if after != before:
        raise TlsnoiseError(
            "the file changed while it was read (its size, modification time or inode differ before "
            "and after): the points may mix two versions; run again when nothing writes to it",
            path=path,
        )


def read_scan(
    path: str | Path, index: int = 0, format: str | None = None, origin: Any = None, columns: Any = None
) -> Scan:
    """Read scan number ``index`` of a file (:func:`unchanged_while_read`; ``columns`` as for
    :func:`read_scans`)."""
    with unchanged_while_read(path):
        scans = read_scans(path, format, origin, columns)
    if not 0 <= index < len(scans):
        raise TlsnoiseError(f"scan index {index} out of range (file holds {len(scans)})", path=path)
    return scans[index]
