"""Observation covariance models as seen by the Gauss-Helmert adjustment.

The plane fit only ever needs three operations on the cofactor matrix ``Q`` of the observations,
given the condition Jacobian ``B`` (one row of three partial derivatives per point):

- ``solve_M(B, y)``: ``M^-1 y`` with ``M = B Q B^T`` (one condition per point);
- ``qbt(B, k)``: ``Q B^T k``, the residuals ``v = -Q B^T k``;
(``v^T Q^-1 v`` follows as ``k^T (A dx + w)``, so no inverse of ``Q`` is ever needed.)

:class:`PointCovariance` holds one 3x3 block per point (uncorrelated points: ``M`` is diagonal).
A fully populated model per scanning line (a later issue) implements the same three methods.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError

__all__ = ["ObservationCovariance", "PointCovariance"]


class ObservationCovariance(Protocol):
    """What the Gauss-Helmert model needs of ``Q``."""

    def solve_M(self, B: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]: ...

    def qbt(self, B: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.float64]: ...


class PointCovariance:
    """Independent points with a 3x3 cofactor block each.

    Parameters
    ----------
    Q
        ``(3,)`` or ``(m, 3)`` variances (diagonal blocks), or ``(3, 3)`` / ``(m, 3, 3)`` full blocks.
    m
        Number of points (to broadcast a shared block).
    """

    def __init__(self, Q: ArrayLike, m: int) -> None:
        Q = np.asarray(Q, float)
        if Q.shape in ((3,), (m, 3)):
            self.diag: NDArray[np.float64] | None = np.broadcast_to(Q, (m, 3))
            self.full = None
            if not np.all(self.diag > 0):
                raise TlsnoiseError("observation variances must be positive", field="sigma")
        elif Q.shape in ((3, 3), (m, 3, 3)):
            self.diag = None
            self.full = np.broadcast_to(Q, (m, 3, 3))
            try:
                np.linalg.cholesky(self.full if Q.ndim == 3 else Q)
            except np.linalg.LinAlgError:
                raise TlsnoiseError(
                    "a 3x3 observation covariance is not positive definite", field="Q"
                ) from None
        else:
            raise TlsnoiseError(f"Q must have shape (3,), (m,3), (3,3) or (m,3,3), got {Q.shape}", field="Q")
        self.m = m

    def M(self, B: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M_i = B_i Q_i B_i^T``, shape ``(m,)``."""
        if self.diag is not None:
            return np.einsum("mj,mj->m", B * B, self.diag)
        return np.einsum("mi,mij,mj->m", B, self.full, B)

    def solve_M(self, B: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M^-1 y`` with ``M = B Q B^T`` (one 3 x 3 or diagonal block per point)."""
        M = self.M(B)
        return y / (M[:, None] if y.ndim == 2 else M)

    def qbt(self, B: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.float64]:
        """``Q B^T k``."""
        if self.diag is not None:
            return self.diag * B * k[:, None]
        return np.einsum("mij,mj->mi", self.full, B) * k[:, None]

    def variances(self) -> NDArray[np.float64]:
        """Diagonal of each block, ``(m, 3)``."""
        if self.diag is not None:
            return np.asarray(self.diag)
        return np.einsum("mii->mi", self.full)
