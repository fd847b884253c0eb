"""The same points twice: no point may enter the source model twice.  Two targets of one scan (the
same file or a byte copy, the same scan index) must not share a grid cell; two targets of different
files must not hold the same points by content (a scan and its conversion, e.g. a PTX and the NPZ
``simulate`` writes beside it, whose grids may be numbered differently): most of the points of one
lying within :data:`SAME_POINT_TOL` of points of the other."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..extraction.target import Points
from .spec import TargetSpec

__all__ = ["SAME_POINT_TOL", "same_content", "same_points"]

# two points this close [m] are one point written twice (a PTX keeps 6 decimals: 1e-6 m); independent
# scans of one target differ by their noise (0.3 mm range noise: 2e-5 m in a fifth of the points at
# most, down to 0.05 mm noise)
SAME_POINT_TOL = 2e-5
SAME_SHARE = 0.5  # of the sampled points: above, the two hold the same points
SAMPLE = 2000  # points of one set looked up in the other


def same_points(a: NDArray[np.float64], b: NDArray[np.float64], tol: float = SAME_POINT_TOL) -> float:
    """The share of (up to :data:`SAMPLE` evenly spread) points of ``b`` ``(m, 3)`` that lie within
    ``tol`` [m] of a point of ``a`` ``(n, 3)``; 0 when their extents do not overlap."""
    from scipy.spatial import cKDTree

    a, b = np.asarray(a, float).reshape(-1, 3), np.asarray(b, float).reshape(-1, 3)
    if a.shape[0] == 0 or b.shape[0] == 0:
        return 0.0
    lo, hi = a.min(axis=0) - tol, a.max(axis=0) + tol
    sample = b[np.linspace(0, b.shape[0] - 1, min(SAMPLE, b.shape[0])).astype(np.int64)]
    inside = np.all((sample >= lo) & (sample <= hi), axis=1)
    if not inside.any():
        return 0.0
    d, _ = cKDTree(a).query(sample[inside], distance_upper_bound=tol)
    return float(np.count_nonzero(np.isfinite(d))) / sample.shape[0]


def same_points_message(what_a: str, what_b: str, share: float, files: str = "") -> str:
    """The error line of two sets of points that are one (the remedy before the files, which may be
    long: the line is cut at 400 characters)."""
    return (
        f"{what_a} and {what_b} hold the same points ({100 * share:.0f} % of those looked up lie "
        f"within {1e3 * SAME_POINT_TOL:g} mm of each other: one scan in two files, e.g. a PTX and its "
        "NPZ): give each scan once (each point would count twice, the standard errors shrink as if "
        f"there were twice the data){files}"
    )


def same_content(a: str | Path, b: str | Path) -> bool:
    """The two files hold the same bytes: the same file (path or inode), or a copy (same size and
    SHA-256; hashed only when the sizes agree)."""
    import hashlib
    import os

    pa, pb = Path(a), Path(b)
    try:
        if pa.resolve() == pb.resolve() or os.path.samefile(pa, pb):
            return True
        if pa.stat().st_size != pb.stat().st_size:
            return False
    except OSError:
        return False

    def digest(p: Path) -> bytes:
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 22), b""):
                h.update(block)
        return h.digest()

    return digest(pa) == digest(pb)


def _check_no_shared_points(targets: list[TargetSpec], names: list[str], points: list[Points]) -> None:
    """No point may enter the source model twice: two targets of the same scan (the same file, or a
    copy of it, and the same scan index) must not share a grid cell.  The targets of one scan mark
    their cells on one grid of owners, in order: a cell already owned is shared."""
    groups: list[tuple[int, np.ndarray]] = []  # (first target of the scan, its grid of owners)
    for i, t in enumerate(targets):
        owner = None
        for k, grid in groups:
            tk = targets[k]
            if (
                t.scan_index == tk.scan_index
                and points[i].shape == points[k].shape
                and same_content(t.path, tk.path)
            ):
                owner = grid
                break
        if owner is None:
            owner = np.zeros(points[i].shape, np.int32)
            groups.append((i, owner))
        prev = owner[points[i].cols, points[i].rows]
        taken = np.flatnonzero(prev)
        if taken.size:
            j = int(prev[taken].min()) - 1
            shared = int(np.count_nonzero(prev == j + 1))
            tj = targets[j]
            same = "the same file" if Path(t.path).resolve() == Path(tj.path).resolve() else "copies"
            raise TlsnoiseError(
                f"targets '{names[j]}' and '{names[i]}' share {shared} points of one scan ({same}: "
                f"{tj.path}, {t.path}): each would count twice and the standard errors shrink as if "
                "there were twice the data; give each scan once, with regions that do not overlap",
                field="targets",
            )
        owner[points[i].cols, points[i].rows] = i + 1
    # targets of different files: the same points by content
    for i, t in enumerate(targets):
        for j in range(i):
            if same_content(t.path, targets[j].path):
                continue  # one scan: the cells above decide
            share = same_points(points[j].xyz, points[i].xyz)
            if share > SAME_SHARE:
                raise TlsnoiseError(
                    same_points_message(
                        f"targets '{names[j]}'", f"'{names[i]}'", share, f"; {targets[j].path}, {t.path}"
                    ),
                    field="targets",
                )
