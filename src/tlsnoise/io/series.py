"""Residual series a user already has: text/CSV (one column per channel) or ``.npy``.

Text: an optional header line names the columns (for example ``r,phi,lam``); comma, semicolon, tab or
space separated; ``#`` starts a comment.  Without a header the columns are called ``c1, c2, ...``
(``r, phi, lam`` when there are exactly three).  ``.npy``: a 1-D array (one channel) or a 2-D array
with one column per channel.  Values in the file's own units; NaN or non-numeric values are errors.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError, one_line

__all__ = ["read_series"]


def _default_names(k: int) -> list[str]:
    return ["r", "phi", "lam"] if k == 3 else [f"c{i + 1}" for i in range(k)]


def read_series(path: str | Path) -> dict[str, NDArray[np.float64]]:
    """Read named series from a text/CSV or ``.npy`` file (see module docstring)."""
    from . import check_file

    p = Path(path)
    check_file(p, "a file of residual series")
    if p.suffix.lower() == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except (OSError, ValueError, EOFError) as exc:
            raise TlsnoiseError(f"not a readable .npy file ({one_line(str(exc), 120)})", path=p) from None
        if not isinstance(a, np.ndarray):
            raise TlsnoiseError("holds an NPZ archive, not a single .npy array", path=p)
        if a.dtype.kind not in "fiu" or a.ndim not in (1, 2):
            raise TlsnoiseError(f"expected a 1-D or 2-D numeric array, got {a.dtype} {a.shape}", path=p)
        a = np.asarray(a, float)
        if a.ndim == 1:
            a = a[:, None]
        if a.shape[1] > a.shape[0]:
            raise TlsnoiseError(
                f"{a.shape[1]} columns of {a.shape[0]} samples: expected one column per channel "
                "(samples down the rows); transpose the array",
                path=p,
            )
        names = _default_names(a.shape[1])
        return _check(dict(zip(names, a.T, strict=True)), p, None)
    try:
        text = p.read_text(encoding="utf-8-sig", errors="replace")
    except OSError as exc:
        raise TlsnoiseError(f"cannot read ({exc.strerror})", path=p) from None
    lines = [(i + 1, ln) for i, ln in enumerate(text.splitlines())]
    lines = [(i, ln.split("#", 1)[0].strip()) for i, ln in lines]
    lines = [(i, ln) for i, ln in lines if ln]
    if not lines:
        raise TlsnoiseError("empty file; expected one column per channel", path=p, line=1)
    sep = re.compile(r"[,;\t ]+")
    first_no, first = lines[0]
    toks = [t for t in sep.split(first) if t]
    header = None
    try:
        [float(t) for t in toks]
    except ValueError:
        header = [t.strip().strip("'\"") for t in toks]
        lines = lines[1:]
    if not lines:
        raise TlsnoiseError("no data after the header", path=p, line=first_no + 1)
    k = len(header) if header else len(toks)
    rows = []
    for ln_no, ln in lines:
        t = [x for x in sep.split(ln) if x]
        if len(t) != k:
            raise TlsnoiseError(f"expected {k} values, found {len(t)}", path=p, line=ln_no)
        try:
            rows.append([float(x) for x in t])
        except ValueError:
            bad = next(x for x in t if not _is_float(x))
            raise TlsnoiseError(f"not a number: {bad!r}", path=p, line=ln_no) from None
    a = np.array(rows, float)
    names = header or _default_names(k)
    if len(set(names)) != len(names):
        raise TlsnoiseError(f"duplicate column names in the header {names}", path=p, line=first_no)
    return _check(dict(zip(names, a.T, strict=True)), p, [n for n, _ in lines])


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _check(cols: dict[str, NDArray[np.float64]], p: Path, line_nos: list[int] | None):
    for name, v in cols.items():
        bad = np.flatnonzero(np.isinf(v))  # NaN is a missing sample (tlsnoise.noise.missing)
        if bad.size:
            where = {"line": line_nos[bad[0]]} if line_nos else {}
            raise TlsnoiseError(
                f"infinite value at sample {bad[0] + 1}; expected finite residuals (nan marks a missing "
                "sample)",
                path=p,
                field=name,
                **where,
            )
        fin = np.abs(v[np.isfinite(v)])
        top = float(fin.max()) if fin.size else 0.0
        if top > SCALE_RANGE[1] or 0.0 < top < SCALE_RANGE[0]:
            raise TlsnoiseError(
                f"its values reach {top:.3g}: the estimators work with their squares and products, "
                f"which leave the range of floating point; give the series in a unit that keeps them "
                f"between {SCALE_RANGE[0]:g} and {SCALE_RANGE[1]:g} (e.g. metres or millimetres, radians)",
                path=p,
                field=name,
            )
    return {k: np.ascontiguousarray(v) for k, v in cols.items()}


# the magnitudes a residual series may take (its periodogram holds products of n values)
SCALE_RANGE = (1e-100, 1e100)
