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

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["M3C2Distances", "m3c2_distances"]


@dataclass(frozen=True)
class M3C2Distances:
    """py4dgeo's M3C2 of ``k`` core points: ``distance``, ``lod`` [m], ``normals`` ``(k, 3)``,
    ``spread1``, ``spread2`` [m] and the points per cylinder ``n1``, ``n2``."""

    distance: NDArray[np.float64]
    lod: NDArray[np.float64]
    normals: NDArray[np.float64]
    spread1: NDArray[np.float64]
    spread2: NDArray[np.float64]
    n1: NDArray[np.int64]
    n2: NDArray[np.int64]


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
    normals: NDArray[np.float64] | None = None,
) -> M3C2Distances:
    """M3C2 of the epochs ``p1``, ``p2`` ``(m, 3)`` at ``core`` ``(k, 3)`` [m]: cylinders of
    ``radius`` and half-length ``max_distance``, normals from ``normal_radii`` (turned towards
    ``scanner``) unless ``normals`` are given."""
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
        corepoint_normals=None if normals is None else np.ascontiguousarray(normals, dtype=np.float64),
    )
    if normals is None:
        n = np.array(m.directions(), dtype=np.float64)
        flip = np.einsum("ij,ij->i", n, np.asarray(scanner, float)[None, :] - core) < 0
        n[flip] *= -1.0
        m.corepoint_normals = np.ascontiguousarray(n)
    d, u = m.run()
    return M3C2Distances(
        np.asarray(d, float),
        np.asarray(u["lodetection"], float),
        np.asarray(m.corepoint_normals, float),
        np.asarray(u["spread1"], float),
        np.asarray(u["spread2"], float),
        np.asarray(u["num_samples1"], np.int64),
        np.asarray(u["num_samples2"], np.int64),
    )
