"""M3C2 distances, normals and py4dgeo's own level of detection, through py4dgeo (the extra
``tlsnoise[change]``; Lague et al. 2013).

Normals come from py4dgeo's multi-scale estimate (the radius of least roughness among
``normal_radii``) and are turned to face the scanner of the first epoch; the distance is py4dgeo's
``mean_2 - mean_1`` along them (positive: the second epoch lies nearer the scanner), its LoD
``1.96 sqrt(s1^2 / n1 + s2^2 / n2) + registration error`` from the points' spread.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["M3C2Distances", "m3c2_distances", "m3c2ep_lod", "normal_defined"]


@dataclass(frozen=True)
class M3C2Distances:
    """py4dgeo's M3C2 of ``k`` core points: ``distance``, ``lod`` [m], ``normals`` ``(k, 3)``,
    ``has_normal`` (False where py4dgeo has no normal, see :func:`normal_defined`: the other
    fields NaN there) and the points per cylinder ``n1``, ``n2``."""

    distance: NDArray[np.float64]
    lod: NDArray[np.float64]
    normals: NDArray[np.float64]
    has_normal: NDArray[np.bool_]
    n1: NDArray[np.int64]
    n2: NDArray[np.int64]


def normal_defined(
    points: NDArray[np.float64],
    core: NDArray[np.float64],
    normal_radii: tuple[float, ...],
    tree: Any = None,
) -> NDArray[np.bool_]:
    """Whether py4dgeo's multi-scale normal of each core point ``(k, 3)`` is defined: some radius of
    ``normal_radii`` holds at least 3 of ``points`` whose covariance has planarity
    ``(l1 - l0) / l2 > 0`` (its eigenvalues ``l0 <= l1 <= l2``), the rule of py4dgeo's
    ``compute_multiscale_directions``; "above 0" is taken as ``l1 > 1e-12 l2`` (points on a line
    give ``l1 = 0`` up to rounding)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points) if tree is None else tree
    ok = np.zeros(core.shape[0], dtype=bool)
    for r in sorted(normal_radii, reverse=True):
        todo = np.flatnonzero(~ok)
        if todo.size == 0:
            break
        count = np.asarray(tree.query_ball_point(core[todo], float(r), return_length=True))
        many = count >= 16  # 16 points on one line within a normal radius: not a scan of a surface
        ok[todo[many]] = True
        for i in todo[(count >= 3) & ~many]:
            sub = points[tree.query_ball_point(core[i], float(r))]
            ev = np.linalg.eigvalsh(np.cov(sub, rowvar=False))
            ok[i] = ev[2] > 0 and ev[1] > 1e-12 * ev[2]
    return ok


def _py4dgeo():
    try:
        import py4dgeo
    except ImportError:  # pragma: no cover - depends on the environment
        raise TlsnoiseError(
            "change detection needs py4dgeo: pip install 'tlsnoise[change]'", field="py4dgeo"
        ) from None
    log = logging.getLogger("py4dgeo")
    log.setLevel(logging.WARNING)
    for h in list(log.handlers):  # py4dgeo logs into py4dgeo.log in the current folder: not ours to write
        if isinstance(h, logging.FileHandler):
            log.removeHandler(h)
            h.close()
    return py4dgeo


def m3c2_distances(
    p1: NDArray[np.float64],
    p2: NDArray[np.float64],
    core: NDArray[np.float64],
    radius: float,
    normal_radii: tuple[float, ...],
    max_distance: float,
    scanner: NDArray[np.float64],
    tree: Any = None,
) -> M3C2Distances:
    """M3C2 of the epochs ``p1``, ``p2`` ``(m, 3)`` at ``core`` ``(k, 3)`` [m]: cylinders of
    ``radius`` and half-length ``max_distance``, normals from ``normal_radii`` turned towards
    ``scanner``; ``tree``: a :class:`scipy.spatial.cKDTree` of ``p1`` to reuse."""
    py4dgeo = _py4dgeo()
    e1 = py4dgeo.Epoch(np.ascontiguousarray(p1, dtype=np.float64))
    e2 = py4dgeo.Epoch(np.ascontiguousarray(p2, dtype=np.float64))
    core = np.ascontiguousarray(core, dtype=np.float64)
    m = py4dgeo.M3C2(
        epochs=(e1, e2),
        corepoints=core,
        cyl_radius=float(radius),
        normal_radii=[float(r) for r in normal_radii],
        max_distance=float(max_distance),
    )
    n = np.array(m.directions(), dtype=np.float64)
    to_scanner = np.asarray(scanner, float)[None, :] - core
    # py4dgeo 1.2.0 keeps, for each core point, the eigenvector of the radius whose planarity
    # (l1 - l0) / l2 is largest and above 0; where no radius qualifies (fewer than 3 points, or points
    # on a line) it leaves the normal uninitialised: values such as 1e-310, -1e228, or even a stale
    # unit vector, so no test on the values can tell. The same rule is applied here, from the points.
    good = normal_defined(p1, core, normal_radii, tree)
    with np.errstate(over="ignore", invalid="ignore"):  # the garbage may be 1e228: its square overflows
        good &= np.all(np.isfinite(n), axis=1)
        good[good] = np.abs(np.linalg.norm(n[good], axis=1) - 1.0) < 1e-6
    # such core points get the direction to the scanner for the distance search (results dropped)
    lengths = np.linalg.norm(to_scanner, axis=1)
    n[~good] = to_scanner[~good] / np.where(lengths[~good] > 0, lengths[~good], 1.0)[:, None]
    n[~good & (lengths == 0)] = [0.0, 0.0, 1.0]
    flip = np.einsum("ij,ij->i", n, to_scanner) < 0
    n[flip] *= -1.0
    m.corepoint_normals = np.ascontiguousarray(n)
    d, u = m.run()
    return M3C2Distances(
        np.where(good, np.asarray(d, float), np.nan),
        np.where(good, np.asarray(u["lodetection"], float), np.nan),
        np.where(good[:, None], n, np.nan),
        good,
        np.asarray(u["num_samples1"], np.int64),
        np.asarray(u["num_samples2"], np.int64),
    )


