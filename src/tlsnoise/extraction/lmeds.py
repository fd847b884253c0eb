"""Least median of squares plane (Rousseeuw 1984) for outlier rejection (docs/method.md, steps 2-6).

Draw ``K`` random minimal subsets of 3 points, take the plane through each, keep the plane that
minimises the median of the squared orthogonal residuals, with
``K = ceil(log(1 - P) / log(1 - (1 - eps)^3))`` (``P = 0.999``, outlier share ``eps = 0.5``).
Robust scale ``s0 = 1.4826 (1 + 5 / (m - 3)) sqrt(med)``; inliers ``|e_i| <= 2.5 s0``.
Seeded and deterministic.

The plane through three points is imprecise, so a cut at ``2.5 s0`` around it would remove more of
one tail of the noise than of the other and bias the plane fitted afterwards.  As recommended by
Rousseeuw & Leroy (1987, Sec. 5.1), the LMedS inliers are refined by reweighted least squares:
orthogonal regression on the inliers, then the same ``2.5 s0`` cut around that plane, until the inlier
set is stable (at most 10 rounds).  LMedS breaks down above 50 % outliers: when fewer than half of the points
lie on the best plane, :func:`lmeds_plane` raises and asks for a tighter region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError

__all__ = ["LMedSResult", "lmeds_plane", "n_subsets"]


def n_subsets(eps: float = 0.5, P: float = 0.999, p: int = 3) -> int:
    """Number of random minimal subsets so that one is outlier-free with probability ``P``."""
    if not (0.0 < eps < 1.0 and 0.0 < P < 1.0):
        raise TlsnoiseError("need 0 < eps < 1 and 0 < P < 1", field="eps")
    return math.ceil(math.log(1.0 - P) / math.log(1.0 - (1.0 - eps) ** p))


@dataclass(frozen=True)
class LMedSResult:
    """The LMedS plane, its robust scale and the inlier mask."""

    normal: NDArray[np.float64]
    d: float
    median_sq: float
    s0: float
    inliers: NDArray[np.bool_]
    n_subsets: int
    seed: int

    @property
    def n_outliers(self) -> int:
        return int((~self.inliers).sum())


def lmeds_plane(
    points: ArrayLike,
    eps: float = 0.5,
    P: float = 0.999,
    cut: float = 2.5,
    seed: int = 0,
    max_median_points: int = 200_000,
) -> LMedSResult:
    """LMedS plane through ``points`` ``(m, 3)`` and its inliers.

    The median for each candidate plane is taken over all points, or over a fixed seeded subsample of
    ``max_median_points`` when there are more (the final inlier test always uses every point).
    """
    p = np.asarray(points, float)
    m = p.shape[0]
    if m < 4:
        raise TlsnoiseError(f"LMedS needs at least 4 points, got {m}", field="points")
    rng = np.random.default_rng(seed)
    K = n_subsets(eps, P)
    sample = p if m <= max_median_points else p[rng.choice(m, max_median_points, replace=False)]
    best = (np.inf, None, 0.0)
    # draw more triples than K so that degenerate ones (collinear) can be skipped deterministically
    triples = rng.integers(0, m, size=(4 * K, 3))
    used = 0
    for t in triples:
        if used == K:
            break
        a, b, c = p[t]
        nrm = np.cross(b - a, c - a)
        ln = np.linalg.norm(nrm)
        if ln <= 1e-12 * max(np.linalg.norm(b - a) * np.linalg.norm(c - a), 1e-300):
            continue
        used += 1
        nrm = nrm / ln
        d = float(nrm @ a)
        med = float(np.median((sample @ nrm - d) ** 2))
        if med < best[0]:
            best = (med, nrm, d)
    med, nrm, d = best
    if nrm is None:
        raise TlsnoiseError("all random triples were collinear: the points do not span a plane")
    s0 = 1.4826 * (1.0 + 5.0 / (m - 3)) * math.sqrt(med)
    e = p @ nrm - d
    inl = np.abs(e) <= cut * s0
    for _ in range(10):  # reweighted least squares around a precise plane
        if inl.sum() < 4:
            break
        c, S = _centred_scatter(p, inl)
        _, v = np.linalg.eigh(S)
        n1 = v[:, 0]
        d1 = float(n1 @ c)
        e1 = p @ n1 - d1
        new = np.abs(e1) <= cut * s0  # the robust scale of LMedS, the cut now centred on a precise plane
        nrm, d, e = n1, d1, e1
        if np.array_equal(new, inl):
            break
        inl = new
    if d < 0:
        nrm, d = -nrm, -d
    share = inl.mean()
    if share < 0.5:
        raise TlsnoiseError(
            f"only {100 * share:.0f} % of the points lie on the best plane: LMedS breaks down above "
            "50 % outliers; choose a tighter region of interest (--cols/--rows, --lam/--phi or --box)",
            field="region",
        )
    return LMedSResult(nrm, d, med, s0, inl, used, seed)


def _centred_scatter(
    p: NDArray[np.float64], keep: NDArray[np.bool_], chunk: int = 1 << 18
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centroid and centred scatter matrix of ``p[keep]``, in one pass of blocks (no copy of the points).

    Sums are taken about a provisional centre (the first point kept), ``S = sum q q^T - K e e^T`` with
    ``q = p - c0``, ``e = mean(q)``: the cancellation is harmless at the extent of a scanned target.
    """
    c0 = p[int(np.argmax(keep))]
    k = 0.0
    s1 = np.zeros(3)
    S = np.zeros((3, 3))
    for a in range(0, p.shape[0], chunk):
        wgt = keep[a : a + chunk].astype(float)
        q = p[a : a + chunk] - c0
        k += wgt.sum()
        s1 += wgt @ q
        S += (q * wgt[:, None]).T @ q
    e = s1 / k
    return c0 + e, S - k * np.outer(e, e)
