"""Noise characterisation of residual series per channel: every estimator of docs/method.md, step 7 at once.

:func:`characterize` takes named channels (``r``, ``phi``, ``lam`` or any names), each a batch of
series (scan lines), and returns the paper's Butterworth separation, the one-component Whittle fits,
the joint white + flicker fits, the AIC/BIC model choice and, when both ``phi`` and ``lam`` are present,
the cross-correlation r_c.  :meth:`Characterization.channel_json` gives the JSON object documented for
``tlsnoise series``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from numpy.typing import ArrayLike
from threadpoolctl import threadpool_limits

from .butterworth import PaperResult, paper_separation
from .crosscorr import CrossResult, cross_correlation
from .estimators import ModelComparison, compare_models
from .estimators.compare import MODELS
from .estimators.results import finite_or_none, flag_names

__all__ = ["SUMMARY_MODELS", "Characterization", "characterize"]

SUMMARY_MODELS = ("wn+fgn",)  # what a target's summary reports besides the paper's method (and r_c)


_f = finite_or_none


@dataclass(frozen=True)
class ChannelResult:
    """One channel: the paper's Butterworth separation and the Whittle fits with their comparison."""

    paper: PaperResult
    models: ModelComparison


@dataclass(frozen=True)
class Characterization:
    """Per channel: the paper's method and all Whittle fits; the phi/lam cross-correlation."""

    channels: dict[str, ChannelResult]
    cross: dict[str, CrossResult]
    f_laser: float | None

    def channel_json(self, name: str, i: int) -> dict[str, Any]:
        """The per-channel JSON object of series ``i`` (see ``tlsnoise series --json``)."""
        ch = self.channels[name]
        fits = ch.models.fits
        j_f, j_p = fits["wn+fgn"], fits["wn+powerlaw"]
        w_f, w_p = fits["fgn"], fits["powerlaw"]
        return {
            "n": int(ch.paper.n[i]),
            "paper": ch.paper.row(i),
            "joint_wn_fgn": {
                "H": _f(j_f["H"][i]),
                "H_se": _f(j_f.se["H"][i]),
                "R_fn_tot": _f(100 * j_f["R"][i]),
                "R_se": _f(100 * j_f.se["R"][i]),
                "R_model": _f(100 * j_f["R_model"][i]),
                "R_model_se": _f(100 * j_f.se["R_model"][i]),
                "sigma2_wn": _f(j_f["sigma2_wn"][i]),
                "sigma2_wn_se": _f(j_f.se["sigma2_wn"][i]),
                "sigma2_fn": _f(j_f["sigma2_fn"][i]),
                "sigma2_fn_se": _f(j_f.se["sigma2_fn"][i]),
                "aic": _f(j_f.aic[i]),
                "bic": _f(j_f.bic[i]),
                "flags": flag_names(int(j_f.flags[i])),
                # model adequacy (tlsnoise.noise.adequacy): Milhoj's test, the low band, and the
                # likelihood ratio of white + fGn against white noise
                "gof": {
                    "milhoj_T": _f(j_f["gof_T"][i]),
                    "milhoj_p": _f(j_f["gof_p"][i]),
                    "low_band_share": _f(j_f["gof_low_share"][i]),
                    "low_band_p": _f(j_f["gof_low_p"][i]),
                    "flicker_lr": _f(2.0 * (fits["wn"].neg_loglik[i] - j_f.neg_loglik[i])),
                },
            },
            "joint_wn_powerlaw": {
                "d": _f(j_p["d"][i]),
                "d_se": _f(j_p.se["d"][i]),
                "alpha": _f(j_p["alpha"][i]),
                "R_fn_tot": _f(100 * j_p["R"][i]),
                "R_se": _f(100 * j_p.se["R"][i]),
                "sigma2_wn": _f(j_p["sigma2_wn"][i]),
                "sigma2_fn": _f(j_p["sigma2_fn"][i]),
                "aic": _f(j_p.aic[i]),
                "bic": _f(j_p.bic[i]),
                "flags": flag_names(int(j_p.flags[i])),
            },
            "whittle_fgn": {
                "H": _f(w_f["H"][i]),
                "H_se": _f(w_f.se["H"][i]),
                "sigma2": _f(w_f["sigma2"][i]),
                "aic": _f(w_f.aic[i]),
                "bic": _f(w_f.bic[i]),
                "flags": flag_names(int(w_f.flags[i])),
            },
            "whittle_powerlaw": {
                "d": _f(w_p["d"][i]),
                "alpha": _f(w_p["alpha"][i]),
                "d_se": _f(w_p.se["d"][i]),
                "aic": _f(w_p.aic[i]),
                "bic": _f(w_p.bic[i]),
                "flags": flag_names(int(w_p.flags[i])),
            },
            "white": {
                "sigma2": _f(fits["wn"]["sigma2"][i]),
                "aic": _f(fits["wn"].aic[i]),
                "bic": _f(fits["wn"].bic[i]),
            },
            "best_model": str(ch.models.best_bic[i]),
            "best_model_aic": str(ch.models.best_aic[i]),
        }

    def cross_json(self, i: int) -> dict[str, Any]:
        """The phi/lam cross-correlation of series ``i`` as a JSON object."""
        return {k: v.row(i) for k, v in self.cross.items()}

    def to_json(self, i: int = 0) -> dict[str, Any]:
        """``{"channels": {NAME: ...}, "cross": {"phi,lam": ...}}`` for series ``i``."""
        out: dict[str, Any] = {"channels": {c: self.channel_json(c, i) for c in self.channels}}
        if self.cross:
            out["cross"] = self.cross_json(i)
        return out


