"""A memory budget for allocations whose size the input decides.

A tiny file can ask for an enormous array: a CSV record with row 1e12, an E57 whose ``rowIndex`` runs
to 65535 for eight points, ``vcm --n 1000000000000``.  Every such allocation is checked first with
:func:`check_allocation` (against the budget) or :func:`check_grid` (also against the number of points
the input really holds), and refused with a one-line :class:`~tlsnoise.errors.TlsnoiseError` that
gives the figure and the remedy.

The budget is 25 % of the machine's memory by default; ``--max-memory`` on the command line or the
environment variable ``TLSNOISE_MAX_MEMORY`` set it (``4G``, ``500M``, ``123456789`` bytes or ``40%``).
"""

from __future__ import annotations

import math
import os
import re

from .errors import TlsnoiseError

__all__ = [
    "BYTES_PER_CELL",
    "budget",
    "check_allocation",
    "check_grid",
    "format_bytes",
    "parse_size",
    "set_budget",
]

DEFAULT_SHARE = 0.25
BYTES_PER_CELL = 64  # a grid cell: xyz (24), valid (1), intensity (8), time (8), polar copies later
MAX_CELLS_PER_POINT = 1000  # a grid this much larger than its points is corrupt indices, not a scan
_UNITS = {"": 1, "B": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}
_budget: int | None = None


def total_memory() -> int:
    """Physical memory of the machine in bytes (8 GiB where the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):  # pragma: no cover - non-POSIX systems
        return 8 << 30


def parse_size(text: str, field: str = "max-memory") -> int:
    """Bytes from ``4G``, ``500M``, ``1.5e9``, ``123456`` or ``40%`` (of the machine's memory)."""
    m = re.fullmatch(r"([0-9]*\.?[0-9]+(?:E[+-]?[0-9]+)?)\s*([KMGT%]?)(?:I?B)?", str(text).strip().upper())
    if not m:
        raise TlsnoiseError(f"expected a size such as 4G, 500M or 25%, got {text!r}", field=field)
    value, unit = float(m[1]), m[2]
    nbytes = value / 100 * total_memory() if unit == "%" else value * _UNITS[unit]
    if not (math.isfinite(nbytes) and nbytes >= 1 << 20):
        raise TlsnoiseError(f"expected at least 1M, got {text!r}", field=field)
    return int(nbytes)


def set_budget(spec: str | int | None = None) -> int:
    """Set the budget from ``spec`` (see :func:`parse_size`; an int is bytes), else from
    ``TLSNOISE_MAX_MEMORY``, else 25 % of the machine's memory; returns it in bytes."""
    global _budget
    if spec is None:
        env = os.environ.get("TLSNOISE_MAX_MEMORY")
        _budget = parse_size(env, "TLSNOISE_MAX_MEMORY") if env else int(DEFAULT_SHARE * total_memory())
    elif isinstance(spec, int):
        _budget = int(spec)
    else:
        _budget = parse_size(spec)
    return _budget


def budget() -> int:
    """The current budget in bytes."""
    return _budget if _budget is not None else set_budget()


def format_bytes(n: float) -> str:
    """``1.5 GiB``-style text."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} PiB"  # pragma: no cover


def check_allocation(
    nbytes: float, what: str, remedy: str, path: str | None = None, field: str | None = None
) -> None:
    """Raise before an allocation of ``nbytes`` that exceeds the budget."""
    if nbytes > budget():
        raise TlsnoiseError(
            f"{what} would need {format_bytes(nbytes)}, more than the memory budget of "
            f"{format_bytes(budget())} (--max-memory); {remedy}",
            path=path,
            field=field,
        )


def check_grid(
    n_cols: int, n_rows: int, n_points: int, path: str | None = None, field: str | None = None
) -> None:
    """Refuse a grid the indices make far larger than the points justify, or larger than the budget."""
    cells = int(n_cols) * int(n_rows)
    if cells > MAX_CELLS_PER_POINT * max(n_points, 1) + 1_000_000:
        raise TlsnoiseError(
            f"the row/column indices span a grid of {n_cols} x {n_rows} = {cells:.3g} cells for only "
            f"{n_points} points; expected a (nearly) dense grid: the indices look corrupt",
            path=path,
            field=field,
        )
    check_allocation(
        cells * BYTES_PER_CELL,
        f"a grid of {n_cols} x {n_rows} cells",
        "read a smaller part of the scan or raise --max-memory",
        path,
        field,
    )
