"""PTX writer (Leica / Z+F ASCII point grids; the format and the reader: :mod:`tlsnoise.io.ptx`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..scan import Scan
from .atomic import atomic_write

__all__ = ["write_ptx"]


def _format_header(scan: Scan) -> str:
    m = scan.meta
    lines = [str(scan.n_cols), str(scan.n_rows)]
    lines.append(" ".join(f"{v:.10g}" for v in m.scanner_position))
    lines.extend(" ".join(f"{v:.10g}" for v in row) for row in m.scanner_axes)
    lines.extend(" ".join(f"{v:.10g}" for v in row) for row in m.transform.T)
    return "\n".join(lines) + "\n"


def write_ptx(
    path: str | Path, scans: Scan | list[Scan], precision: int = 6, chunk_points: int = 200_000
) -> None:
    """Write one or several scans to a PTX file, atomically.

    Invalid cells are written as ``0 0 0 intensity``.  Coordinates and intensity are written with
    ``precision`` decimals (6 = micrometres); colours when the scan has them.
    """
    if isinstance(scans, Scan):
        scans = [scans]
    p = int(precision)
    with atomic_write(path, "w", encoding="ascii", newline="\n") as fh:
        for scan in scans:
            fh.write(_format_header(scan))
            xyz = np.where(scan.valid[..., None], scan.xyz, 0.0).reshape(-1, 3)
            inten = np.nan_to_num(scan.intensity.reshape(-1), nan=0.0)
            cols = [xyz, inten[:, None]]
            fmt = f"%.{p}f %.{p}f %.{p}f %.{p}f"
            if scan.rgb is not None:
                cols.append(scan.rgb.reshape(-1, 3).astype(float))
                fmt += " %d %d %d"
            table = np.hstack(cols)
            # -0.000000 and 0.000000 must read back alike; write positive zeros.
            table = np.where(np.round(table, p) == 0.0, 0.0, table)
            line = fmt + "\n"
            for s in range(0, table.shape[0], chunk_points):
                part = table[s : s + chunk_points]
                fh.write((line * part.shape[0]) % tuple(part.ravel()))
