"""The result of one scan's analysis (:class:`AnalysisResult`): per-line records, the per-scan
summary (aggregates over the lines, docs/method.md step 8), the figures' data and ``result.json``'s
document; and the aggregation functions."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import stdtrit

from .._version import __version__
from ..extraction.residuals import CHANNELS, LineSeries
from ..extraction.target import PlaneAnalysis
from ..noise.adequacy import channel_adequacy
from ..noise.characterize import Characterization
from .summary import AnalysisSummary, one_line, target_rows

__all__ = ["AnalysisResult", "aggregate", "aggregate_bounded"]

ALONG_MAX = 5000  # lines drawn in the along-scan figure


def aggregate(values: np.ndarray, weights: np.ndarray | None = None) -> dict[str, Any]:
    """Per-scan statistics of per-line values: mean (the paper's figure), median, std,
    length-weighted mean, the 95 % confidence interval of the mean (Student t) and the central 95 %
    of the lines; NaN values (undefined estimates) are left out and counted."""
    v = np.asarray(values, float)
    ok = np.isfinite(v)
    k = int(ok.sum())
    out: dict[str, Any] = {"n": k, "n_undefined": int(v.size - k)}
    if k == 0:
        return {
            **out,
            "mean": None,
            "median": None,
            "std": None,
            "weighted_mean": None,
            "ci95": [None, None],
            "range95": [None, None],
        }
    x = v[ok]
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if k > 1 else 0.0
    half = float(stdtrit(k - 1, 0.975) * std / np.sqrt(k)) if k > 1 else float("nan")
    wm = mean
    if weights is not None:
        w = np.asarray(weights, float)[ok]
        wm = float(np.sum(w * x) / np.sum(w))
    return {
        **out,
        "mean": mean,
        "median": float(np.median(x)),
        "std": std,
        "weighted_mean": wm,
        "ci95": [mean - half, mean + half],
        "range95": [float(np.quantile(x, 0.025)), float(np.quantile(x, 0.975))],
    }


def _model_spectrum(fit: Any, w: np.ndarray) -> dict[str, Any]:
    """The pooled white + fGn fit at the frequencies ``w`` [rad/sample], in the periodogram's units
    (two-sided, per rad/sample): the white level, the flicker part, and the corner where they are
    equal (searched on 400 log-spaced frequencies; None when they do not cross)."""
    from ..noise.spectra import fgn_basis, fgn_sd_and_dH

    U = 1.0 / (2.0 * np.pi)
    sig2, rho, H = float(fit["sigma2"][0]), float(fit["rho"][0]), float(fit["H"][0])
    if not all(np.isfinite(v) for v in (sig2, rho, H)) or w.size == 0:
        return {}
    fine = np.geomspace(float(w.min()), np.pi, 400)
    grid = np.concatenate([w, fine])
    g = fgn_sd_and_dH(grid, np.array([[H]]), fgn_basis(grid))[0][0]
    white = sig2 * (1.0 - rho) * U
    flick = sig2 * rho * g
    d = np.sign(flick[w.size :] - white)
    cross = np.flatnonzero(d[:-1] * d[1:] < 0)
    corner = None
    if cross.size and white > 0:
        k = int(cross[0])
        a, b = np.log(fine[k]), np.log(fine[k + 1])
        fa, fb = np.log(flick[w.size + k] / white), np.log(flick[w.size + k + 1] / white)
        corner = float(np.exp(a + (b - a) * fa / (fa - fb)))
    return {
        "white": white,
        "flicker": flick[: w.size].tolist(),
        "corner_w_rad_per_sample": corner,
        "R": rho,
        "H": H,
    }


def aggregate_bounded(
    values: np.ndarray, flags: np.ndarray, weights: np.ndarray | None = None
) -> dict[str, Any]:
    """:func:`aggregate` of a shape parameter over the lines where it is estimated: lines whose
    estimate sits at a bound of the box (``at_upper_bound``, ``at_lower_bound`` flags) are counted in
    ``n_at_upper_bound`` / ``n_at_lower_bound`` and left out of the statistics (an estimate at the
    bound is the box, not the data).  The mean of the others is biased towards the inside of the box;
    the pooled fit of ``model.json`` is the channel's estimate.  ``median_all`` is the median of every
    line with those at a bound counted beyond it (a censored median: None when half the lines or more
    sit at a bound)."""
    from ..noise.estimators.results import Flag

    f = np.asarray(flags, np.int64)
    hi = (f & int(Flag.AT_UPPER)) != 0
    lo = (f & int(Flag.AT_LOWER)) != 0
    v = np.where(hi | lo, np.nan, np.asarray(values, float))
    out = aggregate(v, weights)
    out["n_undefined"] -= int(np.sum(hi | lo))
    out["n_at_upper_bound"] = int(hi.sum())
    out["n_at_lower_bound"] = int(lo.sum())
    # the median of every line, those at a bound counted as lying beyond it (censored): defined while
    # fewer than half the lines sit at either bound
    allv = np.asarray(values, float)
    fin = np.isfinite(allv)
    k = int(fin.sum())
    if k and 2 * int(hi.sum()) < k and 2 * int(lo.sum()) < k:
        out["median_all"] = float(np.median(allv[fin]))
    else:
        out["median_all"] = None
    out["n_all"] = k
    return out


def _flag_counts(ch: Any) -> dict[str, dict[str, int]]:
    """How many lines carry each flag, per estimator (flags reach result.json, the CLI and the report)."""
    from ..noise.estimators.results import flag_names

    out: dict[str, dict[str, int]] = {}
    sources = {
        "paper": ch.paper.flags,
        "joint_wn_fgn": ch.models.fits["wn+fgn"].flags,
        "joint_wn_powerlaw": ch.models.fits["wn+powerlaw"].flags,
    }
    for name, flags in sources.items():
        counts: dict[str, int] = {}
        for f in np.unique(flags):
            for nm in flag_names(int(f)):
                counts[nm] = counts.get(nm, 0) + int(np.sum(flags == f))
        out[name] = counts
    return out


@dataclass(frozen=True)
class AnalysisResult:
    """Everything ``analyze`` computes for one scan (or for the first target of several).

    ``print(result)`` is one line (the targets and the sigmas), ``print(result.summary())`` the answer
    table (:class:`~tlsnoise.pipeline.summary.AnalysisSummary`); ``result.sources`` the source fit
    (:class:`~tlsnoise.noise.sources.results.SourceFit`: ``params``, ``bse``, ``cov_params()``,
    ``conf_int()``); ``result.residual_summary()`` the per-line residual statistics of ``result.json``.
    """

    scan_info: dict[str, Any]
    plane: PlaneAnalysis
    series: LineSeries
    noise: Characterization | None  # None: a target without residual series (its plane only)
    f_laser: float | None
    options: dict[str, Any]
    sources: Any = None  # SourceFit of the instrument's noise (tlsnoise.noise.sources), or None
    source_error: str | None = None  # why there is no source fit
    targets: tuple[dict[str, Any], ...] = ()  # every target of the source fit (this one first)
    pooled: dict[str, Any] | None = None  # per channel the pooled residual fit (pooled_fits)
    plots: dict[str, Any] | None = None  # the figures' data (plot_data), computed by the analysis
    # when the region's points were measured (tlsnoise.extraction.timing.LineTiming.to_dict)
    timing: dict[str, Any] | None = None

    def line_bias(self, channel: str) -> Any:
        """The bias of the per-line ``R`` at the pooled model (:class:`tlsnoise.noise.bias.LineBias`),
        or ``None``."""
        if self.pooled is None:
            return None
        return self.pooled[channel].options.get("line_bias")

    def corrected_R(self, channel: str) -> np.ndarray | None:
        """Per line the bias-corrected ``R`` of the white + fGn model (0..1), or ``None``."""
        lb = self.line_bias(channel)
        if lb is None:
            return None
        R = self.noise.channels[channel].models.fits["wn+fgn"]["R_model"]
        return lb.correct(self.series.lengths, R)

    def lines(self) -> list[dict[str, Any]]:
        """One record per line/segment: its position and every estimator's numbers per channel, with the
        bias-corrected ``R_model_corrected``, and the phi/lam cross-correlation."""
        out = []
        rc = {c: self.corrected_R(c) for c in CHANNELS}
        for i, seg in enumerate(self.series.segments):
            row = {
                "column": seg.column,
                "segment": seg.segment,
                "row_start": seg.row_start,
                "row_stop": seg.row_stop,
                "n": seg.n,
                "n_missing": seg.n_missing,
                "channels": {c: self.noise.channel_json(c, i) for c in CHANNELS},
            }
            for c in CHANNELS:
                v = rc[c][i] if rc[c] is not None else math.nan
                row["channels"][c]["joint_wn_fgn"]["R_model_corrected"] = (
                    100 * float(v) if math.isfinite(v) else None
                )
            cross = self.noise.cross_json(i).get("phi,lam", {})
            row["r_c"] = cross.get("r_c")
            row["cross"] = cross
            out.append(row)
        return out

    def __repr__(self) -> str:
        return one_line(self)

    def summary(self) -> AnalysisSummary:
        """The answer as a table: ``print(result.summary())`` shows per target its points and plane,
        and the source model (per observation sigma with its SE in mm or arcseconds, R, H, what is not
        identified and why; :meth:`~tlsnoise.noise.sources.results.SourceFit.summary`).  The per-line
        residual statistics are :meth:`residual_summary`."""
        tg = target_rows(self.to_targets())
        src = self.sources.summary() if self.sources is not None else None
        return AnalysisSummary(tuple(tg), src, self.f_laser, self.source_error)

    def residual_summary(self) -> dict[str, Any]:
        """Per channel the aggregates over the lines (:func:`aggregate`, :func:`aggregate_bounded` for H),
        the flag counts, the adequacy verdict and the line-bias record; the phi/lam cross terms
        (``result.json``'s ``summary``)."""
        lens = self.series.lengths
        out: dict[str, Any] = self.residual_means()
        for c in CHANNELS:
            ch = self.noise.channels[c]
            jf = ch.models.fits["wn+fgn"]
            jp = ch.models.fits["wn+powerlaw"]
            out[c] = {
                **out[c],
                "R_model_joint": aggregate(100 * jf["R_model"], lens),
                "R_model_joint_corrected": (
                    aggregate(100 * rc, lens) if (rc := self.corrected_R(c)) is not None else None
                ),
                "line_bias": lb.to_dict() if (lb := self.line_bias(c)) is not None else None,
                "R_joint_powerlaw": aggregate(100 * jp["R"], lens),
                "d_joint_powerlaw": aggregate(jp["d"], lens),
                "flag_counts": _flag_counts(ch),
                "adequacy": channel_adequacy(
                    jf,
                    ch.models.fits["wn"],
                    null_rates=lb.null_rates if (lb := self.line_bias(c)) is not None else None,
                    pooled_gof=self._pooled_gof(c),
                ),
                "best_model_counts": {
                    m: int(np.sum(ch.models.best_bic == m))
                    for m in ("wn", "fgn", "powerlaw", "wn+fgn", "wn+powerlaw")
                },
            }
        cr = self.noise.cross.get("phi,lam")
        if cr is not None:
            out["sigma2_phi_lam"] = aggregate(cr.sigma2, lens)
            out["corr0_phi_lam"] = aggregate(cr.corr0, lens)
        return out

    def _pooled_gof(self, channel: str) -> dict[str, float | None] | None:
        """The pooled fit's goodness-of-fit p-values of ``channel`` (``None`` without a pooled fit)."""
        if self.pooled is None:
            return None
        pf = self.pooled[channel]

        def fin(v: Any) -> float | None:
            v = float(v)
            return v if np.isfinite(v) else None

        return {"milhoj_p": fin(pf["gof_p"][0]), "low_band_p": fin(pf["gof_low_p"][0])}

    def to_targets(self, summary: dict[str, Any] | None = None) -> list[dict[str, Any]]:
        """Every target of the source fit (:meth:`target_summary` of this one alone; ``summary``:
        this target's :meth:`residual_summary` when already computed)."""
        return list(self.targets) or [self.target_summary(summary=summary)]

    def residual_means(self) -> dict[str, Any]:
        """The aggregates of :meth:`residual_summary` that :meth:`target_summary` reports (the same numbers),
        from the paper's method, the joint WN + fGn fit and r_c alone (what a target characterised
        with ``summary_only`` holds)."""
        lens = self.series.lengths
        out: dict[str, Any] = {}
        for c in CHANNELS:
            ch = self.noise.channels[c]
            jf = ch.models.fits["wn+fgn"]
            out[c] = {
                "R_fn_tot": aggregate(ch.paper.R_fn_tot, lens),
                "fc_hz": aggregate(ch.paper.fc_hz, lens),
                "fc_cycles_per_sample": aggregate(ch.paper.fc_cycles_per_sample, lens),
                "H": aggregate_bounded(jf["H"], jf.flags, lens),
                "R_joint": aggregate(100 * jf["R"], lens),
                "sigma": aggregate(np.sqrt(jf["sigma2_wn"] + jf["sigma2_fn"]), lens),
            }
        cr = self.noise.cross.get("phi,lam")
        if cr is not None:
            out["r_c"] = aggregate(cr.r_c, lens)
        return out

    def target_summary(
        self, name: str | None = None, summary: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        """This target in ``result.json``'s ``targets`` list: file, region, plane and the residual
        statistics (the paper's Table 2 view) of its lines."""
        f = self.plane.fit
        if self.noise is None:
            summ = None
        else:
            summ = summary if summary is not None else self.residual_means()
        return {
            "name": name or str(self.scan_info.get("source") or ""),
            "file": self.scan_info.get("source"),
            "region": self.options.get("region"),
            "plane": {
                "normal": f.normal.tolist(),
                "d": f.d,
                "sigma0": f.sigma0,
                "n_points": self.plane.n_points,
                "n_outliers": self.plane.n_outliers,
            },
            "systematics": self.plane.systematics,
            "n_series": (self.options.get("series_sample") or {}).get("n_series", len(self.series.segments)),
            # the residual statistics below: the means over a systematic sample of the series where
            # the target had more than analyze_targets characterises (SUMMARY_SERIES)
            "n_series_characterised": len(self.series.segments),
            "time": self.timing,
            "residual_statistics": None
            if summ is None
            else {
                c: {
                    k: summ[c][k]["mean"]
                    for k in ("R_fn_tot", "fc_hz", "fc_cycles_per_sample", "H", "R_joint", "sigma")
                }
                for c in CHANNELS
            },
            "residual_r_c": summ["r_c"]["mean"] if summ is not None and "r_c" in summ else None,
            "identifiability": self.plane.identifiability.to_dict(),
        }

    def plot_data(self, n_examples: int = 3, max_samples: int = 1000) -> dict[str, Any]:
        """Compact data the figures are drawn from (so that ``tlsnoise report`` needs only result.json)."""
        from ..noise.crosscorr import mean_cross_correlation
        from ..noise.spectra import binned_periodogram

        spectra = {}
        for c in CHANNELS:
            w, I, cnt = binned_periodogram(self.series.channel(c))
            spectra[c] = {
                "w_rad_per_sample": w.tolist(),
                "mean_periodogram": I.tolist(),
                "count": cnt.tolist(),
            }
            if self.pooled is not None:
                spectra[c]["model"] = _model_spectrum(self.pooled[c], w)
        lags, rho = mean_cross_correlation(self.series.channel("phi"), self.series.channel("lam"))
        examples = []
        for seg in self.series.segments[:n_examples]:
            examples.append(
                {
                    "column": seg.column,
                    "segment": seg.segment,
                    # the series' time axis: its rows, missing ones too (their values are NaN)
                    "rows": (seg.rows if seg.n_missing == 0 else np.arange(seg.row_start, seg.row_stop))[
                        :max_samples
                    ].tolist(),
                    **{c: seg.values[c][:max_samples].tolist() for c in CHANNELS},
                }
            )
        # along the scan: per line, at most ALONG_MAX lines evenly spaced (a figure, not a table)
        m = len(self.series.segments)
        pick = np.unique(np.linspace(0, m - 1, min(m, ALONG_MAX)).round().astype(int)) if m else []
        along: dict[str, Any] = {"column": [self.series.segments[i].column for i in pick]}
        for c in CHANNELS:
            ch = self.noise.channels[c]
            along[c] = {
                "R_fn_tot": ch.paper.R_fn_tot[pick].tolist(),
                "fc_hz": ch.paper.fc_hz[pick].tolist(),
                "fc_cycles_per_sample": ch.paper.fc_cycles_per_sample[pick].tolist(),
                "R_joint": (100 * ch.models.fits["wn+fgn"]["R"][pick]).tolist(),
            }
        ident = self.plane.identifiability
        k = ident.columns.size
        cpick = np.unique(np.linspace(0, k - 1, min(k, ALONG_MAX)).round().astype(int)) if k else []
        per_line = {
            "columns": ident.columns[cpick].tolist(),
            **{c: {s: v[cpick].tolist() for s, v in ident.per_line[c].items()} for c in CHANNELS},
        }
        return {
            "spectra": spectra,
            "cross_correlation": {"lags": lags.tolist(), "rho_mean": rho.tolist()},
            "examples": examples,
            "along_scan": along,
            "identifiability_per_line": per_line,
        }

    @property
    def model(self) -> Any:
        """The stochastic model of this analysis (:class:`~tlsnoise.model.stochastic.StochasticModel`,
        what ``model.json`` holds)."""
        from ..model.schema import build_model
        from ..model.stochastic import StochasticModel

        return StochasticModel.from_dict(build_model(self, str(self.scan_info.get("source") or "")))

    def save(self, out: str | Path, force: bool = False, figures: bool = True) -> dict[str, Path]:
        """Write what ``tlsnoise analyze`` writes into the folder ``out`` (as a whole; an existing file
        there that tlsnoise did not write is replaced only with ``force``); returns the paths."""
        from ..report.outputs import write_outputs

        src = ", ".join(t.get("file") or "" for t in self.to_targets()) or str(self.scan_info.get("source"))
        return write_outputs(self, out, src, ["tlsnoise.analyze (Python)"], figures=figures, force=force)

    def across_lines(self) -> dict[str, Any] | None:
        """The test of independent lines (the line means of the misclosures against the model,
        :mod:`tlsnoise.noise.sources.across`): ``line_mean_acf``, ``p_independent``, ``verdict``;
        ``None`` without a source fit."""
        if self.sources is None or self.sources.across is None:
            return None
        return self.sources.across.to_dict()

    def to_dict(self, per_line: bool = True) -> dict[str, Any]:
        """The ``result.json`` document; ``per_line=False`` leaves the per-line records out (they
        are in ``lines.csv``: for scans of very many lines)."""
        f = self.plane.fit
        summ = self.residual_summary()
        return {
            "schema": "tlsnoise.result/1",
            "tlsnoise_version": __version__,
            "options": self.options,
            "scan": self.scan_info,
            "plane": {
                "normal": f.normal.tolist(),
                "d": f.d,
                "sigma0": f.sigma0,
                "sigma0_2": f.sigma0_2,
                "prior_check": self.plane.prior_check(),
                "cov": f.cov_aposteriori.tolist(),
                "cov_apriori": f.cov_apriori.tolist(),
                "n_points": self.plane.n_points,
                "n_outliers": self.plane.n_outliers,
                "n_roi": self.plane.n_roi,
                "tilt_condition": self.plane.tilt_condition,
                "iterations": f.iterations,
                "converged": f.converged,
                "observations": self.plane.observations,
                "prior": self.plane.prior.to_dict(),
            },
            "identifiability": self.plane.identifiability.to_dict(),
            "systematics": self.plane.systematics,
            "across_lines": self.across_lines(),
            "time": self.timing,
            "sources": self.sources.to_dict() if self.sources is not None else {"error": self.source_error},
            "targets": self.to_targets(summ),
            "series": self.series.summary(),
            "lines": self.lines() if per_line else [],
            "summary": summ,
            "plots": self.plots if self.plots is not None else self.plot_data(),
        }