def m3c2ep_lod(
    p1: NDArray[np.float64],
    p2: NDArray[np.float64],
    core: NDArray[np.float64],
    normals: NDArray[np.float64],
    radius: float,
    max_distance: float,
    sigmas: tuple[tuple[float, float, float], tuple[float, float, float]],
    origins: tuple[NDArray[np.float64], NDArray[np.float64]],
) -> NDArray[np.float64]:
    """py4dgeo's M3C2EP level of detection (Winiwarter et al. 2021) at ``core`` with the given
    ``normals``: per-point covariances from the scanner's standard deviations ``sigmas`` (range [m],
    vertical and horizontal angle [rad]; the whole variance of each channel, as a specification sheet
    gives it; one triple per epoch), no registration error, the scanners at ``origins`` (the
    registered frame).

    py4dgeo 1.2.0 reads ``sigma_scan`` into the horizontal angle's derivatives and ``sigma_yaw`` into
    the vertical's: they are passed so that each angle gets its own; it also adds ``sigma_range *
    1e-6 r^2`` to the range variance (its ppm term fed with the range's sd), left as it is.  M3C2EP
    forks worker processes from the process it runs in and prints progress: it runs in a fresh
    interpreter of its own (:mod:`tlsnoise.change.m3c2ep_worker`), its output discarded."""
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="tlsnoise-m3c2ep-") as tmp:
        src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(
            src,
            p1=p1,
            p2=p2,
            core=core,
            normals=normals,
            radius=radius,
            max_distance=max_distance,
            sigmas=np.asarray(sigmas, float),
            origins=np.asarray(origins, float),
        )
        r = subprocess.run(
            [sys.executable, "-m", "tlsnoise.change.m3c2ep_worker", str(src), str(dst)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        if r.returncode != 0 or not dst.is_file():
            last = (r.stderr.strip().splitlines() or ["no message"])[-1]
            raise TlsnoiseError(f"py4dgeo's M3C2EP failed: {last}", field="m3c2ep")
        with np.load(dst) as z:
            return np.asarray(z["lod"], float)


def run_m3c2ep(src: str, dst: str) -> None:
    """Run py4dgeo's M3C2EP on the arrays of ``src`` (:func:`m3c2ep_lod`), its LoD into ``dst``."""
    py4dgeo = _py4dgeo()
    with np.load(src) as z:
        a = {k: z[k] for k in z.files}
    eps = []
    for p, o, sg in zip((a["p1"], a["p2"]), a["origins"], a["sigmas"], strict=True):
        s_r, s_phi, s_lam = (float(v) for v in sg)
        sp = [{"origin": [float(v) for v in o], "sigma_range": s_r, "sigma_scan": s_lam, "sigma_yaw": s_phi}]
        e = py4dgeo.Epoch(np.ascontiguousarray(p, dtype=np.float64), scanpos_info=sp)
        e.scanpos_id = np.ones(p.shape[0], dtype=np.int32)
        eps.append(e)
    m = py4dgeo.M3C2EP(
        epochs=tuple(eps),
        corepoints=np.ascontiguousarray(a["core"], dtype=np.float64),
        corepoint_normals=np.ascontiguousarray(a["normals"], dtype=np.float64),
        cyl_radius=float(a["radius"]),
        max_distance=float(a["max_distance"]),
        perform_trans=False,
    )
    _, u, _ = m.run()
    np.savez(dst, lod=np.asarray(u["lodetection"], float))
