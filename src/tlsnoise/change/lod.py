"""The variance of an M3C2 cylinder mean under the fully populated stochastic model, and the level
of detection built from it.

The M3C2 distance of a core point is the difference of two cylinder means along its normal ``n``,
``mean_2 - mean_1`` with ``mean = (1/N) sum_i n^T P_i`` over the cylinder's ``N`` points.  To first
order each point moves by ``R J_i e_i`` (:mod:`tlsnoise.model.cartesian`), so the mean moves by
``sum_i g_i^T e_i`` with the weights ``g_i = (R J_i)^T n / N`` (one per observation channel; the
range's times its point-dependent standard-deviation factor), and

    ``Var(mean) = sum_(i, j) g_i^T C(line_j - line_i, row_j - row_i) g_j``

with ``C`` the observations' covariance at that lag along and across the scanning lines
(:func:`~tlsnoise.model.cartesian.lag_covariance`).  A cylinder's points lie in a small window of
the scan grid (lines x rows), so the double sum is a sum over lags of ``C`` times the
cross-correlation of the weights on that window: by Parseval,
``sum_f Re(conj(F_c) F_d)(f) Chat_cd(f) / M`` with ``F`` the 2-D DFTs of the weights on the window
padded to twice its size (no wrap-around) and ``Chat`` that of ``C`` laid out on the same lags.
Windows of one size are done together.  The level of detection of the difference of two epochs is
``z_(1 - alpha/2) sqrt(Var(mean_1) + Var(mean_2))`` (the epochs' noise independent).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..model.cartesian import lag_covariance
from ..model.stochastic import StochasticModel
from .cylinders import Cylinders

__all__ = ["cylinder_weights", "independent_mean_variance", "mean_variance", "mean_variance_dense"]

CHUNK_VALUES = 1 << 22  # complex values of one chunk's transforms (64 MB)
_PAIRS = ((0, 0, 1.0), (1, 1, 1.0), (2, 2, 1.0), (1, 2, 2.0))  # (c, d, multiplicity); r is uncorrelated


def cylinder_weights(
    cyl: Cylinders,
    polar: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    normals: NDArray[np.float64],
    rotation: NDArray[np.float64] | None = None,
    kappa: float = 0.0,
    intensity_factor: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``(len(cyl.index), 3)``: the weights ``g_i`` of every cylinder entry (see the module
    docstring): ``(R J_i)^T n / N = J_i^T (R^T n) / N`` per channel ``r, phi, lam`` [1, m/rad,
    m/rad] from the points' ``polar`` observations ``(r, phi, lam)`` (the scanner's frame; ``J``
    of Eq. 2 written out, no 3 x 3 matrix per point), the range's times the range model's factor
    ``|cos incidence|^-kappa`` (the incidence on the core point's normal) and ``intensity_factor``
    of the point when given."""
    r, phi, lam = polar
    idx, own = cyl.index, cyl.owner
    n = normals[own] if rotation is None else normals[own] @ np.asarray(rotation, float)
    # the sines and cosines of every point once (a point lies in about two cylinders), then gathered
    sp, cp, sl, cl = (f(a)[idx] for f, a in ((np.sin, phi), (np.cos, phi), (np.sin, lam), (np.cos, lam)))
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    g = np.empty((idx.size, 3))
    g[:, 0] = sp * (cl * nx + sl * ny) + cp * nz
    g[:, 1] = r[idx] * (cp * (cl * nx + sl * ny) - sp * nz)
    g[:, 2] = r[idx] * sp * (cl * ny - sl * nx)
    if kappa:
        g[:, 0] *= np.clip(np.abs(g[:, 0]), 1e-3, 1.0) ** (-kappa)
    if intensity_factor is not None:
        g[:, 0] *= intensity_factor[idx]
    return g / cyl.counts[own].astype(float)[:, None]


