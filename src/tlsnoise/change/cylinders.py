"""The points of each M3C2 cylinder (Lague et al. 2013): within ``radius`` of the axis through a core
point along its normal, and within ``max_distance`` of the core point along it.

Exactly py4dgeo's cylinder working set (1.2.0, ``cylinder_workingset_finder``), so that the variance
of :mod:`tlsnoise.change.lod` describes the mean py4dgeo computes: the distance of a point ``p`` to
the axis is ``|(p - c) x n|`` (``<= radius``), its position along it ``t = (p - c) . n``; the
half-length is ``L = max(max_distance, radius)`` (py4dgeo never makes it shorter than the radius), cut
into ``N = ceil(L / radius)`` slabs, and a point belongs when ``|t - c_i| < L / N`` for the centre
``c_i`` of a slab (strictly: a point exactly on the boundary of two slabs belongs to neither, e.g. a
core point taken from the first epoch itself when ``N`` is even).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["Cylinders", "cylinder_members"]


@dataclass(frozen=True)
class Cylinders:
    """The members of ``k`` cylinders in compressed form: the points of cylinder ``j`` are
    ``index[offsets[j]:offsets[j + 1]]`` (indices into the epoch's points), ``along`` their
    positions along the normal [m]."""

    offsets: NDArray[np.int64]
    index: NDArray[np.int64]
    along: NDArray[np.float64]

    @property
    def counts(self) -> NDArray[np.int64]:
        """``(k,)`` points per cylinder."""
        return np.diff(self.offsets)

    @property
    def owner(self) -> NDArray[np.int64]:
        """``(len(index),)`` the cylinder of each entry."""
        return np.repeat(np.arange(self.offsets.size - 1), self.counts)

    def means(self) -> NDArray[np.float64]:
        """``(k,)`` the mean position along the normal of each cylinder's points (NaN when empty)."""
        s = np.add.reduceat(self.along, self.offsets[:-1]) if self.along.size else np.zeros(self.counts.size)
        n = self.counts
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.where(n > 0, s, 0.0) / np.maximum(n, 1), np.nan)


def cylinder_members(
    points: NDArray[np.float64],
    core: NDArray[np.float64],
    normals: NDArray[np.float64],
    radius: float,
    max_distance: float,
    tree: object | None = None,
    block: int = 4096,
) -> Cylinders:
    """The points of ``points`` ``(m, 3)`` in the cylinder of each core point ``core`` ``(k, 3)``
    with unit ``normals`` ``(k, 3)`` (see the module docstring); ``tree`` a
    :class:`scipy.spatial.cKDTree` of ``points`` to reuse.  As py4dgeo does, each slab's points are
    looked for in the sphere around its centre that holds it (radius ``sqrt(radius^2 + w^2)``, ``w``
    the slab's half-length): a surface crossing the cylinder meets each sphere in a disc not much
    wider than the cylinder, far fewer candidates than one sphere around the whole cylinder."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points) if tree is None else tree
    half = max(float(max_distance), float(radius))
    slabs = int(np.ceil(half / radius)) if max_distance >= radius else 1
    w = half / slabs  # half-length of a slab
    reach = float(np.hypot(radius, w))
    own_parts, index, along = [], [], []
    usable = np.flatnonzero(np.all(np.isfinite(core), axis=1) & np.all(np.isfinite(normals), axis=1))
    for a in range(0, usable.size, block):
        rows = usable[a : a + block]  # core points with a normal (the others' cylinders are empty)
        c, n = core[rows], normals[rows]
        for i in range(slabs):
            centre = (2.0 * i - slabs + 1.0) / slabs * half  # as py4dgeo writes it (the same rounding)
            hits = tree.query_ball_point(c + centre * n, reach, workers=-1, return_sorted=False)
            if any(h is None for h in hits):
                raise TlsnoiseError("the search for the cylinders' points failed", field="corepoints")
            counts = np.fromiter(map(len, hits), np.int64, len(hits))
            idx = np.fromiter(itertools.chain.from_iterable(hits), np.int64, int(counts.sum()))
            own = np.repeat(np.arange(len(hits)), counts)
            d = points[idx] - c[own]
            t = np.einsum("ij,ij->i", d, n[own])
            across2 = np.einsum("ij,ij->i", d, d) - t * t
            keep = (np.abs(t - centre) < w) & (across2 <= radius * radius)
            own_parts.append(rows[own[keep]])
            index.append(idx[keep])
            along.append(t[keep])
    own = np.concatenate(own_parts) if own_parts else np.zeros(0, np.int64)
    order = np.argsort(own, kind="stable")  # grouped by core point (the slabs' points are disjoint)
    counts = np.bincount(own, minlength=core.shape[0])
    return Cylinders(
        np.r_[0, np.cumsum(counts)].astype(np.int64),
        (np.concatenate(index) if index else np.zeros(0, np.int64))[order],
        (np.concatenate(along) if along else np.zeros(0))[order],
    )
