"""Regions of interest on a scan grid: column/row windows, angle windows, an xyz box, or the largest
plane found automatically (docs/method.md, steps 2-6)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import cartesian_to_polar
from ..scan import Scan

__all__ = [
    "CandidatePlane",
    "Region",
    "candidate_planes",
    "criteria_mask",
    "largest_plane_mask",
    "region_mask",
]

Interval = tuple[float, float]


@dataclass(frozen=True)
class Region:
    """A region of interest; every given criterion must hold.  Angles in radians, lengths in metres.

    Attributes
    ----------
    cols, rows
        Half-open index windows ``[start, stop)`` of columns (lines) and rows.
    lam, phi
        Angle windows ``[lo, hi]``; ``lam`` may wrap through +-pi (``lo > hi``).
    box
        ``((xmin, xmax), (ymin, ymax), (zmin, zmax))`` in the scanner frame.
    auto_plane
        Keep only the points near the largest plane (RANSAC, threshold ``auto_threshold`` [m]).
    plane
        ``((nx, ny, nz), d, tol)``: only the points within ``tol`` [m] of the plane ``n^T x = d``
        (a patch found on the grid, :mod:`tlsnoise.extraction.patches`).
    exclude
        Planes ``((nx, ny, nz), d, tol)`` whose points are left out (the other patches of a scene,
        so that no point near two planes' intersection belongs to two targets).
    """

    cols: tuple[int, int] | None = None
    rows: tuple[int, int] | None = None
    lam: Interval | None = None
    phi: Interval | None = None
    box: tuple[Interval, Interval, Interval] | None = None
    auto_plane: bool = False
    auto_threshold: float = 0.005
    plane: tuple[tuple[float, float, float], float, float] | None = None
    exclude: tuple[tuple[tuple[float, float, float], float, float], ...] = ()

    def __post_init__(self) -> None:
        # checked when made, with the fields the command line names: a string '0:50' or a float row
        # raised from deep inside the analysis
        for name in ("cols", "rows"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _index_window(v, name))
        for name in ("lam", "phi"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _number_pair(v, name, "LO, HI [rad]"))
        if self.box is not None:
            if not _sequence(self.box, 3):
                raise TlsnoiseError(
                    f"expected three (MIN, MAX) pairs for x, y, z [m], got {self.box!r}", field="box"
                )
            box = tuple(_number_pair(b, "box", "MIN, MAX [m] per axis") for b in self.box)
            object.__setattr__(self, "box", box)
        if not isinstance(self.auto_plane, bool):
            raise TlsnoiseError(f"expected true or false, got {self.auto_plane!r}", field="auto_plane")
        t = self.auto_threshold
        if not (_real(t) and t > 0):
            raise TlsnoiseError(f"expected a distance > 0 [m], got {t!r}", field="auto_threshold")

    def is_empty(self) -> bool:
        """True when no bound of the region is set (the whole scan)."""
        return (
            all(v is None for v in (self.cols, self.rows, self.lam, self.phi, self.box, self.plane))
            and not self.auto_plane
        )

    def to_dict(self) -> dict:
        """The region's bounds as plain values (``result.json`` ``options.region``)."""
        return {
            "cols": self.cols,
            "rows": self.rows,
            "lam_rad": self.lam,
            "phi_rad": self.phi,
            "box_m": self.box,
            "auto_plane": self.auto_plane,
            "auto_threshold_m": self.auto_threshold,
            "plane": None
            if self.plane is None
            else {"normal": list(self.plane[0]), "d_m": self.plane[1], "tolerance_m": self.plane[2]},
            "exclude": [{"normal": list(n), "d_m": d, "tolerance_m": t} for n, d, t in self.exclude],
        }


def _real(v: Any) -> bool:
    """A finite real number (not a bool)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and np.isfinite(v)


def _sequence(v: Any, n: int) -> bool:
    return isinstance(v, (tuple, list, np.ndarray)) and len(v) == n


def _index_window(v: Any, name: str) -> tuple[int, int]:
    """``(START, STOP)``: two integers, ``0 <= START``."""
    ok = _sequence(v, 2) and all(
        isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0 for x in v
    )
    if not ok:
        raise TlsnoiseError(f"expected (START, STOP), two integers >= 0, got {v!r}", field=name)
    return int(v[0]), int(v[1])


def _number_pair(v: Any, name: str, what: str) -> tuple[float, float]:
    if not (_sequence(v, 2) and all(_real(x) for x in v)):
        raise TlsnoiseError(f"expected ({what}), two finite numbers, got {v!r}", field=name)
    return float(v[0]), float(v[1])


def region_mask(scan: Scan, region: Region | None = None, seed: int = 0) -> NDArray[np.bool_]:
    """Cells of ``scan`` that are valid and inside ``region``, shape ``(n_cols, n_rows)``."""
    mask = criteria_mask(scan, region)
    if region is not None and region.auto_plane:
        mask &= largest_plane_mask(scan, mask, region.auto_threshold, seed)
    if not mask.any():
        whole = not scan.valid.any()
        raise TlsnoiseError(
            "the scan holds no valid point (every cell is a no-return)"
            if whole
            else "the region of interest holds no valid point",
            path=scan.meta.source,
            field="region",
        )
    return mask


def criteria_mask(scan: Scan, region: Region | None = None, col0: int = 0) -> NDArray[np.bool_]:
    """Valid cells that meet the windows and the box of ``region`` (not the automatic plane), for a
    scan or a block of columns starting at column ``col0`` (as streamed); may be empty.  The angle,
    box and plane criteria are evaluated inside the column and row windows only (a patch's region
    costs its window, not the scan)."""
    mask = scan.valid.copy()
    if region is None or region.is_empty():
        return mask
    cs, rs = slice(0, scan.n_cols), slice(0, scan.n_rows)
    if region.cols is not None:
        a, b = region.cols
        if not (0 <= a < b):
            raise TlsnoiseError(
                f"column window must satisfy 0 <= start < stop, got {region.cols}", field="cols"
            )
        cs = slice(min(max(a - col0, 0), scan.n_cols), min(max(b - col0, 0), scan.n_cols))
    if region.rows is not None:
        a, b = region.rows
        if not (0 <= a < b):
            raise TlsnoiseError(f"row window must satisfy 0 <= start < stop, got {region.rows}", field="rows")
        rs = slice(min(a, scan.n_rows), min(b, scan.n_rows))
    out = np.zeros_like(mask)
    sub = mask[cs, rs]
    if sub.size == 0:
        return out
    xyz = scan.xyz[cs, rs]
    with np.errstate(invalid="ignore"):
        if region.phi is not None or region.lam is not None:
            _, phi, lam = cartesian_to_polar(xyz)
        if region.phi is not None:
            lo, hi = region.phi
            sub &= (phi >= lo) & (phi <= hi)
        if region.lam is not None:
            lo, hi = region.lam
            if lo <= hi:
                sub &= (lam >= lo) & (lam <= hi)
            else:  # window through +-pi
                sub &= (lam >= lo) | (lam <= hi)
        if region.box is not None:
            for axis, (lo, hi) in enumerate(region.box):
                if not lo < hi:
                    raise TlsnoiseError(f"box limits must satisfy min < max, got {(lo, hi)}", field="box")
                c = xyz[..., axis]
                sub &= (c >= lo) & (c <= hi)
        if region.plane is not None:
            n, d, tol = region.plane
            n = np.asarray(n, float)
            if not (n.shape == (3,) and abs(float(np.linalg.norm(n)) - 1.0) < 1e-6 and tol > 0):
                raise TlsnoiseError(
                    f"expected a unit normal and a tolerance > 0, got {region.plane}", field="plane"
                )
            sub &= np.abs(xyz @ n - d) <= tol
        for n, d, tol in region.exclude:
            sub &= np.abs(xyz @ np.asarray(n, float) - d) > tol
    out[cs, rs] = sub
    return out


def largest_plane_mask(
    scan: Scan, within: NDArray[np.bool_], threshold: float = 0.005, seed: int = 0, trials: int = 500
) -> NDArray[np.bool_]:
    """Cells within ``threshold`` of the plane supported by most points (seeded RANSAC)."""
    col, row = np.nonzero(within)
    if col.size < 3:
        raise TlsnoiseError("fewer than 3 points to look for a plane in", field="region")
    p = scan.xyz[col, row]
    nrm, d = _ransac_plane(p, threshold, np.random.default_rng(seed), trials)
    out = np.zeros(scan.shape, bool)
    out[col, row] = np.abs(p @ nrm - d) <= threshold
    return out


@dataclass(frozen=True)
class CandidatePlane:
    """A plane found by :func:`candidate_planes`: its cells' window and the points near it."""

    normal: tuple[float, float, float]
    d: float
    n_points: int
    cols: tuple[int, int]
    rows: tuple[int, int]
    n_lines: int
    median_points_per_line: float

    def flags(self) -> str:
        """The region options that select it (the window, then the largest plane inside)."""
        return f"--cols {self.cols[0]}:{self.cols[1]} --rows {self.rows[0]}:{self.rows[1]} --auto-plane"


def candidate_planes(
    scan: Scan,
    within: NDArray[np.bool_] | None = None,
    threshold: float = 0.005,
    max_planes: int = 5,
    min_points: int = 1000,
    seed: int = 0,
    trials: int = 300,
) -> list[CandidatePlane]:
    """Planes in the scan, largest first: sequential RANSAC (the largest plane, then the largest in
    what is left, ...).  Each keeps the biggest contiguous block of columns of its cells (a plane
    seen twice, e.g. a floor on both sides of an object, is split at the gap), and its window holds
    the central 98 % of those cells; planes of fewer than ``min_points`` points are not reported."""
    within = scan.valid if within is None else (within & scan.valid)
    col, row = np.nonzero(within)
    p = scan.xyz[col, row]
    rng = np.random.default_rng(seed)
    left = np.ones(col.size, bool)
    out: list[CandidatePlane] = []
    while len(out) < max_planes and left.sum() >= max(min_points, 3):
        idx = np.flatnonzero(left)
        nrm, d = _ransac_plane(p[idx], threshold, rng, trials)
        near = idx[np.abs(p[idx] @ nrm - d) <= threshold]
        left[near] = False
        if near.size < min_points:
            break
        c, r = col[near], row[near]
        used = np.unique(c)
        breaks = np.flatnonzero(np.diff(used) > 3) + 1  # gaps of more than 3 lines split the plane
        runs = np.split(used, breaks)
        counts = [np.isin(c, run).sum() for run in runs]
        keep = np.isin(c, runs[int(np.argmax(counts))])
        c, r = c[keep], r[keep]
        if c.size < min_points:
            continue
        c0, c1 = (int(v) for v in np.quantile(c, [0.01, 0.99]).round())
        r0, r1 = (int(v) for v in np.quantile(r, [0.01, 0.99]).round())
        per_line = np.bincount(c - c.min())
        per_line = per_line[per_line > 0]
        out.append(
            CandidatePlane(
                tuple(float(v) for v in nrm),
                float(d),
                int(c.size),
                (c0, c1 + 1),
                (r0, r1 + 1),
                int(per_line.size),
                float(np.median(per_line)),
            )
        )
    return out


def _ransac_plane(
    p: NDArray[np.float64], threshold: float, rng: np.random.Generator, trials: int
) -> tuple[NDArray[np.float64], float]:
    """The plane through three of the points that most points lie within ``threshold`` of."""
    sub = p if p.shape[0] <= 50_000 else p[rng.choice(p.shape[0], 50_000, replace=False)]
    best = (-1, None, 0.0)
    for _ in range(trials):
        a, b, c = sub[rng.integers(0, sub.shape[0], 3)]
        nrm = np.cross(b - a, c - a)
        ln = np.linalg.norm(nrm)
        if ln < 1e-12:
            continue
        nrm = nrm / ln
        d = nrm @ a
        cnt = int(np.count_nonzero(np.abs(sub @ nrm - d) <= threshold))
        if cnt > best[0]:
            best = (cnt, nrm, d)
    _, nrm, d = best
    if nrm is None:
        raise TlsnoiseError("no plane found in the region", field="region")
    return nrm, d


@dataclass(frozen=True)
class RegionOverview:
    """What ``tlsnoise preview`` draws: the grid as an image, the region and the candidate planes.

    ``image`` is ``(n_cols, n_rows)`` range [m] or intensity (NaN where there is no return);
    ``lam_of_col`` / ``phi_of_row`` the median angles [rad] of each column and row (NaN when empty);
    ``region`` the cells of the region options (None without any).
    """

    image: NDArray[np.float64]
    quantity: str
    lam_of_col: NDArray[np.float64]
    phi_of_row: NDArray[np.float64]
    region: NDArray[np.bool_] | None
    candidates: list[CandidatePlane]


def region_overview(
    scan: Scan,
    region: Region | None = None,
    quantity: str = "range",
    threshold: float = 0.005,
    max_planes: int = 5,
    min_points: int = 1000,
    seed: int = 0,
    scene: Any = None,
) -> RegionOverview:
    """The data of a preview: image, angle axes, region cells, and the candidate planes inside the
    region (the whole scan without one); with ``scene`` (a
    :class:`~tlsnoise.extraction.patches.PatchSearch`) its patches instead, their cells as the
    region."""
    if quantity not in ("range", "intensity"):
        raise TlsnoiseError(f"quantity must be 'range' or 'intensity', got {quantity!r}", field="quantity")
    img = np.where(scan.valid, scan.r if quantity == "range" else scan.intensity, np.nan)
    with np.errstate(all="ignore"):
        lam = np.where(scan.valid, scan.lam, np.nan)
        phi = np.where(scan.valid, scan.phi, np.nan)
        empty_c, empty_r = ~scan.valid.any(axis=1), ~scan.valid.any(axis=0)
        lam_c = np.full(scan.n_cols, np.nan)
        phi_r = np.full(scan.n_rows, np.nan)
        lam_c[~empty_c] = np.nanmedian(lam[~empty_c], axis=1)
        phi_r[~empty_r] = np.nanmedian(phi[:, ~empty_r], axis=0)
    mask = None if region is None or region.is_empty() else region_mask(scan, region, seed)
    if scene is not None:
        cands = []
        mask = np.zeros(scan.shape, bool)
        for p in scene.patches:
            mask[p.cols, p.rows] = True
            per_line = np.bincount(np.unique(p.cols, return_inverse=True)[1])
            cands.append(
                CandidatePlane(
                    tuple(float(x) for x in p.normal),
                    float(p.d),
                    p.n_points,
                    (int(p.cols.min()), int(p.cols.max()) + 1),
                    (int(p.rows.min()), int(p.rows.max()) + 1),
                    p.n_lines,
                    float(np.median(per_line)),
                )
            )
        return RegionOverview(img, quantity, lam_c, phi_r, mask, cands)
    cands = candidate_planes(scan, mask, threshold, max_planes, min_points, seed)
    return RegionOverview(img, quantity, lam_c, phi_r, mask, cands)
