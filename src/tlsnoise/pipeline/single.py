"""One target: read, plane, residual series per line, noise characterisation, the source model.

``scan -> region -> LMedS -> Gauss-Helmert -> polar residuals -> series per line (r, phi, lam) ->
paper's method + joint estimators per line and channel -> r_c per line -> aggregation``.
The per-line work is one batched call per channel (:func:`tlsnoise.noise.characterize.characterize`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import CHANNELS, MAX_GAP, LineSeries
from ..extraction.roi import Region, region_mask
from ..extraction.target import PlaneAnalysis, Points, PolarPrior, fit_points
from ..extraction.timing import scan_timing
from ..noise.characterize import SUMMARY_MODELS
from ..scan import Scan, ScanMeta, summarize
from .lines import characterize_lines, resolve_executor
from .result import AnalysisResult
from .sourcefit import source_fit, source_gap


def analyze_scan(
    scan: Scan,
    *,
    region: Region | None = None,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    **kw: Any,
) -> AnalysisResult:
    """Run the pipeline on one scan in memory (see the module docstring and :func:`analyze_points`)."""
    (progress or (lambda _m: None))("plane")
    points, info, meta, roi = scan_points(scan, region, seed)
    return analyze_points(points, info, meta, region=region, seed=seed, progress=progress, roi=roi, **kw)


def scan_points(
    scan: Scan, region: Region | None = None, seed: int = 0
) -> tuple[Points, dict[str, Any], ScanMeta, np.ndarray]:
    """The region's points of a scan in memory: ``(points, scan summary, metadata, region mask)``;
    a scan without line structure is refused (the series need each line's points in time order)."""
    if scan.meta.line_structure == "lost":
        raise TlsnoiseError(
            "the file has no scan-line structure (no rowIndex/columnIndex grid); the noise analysis needs "
            "the points of each line in time order: export a structured scan (PTX, structured E57)",
            path=scan.meta.source,
            field="rowIndex",
        )
    roi = region_mask(scan, region, seed)
    return Points.from_mask(scan, roi), summarize(scan), scan.meta, roi


def analyze_file(
    path: str | Path,
    scan_index: int = 0,
    *,
    region: Region | None = None,
    stream: bool | None = None,
    origin: Any = None,
    columns: Any = None,
    progress: Callable[[str], None] | None = None,
    **kw: Any,
) -> AnalysisResult:
    """Read a scan file and run the pipeline (``columns``: the names of an ASCII export's columns,
    :mod:`tlsnoise.io.ascii`).

    A PTX file is streamed in blocks of columns (only the region's points are kept, see
    :mod:`tlsnoise.pipeline.stream`) unless ``stream=False``, the region is the automatic largest plane or an
    ``origin`` (scanner position in the file's coordinates) is given; other formats are read whole.
    The numbers are the same either way.
    """
    (progress or (lambda _m: None))("read")
    points, info, meta, roi = read_points(
        path, scan_index, region=region, stream=stream, origin=origin, seed=kw.get("seed", 0), columns=columns
    )
    return analyze_points(points, info, meta, region=region, progress=progress, roi=roi, **kw)


def read_points(
    path: str | Path,
    scan_index: int = 0,
    *,
    region: Region | None = None,
    stream: bool | None = None,
    origin: Any = None,
    seed: int = 0,
    columns: Any = None,
) -> tuple[Points, dict[str, Any], ScanMeta, np.ndarray | None]:
    """The region's points of a scan file: ``(points, scan summary, metadata, region mask)`` (the
    mask ``None`` when the PTX file is streamed in blocks of columns; see :func:`analyze_file`)."""
    from ..io import check_file, detect_format, read_scan, unchanged_while_read

    check_file(path)
    auto = region is not None and region.auto_plane
    if columns is not None:  # an ASCII export's columns: read whole (read_scans refuses other formats)
        stream = False
    if stream is None:
        stream = detect_format(path) == "ptx" and not auto and origin is None
    if stream:
        from .stream import stream_points

        with unchanged_while_read(path):
            points, info, meta = stream_points(path, scan_index, region)
        return points, info, meta, None
    return scan_points(read_scan(path, scan_index, origin=origin, columns=columns), region, seed)


def _series(plane: Any, gaps: str, min_length: int | str, detrend: str, max_gap: int) -> Any:
    """The residual series of a plane; ``min_length="auto"``: the length from the data
    (:func:`~tlsnoise.extraction.residuals.choose_min_length`, recorded in ``series.min_length``)."""
    if min_length != "auto":
        return plane.series(gaps, min_length, detrend, max_gap)
    from ..extraction.residuals import AUTO_LENGTHS, choose_min_length

    low = plane.series(gaps, AUTO_LENGTHS[-1], detrend, max_gap)
    chosen = choose_min_length(low.lengths, np.array([g.n for g in low.segments], np.int64))
    return low if chosen == AUTO_LENGTHS[-1] else plane.series(gaps, chosen, detrend, max_gap)


def analyze_points(
    points: Points,
    info: dict[str, Any],
    meta: ScanMeta,
    *,
    region: Region | None = None,
    prior: PolarPrior | None = None,
    f_laser: float | None = None,
    gaps: str = "keep",
    max_gap: int = MAX_GAP,
    min_length: int | str = "auto",
    detrend: str = "constant",
    observations: str = "polar",
    seed: int = 0,
    paper_method: str = "time",
    zero_phase: bool = False,
    debiased: bool = False,
    executor: str = "auto",
    scheduler: str | None = None,
    chunk_lines: int | None = None,
    progress: Callable[[str], None] | None = None,
    roi: np.ndarray | None = None,
    sources: bool = True,
    range_model: str = "auto",
    rescale_prior: bool = False,
    series_required: bool = True,
    pooled: bool = True,
    max_series: int | None = None,
    summary_only: bool = False,
    plane: PlaneAnalysis | None = None,
    options_record: dict[str, Any] | None = None,
    line_period: float | None = None,
    time_model: str = "auto",
) -> AnalysisResult:
    """The pipeline from the region's points on: plane, series, noise, aggregation.

    ``info`` and ``meta`` are the scan's summary (:func:`tlsnoise.scan.summarize`) and metadata; every
    option is documented in the CLI.  ``executor`` (``auto``, ``serial``, ``processes``, ``dask``;
    ``scheduler`` for an existing Dask cluster) runs the per-line noise characterisation in chunks of
    ``chunk_lines`` lines (default: about a million samples per chunk; ``serial`` too, so that memory
    stays bounded on large scans); the numbers are the same whichever executor and chunk size.
    ``sources``: also estimate the noise of the observations from this target's misclosures
    (:func:`tlsnoise.noise.sources.fit_sources`; ``range_model`` its candidates).
    ``rescale_prior``: estimate the prior's scale (one variance component: ``sigma0^2`` of the first
    plane fit) and refit with every prior standard deviation times ``sigma0``; the factor and both
    priors are recorded in ``options["prior_rescale"]``.  The plane itself does not change (its weights
    are relative); what uses the prior's absolute scale does: the sources the geometry does not
    identify hold it, and ``sigma0`` then tests the rest of the stochastic model.
    ``max_series``: characterise at most this many residual series, evenly spread over the target's
    series in scan order (a systematic sample; ``analyze_targets`` for the targets whose lines only
    feed their summary); the result's ``series`` is then that sample and ``options["series_sample"]``
    says so (``n_series``: all of them).  ``summary_only``: only what the target's summary reports
    (the paper's method, the joint WN + fGn fit and r_c: :data:`~tlsnoise.noise.characterize.SUMMARY_MODELS`;
    no figures' data): :meth:`AnalysisResult.target_summary` is then all the result serves.
    """
    say = progress or (lambda _msg: None)
    f_laser, f_source = laser_frequency(f_laser, meta, info)
    timing = scan_timing(f_laser, info, meta, line_period, options_record)
    say("plane")
    if plane is None:
        plane = fit_points(points, prior, observations, seed=seed, roi=roi)
        check_not_rounding(points.xyz, plane.fit.normal, plane.fit.d, meta.source)
    rescale = None
    if rescale_prior:
        given = prior or PolarPrior()
        factor = float(plane.fit.sigma0)
        if not (np.isfinite(factor) and factor > 0):
            raise TlsnoiseError(f"cannot rescale the prior by sigma0 = {factor}", field="rescale_prior")
        prior = given.scaled(factor)
        say("plane (rescaled prior)")
        plane = fit_points(points, prior, observations, seed=seed, roi=roi)
        rescale = {
            "factor": factor,
            "method": "one variance component: every prior standard deviation times sigma0 of the "
            "first fit, then the plane refitted",
            "prior_given": given.to_dict(),
            "prior_used": prior.to_dict(),
            "sigma0_after": float(plane.fit.sigma0),
        }
    del points
    time_doc = timing.to_dict(timing.times(plane.cols, plane.rows, meta.time_stamps))
    say("series")
    series = _series(plane, gaps, min_length, detrend, max_gap)
    min_length = series.min_length
    if not series.segments and not series_required:
        opts = {"region": (region or Region()).to_dict(), "min_length": min_length, "gaps": gaps}
        return AnalysisResult(
            dict(info, f_laser_hz=f_laser), plane, series, None, f_laser, opts, timing=time_doc
        )
    if not series.segments:
        sk = series.skipped
        raise TlsnoiseError(
            f"no residual series of at least {min_length} samples (lines with inliers: {series.n_lines}, "
            f"short runs: {sk.get('short_runs', 0)}, short lines: {sk.get('short_lines', 0)}); "
            "lower --min-length, use --gaps concat or enlarge the region",
            field="min_length",
        )
    sample = None
    if max_series is not None and len(series.segments) > max_series:
        pick = np.unique(np.linspace(0, len(series.segments) - 1, max_series).round().astype(np.int64))
        sample = {"n_series": len(series.segments), "n_characterised": int(pick.size), "method": "systematic"}
        series = replace(series, segments=[series.segments[i] for i in pick])
    # the source model (one fit over the misclosures) and the pooled residual fits of model.json run
    # beside the per-line work (a forked process where there are several CPUs)
    from .executors import SideJob

    calls = [(pooled_fits, (series,), {"debiased_lines": debiased})] if pooled else []
    if sources:
        calls.append(
            (
                source_fit,
                ([plane], prior or PolarPrior(), range_model),
                {
                    "max_gap": source_gap(gaps, max_gap),
                    "samples_per_line": timing.samples_per_line,
                    "time_model": time_model,
                },
            )
        )
    executor = resolve_executor(executor, int(series.lengths.sum()), scheduler, len(series.segments))
    say("noise")
    side = SideJob(calls)
    try:
        noise = characterize_lines(
            series,
            f_laser,
            executor,
            scheduler,
            chunk_lines,
            paper_method=paper_method,
            zero_phase=zero_phase,
            debiased=debiased,
            **({"models": SUMMARY_MODELS} if summary_only else {}),
        )
    except BaseException:
        side.close()
        raise
    info = dict(info)
    info["f_laser_hz"] = f_laser
    options = {
        "region": (region or Region()).to_dict(),
        "gaps": gaps,
        "max_gap": max_gap if gaps == "keep" else None,
        "min_length": min_length,
        "detrend": detrend,
        "observations": observations,
        "seed": seed,
        "paper_method": paper_method,
        "zero_phase": zero_phase,
        "debiased": debiased,
        "executor": executor,
        "range_model": range_model,
        "prior_rescale": rescale,
        "f_laser_source": f_source,
        "series_sample": sample,
        # the options as asked (AnalysisOptions.to_dict, from pipeline_kwargs): result.json's
        # options read back with AnalysisOptions.from_dict
        **(options_record or {}),
    }
    say("sources")
    done = side.results()
    pooled_res = done.pop(0) if pooled else None
    fit, err = done[0] if done else (None, None)
    res = AnalysisResult(
        info, plane, series, noise, f_laser, options, fit, err, pooled=pooled_res, timing=time_doc
    )
    # the figures' data too, so that the writers only serialise
    return res if summary_only else replace(res, plots=res.plot_data())


def pooled_fits(series: LineSeries, debiased_lines: bool = False) -> dict[str, Any]:
    """Per channel one joint white + fGn debiased Whittle fit pooled over all lines
    (:func:`tlsnoise.noise.estimators.fit_pooled`): the residual statistics of ``model.json``.

    ``options["line_bias"]`` of each fit holds the bias of the per-line estimate of ``R`` at the
    pooled model (:func:`tlsnoise.noise.bias.line_bias`; ``debiased_lines``: the per-line fits use
    the debiased Whittle likelihood), or ``None`` where the pooled fit has no finite estimate or
    detects no flicker."""
    from threadpoolctl import threadpool_limits

    from ..noise.bias import line_bias
    from ..noise.estimators import fit_pooled
    from ..noise.estimators.results import Flag
    from ..noise.intervals import edge_bounds

    out = {}
    with threadpool_limits(1, user_api="blas"):
        for c in CHANNELS:
            x = series.channel(c)
            # debiased Whittle: the standard one overstates R and H on short lines with H near 1
            # (R 0.5, H 0.95 at n = 128: 0.69 against 0.56 debiased; docs/method.md, step 8)
            fit = fit_pooled(x, "wn+fgn", debiased=True)
            # where the pooled estimate sits at a bound (no flicker detected, or H at its upper
            # bound): the one-sided profile bound (tlsnoise.noise.intervals)
            used = x[:: fit.options["pooled_stride"]]
            lr = 2.0 * (fit.options["white_neg_loglik"] - float(fit.neg_loglik[0]))
            at_upper = bool(int(fit.flags[0]) & int(Flag.AT_UPPER))
            fit.options["flicker_lr"] = lr
            fit.options["edge_bounds"] = edge_bounds(
                used, float(fit["rho"][0]), float(fit["H"][0]), at_upper, lr, debiased=True
            )
            w, f, H = (float(fit[k][0]) for k in ("sigma2_wn", "sigma2_fn", "H"))
            # where no flicker is detected the lines' R is not identified (at H = 0.5 fGn is white
            # noise: any R fits), so there is no bias of it to correct
            ok = all(math.isfinite(v) for v in (w, f, H)) and w + f > 0
            ok = ok and "R_upper" not in fit.options["edge_bounds"]
            fit.options["line_bias"] = (
                line_bias(
                    w,
                    f,
                    H,
                    series.lengths,
                    series.detrend,
                    debiased_lines,
                    seed=CHANNELS.index(c),
                    missing=series.n_missing,
                )
                if ok
                else None
            )
            out[c] = fit
    return out


def laser_frequency(f_laser: float | None, meta: ScanMeta, info: dict[str, Any]) -> tuple[float | None, str]:
    """The laser measuring frequency of an analysis and where it comes from: given (``--f-laser`` or
    a preset), the file's, or the preset the scan's angular step points to (as ``tlsnoise info``
    says), else unknown."""
    if f_laser is not None:
        return f_laser, "given"
    if meta.f_laser_hz is not None:
        return meta.f_laser_hz, "file"
    name = info.get("likely_preset")
    if name:
        from ..presets import get_preset

        return get_preset(name).f_laser_hz, f"detected preset {name} from the angular step, --preset sets it"
    return None, "unknown (give --preset or --f-laser)"


def coordinate_step(xyz: np.ndarray, sample: int = 200_000) -> float:
    """The finest step of the coordinates [m]: the smallest positive difference between sorted
    distinct values of each coordinate in a sample of the points (the file's quantisation, e.g.
    1e-6 m for six decimals), and at least 4 float64 epsilons of the largest coordinate."""
    pts = np.asarray(xyz, float)[:sample]
    steps = []
    for k in range(pts.shape[1] if pts.ndim == 2 else 0):
        d = np.diff(np.unique(pts[:, k]))
        if d.size:
            steps.append(float(d.min()))
    floor = 4 * np.finfo(float).eps * float(np.abs(pts).max(initial=1.0))
    return max(min(steps, default=floor), floor)


def check_not_rounding(xyz: np.ndarray, normal: np.ndarray, d: float, source: str | None = None) -> None:
    """Refuse a target whose residuals are at the rounding level of its coordinates.

    A scan of an exactly planar target (a synthetic file, coordinates projected onto the plane) has
    orthogonal residuals of the order of the coordinates' quantisation ``q`` (uniform rounding:
    ``q / sqrt(12)``); its "noise" is rounding, and every estimate would describe the file format.
    The robust scale ``1.4826 med|e|`` of the orthogonal residuals must exceed ``3 q / sqrt(12)``.
    """
    e = np.asarray(xyz, float) @ np.asarray(normal, float) - float(d)
    scale = 1.4826 * float(np.median(np.abs(e))) if e.size else 0.0
    q = coordinate_step(xyz)
    if scale <= 3 * q / np.sqrt(12):
        raise TlsnoiseError(
            f"the residuals of the plane are at the rounding level of the coordinates (robust scale "
            f"{scale:.2g} m against a coordinate step of {q:.2g} m): the target carries no measurement "
            "noise to characterise (an exactly planar or synthetic scan?)",
            path=source,
        )


def _raise_empty() -> None:
    raise TlsnoiseError("the region of interest holds no valid point", field="region")
