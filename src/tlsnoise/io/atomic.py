"""Atomic file output: write to a temporary file in the same folder, then rename."""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = ["atomic_write", "json_default", "write_json"]


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary sibling of ``path`` for writing; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as it was, so a reader never
    sees a half-written file.  The temporary is named ``.<name>.tlsnoise-new.<pid>.<token>``; one left
    by a killed run is removed by the next write of the same file (:func:`~.transaction.remove_stale`).
    """
    from .transaction import default_permissions, note_parent, remove_stale, temporary_name

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path.parent, [path.name])
    note_parent(path.parent)
    tmp = str(path.parent / temporary_name(path.name))
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    default_permissions(tmp)  # created 0600; outputs get the usual permissions
    try:
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def json_default(obj: Any) -> Any:
    """JSON encoder hook for NumPy scalars and arrays."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _clean(obj: Any) -> Any:
    """Replace non-finite floats by None so that the output is strict JSON."""
    if isinstance(obj, dict):  # in key order, as written (the same document read back)
        return {k: _clean(obj[k]) for k in sorted(obj)}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


_ENCODE = json.JSONEncoder(sort_keys=True, allow_nan=False, separators=(", ", ": ")).encode
_KEY = json.JSONEncoder().encode
PRETTY_WIDTH = 100  # a container whose one-line form fits stays on one line
PRETTY_LIST_FLAT = 20  # the items of a longer list (the lines of a scan) are one line each


def _pretty(obj: Any, level: int, indent: int) -> str:
    """Indented JSON: a container that fits ``PRETTY_WIDTH``, a list of scalars and each item of a
    long list stay on one line.  Every piece is written by the C encoder of the standard library."""
    if not isinstance(obj, (dict, list)) or not obj:
        return _ENCODE(obj)
    nested = [v for v in (obj.values() if isinstance(obj, dict) else obj) if isinstance(v, (dict, list))]
    if not nested:
        return _ENCODE(obj)
    if level > 0 and len(nested) <= PRETTY_LIST_FLAT:
        flat = _ENCODE(obj)
        if len(flat) + indent * level <= PRETTY_WIDTH:
            return flat
    pad = " " * (indent * (level + 1))
    end = "\n" + " " * (indent * level)
    if isinstance(obj, dict):
        items = [f"{pad}{_KEY(str(k))}: {_pretty(obj[k], level + 1, indent)}" for k in sorted(obj)]
        return "{\n" + ",\n".join(items) + end + "}"
    if len(obj) > PRETTY_LIST_FLAT:
        return "[\n" + ",\n".join(pad + _ENCODE(v) for v in obj) + end + "]"
    return "[\n" + ",\n".join(pad + _pretty(v, level + 1, indent) for v in obj) + end + "]"


def dumps(obj: Any, indent: int | None = 2, clean: bool = True) -> str:
    """Strict, deterministic JSON (sorted keys, NaN/inf as null).  ``indent``: nested containers
    indented, short ones on one line (the C encoder of the standard library writes every piece,
    several times faster than its indenting encoder); ``None``: all on one line.  ``clean=False``
    for an object already passed through :func:`strict` (saves a copy)."""
    obj = _clean(obj) if clean else obj
    if indent is None:
        return json.dumps(obj, sort_keys=True, allow_nan=False)
    return _pretty(obj, 0, indent)


def strict(obj: Any) -> Any:
    """A copy of ``obj`` made of JSON types only: NumPy values as Python ones, non-finite floats as
    None, keys sorted (the document :func:`dumps` writes, read back)."""
    return _clean(obj)


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> None:
    """Write ``obj`` as strict JSON, atomically."""
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(dumps(obj, indent))
        fh.write("\n")


def read_json(path: str | Path, what: str = "a JSON file") -> Any:
    """Parse a JSON file; a missing, non-text or malformed file is a :class:`TlsnoiseError` naming
    the file (and the line for a syntax error)."""
    import stat

    from ..errors import TlsnoiseError

    p = Path(path)
    try:
        mode = p.stat().st_mode
        if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):  # a FIFO would block the read
            kind = "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "not a regular file"
            raise TlsnoiseError(f"is {kind}; expected {what} on disk", path=p)
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TlsnoiseError(f"no such file (expected {what})", path=p) from None
    except IsADirectoryError:
        raise TlsnoiseError(f"is a folder (expected {what})", path=p) from None
    except UnicodeDecodeError:
        raise TlsnoiseError(f"not a text file (expected {what})", path=p) from None
    except OSError as exc:
        raise TlsnoiseError(f"cannot read ({exc.strerror}; expected {what})", path=p) from None
    return loads_json(text, p)


def _int(text: str) -> int | float:
    if len(text.lstrip("-")) > 30:  # beyond any count or index tlsnoise writes
        raise ValueError(f"integer with {len(text)} digits")
    return int(text)


def loads_json(text: str, path: str | Path | None = None) -> Any:
    """JSON of a user-supplied file: integers of more than 30 digits, ``NaN``/``Infinity`` literals and
    absurd nesting are errors naming the file, not crashes (a float such as ``1e400`` reads as inf and
    is refused by the schema checks, which want finite numbers)."""
    from ..errors import TlsnoiseError

    try:
        return json.loads(text, parse_int=_int, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise TlsnoiseError(f"not valid JSON ({exc.msg})", path=path, line=exc.lineno) from None
    except RecursionError:
        raise TlsnoiseError("not a tlsnoise document: nested too deeply", path=path) from None
    except ValueError as exc:
        raise TlsnoiseError(f"not valid JSON ({exc})", path=path) from None


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")
