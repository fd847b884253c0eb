"""The ``--targets`` file of ``tlsnoise analyze``: several targets (planes) in one or several scans.

TOML, one ``[[target]]`` table per target; paths relative to the file's folder; angles in degrees
and lengths in metres, as on the command line::

    [[target]]
    scan = "facing.ptx"
    name = "facing"              # optional (default: file name and number)
    cols = "120:480"             # optional region criteria, as --cols/--rows/--lam/--phi/--box
    box = "-10:10,-10:10,-1.95:-1.75"
    scan_index = 0               # optional

    [[target]]
    scan = "site.ptx"
    lam = "30:40"
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from ..errors import TlsnoiseError
from ..units import DEG

__all__ = ["check_table", "parse_targets", "read_targets", "read_toml"]

KEYS = {"scan", "name", "cols", "rows", "lam", "phi", "box", "scan_index", "auto_plane"}


def _pair(text: Any, where: str, path: str, cast=float) -> tuple:
    if not isinstance(text, str):
        raise TlsnoiseError(f"expected a string LOW:HIGH, got {text!r}", path=path, field=where)
    try:
        a, b = text.split(":")
        lo, hi = cast(a), cast(b)
    except ValueError:
        raise TlsnoiseError(f"expected LOW:HIGH, got {text!r}", path=path, field=where) from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise TlsnoiseError(f"expected finite LOW < HIGH, got {text!r}", path=path, field=where)
    return lo, hi


def _bool(v: Any, path: str, where: str) -> bool:
    if not isinstance(v, bool):
        raise TlsnoiseError(f"expected true or false, got {v!r}", path=path, field=where)
    return v


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; unreadable or invalid TOML is a :class:`TlsnoiseError` naming the file."""
    p = Path(path)
    if p.exists() and not p.is_file():  # a FIFO or a device would block or never end
        raise TlsnoiseError(f"{what} is not a regular file", path=str(p))
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise TlsnoiseError(f"not valid TOML: {exc}", path=str(p)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TlsnoiseError(f"cannot read {what}: {exc}", path=str(p)) from None


def check_table(t: Any, keys: set[str], path: Path, where: str, kind: str) -> dict[str, Any]:
    """``t`` is a TOML table (``[[kind]]``) whose keys are all in ``keys``; else a
    :class:`TlsnoiseError` naming the file and the table."""
    if not isinstance(t, dict):
        raise TlsnoiseError(f"expected a [[{kind}]] table", path=str(path), field=where)
    unknown = set(t) - keys
    if unknown:
        raise TlsnoiseError(
            f"unknown key(s) {sorted(unknown)} (expected {sorted(keys)})", path=str(path), field=where
        )
    return t


def read_targets(path: str | Path) -> list[Any]:
    """The :class:`~tlsnoise.pipeline.analysis.TargetSpec` list of a targets file (see the module
    docstring)."""
    p = Path(path)
    doc = read_toml(p, "the targets file")
    unknown = set(doc) - {"target"}
    if unknown:
        raise TlsnoiseError(
            f"unknown key(s) or table(s) {sorted(unknown)} (expected [[target]])", path=str(p)
        )
    items = doc.get("target")
    if not isinstance(items, list) or not items:
        raise TlsnoiseError("expected one or more [[target]] tables", path=str(p), field="target")
    return parse_targets(items, p)


def parse_targets(items: list[Any], path: Path, prefix: str = "") -> list[Any]:
    """The :class:`~tlsnoise.pipeline.analysis.TargetSpec` of ``[[target]]`` tables read from ``path`` (scan
    paths relative to its folder); ``prefix`` names the tables' place in the file for errors."""
    from ..extraction.roi import Region
    from .analysis import TargetSpec

    p = Path(path)
    out = []
    for i, t in enumerate(items):
        where = f"{prefix}target[{i + 1}]"
        check_table(t, KEYS, p, where, "target")
        scan = t.get("scan")
        if not isinstance(scan, str) or not scan:
            raise TlsnoiseError('expected the scan file (scan = "PATH")', path=str(p), field=f"{where}.scan")
        sp = Path(scan)
        sp = sp if sp.is_absolute() else p.parent / sp
        if not sp.is_file():
            raise TlsnoiseError(f"no such scan file: {sp}", path=str(p), field=f"{where}.scan")
        box = None
        if "box" in t:
            parts = t["box"].split(",") if isinstance(t["box"], str) else []
            if len(parts) != 3:
                raise TlsnoiseError(
                    f"expected XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX, got {t['box']!r}",
                    path=str(p),
                    field=f"{where}.box",
                )
            box = tuple(_pair(q, f"{where}.box", str(p)) for q in parts)
        idx = t.get("scan_index", 0)
        if not isinstance(idx, int) or isinstance(idx, bool) or idx < 0:
            raise TlsnoiseError(
                f"expected an integer >= 0, got {idx!r}", path=str(p), field=f"{where}.scan_index"
            )
        region = Region(
            cols=_pair(t["cols"], f"{where}.cols", str(p), int) if "cols" in t else None,
            rows=_pair(t["rows"], f"{where}.rows", str(p), int) if "rows" in t else None,
            lam=tuple(v * DEG for v in _pair(t["lam"], f"{where}.lam", str(p))) if "lam" in t else None,
            phi=tuple(v * DEG for v in _pair(t["phi"], f"{where}.phi", str(p))) if "phi" in t else None,
            box=box,
            auto_plane=_bool(t.get("auto_plane", False), str(p), f"{where}.auto_plane"),
        )
        name = t.get("name")
        if name is not None and not isinstance(name, str):
            raise TlsnoiseError(f"expected a string, got {name!r}", path=str(p), field=f"{where}.name")
        out.append(TargetSpec(str(sp), region, idx, name))
    return out