def characterize(
    series: Mapping[str, ArrayLike | Sequence[ArrayLike]],
    f_laser: float | None = None,
    *,
    paper_method: str = "time",
    zero_phase: bool = False,
    debiased: bool = False,
    max_lag: int = 50,
    threads: int = 1,
    models: Sequence[str] = MODELS,
) -> Characterization:
    """Characterise the noise of every channel.

    Parameters
    ----------
    series
        ``{channel: series}``; each value is one series, an ``(n_series, n)`` array or a list of
        series (all channels with the same number of series, pairwise of equal length for r_c).
    f_laser
        Laser measuring frequency [Hz] (cut-offs in Hz).
    paper_method, zero_phase
        Options of :func:`~tlsnoise.noise.butterworth.paper_separation`.
    debiased
        Debiased Whittle likelihood for the fGn-based fits.
    max_lag
        Largest lag of the r_c fit (``min(max_lag, n // 4)``).
    threads
        Channels characterised at once on threads (default 1; 0: the number of CPUs); results do not
        depend on it.  For parallel work use processes
        (:func:`tlsnoise.pipeline.analysis.characterize_lines`).
    models
        The models of :func:`~tlsnoise.noise.estimators.compare_models` to fit (default all five;
        :data:`SUMMARY_MODELS` for the means a target's summary reports).
    """

    def one(x: ArrayLike | Sequence[ArrayLike]) -> ChannelResult:
        return ChannelResult(
            paper_separation(x, f_laser, method=paper_method, zero_phase=zero_phase),
            compare_models(x, debiased=debiased, models=models),
        )

    # channels are independent and may run on threads; on ragged sets of short series the Python work
    # between array calls holds the GIL, so threads gain little (processes do: see the executors)
    names = list(series)
    workers = max(1, min(len(names), threads or (os.cpu_count() or 1)))
    # the matrix products here are small: BLAS on one thread (its own threads would busy-wait against
    # ours and against other worker processes; with them two processes ran no faster than one)
    has_cross = "phi" in series and "lam" in series
    with threadpool_limits(limits=1, user_api="blas"):
        cross = {}
        if workers == 1:
            results = [one(series[n]) for n in names]
            if has_cross:
                cross["phi,lam"] = cross_correlation(series["phi"], series["lam"], max_lag=max_lag)
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                # the short r_c job first: it then runs beside a channel, not alone at the end
                if has_cross:
                    fc = pool.submit(cross_correlation, series["phi"], series["lam"], max_lag=max_lag)
                futs = [pool.submit(one, series[n]) for n in names]
                results = [f.result() for f in futs]
                if has_cross:
                    cross["phi,lam"] = fc.result()
    chans = dict(zip(names, results, strict=True))
    return Characterization(chans, cross, f_laser)
