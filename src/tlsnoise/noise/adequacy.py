"""Does the fitted spectral model describe the series?  Goodness-of-fit tests on the standardised
periodogram, a likelihood-ratio test of flicker against white noise, and the per-channel verdict.

Under a correct model the standardised periodogram ``z_k = I(w_k) / S(w_k)`` at the Fourier
frequencies ``0 < w_k < pi`` is approximately i.i.d. Exp(1) (Brillinger 1981, Thm 5.2.6); with the
scale profiled out (``S = sigma^2 s``, ``sigma^2 = mean(I/s)``) the ``z_k / sum z`` are the spacings
of a uniform sample, which gives the null distributions below exactly (up to the estimation of the
two shape parameters, negligible against ``m`` frequencies):

* **Milhoj's test** (Milhoj 1981, Biometrika 68, 177-187): ``T = m sum z^2 / (sum z)^2``, large
  when the periodogram is more dispersed around the fit than Exp(1) allows (power the model misses
  or puts in the wrong place); equivalent to a portmanteau test on the autocorrelations of the
  model's residuals.  ``T / m`` is Greenwood's statistic of the spacings; its exact first three
  moments (Moran 1947, J. R. Stat. Soc. B 9, 92-98) fix the Pearson type III approximation used for
  the p-value (checked against simulation in the tests).
* **Low-frequency band**: ``b = sum_{k <= L} z_k / sum z`` over the ``L`` lowest frequencies is
  Beta(L, m - L); too large means power at the lowest frequencies that the model lacks (a trend or a
  curved target along the line), too small the reverse.  Two-sided p-value.
* **Flicker against white noise**: ``LR = 2 (nll_WN - nll_WN+fGn)`` (Whittle objectives), compared
  with chi^2(2) at 95 % (5.991): under white noise the flicker weight sits on its bound and H is not
  identified (Davies' problem), for which chi^2(2) is a conservative reference (Self & Liang 1987);
  its size on white noise is checked in the tests.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.special import betainc, gammaincc

__all__ = [
    "ALPHA",
    "LOW_BAND_FRACTION",
    "LR_WHITE_95",
    "channel_adequacy",
    "greenwood_sf",
    "low_band_p",
    "milhoj_p",
]

ALPHA = 0.05
LR_WHITE_95 = 5.991  # chi^2(2), 95 %
LOW_BAND_FRACTION = 0.05  # the lowest 5 % of the Fourier frequencies (at least 2)


def low_band_size(m: ArrayLike) -> NDArray[np.int64]:
    """Number of frequencies of the low band: 5 % of ``m``, at least 2 (and below ``m``)."""
    m = np.asarray(m, np.int64)
    return np.clip(np.ceil(LOW_BAND_FRACTION * m).astype(np.int64), 2, np.maximum(m - 1, 2))


def greenwood_sf(T: ArrayLike, m: ArrayLike) -> NDArray[np.float64]:
    """P(T' >= T) for ``T' = m G`` with G Greenwood's statistic of ``m`` uniform spacings.

    Pearson type III (a shifted gamma) with the exact first three moments of G, from the Dirichlet
    moments of the spacings ``E prod u_i^a_i = Gamma(m) prod a_i! / Gamma(m + sum a_i)`` (Moran
    1947): ``E G = 2 / (m + 1)``, ``E G^2 = (4 m + 20) / ((m + 1)(m + 2)(m + 3))``,
    ``E G^3 = (720 m + 144 m (m - 1) + 8 m (m - 1)(m - 2)) / ((m + 1) ... (m + 5))`` over ``m``.
    On i.i.d. exponentials (40,000 simulated samples each, m = 8 ... 2000) it rejects 4.4-5.0 % at
    the 5 % level and 0.9-1.1 % at 1 % (tests/test_adequacy.py).
    """
    T = np.asarray(T, float)
    m = np.broadcast_to(np.asarray(m, float), T.shape).copy()
    # products written out (no **): array and scalar powers may differ in the last bit
    D = m * (m + 1) * (m + 2) * (m + 3) * (m + 4) * (m + 5)
    e1 = 2.0 / (m + 1.0)
    e2 = (4.0 * m + 20.0) / ((m + 1.0) * (m + 2.0) * (m + 3.0))
    e3 = (720.0 * m + 144.0 * m * (m - 1.0) + 8.0 * m * (m - 1.0) * (m - 2.0)) / D
    var = e2 - e1 * e1
    mu3 = e3 - 3.0 * e1 * e2 + 2.0 * e1 * e1 * e1
    k = 4.0 * var * var * var / (mu3 * mu3)  # shape from the skewness 2 / sqrt(k)
    theta = np.sqrt(var / k)
    shift = e1 - k * theta
    return gammaincc(k, np.maximum(T / m - shift, 0.0) / theta)


def milhoj_p(z: NDArray[np.float64], mask: NDArray[np.float64] | None = None) -> tuple[NDArray, NDArray]:
    """Milhoj's statistic and its p-value along the last axis of the standardised periodogram ``z``
    (``mask``: 1 at valid frequencies, 0 on padding).  Returns ``(T, p)``."""
    zm = z if mask is None else z * mask
    m = zm.shape[-1] if mask is None else mask.sum(axis=-1) if mask.ndim == zm.ndim else mask.sum()
    s1 = zm.sum(axis=-1)
    s2 = (zm * zm).sum(axis=-1)
    # per series, as an array whatever the mask's form: a series' numbers do not depend on its batch
    m = np.broadcast_to(np.asarray(m, float), s1.shape).copy()
    T = m * s2 / (s1 * s1)
    return T, greenwood_sf(T, m)


def low_band_p(z: NDArray[np.float64], m: ArrayLike) -> tuple[NDArray, NDArray]:
    """The low-band share ``b`` and its two-sided p-value (Beta(L, m - L)) for standardised
    periodograms ``z`` whose first ``m`` entries along the last axis are valid (lowest first)."""
    m = np.asarray(m, np.int64)
    L = low_band_size(m)
    idx = np.arange(z.shape[-1])
    valid = idx < m[..., None]
    low = idx < L[..., None]
    tot = np.where(valid, z, 0.0).sum(axis=-1)
    b = np.where(low, z, 0.0).sum(axis=-1) / tot
    F = betainc(L.astype(float), (m - L).astype(float), b)
    return b, np.minimum(1.0, 2.0 * np.minimum(F, 1.0 - F))


def _binom_sf(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p): the regularised incomplete beta ``I_p(k, n - k + 1)``
    (scipy.special; scipy.stats takes half a second to import)."""
    if k <= 0:
        return 1.0
    if k > n:
        return 0.0
    return float(betainc(k, n - k + 1, p))


POOLED_ALPHA = 0.001  # the pooled fit's tests: a p below this is said beside the verdict


def channel_adequacy(
    fit: Any,
    white: Any,
    alpha: float = ALPHA,
    null_rates: dict[str, float] | None = None,
    pooled_gof: dict[str, float | None] | None = None,
) -> dict[str, Any]:
    """The verdict on one channel's joint white + fGn fits over its lines.

    ``fit`` is the ``wn+fgn`` :class:`~tlsnoise.noise.estimators.WhittleFit` of the channel's lines
    (with the ``gof_*`` entries of the engine), ``white`` the ``wn`` fit of the same lines.  Under the
    model each line rejects at level ``alpha`` with the test's real size: each line's own fit follows
    its low frequencies, so the low-band test rejects far fewer model-true lines than ``alpha``
    (0.1 % at 5 % measured); ``null_rates`` gives the rates on lines simulated from the pooled model
    and fitted alike (``null_rates`` of :class:`tlsnoise.noise.bias.LineBias`; without it, ``alpha``).  The
    channel's test is the binomial tail of the number of rejecting lines against that rate.  Lines at
    the H bound are counted.  ``pooled_gof`` (the pooled fit's ``milhoj_p``, ``low_band_p``): where
    one is below :data:`POOLED_ALPHA` while the lines pass, the verdict says that the pooled fit
    disagrees and which of its tests.  Returns a JSON-ready dict: ``verdict`` (``"adequate"``,
    ``"adequate line by line; the pooled fit disagrees"`` or ``"not adequate"``), ``problems`` and
    ``advice`` (lists of sentences), and the counts and p-values behind them.
    """
    from .estimators.results import Flag

    ok = np.isfinite(fit.estimates["gof_p"])
    n = int(ok.sum())
    out: dict[str, Any] = {"n_lines": n, "alpha": alpha}
    if n == 0:
        return {**out, "verdict": "not tested", "problems": ["no line could be fitted"], "advice": []}
    p_t = fit.estimates["gof_p"][ok]
    p_low = fit.estimates["gof_low_p"][ok]
    b_low = fit.estimates["gof_low_share"][ok]
    L_exp = low_band_size(fit.n_freq[ok]) / fit.n_freq[ok]
    lr = 2.0 * (white.neg_loglik[ok] - fit.neg_loglik[ok])
    flags = fit.flags[ok]
    at_hi = (flags & int(Flag.AT_UPPER)) != 0
    k_t = int(np.sum(p_t < alpha))
    k_low_hi = int(np.sum((p_low < alpha) & (b_low > L_exp)))
    k_low = int(np.sum(p_low < alpha))
    k_flicker = int(np.sum(lr > LR_WHITE_95))
    # the tests' real size on model-true lines, at least 3 / n_sim (the 95 % upper bound of a rate
    # with no rejection among n_sim simulated lines: the Monte Carlo error errs on the safe side)
    rates = {"milhoj": alpha, "low_band": alpha}
    n_sim = float((null_rates or {}).get("n_sim") or 1000.0)
    for key in rates:
        r = (null_rates or {}).get(key)
        if r is not None and np.isfinite(r):
            rates[key] = float(min(max(r, 3.0 / n_sim), 1.0))
    p_binom_t = _binom_sf(k_t, n, rates["milhoj"])
    p_binom_low = _binom_sf(k_low, n, rates["low_band"])
    H = fit.estimates["H"][ok]
    upper = float(fit.options.get("bounds", [0.5, 0.99])[1])
    out.update(
        {
            "milhoj": {
                "lines_rejecting": k_t,
                "p_binomial": p_binom_t,
                "median_p": float(np.median(p_t)),
                "null_rate": rates["milhoj"],
            },
            "low_band": {
                "lines_rejecting": k_low,
                "lines_with_excess_low_power": k_low_hi,
                "p_binomial": p_binom_low,
                "null_rate": rates["low_band"],
            },
            "reference": "the tests' rejection rates on lines simulated from the pooled model"
            if null_rates
            else f"the nominal level {alpha:g}",
            "flicker_lr": {"lines_detecting_flicker": k_flicker, "threshold": LR_WHITE_95},
            "H_at_upper_bound": {"lines": int(at_hi.sum()), "bound": upper},
        }
    )
    problems, advice = [], []
    if p_binom_t < alpha:
        problems.append(
            f"the periodogram scatters around the fitted white + fGn spectrum more than the model "
            f"allows in {k_t} of {n} lines (Milhoj's test at {alpha:g}; {rates['milhoj'] * n:.1f} expected "
            f"by chance, binomial p = {p_binom_t:.2g})"
        )
    if p_binom_low < alpha:
        side = "more" if k_low_hi >= k_low - k_low_hi else "less"
        problems.append(
            f"the lowest frequencies hold {side} power than the model in {k_low} of {n} lines "
            f"({rates['low_band'] * n:.1f} expected by chance, binomial p = {p_binom_low:.2g})"
        )
        if side == "more":
            advice.append(
                "a trend or a curved target along the lines looks like flicker noise: try --detrend linear, "
                "a tighter region on the flattest part of the target, or the power-law model "
                "(joint_wn_powerlaw)"
            )
    notes = []
    # H at the bound is a fact about the estimates (short lines and H near 1 put many there under
    # the model itself), not a test of the model: said, and left out of the verdict
    detected = lr > LR_WHITE_95
    k_hi = int(np.sum(at_hi & detected))
    if k_hi:
        notes.append(
            f"H sits at its upper bound {upper:g} in {k_hi} of the {int(detected.sum())} lines with flicker "
            "detected: left out of the line statistics of H (the pooled fit is the channel's estimate)"
        )
        if k_hi > 0.9 * max(int(detected.sum()), 1) and not advice:
            advice.append(
                "almost every line puts H at the bound: if a trend or a curved target is the reason, "
                "--detrend linear or a tighter region removes it; the power-law model "
                "(joint_wn_powerlaw) allows d up to 1.5"
            )
    chance = _binom_critical(n, alpha)
    if k_flicker <= chance:
        notes.append(
            f"no flicker noise detected: the likelihood-ratio test against white noise rejects in "
            f"{k_flicker} of {n} lines (no more than chance); R and H describe nothing here"
        )
    out["verdict"] = "not adequate" if problems else "adequate"
    if pooled_gof is not None:
        bad = [
            f"{name} p = {p:.2g}"
            for name, p in (
                ("Milhoj", pooled_gof.get("milhoj_p")),
                ("low band", pooled_gof.get("low_band_p")),
            )
            if p is not None and p < POOLED_ALPHA
        ]
        out["pooled"] = {"milhoj_p": pooled_gof.get("milhoj_p"), "low_band_p": pooled_gof.get("low_band_p")}
        if bad and not problems:
            out["verdict"] = "adequate line by line; the pooled fit disagrees"
            problems.append(
                "the lines pass their tests, but the one model pooled over them does not ("
                + ", ".join(bad)
                + "): the lines differ from each other more than one white + fGn model allows (a "
                "scale or shape that varies along the target); the pooled R and H are an average"
            )
    out["notes"] = notes
    out["flicker_detected"] = k_flicker > chance
    out["median_H"] = float(np.median(H))
    out["problems"] = problems
    out["advice"] = advice
    return out


def _binom_critical(n: int, alpha: float) -> int:
    """The largest count of lines rejecting at ``alpha`` that chance explains: the 95 % quantile of
    Binomial(n, alpha), the smallest ``c`` with ``P(X <= c) >= 0.95``."""
    c = np.arange(n + 1)
    cdf = np.where(c < n, 1.0 - betainc(c + 1.0, np.maximum(n - c, 1).astype(float), alpha), 1.0)
    return int(np.argmax(cdf >= 0.95))


def series_adequacy(joint: dict[str, Any], alpha: float = ALPHA) -> dict[str, Any]:
    """The verdict on one series from its ``joint_wn_fgn`` JSON object (``gof`` and ``flags``, as
    :meth:`tlsnoise.noise.characterize.Characterization.channel_json` writes them)."""
    g = joint.get("gof") or {}
    p_t, p_low, b = g.get("milhoj_p"), g.get("low_band_p"), g.get("low_band_share")
    lr = g.get("flicker_lr")
    problems, advice = [], []
    if p_t is None:
        return {
            "verdict": "not tested",
            "problems": ["the fit failed"],
            "advice": [],
            "flicker_detected": None,
        }
    if p_t < alpha:
        problems.append(
            f"the periodogram scatters around the fitted white + fGn spectrum more than the model allows "
            f"(Milhoj's test p = {p_t:.2g})"
        )
    if p_low is not None and p_low < alpha:
        problems.append(f"the lowest frequencies do not follow the model (low-band test p = {p_low:.2g})")
    if problems:
        advice.append(
            "a trend or a curved target along the line looks like flicker noise: try --detrend linear, "
            "or the power-law model (joint_wn_powerlaw)"
        )
    detected = lr is not None and lr > LR_WHITE_95
    return {
        "verdict": "not adequate" if problems else "adequate",
        "problems": problems,
        "advice": advice,
        "flicker_detected": bool(detected),
        "flicker_lr": lr,
        "milhoj_p": p_t,
        "low_band_p": p_low,
        "low_band_share": b,
    }
