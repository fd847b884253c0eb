"""Are the lines independent?  The test of the line means of the misclosures against the model.

Under the model with independent lines, the mean of a line's misclosures is a zero-mean normal
variable of the variance the model gives it (its ``k = 0`` expected periodogram, the plane's share
taken out), independent of the other lines'.  Standardised by that variance, the line means of a
target form a white series across the lines.  A process that runs in time across lines (flicker
one mirror revolution later still correlated), an uneven target surface or scanner systematics
that repeat from line to line make it correlated instead: the real floor of
``pumpAVisualReferenceImage.e57`` gives a lag-1 autocorrelation of 0.96.

The test: the Ljung-Box statistic (Ljung & Box 1978) of the standardised line means of every
target with at least :data:`MIN_LINES` lines, over lags ``1 .. K`` (``K = min(10, L / 20)``, at least
2: with more lags on few lines the test rejects too often, 1.7-2 % at its 1 % level for 93 lines and
10 lags on white noise), summed
over the targets and referred to chi-square with the summed ``K``.  The plane's level and slope
across the lines make the residual series slightly anticorrelated (order ``1/L``), which makes the
test slightly conservative.  Scale-free: a wrong variance level of the model does not move it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.special import chdtrc  # chi-square tail (scipy.stats takes half a second to import)

from .params import P_INDEPENDENT, TWO_PI

MIN_LINES = 10
MAX_LAG = 10


@dataclass(frozen=True)
class AcrossLines:
    """The across-line test of one source fit.

    Attributes
    ----------
    line_mean_acf
        Autocorrelation of the standardised line means at lags ``1 .. MAX_LAG``, pooled over the
        targets (weighted by their numbers of lines).
    p_independent
        p-value of "lines independent" (NaN when no target has :data:`MIN_LINES` lines).
    verdict
        One sentence, the conclusion first.
    variance_ratio
        Mean squared standardised line mean (1 under the model).
    """

    line_mean_acf: list[float]
    p_independent: float
    verdict: str
    independent: bool | None
    n_lines: int
    variance_ratio: float
    per_target: list[dict[str, Any]] = field(default_factory=list)
    time: dict[str, Any] | None = None  # the time model chosen (noise.sources.continuous)

    def to_dict(self) -> dict[str, Any]:
        """The test as ``result.json``'s ``across_lines``."""
        f = lambda v: v if math.isfinite(v) else None  # noqa: E731
        return {
            "line_mean_acf": [f(v) for v in self.line_mean_acf],
            "p_independent": f(self.p_independent),
            "verdict": self.verdict,
            "independent": self.independent,
            "n_lines": self.n_lines,
            "variance_ratio": f(self.variance_ratio),
            "test": "Ljung-Box of the line means standardised by the model, summed over targets",
            "per_target": self.per_target,
            "time_model": self.time,
        }


def standardised_line_means(model: Any, E: NDArray[np.float64]) -> dict[int, tuple[NDArray, NDArray]]:
    """Per target: the lines in order and their standardised means ``sum w / sqrt(Var(sum w))``
    (segments of one line pooled)."""
    des = model.design
    d = des.data
    k0 = np.flatnonzero(des.k0)
    seg = des.row_seg[k0]
    # Var(sum w) = 2 pi n_o E(0); sum w from the data
    var_sum = TWO_PI * des.n_obs[seg] * E[k0]
    sums = np.bincount(d.seg, d.w, d.lengths.size)[seg]
    out = {}
    for t in np.unique(d.target[seg]):
        j = d.target[seg] == t
        lines = d.lines[seg[j]]
        order = np.unique(lines)
        pos = np.searchsorted(order, lines)
        s = np.bincount(pos, sums[j], order.size)
        v = np.bincount(pos, var_sum[j], order.size)
        out[int(t)] = (order, s / np.sqrt(np.maximum(v, 1e-300)))
    return out


def _acf(z: NDArray[np.float64], K: int) -> NDArray[np.float64]:
    zc = z - z.mean()
    den = float(zc @ zc)
    if den <= 0:
        return np.zeros(K)
    return np.array([float(zc[: z.size - k] @ zc[k:]) / den for k in range(1, K + 1)])


def lags_tested(L: int) -> int:
    """The Ljung-Box lags for a series of ``L`` lines: ``min(10, L / 20)``, at least 2 (module
    docstring)."""
    return max(2, min(MAX_LAG, L // 20))


def ljung_box(z: NDArray[np.float64], K: int | None = None) -> tuple[float, int, float, NDArray[np.float64]]:
    """``(Q, K, p, acf)``: the Ljung-Box statistic of ``z`` over lags ``1 .. K`` (default
    :func:`lags_tested`), its chi-square(K) p-value and the autocorrelations."""
    L = z.size
    K = lags_tested(L) if K is None else K
    r = _acf(z, K)
    q = L * (L + 2) * float(np.sum(r**2 / (L - np.arange(1, K + 1))))
    return q, K, float(chdtrc(K, q)), r


def across_line_test(model: Any, E: NDArray[np.float64], names: tuple[str, ...] = ()) -> AcrossLines:
    """The across-line test (module docstring) at the expected periodogram ``E`` of a fit."""
    per, Q, dof = [], 0.0, 0
    acf_sum = np.zeros(MAX_LAG)
    acf_w = np.zeros(MAX_LAG)
    zz, n_all = 0.0, 0
    for t, (_lines, z) in standardised_line_means(model, E).items():
        L = z.size
        zz += float(z @ z)
        n_all += L
        name = names[t] if t < len(names) else str(t)
        if L < MIN_LINES:
            per.append({"target": name, "n_lines": L, "tested": False})
            continue
        K = lags_tested(L)
        r = _acf(z, MAX_LAG if L > MAX_LAG + 1 else K)
        q, _, _, _ = ljung_box(z, K)
        Q += q
        dof += K
        m = r.size
        acf_sum[:m] += L * r
        acf_w[:m] += L
        per.append(
            {
                "target": name,
                "n_lines": L,
                "tested": True,
                "acf_lag1": float(r[0]),
                "ljung_box": q,
                "lags": K,
                "p": float(chdtrc(K, q)),
            }
        )
    acf = [float(a / w) if w > 0 else math.nan for a, w in zip(acf_sum, acf_w, strict=True)]
    vr = zz / n_all if n_all else math.nan
    if dof == 0:
        return AcrossLines(
            acf,
            math.nan,
            f"lines independent not tested: no target has {MIN_LINES} lines",
            None,
            n_all,
            vr,
            per,
        )
    p = float(chdtrc(dof, Q))
    if p >= P_INDEPENDENT:
        verdict = (
            f"lines independent not rejected (p = {p:.2g}; lag-1 autocorrelation of the line means "
            f"{acf[0]:+.2f}; {n_all} lines: fewer lines test less): the line means enter the source fit"
        )
    else:
        verdict = (
            f"lines not independent (p = {p:.2g}; the line means are correlated across lines, lag-1 "
            f"autocorrelation {acf[0]:+.2f}): noise that runs on in time across lines, an uneven "
            "target or scanner systematics; the source fit uses the within-line spectra only and "
            "its covariance model does not describe the correlation across lines"
        )
    return AcrossLines(acf, p, verdict, bool(p >= P_INDEPENDENT), n_all, vr, per)
