"""The covariance across lines of a scan whose flicker runs on in time (time model ``"continuous"``).

Under the continuous-time model each channel's flicker part is one fGn in time over the whole scan:
the point in line ``j`` (column), row ``i`` is sample ``t = j P + i`` of it, ``P`` the samples of
one line period (``T_line f_laser``; gaps between the lines of a target are real time gaps).
Within a line the covariance is the per-line model's (the corrected Eq. 7 of Kermarrec & Hartmann
2021); between lines ``j != k`` it is the flicker part alone,

    ``cov(e_c(j, i), e_c(k, i')) = sigma_c^2 R_c gamma_H((k - j) P + i' - i)``,

and, for the two angles, the flicker cross term ``rho sigma_phi sigma_lam sqrt(R_phi R_lam)
gamma_Hx``.  A fit's parameters ``x = G l`` (``G`` the rows ``E_c`` of a channel's points) then
carry, besides the per-line covariance ``N``, the across-line sum

    ``X = sum_c f_c sum_(j != k) sum_(i, i') E_c,ji gamma((k - j) P + i' - i) E_c,ki'^T``,

computed without any ``m x m`` matrix: the rows of a line are summed in bins of ``width`` rows,
and the lag-resolved moments ``K_c(dj, db) = sum_(j, b) E_c[j, b] E_c[j + dj, b + db]^T`` come from
one two-dimensional FFT cross-correlation over (line, bin).  ``X`` is then a sum over
``(2 L - 1)(2 n_b - 1) / 2`` lags of ``gamma`` times ``4 x 4`` matrices: exact for bins of one row,
and between lines ``gamma`` is so smooth at lags of about ``P`` (its relative change over a bin is
``(2 - 2H) width / P``) that bins of up to :data:`MAX_BINS` per line change it by far less than
its estimation uncertainty (tests/test_across_covariance.py compares it with the dense sum).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..noise.acvf import fgn_acvf

__all__ = ["MAX_BINS", "AcrossLineMoments", "dense_across_sum"]

MAX_BINS = 32  # bins of rows per line (one row per bin on lines of up to 32 rows)


@dataclass(frozen=True)
class AcrossLineMoments:
    """The lag-resolved across-line moments of one fit (see the module docstring).

    Attributes
    ----------
    lags
        ``(n,)`` lags in samples (``dj P + db width``, all positive).
    K
        ``{(c, d): (n, q, q)}`` symmetrised moments ``K_cd(dj, db) + K_dc(dj, db)^T`` for ``dj >= 1``
        (``c, d`` channel indices, ``q`` the parameters).
    samples_per_line, width
        ``P`` and the bin width in rows.
    """

    lags: NDArray[np.float64]
    K: dict[tuple[int, int], NDArray[np.float64]]
    samples_per_line: float
    width: int

    @classmethod
    def build(
        cls,
        E: NDArray[np.float64],
        columns: NDArray[np.integer],
        rows: NDArray[np.integer],
        samples_per_line: float,
        pairs: tuple[tuple[int, int], ...] = ((0, 0), (1, 1), (2, 2), (1, 2)),
        max_bins: int = MAX_BINS,
    ) -> AcrossLineMoments:
        """From ``E`` ``(m, channels, q)``: each point's rows of ``G`` per channel (``diag(B_c)
        M^-1 A`` for a Gauss-Helmert fit), its line and row."""
        E = np.asarray(E, float)
        columns = np.asarray(columns, np.int64)
        rows = np.asarray(rows, np.int64)
        if not (np.isfinite(samples_per_line) and samples_per_line >= 1):
            raise TlsnoiseError(
                f"the samples of one line period must be a number >= 1, got {samples_per_line}",
                field="samples_per_line",
            )
        span = int(rows.max() - rows.min()) + 1
        if samples_per_line < span:
            raise TlsnoiseError(
                f"one line period of {samples_per_line:g} samples is shorter than the {span} rows the "
                "lines span: the line period or the laser frequency is wrong",
                field="samples_per_line",
            )
        width = max(1, math.ceil(span / max_bins))
        c0 = columns - columns.min()
        L = int(c0.max()) + 1
        b = (rows - rows.min()) // width
        nb = int(b.max()) + 1
        q = E.shape[2]
        shape = (2 * L, 2 * nb)
        F = {}
        for c in {c for p in pairs for c in p}:
            G = np.zeros((L, nb, q))
            np.add.at(G, (c0, b), E[:, c, :])
            F[c] = np.fft.rfft2(G, s=shape, axes=(0, 1))
        dj = np.arange(1, L)
        db = np.arange(-(nb - 1), nb)
        lag = (dj[:, None] * samples_per_line + db[None, :] * width).ravel()
        K = {}
        for c, d in pairs:
            # K_cd(dj, db) = sum G_c[j, b] G_d[j + dj, b + db]^T: the cross-correlation of G_c and G_d
            X = np.fft.irfft2(np.conj(F[c])[..., :, None] * F[d][..., None, :], s=shape, axes=(0, 1))
            Y = (
                X
                if c == d
                else np.fft.irfft2(np.conj(F[d])[..., :, None] * F[c][..., None, :], s=shape, axes=(0, 1))
            )
            sel = X[1:L][:, db % shape[1]]  # (L - 1, 2 nb - 1, q, q)
            selY = Y[1:L][:, db % shape[1]]
            K[(c, d)] = (sel + np.swapaxes(selY, -1, -2)).reshape(-1, q, q)
        return cls(lag.astype(float), K, float(samples_per_line), width)

    def sum(self, c: int, d: int, acvf: NDArray[np.float64]) -> NDArray[np.float64]:
        """``sum_lags acvf * K_cd``: ``acvf`` ``(n,)`` or ``(b, n)`` values at ``lags``."""
        return np.tensordot(np.asarray(acvf, float), self.K[(c, d)], axes=(-1, 0))

    def fgn_sum(self, c: int, d: int, H: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """``sum_lags gamma_H(lag) K_cd`` for one ``H`` or ``(b,)`` of them."""
        H = np.asarray(H, float)
        g = fgn_acvf(H[..., None], self.lags)
        return self.sum(c, d, g)


def dense_across_sum(
    E: NDArray[np.float64],
    columns: NDArray[np.integer],
    rows: NDArray[np.integer],
    samples_per_line: float,
    c: int,
    H: float,
) -> NDArray[np.float64]:
    """``sum_(j != k) sum E_c,ji gamma_H(t_ki' - t_ji) E_c,ki'^T`` by the dense double sum (the
    reference of :class:`AcrossLineMoments`, for small fits)."""
    t = np.asarray(columns, float) * samples_per_line + np.asarray(rows, float)
    G = fgn_acvf(H, t[:, None] - t[None, :])
    G[np.asarray(columns)[:, None] == np.asarray(columns)[None, :]] = 0.0
    Ec = np.asarray(E, float)[:, c, :]
    return Ec.T @ G @ Ec
