"""The fully populated observation covariance as the Gauss-Helmert model sees it (lines independent).

Within a scanning line, the covariance of two observations at rows ``i`` and ``j`` is the channel
block at lag ``|i - j|`` (time gaps are real gaps), so for the ``n_l`` points of line ``l``
``M_l = sum_(c, c') diag(B_c) T_cc'(|rows_i - rows_j|) diag(B_c')`` is a dense ``n_l x n_l`` matrix,
factorised once per linearisation.  Lines are independent (docs/method.md, step 10).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import linalg as sla

from ..errors import TlsnoiseError
from .stochastic import CHANNELS, StochasticModel

__all__ = ["LineBlockCovariance"]


class LineBlockCovariance:
    """``Q`` with one fully populated ``(r, phi, lam)`` block per scanning line.

    Parameters
    ----------
    model
        The stochastic model (channels ``r, phi, lam``).
    columns, rows
        Line and row (time index) of each observation, sorted by line then row.
    """

    def __init__(self, model: StochasticModel, columns: NDArray[np.int64], rows: NDArray[np.int64]) -> None:
        columns = np.asarray(columns)
        rows = np.asarray(rows)
        if columns.shape != rows.shape:
            raise TlsnoiseError("columns and rows must have the same length", field="rows")
        order = np.lexsort((rows, columns))
        if not np.all(order == np.arange(order.size)):
            raise TlsnoiseError("observations must be sorted by line, then row", field="rows")
        self.m = rows.size
        cuts = np.flatnonzero(np.diff(columns)) + 1
        self.slices = [slice(a, b) for a, b in zip(np.r_[0, cuts], np.r_[cuts, rows.size], strict=True)]
        span = max(int(rows[s].max() - rows[s].min()) + 1 for s in self.slices)
        self.blocks = model.blocks(span, CHANNELS)  # (3, 3, span)
        nonzero = [(c, d) for c in range(3) for d in range(3) if np.any(self.blocks[c, d] != 0.0)]
        # per line, the dense lag matrices of the non-zero channel blocks (built once)
        self.T: list[dict[tuple[int, int], NDArray[np.float64]]] = []
        for sl in self.slices:
            lag = np.abs(rows[sl][:, None] - rows[sl][None, :])
            self.T.append({cd: self.blocks[cd[0], cd[1]][lag] for cd in nonzero})
        self._B = None
        self._chol: list = []

    def _factor(self, B: NDArray[np.float64]) -> None:
        if self._B is B:
            return
        self._chol = []
        for li, s in enumerate(self.slices):
            Bl = B[s]
            M = np.zeros((Bl.shape[0], Bl.shape[0]))
            for (c, d), T in self.T[li].items():
                M += Bl[:, c, None] * T * Bl[None, :, d]
            try:
                self._chol.append(sla.cho_factor(M, lower=True, check_finite=False))
            except np.linalg.LinAlgError:
                raise TlsnoiseError(
                    f"the covariance of line {li} is not positive definite; shrink the phi/lam cross block",
                    field="covariance",
                ) from None
        self._B = B

    def solve_M(self, B: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``M^-1 y`` with ``M = B Q B^T`` the misclosures' covariance per line (factorised once per
        ``B``)."""
        self._factor(B)
        out = np.empty_like(y, dtype=float)
        for s, c in zip(self.slices, self._chol, strict=True):
            out[s] = sla.cho_solve(c, y[s], check_finite=False)
        return out

    def qbt(self, B: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.float64]:
        """``Q B^T k``: the residuals of the Gauss-Helmert model from the correlates ``k``."""
        out = np.zeros((self.m, 3))
        for li, s in enumerate(self.slices):
            bk = B[s] * k[s][:, None]
            for (c, d), T in self.T[li].items():
                out[s, c] += T @ bk[:, d]
        return out

    def variances(self) -> NDArray[np.float64]:
        """The ``(m, 3)`` variances of the observations (the diagonal of ``Q``)."""
        return np.broadcast_to(self.blocks[np.arange(3), np.arange(3), 0], (self.m, 3))
