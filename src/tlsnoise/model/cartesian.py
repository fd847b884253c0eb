"""The stochastic model in the scanner's Cartesian frame: the 3 x 3 covariance of each point and the
cross-covariance of any two points, along and across scanning lines.

A point ``P(l) = r (sin phi cos lam, sin phi sin lam, cos phi)`` (Eq. 2 of Kermarrec & Hartmann
2021) carries the noise ``e = (e_r, e_phi, e_lam)`` of its observations, so to first order
``P + J e`` with ``J = dP / d(r, phi, lam)`` (:func:`~tlsnoise.geometry.polar.polar_jacobian`), and

    ``cov(P_a, P_b) = R J_a C(a, b) J_b^T R^T``,

``C(a, b)`` the ``3 x 3`` covariance of the two points' observations: within one line (the same
column) the channel blocks of the corrected Eq. 7 at the lag ``|row_b - row_a|``, with the phi/lam
cross block (Eq. 5 or the flicker cross term); across lines zero when the lines are independent, and
under the continuous time model the flicker parts at the lag ``(line_b - line_a) P + row_b - row_a``
samples (``P`` the samples of one line period; :mod:`tlsnoise.model.across`).  ``R`` is the rotation
of the scan's pose (the registered frame; the identity in the scanner's own frame).  A range noise
that depends on the point (the incidence or intensity range model) enters as a factor ``f`` of the
range's standard deviation: ``C_rr(a, b) f_a f_b``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import polar_jacobian
from ..observations import CHANNELS
from .stochastic import StochasticModel

__all__ = ["lag_covariance", "point_covariance", "xyz_covariance", "xyz_cross_covariance"]


def lag_covariance(model: StochasticModel, dline: ArrayLike, drow: ArrayLike) -> NDArray[np.float64]:
    """``(..., 3, 3)``: the covariance of the observations ``(r, phi, lam)`` of a point with those of
    a point ``dline`` lines and ``drow`` rows later (integers, broadcast against each other).

    Within a line (``dline == 0``) the model's channel blocks at ``|drow|``; across lines the flicker
    parts at ``dline P + drow`` samples under the continuous time model, zero with lines independent.

    Examples
    --------
    White range noise of 0.3 mm: the variance at lag 0, nothing at any other lag.

    >>> m = StochasticModel.from_dict(
    ...     {"schema": "tlsnoise.model/2", "sources": {"r": {"sigma": 3e-4, "R": 0.0, "H": 0.9},
    ...      "phi": {"sigma": 1e-5, "R": 0.0, "H": 0.9}, "lam": {"sigma": 1e-5, "R": 0.0, "H": 0.9}}}
    ... )
    >>> C = lag_covariance(m, [0, 0, 1], [0, 1, 0])
    >>> round(float(C[0, 0, 0]) / 9e-8, 12), float(C[1, 0, 0]), float(C[2, 0, 0])
    (1.0, 0.0, 0.0)
    """
    missing = [c for c in CHANNELS if c not in model.channels]
    if missing:
        raise TlsnoiseError(
            f"the model has no {', '.join(missing)}: the Cartesian covariance needs all three channels",
            field="sources",
        )
    dl, dr = np.broadcast_arrays(np.asarray(dline, np.int64), np.asarray(drow, np.int64))
    out = np.zeros((*dl.shape, 3, 3))
    same = dl == 0
    if np.any(same):
        a = np.abs(dr[same])
        blocks = model.blocks(int(a.max()) + 1, CHANNELS)  # (3, 3, n)
        out[same] = np.moveaxis(blocks[:, :, a], -1, 0)
    if model.time.continuous and not np.all(same):
        lag = dl[~same] * float(model.time.samples_per_line) + dr[~same]
        out[~same] = np.moveaxis(model.flicker_across(lag, CHANNELS), -1, 0)
    return out


def _frame(rotation: ArrayLike | None) -> NDArray[np.float64]:
    R = np.eye(3) if rotation is None else np.asarray(rotation, float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
        raise TlsnoiseError(
            f"the pose's rotation must be an orthonormal 3 x 3 matrix, got {R!r}", field="pose"
        )
    return R


def _scaled(C: NDArray[np.float64], fa: ArrayLike | None, fb: ArrayLike | None) -> NDArray[np.float64]:
    """``C`` with its range-range entry times ``f_a f_b`` (the point-dependent range sd)."""
    if fa is None and fb is None:
        return C
    fa = np.ones(C.shape[:-2]) if fa is None else np.asarray(fa, float)
    fb = np.ones(C.shape[:-2]) if fb is None else np.asarray(fb, float)
    C = C.copy()
    C[..., 0, 0] *= fa * fb
    return C


def point_covariance(
    model: StochasticModel,
    r: ArrayLike,
    phi: ArrayLike,
    lam: ArrayLike,
    range_scale: ArrayLike | None = None,
    rotation: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """``(m, 3, 3)``: the covariance of each point's ``x, y, z`` [m^2], ``R J C(0, 0) J^T R^T``.

    Parameters
    ----------
    model
        The stochastic model (channels ``r, phi, lam``).
    r, phi, lam
        The points' polar observations [m, rad] (the scanner's own frame).
    range_scale
        ``(m,)`` factor of the range's standard deviation per point (range model), or None.
    rotation
        ``(3, 3)`` rotation of the scan's pose (scanner frame to registered frame), or None.

    Examples
    --------
    A point straight ahead at 10 m: x along the beam carries the range variance, y the horizontal
    angle's times ``r^2``, z the vertical angle's times ``r^2``.

    >>> m = StochasticModel.from_dict(
    ...     {"schema": "tlsnoise.model/2", "sources": {"r": {"sigma": 3e-4, "R": 0.5, "H": 0.9},
    ...      "phi": {"sigma": 1e-5, "R": 0.5, "H": 0.9}, "lam": {"sigma": 2e-5, "R": 0.5, "H": 0.9}}}
    ... )
    >>> S = point_covariance(m, [10.0], [np.pi / 2], [0.0])[0]
    >>> [round(float(v), 15) for v in np.diag(S)]
    [9e-08, 4e-08, 1e-08]
    """
    J = polar_jacobian(r, phi, lam)
    R = _frame(rotation)
    C = _scaled(lag_covariance(model, np.zeros(J.shape[0], np.int64), 0), range_scale, range_scale)
    RJ = R @ J
    return RJ @ C @ np.swapaxes(RJ, -1, -2)


def xyz_cross_covariance(
    model: StochasticModel,
    a: tuple[ArrayLike, ...],
    b: tuple[ArrayLike, ...],
    rotation: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """``(k, 3, 3)``: ``cov(P_a, P_b)`` [m^2] of ``k`` pairs of points.

    ``a`` and ``b`` are each ``(r, phi, lam, line, row)`` or ``(r, phi, lam, line, row,
    range_scale)`` of ``k`` points (arrays; ``line`` the scanning line, ``row`` the time index
    within it).  Entry ``[p, i, j]`` is the covariance of coordinate ``i`` of the ``p``-th point of
    ``a`` with coordinate ``j`` of the ``p``-th point of ``b``.
    """
    ra, pa, la, line_a, row_a, *fa = (np.atleast_1d(np.asarray(v)) for v in a)
    rb, pb, lb, line_b, row_b, *fb = (np.atleast_1d(np.asarray(v)) for v in b)
    R = _frame(rotation)
    C = lag_covariance(model, line_b.astype(np.int64) - line_a, row_b.astype(np.int64) - row_a)
    C = _scaled(C, fa[0] if fa else None, fb[0] if fb else None)
    Ja = R @ polar_jacobian(ra, pa, la)
    Jb = R @ polar_jacobian(rb, pb, lb)
    return Ja @ C @ np.swapaxes(Jb, -1, -2)


def xyz_covariance(
    model: StochasticModel,
    r: ArrayLike,
    phi: ArrayLike,
    lam: ArrayLike,
    line: ArrayLike,
    row: ArrayLike,
    range_scale: ArrayLike | None = None,
    rotation: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """``(3 m, 3 m)``: the fully populated covariance of the ``x, y, z`` of ``m`` points [m^2],
    ordered by point (``x, y, z`` of each point in turn), along and across the scanning lines.

    Dense: for the few thousand points a matrix of this size is meant for (``tlsnoise vcm --frame
    xyz`` writes it below its size limit, the per-point blocks above)."""
    r, phi, lam = (np.asarray(v, float).ravel() for v in (r, phi, lam))
    line, row = np.asarray(line, np.int64).ravel(), np.asarray(row, np.int64).ravel()
    m = r.size
    R = _frame(rotation)
    C = lag_covariance(model, line[None, :] - line[:, None], row[None, :] - row[:, None])  # (m, m, 3, 3)
    if range_scale is not None:
        f = np.asarray(range_scale, float).ravel()
        C[..., 0, 0] *= f[:, None] * f[None, :]
    J = R @ polar_jacobian(r, phi, lam)  # (m, 3, 3)
    S = np.einsum("aik,abkl,bjl->aibj", J, C, J, optimize=True)
    return S.reshape(3 * m, 3 * m)
