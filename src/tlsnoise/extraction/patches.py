"""Planar patches found on the organised scan grid (region growing on local normals).

A scan is a grid: neighbouring cells are neighbouring points on the surface unless an edge lies
between them.  The patches are grown on that grid, not in 3-D space (Holz & Behnke 2012, Trevor et
al. 2013, PCL's organised multi-plane segmentation, work alike):

1. *Local planes*: for every cell, the plane of the valid points in a ``window x window``
   neighbourhood (moments by box filters, the coordinates centred on the scan's centroid against
   cancellation): its normal (the smallest eigenvector of the local covariance), its surface
   variation ``lambda_0 / (lambda_0 + lambda_1 + lambda_2)`` (0 on a plane, 1/3 for isotropic
   scatter; Pauly et al. 2002) and its rms ``sqrt(lambda_0)``, the local noise across the surface.
2. *Growing*: two 4-neighbouring planar cells (surface variation at most ``max_variation``) belong to
   one patch when their normals differ by at most ``max_angle_deg`` and each point lies within
   ``distance_k`` local rms of the other's local plane; the patches are the connected components of
   that graph (:func:`scipy.sparse.csgraph.connected_components`).
3. *Checks* (what is not a plane is rejected, with the reason), after the cells farther than
   ``TRIM_K`` robust scales from the candidate's plane are trimmed (cells grown in across an
   edge): too few points or lines; a strip
   narrower than ``min_width_m`` across its smaller extent; a curved surface, whose rms about its
   best plane exceeds ``rms_factor`` times its median local rms (a cylinder's stripe: smooth
   locally, bent over its width).
4. *Merging*: patches whose planes agree (normals within ``merge_angle_deg``, each patch's points
   within ``distance_k`` rms of the other's plane on average) are one plane seen in several parts
   (a wall behind a pillar), merged.

A grid of more than ``max_cells`` cells is searched on every ``k``-th column and row (``k`` the
smallest that brings it within ``max_cells``): the scan as a ``k`` times coarser scan would see it,
the local windows ``k`` times wider on the surface.  Each patch found there is then given every
valid cell of the full grid in the ``k x k`` blocks of its coarse cells whose point lies within
``distance_k`` rms of the patch's plane, and its statistics are those of the full cells
(tests/test_patches.py compares the two searches).

Each :class:`Patch` carries its plane, cells, lines, incidence and range spans and planarity
statistics; :func:`find_patches` returns them largest first, with the rejected candidates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..scan import Scan

__all__ = ["Patch", "PatchOptions", "PatchSearch", "find_patches", "local_planes", "smallest_eigenpair"]

EIGEN_BLOCK = 1 << 20  # cells per block of the local planes' eigenpairs


@dataclass(frozen=True)
class PatchOptions:
    """The thresholds of :func:`find_patches` (module docstring)."""

    window: int = 5
    max_variation: float = 0.01
    max_angle_deg: float = 3.0
    distance_k: float = 4.0
    min_points: int = 1000
    min_lines: int = 10
    min_width_m: float = 0.05
    rms_factor: float = 3.0
    merge_angle_deg: float = 2.0
    max_cells: int = 3_000_000

    def __post_init__(self) -> None:
        if not (isinstance(self.window, int) and self.window >= 3 and self.window % 2 == 1):
            raise TlsnoiseError(f"must be an odd integer >= 3, got {self.window!r}", field="window")
        for name in (
            "max_variation",
            "max_angle_deg",
            "distance_k",
            "min_width_m",
            "rms_factor",
            "merge_angle_deg",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TlsnoiseError(f"must be a positive number, got {v!r}", field=name)
        for name in ("min_points", "min_lines", "max_cells"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise TlsnoiseError(f"must be an integer >= 1, got {v!r}", field=name)


@dataclass(frozen=True)
class Patch:
    """One planar patch: the plane ``n^T x = d`` (``d >= 0``), its cells and their statistics."""

    normal: NDArray[np.float64]
    d: float
    cols: NDArray[np.int64]
    rows: NDArray[np.int64]
    rms_m: float  # about its best plane
    local_rms_m: float  # the median local rms of its cells (noise across the surface)
    extent_m: tuple[float, float]  # along its two principal directions in the plane
    incidence_deg: tuple[float, float]
    range_m: tuple[float, float]
    merged_from: int = 1

    @property
    def n_points(self) -> int:
        return int(self.cols.size)

    @property
    def n_lines(self) -> int:
        return int(np.unique(self.cols).size)

    def to_dict(self) -> dict[str, Any]:
        return {
            "normal": self.normal.tolist(),
            "d": self.d,
            "n_points": self.n_points,
            "n_lines": self.n_lines,
            "cols": [int(self.cols.min()), int(self.cols.max())],
            "rows": [int(self.rows.min()), int(self.rows.max())],
            "rms_m": self.rms_m,
            "local_rms_m": self.local_rms_m,
            "extent_m": list(self.extent_m),
            "incidence_deg": list(self.incidence_deg),
            "range_m": list(self.range_m),
            "merged_from": self.merged_from,
        }


@dataclass(frozen=True)
class PatchSearch:
    """The patches, largest first, and the rejected candidates with their reasons."""

    patches: list[Patch]
    rejected: list[dict[str, Any]] = field(default_factory=list)
    planar_share: float = math.nan  # of the cells with a local plane: those planar enough
    median_variation: float = math.nan  # the local planes' median surface variation
    options: PatchOptions | None = None  # the thresholds used

    def why_none(self) -> str:
        """What to change when no patch was found: the rejected candidates, or the local planarity
        test that no cell passed, with the options that relax it."""
        o = self.options or PatchOptions()
        if self.rejected:
            reasons = "; ".join(str(r.get("reason")) for r in self.rejected[:3])
            more = f" and {len(self.rejected) - 3} more" if len(self.rejected) > 3 else ""
            return f"{len(self.rejected)} candidate(s) rejected ({reasons}{more})"
        return (
            f"{100 * self.planar_share:.0f} % of the cells are locally planar (median surface variation "
            f"{self.median_variation:.3g} in {o.window} x {o.window} windows, at most {o.max_variation:g} "
            "taken as planar: the noise is large for the window); try a larger --patch-window (e.g. 21) "
            "or --patch-variation"
        )


def local_planes(
    xyz: NDArray[np.float64], valid: NDArray[np.bool_], window: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Per cell: the local plane's unit normal ``(n_cols, n_rows, 3)``, surface variation, rms [m]
    and whether the window held enough valid points (at least half)."""
    from scipy.ndimage import uniform_filter

    v = valid.astype(float)
    c = xyz[valid].mean(axis=0) if valid.any() else np.zeros(3)
    X = np.where(valid[..., None], xyz - c, 0.0)
    cnt = uniform_filter(v, window, mode="constant")
    ok = valid & (cnt * window * window >= 0.5 * window * window)
    safe = np.maximum(cnt, 1e-12)
    mean = (
        np.stack([uniform_filter(X[..., i], window, mode="constant") for i in range(3)], -1) / safe[..., None]
    )
    C = np.empty((*valid.shape, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            m = uniform_filter(X[..., i] * X[..., j], window, mode="constant") / safe
            C[..., i, j] = C[..., j, i] = m - mean[..., i] * mean[..., j]
    del X, mean
    # the eigenpairs of the cells with a local plane, in blocks (the closed form's temporaries stay
    # small); elsewhere no plane: surface variation 1/3 (isotropic), rms 0, no normal
    lam0 = np.zeros(valid.shape)
    trace = np.ones(valid.shape)
    normal = np.zeros((*valid.shape, 3))
    where = np.flatnonzero(ok.ravel())
    Cf = C.reshape(-1, 3, 3)
    l0, tr, nv = lam0.reshape(-1), trace.reshape(-1), normal.reshape(-1, 3)
    for a in range(0, where.size, EIGEN_BLOCK):
        idx = where[a : a + EIGEN_BLOCK]
        l0[idx], tr[idx], nv[idx] = smallest_eigenpair(Cf[idx])
    l0[~ok.ravel()] = 1.0 / 3.0
    del C, Cf
    # the normal points away from the scanner (x . n >= 0)
    flip = np.sum(normal * xyz, axis=-1) < 0
    normal = np.where(flip[..., None], -normal, normal)
    var = lam0 / np.maximum(trace, 1e-300)
    rms = np.where(ok, np.sqrt(lam0), 0.0)
    return normal, var, rms, ok


def smallest_eigenpair(C: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """Smallest eigenvalue (clipped at 0), trace and unit eigenvector of symmetric 3 x 3 matrices
    ``C`` ``(..., 3, 3)``, in closed form (the trigonometric solution of the characteristic cubic,
    Smith 1961; the eigenvector as the largest cross product of two rows of ``C - lambda I``);
    where the smallest eigenvalue is not simple (isotropic or line-like windows, no plane), the
    vector is that of :func:`numpy.linalg.eigh`.  Tested against ``eigh``."""
    c00, c11, c22 = C[..., 0, 0], C[..., 1, 1], C[..., 2, 2]
    c01, c02, c12 = C[..., 0, 1], C[..., 0, 2], C[..., 1, 2]
    q = (c00 + c11 + c22) / 3.0
    p1 = c01 * c01 + c02 * c02 + c12 * c12
    p2 = (c00 - q) ** 2 + (c11 - q) ** 2 + (c22 - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    safe = np.where(p > 0, p, 1.0)
    b00, b11, b22 = (c00 - q) / safe, (c11 - q) / safe, (c22 - q) / safe
    b01, b02, b12 = c01 / safe, c02 / safe, c12 / safe
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    ang = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    lam_min = np.where(p > 0, q + 2.0 * p * np.cos(ang + 2.0 * np.pi / 3.0), q)
    lam_mid = np.where(p > 0, q + 2.0 * p * np.cos(ang - 2.0 * np.pi / 3.0), q)
    # rows of C - lambda I; the eigenvector is orthogonal to all of them
    r0 = np.stack([c00 - lam_min, c01, c02], -1)
    r1 = np.stack([c01, c11 - lam_min, c12], -1)
    r2 = np.stack([c02, c12, c22 - lam_min], -1)
    cands = [np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)]
    norms = np.stack([np.linalg.norm(v, axis=-1) for v in cands], -1)
    best = np.argmax(norms, axis=-1)
    vec = np.choose(best[..., None], cands)
    nb = np.take_along_axis(norms, best[..., None], -1)[..., 0]
    vec = vec / np.where(nb > 0, nb, 1.0)[..., None]
    # not simple (the two smallest eigenvalues within 1e-6 of the spread), or no cross product: eigh
    bad = ~((lam_mid - lam_min) > 1e-6 * np.maximum(2.0 * p, 1e-300)) | ~(nb > 0)
    if bad.any():
        _, v = np.linalg.eigh(C[bad])
        vec[bad] = v[..., :, 0]
    return np.clip(lam_min, 0.0, None), 3.0 * q, vec


def _plane(P: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, float, NDArray[np.float64], NDArray]:
    c = P.mean(axis=0)
    _, vec = np.linalg.eigh(np.cov((P - c).T))
    n = vec[:, 0]
    if n @ c < 0:
        n = -n
    d = float(n @ c)
    dist = P @ n - d
    return n, d, float(np.sqrt(np.mean(dist**2))), vec, c


def _extent(P: NDArray[np.float64], vec: NDArray[np.float64], c: NDArray[np.float64]) -> tuple[float, float]:
    """The extent of the points ``P`` along the two principal directions of their plane (``vec``
    from :func:`_plane`, centred on ``c``)."""
    return float(np.ptp((P - c) @ vec[:, 2])), float(np.ptp((P - c) @ vec[:, 1]))


def find_patches(
    scan: Scan, options: PatchOptions | None = None, map_jobs: Callable[[Callable, list], list] | None = None
) -> PatchSearch:
    """The planar patches of ``scan`` (module docstring).  ``map_jobs(fn, jobs)``: how the patches
    of a coarse search get their full-grid cells, ``[fn(j) for j in jobs]`` in order (default
    serial; e.g. :func:`tlsnoise.pipeline.executors.run_chunks` on processes: the same patches)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    o = options or PatchOptions()
    k = max(1, math.ceil(math.sqrt(scan.valid.size / o.max_cells)))
    # the grid searched: every k-th column and row (the full grid where it is within max_cells)
    xyz, valid = (scan.xyz, scan.valid) if k == 1 else (scan.xyz[::k, ::k], scan.valid[::k, ::k])
    n_c, n_r = valid.shape
    normal, var, rms, ok = local_planes(xyz, valid, o.window)
    planar = ok & (var <= o.max_variation)
    idx = np.full(valid.shape, -1, np.int64)
    idx[planar] = np.arange(int(planar.sum()))
    cos_max = math.cos(math.radians(o.max_angle_deg))
    rows_e, cols_e = [], []
    for da, db in ((1, 0), (0, 1)):
        a = planar[: n_c - da, : n_r - db] & planar[da:, db:]
        ia = np.argwhere(a)
        ib = ia + np.array([da, db])
        na = normal[ia[:, 0], ia[:, 1]]
        nb = normal[ib[:, 0], ib[:, 1]]
        pa = xyz[ia[:, 0], ia[:, 1]]
        pb = xyz[ib[:, 0], ib[:, 1]]
        tol = o.distance_k * np.maximum(rms[ia[:, 0], ia[:, 1]], rms[ib[:, 0], ib[:, 1]]) + 1e-9
        same = (
            (np.sum(na * nb, axis=1) >= cos_max)
            & (np.abs(np.sum(na * (pb - pa), 1)) <= tol)
            & (np.abs(np.sum(nb * (pa - pb), 1)) <= tol)
        )
        rows_e.append(idx[ia[same, 0], ia[same, 1]])
        cols_e.append(idx[ib[same, 0], ib[same, 1]])
    m = int(planar.sum())
    r_e = np.concatenate(rows_e) if rows_e else np.zeros(0, np.int64)
    c_e = np.concatenate(cols_e) if cols_e else np.zeros(0, np.int64)
    g = coo_matrix((np.ones(r_e.size), (r_e, c_e)), shape=(m, m))
    _, label = connected_components(g, directed=False)
    cells = np.argwhere(planar)
    order = np.argsort(label, kind="stable")
    cuts = np.flatnonzero(np.diff(label[order])) + 1
    # the local rms by full-grid cell (the searched cells' own where k > 1)
    local = _Local(rms, k)
    cand = []
    rejected: list[dict[str, Any]] = []
    for grp in np.split(order, cuts):
        if grp.size * k * k < o.min_points:
            continue
        cc, rr = k * cells[grp, 0], k * cells[grp, 1]
        cand.append(_candidate(scan, cc, rr, local, o, rejected))
    cand = [p for p in cand if p is not None]
    patches = _merge(scan, cand, local, o)
    if k > 1:
        jobs = [(scan, p, k, o) for p in patches]
        patches = (map_jobs or (lambda fn, js: [fn(j) for j in js]))(_full_cells_job, jobs)
        for r in rejected:  # their points are those of the grid searched
            r["searched_every"] = k
    patches.sort(key=lambda p: -p.n_points)
    share = float(planar.sum()) / max(int(ok.sum()), 1)
    med = float(np.median(var[ok])) if ok.any() else math.nan
    return PatchSearch(patches, rejected, share, med, o)


class _Local:
    """The local rms of the searched grid looked up by full-grid cells (every ``k``-th)."""

    def __init__(self, rms: NDArray[np.float64], k: int) -> None:
        self.rms, self.k = rms, k

    def __getitem__(self, key: tuple[NDArray, NDArray]) -> NDArray[np.float64]:
        cc, rr = key
        return self.rms[cc // self.k, rr // self.k]


def _full_cells_job(job: tuple[Scan, Patch, int, PatchOptions]) -> Patch:
    return _full_cells(*job)


def _full_cells(scan: Scan, p: Patch, k: int, o: PatchOptions) -> Patch:
    """The patch ``p`` found on every ``k``-th cell, given the valid full-grid cells of its blocks
    within ``distance_k`` rms of its plane (module docstring); its statistics from those cells.

    A coarse cell ``(i, j)`` stands for the full cells within ``k - 1`` of ``(k i, k j)`` on
    either side (the cells between two coarse ones belong to both; at the patch's rim the plane
    test decides)."""
    from scipy.ndimage import binary_dilation

    n_c, n_r = scan.valid.shape
    c0, r0 = max(int(p.cols.min()) - k, 0), max(int(p.rows.min()) - k, 0)
    c1, r1 = min(int(p.cols.max()) + k + 1, n_c), min(int(p.rows.max()) + k + 1, n_r)
    box = np.zeros((c1 - c0, r1 - r0), bool)
    box[p.cols - c0, p.rows - r0] = True
    box = binary_dilation(box, np.ones((2 * k - 1, 2 * k - 1), bool)) & scan.valid[c0:c1, r0:r1]
    cc, rr = np.nonzero(box)
    cc, rr = cc + c0, rr + r0
    keep = np.abs(scan.xyz[cc, rr] @ p.normal - p.d) <= o.distance_k * max(p.rms_m, 1e-9)
    cc, rr = cc[keep], rr[keep]
    P = scan.xyz[cc, rr]
    n, d, prms, vec, c = _plane(P)
    extent = _extent(P, vec, c)
    return _patch(scan, cc, rr, n, d, prms, p.local_rms_m, extent, p.merged_from)


TRIM_K = 5.0  # cells farther from a candidate's plane than this many robust scales are not its own


def _candidate(scan: Scan, cc, rr, rms, o: PatchOptions, rejected: list) -> Patch | None:
    P = scan.xyz[cc, rr]
    n, d, prms, vec, c = _plane(P)
    # the few cells grown in across an edge (where two surfaces meet, their local windows agree with
    # both) are trimmed: farther than TRIM_K robust scales (1.4826 MAD) from the plane, then refitted
    dist = P @ n - d
    scale = 1.4826 * float(np.median(np.abs(dist - np.median(dist))))
    far = np.abs(dist) > TRIM_K * scale
    if scale > 0 and far.any() and not far.all():
        cc, rr = cc[~far], rr[~far]
        P = P[~far]
        n, d, prms, vec, c = _plane(P)
    lrms = float(np.median(rms[cc, rr]))
    extent = _extent(P, vec, c)
    n_lines = int(np.unique(cc).size)
    where = {
        "cols": [int(cc.min()), int(cc.max())],
        "rows": [int(rr.min()), int(rr.max())],
        "n_points": int(cc.size),
    }
    if n_lines < o.min_lines:
        rejected.append({**where, "reason": f"{n_lines} lines, fewer than {o.min_lines}"})
        return None
    if min(extent) < o.min_width_m:
        rejected.append(
            {
                **where,
                "reason": f"a strip {1e3 * min(extent):.0f} mm wide (at least {1e3 * o.min_width_m:.0f} mm)",
            }
        )
        return None
    if prms > o.rms_factor * max(lrms, 1e-12):
        rejected.append(
            {
                **where,
                "reason": f"curved: rms {1e3 * prms:.2f} mm about its best plane against {1e3 * lrms:.2f} mm "
                f"locally (more than {o.rms_factor:g} times)",
            }
        )
        return None
    return _patch(scan, cc, rr, n, d, prms, lrms, extent, 1)


def _patch(scan: Scan, cc, rr, n, d, prms, lrms, extent, merged: int) -> Patch:
    P = scan.xyz[cc, rr]
    r = np.linalg.norm(P, axis=1)
    cosi = np.clip(np.abs(P @ n) / np.maximum(r, 1e-12), 0.0, 1.0)
    inc = np.degrees(np.arccos(cosi))
    # in line-major order (the cells of one search already are; merged parts are not)
    key = cc.astype(np.int64) * scan.valid.shape[1] + rr
    if key.size > 1 and not np.all(key[1:] > key[:-1]):
        order = np.lexsort((rr, cc))
        cc, rr = cc[order], rr[order]
    return Patch(
        n,
        d,
        cc.astype(np.int64),
        rr.astype(np.int64),
        prms,
        lrms,
        extent,
        (float(inc.min()), float(inc.max())),
        (float(r.min()), float(r.max())),
        merged,
    )


def _merge(scan: Scan, cand: list[Patch], rms, o: PatchOptions) -> list[Patch]:
    """Merge patches of one plane (module docstring), until none agree."""
    cos_m = math.cos(math.radians(o.merge_angle_deg))
    out = list(cand)
    changed = True
    while changed:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if float(a.normal @ b.normal) < cos_m:
                    continue
                Pb = scan.xyz[b.cols, b.rows]
                Pa = scan.xyz[a.cols, a.rows]
                if abs(float(np.mean(Pb @ a.normal)) - a.d) > o.distance_k * max(a.rms_m, 1e-9):
                    continue
                if abs(float(np.mean(Pa @ b.normal)) - b.d) > o.distance_k * max(b.rms_m, 1e-9):
                    continue
                cc = np.concatenate([a.cols, b.cols])
                rr = np.concatenate([a.rows, b.rows])
                P = scan.xyz[cc, rr]
                n, d, prms, vec, c = _plane(P)
                if prms > o.rms_factor * max(a.local_rms_m, b.local_rms_m, 1e-12):
                    continue
                lrms = float(np.median(rms[cc, rr]))
                out[i] = _patch(
                    scan,
                    cc,
                    rr,
                    n,
                    d,
                    prms,
                    lrms,
                    _extent(P, vec, c),
                    a.merged_from + b.merged_from,
                )
                del out[j]
                changed = True
                break
            if changed:
                break
    return out
