"""Scan readers and writers.  :func:`read_scans` dispatches on the file extension."""

from __future__ import annotations

from pathlib import Path

from ..errors import TlsnoiseError
from ..scan import Scan
from .atomic import atomic_write, write_json
from .ptx import iter_ptx_columns, read_ptx, write_ptx

__all__ = [
    "FORMATS",
    "atomic_write",
    "check_file",
    "detect_format",
    "iter_ptx_columns",
    "read_scan",
    "read_scans",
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


def check_file(path: str | Path) -> None:
    """A clear error for a missing path, a folder or an empty file."""
    path = Path(path)
    if not path.exists():
        raise TlsnoiseError("no such file", path=path)
    if path.is_dir():
        raise TlsnoiseError("is a folder; expected a scan file", path=path)
    if path.stat().st_size == 0:
        raise TlsnoiseError("empty file", path=path)


def read_scans(path: str | Path, format: str | None = None) -> list[Scan]:
    """Read every scan of a file (PTX, E57, LAS/LAZ, text/CSV, NPZ)."""
    path = Path(path)
    fmt = format or detect_format(path)
    check_file(path)
    if fmt == "ptx":
        return read_ptx(path)
    if fmt == "e57":
        from .e57 import read_e57

        return read_e57(path)
    if fmt == "las":
        from .las import read_las

        return read_las(path)
    if fmt == "text":
        from .text import read_text

        return read_text(path)
    if fmt == "npz":
        from .text import read_npz

        return read_npz(path)
    raise TlsnoiseError(f"unknown format '{fmt}'", path=path, field="format")


def read_scan(path: str | Path, index: int = 0, format: str | None = None) -> Scan:
    """Read scan number ``index`` of a file."""
    scans = read_scans(path, format)
    if not 0 <= index < len(scans):
        raise TlsnoiseError(f"scan index {index} out of range (file holds {len(scans)})", path=path)
    return scans[index]
