"""Many core points are many tests: p-values, the expected number of false alarms and the control of
the false-discovery rate.

With ``k`` core points tested at level ``alpha`` each, ``alpha k`` of them are expected to be flagged
on a surface that did not move.  Benjamini & Hochberg (1995) keep the expected share of false
discoveries among the flagged ones at ``alpha`` for independent or positively dependent tests;
Benjamini & Yekutieli (2001) for any dependence (the threshold divided by ``sum_(i<=k) 1/i``).
Neighbouring core points share points and correlated noise, so ``"by"`` is the one that holds for
sure; ``"bh"`` is the usual, more powerful choice.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["FDR_METHODS", "fdr_reject", "two_sided_p"]

FDR_METHODS = ("none", "bh", "by")


def two_sided_p(distance: NDArray[np.float64], sd: NDArray[np.float64]) -> NDArray[np.float64]:
    """``2 (1 - Phi(|d| / sd))`` (NaN where either is NaN or ``sd`` is not positive)."""
    from scipy.special import ndtr

    d = np.asarray(distance, float)
    s = np.asarray(sd, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(s > 0, np.abs(d) / s, np.nan)
    return 2.0 * ndtr(-z)


def fdr_reject(p: NDArray[np.float64], alpha: float, method: str = "bh") -> NDArray[np.bool_]:
    """Which tests are rejected: ``p <= alpha`` (``"none"``), or the step-up rule of Benjamini and
    Hochberg (``"bh"``) or of Benjamini and Yekutieli (``"by"``) at false-discovery rate ``alpha``.
    NaN p-values are not tested (never rejected, not counted).

    Examples
    --------
    >>> fdr_reject(np.array([0.001, 0.02, 0.03, 0.5]), 0.05, "bh").tolist()
    [True, True, True, False]
    >>> fdr_reject(np.array([0.001, 0.02, 0.03, 0.5]), 0.05, "by").tolist()
    [True, False, False, False]
    """
    if method not in FDR_METHODS:
        raise TlsnoiseError(f"expected one of {', '.join(FDR_METHODS)}, got {method!r}", field="fdr")
    if not 0.0 < alpha < 1.0:
        raise TlsnoiseError(f"alpha must lie in (0, 1), got {alpha}", field="alpha")
    p = np.asarray(p, float)
    out = np.zeros(p.shape, bool)
    ok = np.isfinite(p)
    if method == "none":
        out[ok] = p[ok] <= alpha
        return out
    q = p[ok]
    k = q.size
    if k == 0:
        return out
    order = np.argsort(q, kind="stable")
    c = 1.0 if method == "bh" else float(np.sum(1.0 / np.arange(1, k + 1)))
    below = q[order] <= alpha * np.arange(1, k + 1) / (k * c)
    rej = np.zeros(k, bool)
    if below.any():
        rej[order[: int(np.flatnonzero(below).max()) + 1]] = True
    out[np.flatnonzero(ok)] = rej
    return out
