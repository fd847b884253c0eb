"""Cramér-Rao bounds for white noise + fGn (how well a line length can pin R and H down).

Exact Gaussian Fisher information for ``Sigma = sigma^2 [(1 - R) I + R Gamma_H]`` of a series of
length ``n`` whose mean is removed (the information of the ``n - 1`` contrasts orthogonal to the
constant): ``F_ij = 1/2 tr(A^-1 A_i A^-1 A_j)``, ``A = K^T Sigma K`` (Porat & Friedlander 1986;
Beran 1994, Ch. 5).  Dense, so meant for ``n`` up to a few thousand.  :func:`whittle_crb` gives the
asymptotic Whittle version, cheap for any ``n``.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import toeplitz

from ..errors import TlsnoiseError
from .acvf import fgn_acvf, fgn_acvf_dH
from .spectra import fgn_log_sd_and_dH, fourier_frequencies

__all__ = ["cramer_rao_wn_fgn", "whittle_crb"]


def cramer_rao_wn_fgn(
    n: int, R: float, H: float, sigma2: float = 1.0, demean: bool = True
) -> dict[str, float]:
    """Cramér-Rao standard deviations of ``sigma2``, ``R`` (share of model variance) and ``H``.

    Parameters
    ----------
    n
        Series length (dense ``n x n`` algebra: keep it below ~4000).
    R, H, sigma2
        The true parameters; ``0 < R < 1`` so that all three are identified.
    demean
        Remove the information spent on the unknown mean (the residual series are centred).
    """
    if not (0.0 < R < 1.0 and 0.0 < H < 1.0 and n >= 8 and sigma2 > 0):
        raise TlsnoiseError("need 0 < R < 1, 0 < H < 1, sigma2 > 0 and n >= 8")
    if n > 6000:
        raise TlsnoiseError(f"n = {n} is too large for the dense bound; use whittle_crb")
    lags = np.arange(n)
    G = toeplitz(fgn_acvf(H, lags))
    dG = toeplitz(fgn_acvf_dH(H, lags))
    eye = np.eye(n)
    S = sigma2 * ((1.0 - R) * eye + R * G)
    dS = [S / sigma2, sigma2 * (G - eye), sigma2 * R * dG]
    if demean:
        # orthonormal basis of the contrasts (Helmert-like, from a QR of the centring matrix)
        K = np.linalg.qr(eye[:, : n - 1] - 1.0 / n)[0]
        S = K.T @ S @ K
        dS = [K.T @ d @ K for d in dS]
    c = np.linalg.cholesky(S)
    A = [np.linalg.solve(c.T, np.linalg.solve(c, d)) for d in dS]
    F = np.array([[0.5 * np.sum(a * b.T) for b in A] for a in A])
    sd = np.sqrt(np.diag(np.linalg.inv(F)))
    return {"sigma2": float(sd[0]), "R": float(sd[1]), "H": float(sd[2])}


def whittle_crb(n: int, R: float, H: float, sigma2: float = 1.0) -> dict[str, float]:
    """Asymptotic (Whittle) standard deviations of ``sigma2``, ``R`` and ``H`` for length ``n``."""
    w = fourier_frequencies(n)
    g, dl = fgn_log_sd_and_dH(w, H)
    u = 1.0 / (2.0 * np.pi)
    s = (1.0 - R) * u + R * g
    D = np.stack([np.full_like(s, 1.0 / sigma2), (g - u) / s, R * g * dl / s])
    F = D @ D.T
    sd = np.sqrt(np.diag(np.linalg.inv(F)))
    return {"sigma2": float(sd[0]), "R": float(sd[1]), "H": float(sd[2])}