def _bucket(n: NDArray[np.int64]) -> NDArray[np.int64]:
    """Window sizes rounded up to 1, 2, 3, 4, 6, 8, 12, 16, ... (few distinct sizes, little padding)."""
    n = np.maximum(np.asarray(n, np.int64), 1)
    p = 2 ** np.floor(np.log2(n)).astype(np.int64)
    return np.where(n <= p, p, np.where(n <= p + p // 2, p + p // 2, 2 * p))


def _kernel_spectra(model: StochasticModel, L: int, R: int) -> NDArray[np.float64]:
    """``(4, 2 L, R + 1)``: the real parts of the 2-D DFTs of ``C_cd`` on the lags of a ``L x R``
    window padded to ``2 L x 2 R`` (pairs r r, phi phi, lam lam, phi lam).  The lags ``L`` and ``R``
    never occur (the weights' cross-correlation is zero there) and are set to zero, which makes the
    layout circularly even: only the real parts enter the Parseval sum either way."""
    il, ir = np.arange(2 * L), np.arange(2 * R)
    dl = np.where(il < L, il, il - 2 * L)
    dr = np.where(ir < R, ir, ir - 2 * R)
    C = lag_covariance(model, dl[:, None], dr[None, :])  # (2L, 2R, 3, 3)
    C[L] = 0.0
    C[:, R] = 0.0
    return np.stack([np.fft.rfft2(C[..., c, d]).real for c, d, _ in _PAIRS])


def mean_variance(
    model: StochasticModel,
    cyl: Cylinders,
    g: NDArray[np.float64],
    line: NDArray[np.int64],
    row: NDArray[np.int64],
) -> NDArray[np.float64]:
    """``(k,)``: ``Var(mean)`` [m^2] of each cylinder's mean along its normal (module docstring);
    ``g`` from :func:`cylinder_weights`, ``line`` and ``row`` the epoch's points' scanning line and
    time index within it.  NaN for an empty cylinder."""
    k = cyl.counts.size
    out = np.full(k, np.nan)
    full = np.flatnonzero(cyl.counts > 0)
    if full.size == 0:
        return out
    l_e, r_e = line[cyl.index], row[cyl.index]
    starts = cyl.offsets[:-1][full]
    l0 = np.minimum.reduceat(l_e, starts)
    r0 = np.minimum.reduceat(r_e, starts)
    Lb = _bucket(np.maximum.reduceat(l_e, starts) - l0 + 1)
    Rb = _bucket(np.maximum.reduceat(r_e, starts) - r0 + 1)
    pos = np.full(k, -1, np.int64)
    pos[full] = np.arange(full.size)
    own = pos[cyl.owner]  # position in `full` of each entry's cylinder
    spectra: dict[tuple[int, int], NDArray[np.float64]] = {}
    for L, R in sorted(set(zip(Lb.tolist(), Rb.tolist(), strict=True))):
        group = np.flatnonzero((Lb == L) & (Rb == R))
        if (L, R) not in spectra:
            spectra[(L, R)] = _kernel_spectra(model, L, R)
        S = spectra[(L, R)]
        wts = np.full(R + 1, 2.0)
        wts[0] = wts[-1] = 1.0
        M = 4 * L * R
        step = max(1, CHUNK_VALUES // (3 * 2 * L * (R + 1)))
        slot = np.full(full.size, -1, np.int64)
        for a in range(0, group.size, step):
            part = group[a : a + step]
            slot[:] = -1
            slot[part] = np.arange(part.size)
            sel = np.flatnonzero(slot[own] >= 0) if part.size < full.size else np.arange(own.size)
            s = slot[own[sel]]
            W = np.zeros((part.size, L, R, 3))
            # one entry per cell: a cylinder holds each point of the scan grid once (a cell twice
            # would be summed by the dense double sum and overwritten here)
            li, ri = l_e[sel] - l0[own[sel]], r_e[sel] - r0[own[sel]]
            if np.bincount(s * (L * R) + li * R + ri).max(initial=0) > 1:
                raise TlsnoiseError("a cylinder holds one cell of the scan grid twice", field="epochs")
            W[s, li, ri] = g[sel]
            W = np.moveaxis(W, -1, 1)
            F = np.fft.rfft2(W, s=(2 * L, 2 * R))
            v = np.zeros(part.size)
            for t, (c, d, mult) in enumerate(_PAIRS):
                P = (np.conj(F[:, c]) * F[:, d]).real
                v += mult * np.einsum("kab,ab->k", P, S[t] * wts[None, :])
            out[full[part]] = v / M
    return out


def independent_mean_variance(model: StochasticModel, cyl: Cylinders, g: NDArray[np.float64]) -> NDArray:
    """``(k,)``: ``Var(mean)`` [m^2] with every point's noise independent of the others' (the same
    variances, no correlation; NaN for an empty cylinder)."""
    C0 = lag_covariance(model, 0, 0)
    q = np.einsum("ei,ij,ej->e", g, C0, g)
    v = np.bincount(cyl.owner, q, minlength=cyl.counts.size)
    return np.where(cyl.counts > 0, v, np.nan)


def mean_variance_dense(
    model: StochasticModel,
    cyl: Cylinders,
    g: NDArray[np.float64],
    line: NDArray[np.int64],
    row: NDArray[np.int64],
    which: int,
) -> float:
    """The same double sum for cylinder ``which`` by the dense ``N x N`` lag matrix (the reference of
    :func:`mean_variance`, for tests and small cylinders)."""
    sl = slice(int(cyl.offsets[which]), int(cyl.offsets[which + 1]))
    if sl.stop == sl.start:
        return math.nan
    idx = cyl.index[sl]
    gi = g[sl]
    C = lag_covariance(model, line[idx][None, :] - line[idx][:, None], row[idx][None, :] - row[idx][:, None])
    return float(np.einsum("ic,ijcd,jd->", gi, C, gi))
