"""Bias correction of the per-line white + fGn estimate of ``R`` (docs/method.md, step 8).

On lines of a few hundred samples with ``H`` near 1 the per-line joint Whittle estimates are biased:
``R = 0.5, H = 0.95`` gives a mean per-line ``R`` of 0.756 at ``n = 128`` and 0.630 at 512, with 45
and 40 % of the lines at the upper bound of ``H`` (``docs/validation_line_bias.md``). The debiased
Whittle likelihood does not remove it (it is the small-sample bias of a nonlinear estimator near its
bound, not periodogram leakage: 0.740 -> 0.726 at ``n = 128``). The pooled fit of all lines
(:func:`tlsnoise.noise.estimators.fit_pooled`, debiased) is not biased, so the bias of the per-line
estimator is estimated by a parametric bootstrap at the pooled estimate (Efron & Tibshirani 1993,
Sec. 10.6; MacKinnon & Smith 1998, the bias function evaluated at a consistent estimate): lines of
the same lengths are simulated from the pooled model (1,000 in all, shared by the classes' numbers
of lines), fitted by the same estimator, and the mean departure from the pooled value is the bias
``b(n)`` per length class. The corrected ``R`` of a line is ``R_hat - b(n)``, clipped to [0, 1]
(:meth:`LineBias.correct`, which says why ``H`` is not corrected).

The correction is a shift per length class, so it moves the mean of the lines onto the pooled value
and leaves the differences between lines as they are; a line at a bound stays flagged.  The Monte Carlo
standard error of each ``b`` is reported with it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError

__all__ = ["LineBias", "line_bias"]

N_SIM = 1000  # simulated lines in all, shared among the length classes by their numbers of lines
N_SIM_MIN = 100  # simulated lines at least per class
CLASS_RATIO = 2.0**0.5  # a length class spans a factor sqrt(2)
H_BOUNDS = (0.01, 0.99)
BOUND_TOL = 1e-3  # an H this close to the upper bound counts as at the bound


@dataclass(frozen=True)
class LineBias:
    """Bias of the per-line ``R`` and ``H`` per length class, at the pooled model.

    ``edges`` are the class limits (samples; class ``k`` holds ``edges[k] <= n < edges[k + 1]``),
    ``n`` the simulated length of each class, ``R``/``H`` the bias and ``R_se``/``H_se`` its Monte
    Carlo standard error, ``at_bound`` the share of simulated lines at the upper bound of ``H``
    (``H``'s bias is that of the other lines).
    """

    pooled: dict[str, float]
    edges: NDArray[np.float64]
    n: NDArray[np.int64]
    R: NDArray[np.float64]
    R_se: NDArray[np.float64]
    H: NDArray[np.float64]
    H_se: NDArray[np.float64]
    at_bound: NDArray[np.float64]
    n_sim: int
    options: dict[str, Any] = field(default_factory=dict)
    # share of the simulated lines (the model true) whose per-line adequacy tests reject at 5 %:
    # the tests' real size, the reference of the channel's verdict (tlsnoise.noise.adequacy)
    null_rates: dict[str, float] = field(default_factory=dict)

    def classes(self, lengths: ArrayLike) -> NDArray[np.int64]:
        """The length class of each line (``edges[k] <= n < edges[k + 1]``; beyond the ends: the nearest)."""
        k = np.searchsorted(self.edges, np.asarray(lengths), side="right") - 1
        return np.clip(k, 0, self.n.size - 1)

    def correct(self, lengths: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
        """``R - b_R(n)`` per line, clipped to ``[0, 1]``.

        ``H`` is not corrected: near 1 on short lines its per-line estimate is a mass at the bound
        plus a wide spread below it, and a shift (on the H or on a logit scale) pushes the interior
        lines over the bound (measured: H = 0.95 at n = 128 gave 0.90 and 0.94 for the mean of the
        corrected lines).  Its bias (of the lines not at the bound) and the share at the bound are
        reported; the pooled H is the channel's estimate.
        """
        k = self.classes(lengths)
        return np.clip(np.asarray(R, float) - self.R[k], 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """The bias per length class, for ``result.json`` (``summary.<channel>.line_bias``)."""
        return {
            "method": "parametric bootstrap at the pooled estimate (Efron & Tibshirani 1993, 10.6)",
            "pooled": dict(self.pooled),
            "n_sim": self.n_sim,
            "null_rates": dict(self.null_rates),
            "classes": [
                {
                    "n_min": int(self.edges[k]),
                    "n_max": int(self.edges[k + 1]) - 1 if np.isfinite(self.edges[k + 1]) else None,
                    "n_simulated": int(self.n[k]),
                    "bias_R": float(self.R[k]),
                    "bias_R_se": float(self.R_se[k]),
                    "bias_H": float(self.H[k]),
                    "bias_H_se": float(self.H_se[k]),
                    "share_H_at_bound": float(self.at_bound[k]),
                }
                for k in range(self.n.size)
            ],
        }


def line_bias(
    sigma2_wn: float,
    sigma2_fn: float,
    H: float,
    lengths: ArrayLike,
    detrend: str = "constant",
    debiased: bool = False,
    n_sim: int = N_SIM,
    seed: int = 0,
    missing: ArrayLike | None = None,
) -> LineBias:
    """The bias of the per-line joint white + fGn estimate (:func:`~tlsnoise.noise.estimators.fit_wn_fgn`)
    for lines of ``lengths`` when the noise follows the pooled model (``sigma2_wn``, ``sigma2_fn``, ``H``).

    Parameters
    ----------
    sigma2_wn, sigma2_fn, H
        The pooled estimate (variances in any unit: ``R`` and ``H`` do not depend on the scale).
    lengths
        Lengths of the lines; one class per factor ``sqrt(2)`` of length, simulated at its median.
    detrend, debiased
        As for the real lines (:func:`tlsnoise.extraction.residuals.detrend`; the debiased Whittle
        likelihood).
    n_sim, seed
        Simulated lines in all, shared among the classes by their numbers of lines (at least
        :data:`N_SIM_MIN` per class; the standard error of the bias falls as ``1 / sqrt(n_sim)``), seed.
    missing
        Missing samples inside each line (:mod:`tlsnoise.noise.missing`; ``None``: none).  A line
        with gaps is fitted through the first-order form of its expected periodogram (the exact
        form when ``debiased``), which moves its estimate a little (R by +0.004 to +0.016 against
        the same line complete, ``docs/validation_gaps.md``), so each class simulates as many lines
        with gaps as it holds, each with the class's mean number of missing samples at random places
        inside the line.
    """
    from ..extraction.residuals import detrend as _detrend
    from .estimators import fit_wn_fgn
    from .generators import mixed_noise

    lengths = np.asarray(lengths, int)
    if lengths.size == 0 or lengths.min() < 8:
        raise TlsnoiseError("the bias correction needs lines of at least 8 samples", field="lengths")
    var = float(sigma2_wn) + float(sigma2_fn)
    if not (var > 0 and np.isfinite(var)):
        raise TlsnoiseError(f"the pooled variance must be positive, got {var}", field="pooled")
    R0 = float(sigma2_fn) / var
    H0 = float(np.clip(H, *H_BOUNDS))
    lo = float(lengths.min())
    k_max = int(np.floor(np.log(lengths.max() / lo) / np.log(CLASS_RATIO))) + 1
    edges = np.append(lo * CLASS_RATIO ** np.arange(k_max), np.inf)
    rng = np.random.default_rng(seed)
    cls = np.clip(np.searchsorted(edges, lengths, side="right") - 1, 0, k_max - 1)
    missing = np.zeros(lengths.size, int) if missing is None else np.asarray(missing, int)
    if missing.shape != lengths.shape:
        raise TlsnoiseError("missing needs one count per line", field="missing")
    ns, bR, sR, bH, sH, ab = [], [], [], [], [], []
    rej = {"milhoj": [0, 0], "low_band": [0, 0]}  # per test: rejections, lines
    for k in range(k_max):
        inside = lengths[cls == k]
        # an empty class borrows the length of its lower edge (it corrects no line)
        n = int(np.median(inside)) if inside.size else int(edges[k])
        # the simulated lines shared by the classes' numbers of lines: the Monte Carlo error of the
        # lines' mean is then that of n_sim lines
        k_sim = max(N_SIM_MIN, round(n_sim * inside.size / lengths.size))
        x = mixed_noise(1.0, R0, n, k_sim, rng, H=H0)
        gapped = missing[cls == k] > 0
        if gapped.any():
            # the class's share of lines with gaps, each with its mean count inside the line
            n_gap = round(k_sim * gapped.mean())
            m_gap = min(n - 2 - 8, max(1, round(float(missing[cls == k][gapped].mean()))))
            for j in range(n_gap):
                x[j, 1 + rng.choice(n - 2, m_gap, replace=False)] = np.nan
        x = _detrend(x, detrend) if detrend != "none" else x
        # many lines of one length: their gaps by FFT, all at once (the same numbers as by weights)
        f = fit_wn_fgn(x, debiased=debiased, gap_weights=False)
        R_hat, H_hat = np.asarray(f["R_model"], float), np.asarray(f["H"], float)
        ok = np.isfinite(R_hat) & np.isfinite(H_hat)
        # the adequacy tests on lines the model describes: their real rejection rate at 5 %,
        # weighted like the bias by the classes' numbers of real lines
        w_cls = inside.size / lengths.size
        for key, pk in (("milhoj", "gof_p"), ("low_band", "gof_low_p")):
            pv = np.asarray(f.estimates[pk], float)
            good = np.isfinite(pv)
            if good.any():
                rej[key][0] += w_cls * float(np.mean(pv[good] < 0.05))
                rej[key][1] += w_cls
        inner = ok & (H_hat < H_BOUNDS[1] - BOUND_TOL)
        ns.append(n)
        bR.append(R_hat[ok].mean() - R0)
        sR.append(R_hat[ok].std(ddof=1) / np.sqrt(ok.sum()))
        if inner.sum() >= 2:
            bH.append(H_hat[inner].mean() - H0)
            sH.append(H_hat[inner].std(ddof=1) / np.sqrt(inner.sum()))
        else:  # every simulated line at the bound: nothing to correct the interior lines by
            bH.append(np.nan)
            sH.append(np.nan)
        ab.append(float(1.0 - inner.sum() / max(ok.sum(), 1)))
    return LineBias(
        {"R": R0, "H": H0},
        edges,
        np.array(ns),
        np.array(bR),
        np.array(sR),
        np.array(bH),
        np.array(sH),
        np.array(ab),
        int(n_sim),
        {"detrend": detrend, "debiased": debiased, "seed": seed},
        {k: (r / w if w > 0 else float("nan")) for k, (r, w) in rej.items()} | {"n_sim": float(n_sim)},
    )
