"""The per-scan pipeline: plane, residual series per line, noise characterisation, aggregation.

``scan -> region -> LMedS -> Gauss-Helmert -> polar residuals -> series per line (r, phi, lam) ->
paper's method + joint estimators per line and channel -> r_c per line -> aggregation``.
The per-line work is one batched call per channel (:func:`tlsnoise.noise.characterize.characterize`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import CHANNELS, MAX_GAP, LineSeries
from ..extraction.roi import Region, criteria_mask, region_mask
from ..extraction.target import PlaneAnalysis, Points, PolarPrior, fit_points
from ..extraction.timing import scan_timing
from ..noise.characterize import SUMMARY_MODELS, Characterization, characterize
from ..presets import steps_differ
from ..scan import Scan, ScanMeta, summarize

__all__ = [
    "AnalysisResult",
    "TargetSpec",
    "aggregate",
    "analyze_file",
    "analyze_points",
    "analyze_scan",
    "analyze_targets",
    "check_not_rounding",
    "coordinate_step",
    "estimate_model",
]


from .partial import estimate_model
from .result import AnalysisResult, aggregate, aggregate_bounded  # noqa: F401 - re-exported
from .sameness import _check_no_shared_points, same_content  # noqa: F401 - re-exported
from .spec import TargetSpec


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


def _shortest(results: list[Any]) -> str:
    """The series length the targets asked for (one number, or their range)."""
    ls = sorted({r.series.min_length for r in results})
    return str(ls[0]) if len(ls) == 1 else f"{ls[0]}-{ls[-1]}"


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


def source_gap(gaps: str, max_gap: int) -> int:
    """The longest run of missing samples the source model keeps inside a segment: ``max_gap`` for
    the ``keep`` policy, 0 (contiguous segments) otherwise."""
    return int(max_gap) if gaps == "keep" else 0


def source_fit(
    planes: list[PlaneAnalysis],
    prior: PolarPrior,
    range_model: str = "auto",
    names: list[str] | None = None,
    max_gap: int = 0,
    samples_per_line: float | None = None,
    time_model: str = "auto",
    repeat: bool = False,
    scans: list[str] | None = None,
) -> tuple[Any, str | None]:
    """The source model of one or several targets (:mod:`tlsnoise.noise.sources`): ``(fit, None)``
    or ``(None, reason)`` when the targets hold no usable segment; ``max_gap`` as for
    :func:`tlsnoise.noise.sources.source_data`.  ``scans``: each target's scan (file and index):
    the segments of targets on one scan's line are one line, the unit of the cluster-robust standard
    errors (a line's noise runs on from one patch to the next: its segments are not independent)."""
    from threadpoolctl import threadpool_limits

    from ..noise.sources import combine, fit_sources, plane_source_data

    names = names or [str(i) for i in range(len(planes))]
    if repeat:
        return repeat_source_fit(planes, prior, range_model, names, max_gap, samples_per_line, time_model)
    try:
        keys = scans or [None] * len(planes)
        data = combine(
            [
                plane_source_data(p, name=nm, max_gap=max_gap, scan_key=k)
                for p, nm, k in zip(planes, names, keys, strict=True)
            ]
        )
        pr = {"r": prior.range_a, "phi": prior.phi, "lam": prior.lam}
        # BLAS on one thread: its threads would busy-wait against the per-line work beside this fit
        with threadpool_limits(1, user_api="blas"):
            return (
                fit_sources(
                    data,
                    prior=pr,
                    range_models=range_model,
                    samples_per_line=samples_per_line,
                    time_model=time_model,
                ),
                None,
            )
    except TlsnoiseError as exc:
        return None, str(exc)


def repeat_source_fit(
    planes: list[PlaneAnalysis],
    prior: PolarPrior,
    range_model: str,
    names: list[str],
    max_gap: int,
    samples_per_line: float | None,
    time_model: str,
) -> tuple[Any, str | None]:
    """The source model of repeated scans of one unmoved target (:mod:`tlsnoise.noise.surface`): the
    noise fitted to the Helmert contrasts of the repeats on their shared cells (free of a repeatable
    surface), the surface term from the products of different repeats, and the attribution of the
    across-line correlation."""
    from dataclasses import replace

    from threadpoolctl import threadpool_limits

    from ..noise.sources import combine, fit_sources
    from ..noise.sources.data import source_data
    from ..noise.surface import attribution, common_cells, fit_surface, helmert
    from .repeats import repeat_estimates

    try:
        rep = common_cells([p.misclosures for p in planes], tuple(names))
        Z = helmert(rep.W)
        parts = [
            source_data(
                rep.cols,
                rep.rows,
                Z[k],
                rep.B,
                rep.intensity,
                name=f"contrast {k + 1} of the repeats",
                max_gap=max_gap,
                scan_key=f"contrast {k + 1}",
            )
            for k in range(Z.shape[0])
        ]
        pr = {"r": prior.range_a, "phi": prior.phi, "lam": prior.lam}
        with threadpool_limits(1, user_api="blas"):
            fit = fit_sources(
                combine(parts),
                prior=pr,
                range_models=range_model,
                samples_per_line=samples_per_line,
                time_model=time_model,
            )
            surface = fit_surface(rep)
        att = attribution(rep, fit.across)
        # each repeat's own fit, as analyze of that scan alone: the referee of the contrasts' answer
        own = [
            source_fit([p], prior, range_model, [nm], max_gap, samples_per_line, time_model)
            for p, nm in zip(planes, names, strict=True)
        ]
        referee = repeat_estimates(own, names)
        notes = [
            f"repeated scans: the noise fitted to the {Z.shape[0]} Helmert contrast(s) of {rep.K} repeats on "
            f"their {rep.cols.size} shared cells (a repeatable surface cancels in them)",
            surface.note,
            att["verdict"],
            referee["verdict"],
        ]
        doc = {**surface.to_dict(), "attribution": att, "repeats": referee}
        return replace(fit, surface=doc, notes=notes + fit.notes), None
    except TlsnoiseError as exc:
        return None, str(exc)


SUMMARY_SERIES = 300  # series characterised at most for a target whose lines feed its summary only


def analyze_targets(
    targets: list[TargetSpec],
    *,
    origin: Any = None,
    columns: Any = None,
    progress: Callable[[str], None] | None = None,
    range_model: str = "auto",
    repeat: bool = False,
    scans: dict[tuple[str, int], HeldScan] | None = None,
    **kw: Any,
) -> AnalysisResult:
    """One plane per target, one instrument noise model for all of them (docs/method.md, step 9).

    ``scans``: scans already in memory (:class:`HeldScan`), by :func:`scan_key` (``analyze --scene``
    read them to find the patches): their targets' points are taken from them instead of reading the
    files again; the dict is emptied once the points are taken (its memory goes before the fits).

    ``repeat``: the targets are repeated scans of one unmoved target from one scanner position (the
    same region in each): the noise is fitted to their contrasts and a repeatable surface term is
    estimated beside it (:mod:`tlsnoise.noise.surface`).

    Each target is analysed as by :func:`analyze_file` (its residual statistics are kept in
    ``targets``); the source model is fitted to the misclosures of all targets jointly.  The
    targets must share the laser measuring frequency (``f_laser`` given, or the same in every
    file).  The result is the first target's analysis with ``sources`` and ``targets`` of all.
    """
    if not targets:
        raise TlsnoiseError("no target given", field="targets")
    if repeat and len(targets) < 2:
        raise TlsnoiseError("--repeat needs two or more scans of the target", field="repeat")
    import warnings

    from ..errors import TlsnoiseWarning

    names = [t.name or f"{Path(t.path).name}#{i}" for i, t in enumerate(targets)]
    say = progress or (lambda _m: None)
    prior = kw.get("prior") or PolarPrior()
    gap = source_gap(kw.get("gaps", "keep"), kw.get("max_gap", MAX_GAP))

    def named(nm: str, t: TargetSpec, fn: Callable[[], Any]) -> Any:
        """``fn()`` with its errors and warnings naming the target (file and name)."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                out = fn()
            except TlsnoiseError as exc:
                raise TlsnoiseError(
                    f"target '{nm}': {exc.message}", path=exc.path or t.path, line=exc.line, field=exc.field
                ) from exc
        for w in caught:
            warnings.warn(f"target '{nm}' ({t.path}): {w.message}", w.category, stacklevel=3)
        return out

    # 1. every target's points and plane (and the laser frequency checked before any fit); the
    # targets of one PTX scan in one pass over the file
    say("read")
    held = scans if scans is not None else {}
    shared = _in_memory(targets, held, kw.get("seed", 0), origin) if held else {}
    shared.update(_streamed_together(targets, origin, skip=shared))
    held.clear()  # the scans are read: their memory goes before the fits
    read = []
    for i, (t, nm) in enumerate(zip(targets, names, strict=True)):
        if i in shared:
            got = shared[i]
            if got is None:
                named(nm, t, lambda: _raise_empty())
            read.append((*got, None))
            continue
        read.append(
            named(
                nm,
                t,
                lambda t=t: read_points(
                    t.path,
                    t.scan_index,
                    region=t.region,
                    origin=origin,
                    seed=kw.get("seed", 0),
                    columns=columns,
                ),
            )
        )
    _check_one_setting(targets, [(info, meta) for _, info, meta, _ in read], kw.get("f_laser"))
    _check_no_shared_points(targets, names, [pts for pts, _, _, _ in read])
    planes: list[PlaneAnalysis | None] = [None] * len(targets)
    # one setting (checked above): the line period of the first target's scan is every target's
    _, info0, meta0, _ = read[0]
    f0, _ = laser_frequency(kw.get("f_laser"), meta0, info0)
    period = scan_timing(f0, info0, meta0, kw.get("line_period"), kw.get("options_record")).samples_per_line
    side = None
    if not kw.get("rescale_prior"):
        say("plane")
        planes[:] = _planes(read, targets, names, prior, kw, named)
        # 2. the source model beside the per-line work of the targets
        from .executors import SideJob

        side = SideJob(
            [
                (
                    source_fit,
                    (planes, prior, range_model, names, gap),
                    {
                        "samples_per_line": period,
                        "time_model": kw.get("time_model", "auto"),
                        "repeat": repeat,
                        "scans": ["#".join(map(str, scan_key(t.path, t.scan_index))) for t in targets],
                    },
                )
            ]
        )

    # 3. each target's residual series and statistics; the pooled fits and their bootstrap only for
    # the target whose residual statistics the result carries (the first with series), the targets
    # after it (their lines feed their summaries only) on the executor, one target per job.  Where
    # the source fit still has one of two CPUs (a forked side job), those targets take the other
    # (``auto``: serial; the source fit, the longest job, is the last to finish)
    line_kw = kw
    if (
        side is not None
        and side.forked
        and kw.get("executor", "auto") == "auto"
        and not kw.get("scheduler")
        and (os.cpu_count() or 1) <= 2
    ):
        line_kw = dict(kw, executor="serial")

    def no_series(res: AnalysisResult, t: TargetSpec, nm: str) -> None:
        sk = res.series.skipped
        warnings.warn(
            f"target '{nm}' ({t.path}): no residual series of at least {res.series.min_length} "
            f"samples (lines with inliers: {res.series.n_lines}, short runs: "
            f"{sk.get('short_runs', 0)}); its misclosures feed the source model, its residual "
            "statistics are left out (--min-length sets the residual statistics' limit only)",
            TlsnoiseWarning,
            stacklevel=3,
        )

    results: list[AnalysisResult] = []
    try:
        for i, ((pts, info, meta, roi), t, nm) in enumerate(zip(read, targets, names, strict=True)):
            if any(r.noise is not None for r in results):
                break
            res = named(
                nm,
                t,
                lambda pts=pts, info=info, meta=meta, roi=roi, i=i, t=t: analyze_points(
                    pts,
                    info,
                    meta,
                    region=t.region,
                    progress=progress,
                    roi=roi,
                    sources=False,
                    series_required=False,
                    plane=planes[i],
                    **kw,
                ),
            )
            if res.noise is None:
                no_series(res, t, nm)
            results.append(res)
        rest = list(range(len(results), len(targets)))
        if rest:
            say("targets")
            done = _summary_targets(read, targets, planes, rest, line_kw, names, named)
            for i, res in zip(rest, done, strict=True):
                if res.noise is None:
                    no_series(res, targets[i], names[i])
                results.append(res)
    except BaseException:
        if side is not None:
            side.close()
        raise
    with_series = [r for r in results if r.noise is not None]
    if not with_series:
        if side is not None:
            side.close()
        raise TlsnoiseError(
            f"no target has a residual series of at least {_shortest(results)} samples ("
            + "; ".join(f"'{nm}': {r.series.n_lines} lines" for nm, r in zip(names, results, strict=True))
            + "): lower --min-length, use --gaps concat or enlarge the regions",
            field="min_length",
        )
    say("sources")
    if side is not None:
        fit, err = side.results()[0]
    else:
        # one scale for all targets: the points-weighted mean of their sigma0^2
        f2 = [r.options["prior_rescale"]["factor"] ** 2 for r in results]
        n = [r.plane.n_points for r in results]
        prior = prior.scaled(float(np.sqrt(np.average(f2, weights=n))))
        fit, err = source_fit(
            [r.plane for r in results],
            prior,
            range_model,
            names,
            gap,
            period,
            kw.get("time_model", "auto"),
            repeat,
            ["#".join(map(str, scan_key(t.path, t.scan_index))) for t in targets],
        )
    summaries = tuple(r.target_summary(nm) for r, nm in zip(results, names, strict=True))
    first = with_series[0]  # the residual statistics of the result: the first target that has series
    options = dict(
        first.options,
        range_model=range_model,
        targets=[
            {
                "file": t.path,
                "scan_index": t.scan_index,
                "region": (t.region or Region()).to_dict(),
                "name": nm,
            }
            for t, nm in zip(targets, names, strict=True)
        ],
    )

    return replace(first, options=options, sources=fit, source_error=err, targets=summaries)


def _raise_empty() -> None:
    raise TlsnoiseError("the region of interest holds no valid point", field="region")


def scan_key(path: str | Path, scan_index: int) -> tuple[str, int]:
    """The key of a scan in the ``scans`` given to :func:`analyze_targets`."""
    return str(Path(path).resolve()), int(scan_index)


@dataclass(frozen=True)
class HeldScan:
    """A scan held in memory for :func:`analyze_targets` (``analyze --scene`` read it to find the
    patches) and its summary (:func:`tlsnoise.scan.summarize`; None: computed when needed)."""

    scan: Scan
    summary: dict[str, Any] | None = None


def _in_memory(
    targets: list[TargetSpec], scans: dict[tuple[str, int], HeldScan], seed: int, origin: Any = None
) -> dict[int, Any]:
    """The points of the targets whose scan is held in memory (``analyze --scene`` read it to find
    the patches): ``{target index: (points, summary, meta) or None}``, the summary computed once per
    scan (where the held scan does not carry it)."""
    from ..io import detect_format

    out: dict[int, Any] = {}
    info: dict[tuple[str, int], dict[str, Any]] = {}
    for i, t in enumerate(targets):
        key = scan_key(t.path, t.scan_index)
        if key not in scans or (t.region is not None and t.region.auto_plane):
            continue
        scan = scans[key].scan
        if key not in info:
            info[key] = scans[key].summary or summarize(scan)
        mask = criteria_mask(scan, t.region)
        if not mask.any():
            out[i] = None
            continue
        pts = Points.from_mask(scan, mask)
        if detect_format(t.path) == "ptx" and origin is None:
            # as the PTX is streamed when these targets are given with --targets (without --origin; the
            # streamed points carry no intensities): the same targets give the same numbers either way
            pts = Points(pts.shape, pts.cols, pts.rows, pts.xyz)
        out[i] = (pts, dict(info[key]), scan.meta)
    return out


def _streamed_together(targets: list[TargetSpec], origin: Any, skip: Any = ()) -> dict[int, Any]:
    """The points of the targets that share a PTX scan with another target, each scan streamed once
    (:func:`~tlsnoise.pipeline.stream.stream_regions`): ``{target index: (points, summary, meta) or
    None}``; targets alone on their scan, of other formats, with an automatic region or whose index
    is in ``skip`` (read already) are left to :func:`read_points`."""
    from ..io import check_file, detect_format, unchanged_while_read
    from .stream import stream_regions

    if origin is not None:
        return {}
    groups: dict[tuple[str, int], list[int]] = {}
    for i, t in enumerate(targets):
        if i in skip or (t.region is not None and t.region.auto_plane):
            continue
        groups.setdefault(scan_key(t.path, t.scan_index), []).append(i)
    out: dict[int, Any] = {}
    for (path, index), idx in groups.items():
        if len(idx) < 2:
            continue
        check_file(path)
        if detect_format(path) != "ptx":
            continue
        with unchanged_while_read(path):
            got = stream_regions(path, index, [targets[i].region for i in idx])
        out.update(zip(idx, got, strict=True))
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


PLANES_PARALLEL_POINTS = 200_000  # targets holding more points than this together: planes on the executor


def _target_job(job: tuple[Callable[..., Any], tuple, dict]) -> tuple[Any, list[tuple[type, str]]]:
    """One target's work on an executor, ``fn(*args, **kw)``: ``(its result or the TlsnoiseError,
    the warnings raised)``, replayed in the caller by :func:`_per_target` (they name the target)."""
    import warnings

    from threadpoolctl import threadpool_limits

    fn, args, kw = job
    # one BLAS thread per job: the jobs are the parallelism (two workers of two threads each on two
    # cores oversubscribed them)
    with warnings.catch_warnings(record=True) as caught, threadpool_limits(1, user_api="blas"):
        warnings.simplefilter("always")
        try:
            out: Any = fn(*args, **kw)
        except TlsnoiseError as exc:
            out = exc
    return out, [(w.category, str(w.message)) for w in caught]


def _per_target(
    calls: list[tuple[Callable[..., Any], tuple, dict]],
    which: list[int],
    targets: list,
    names: list[str],
    kw: dict,
    named: Callable,
    parallel: bool,
) -> list:
    """``fn(*args, **kw)`` of each call, for the targets ``which``: on the executor (``kw["executor"]``;
    ``auto``: local processes where ``parallel`` and there are several CPUs and calls, else serial),
    each by the same code whichever executor (the same numbers); errors and warnings name their
    target as in a serial run."""
    import warnings

    from .executors import run_chunks

    executor = kw.get("executor", "auto")
    if executor == "auto":
        many = parallel and len(calls) > 1 and (os.cpu_count() or 1) > 1
        executor = "dask" if kw.get("scheduler") else "processes" if many else "serial"
    if executor == "serial":
        return [
            named(names[i], targets[i], lambda c=c: c[0](*c[1], **c[2]))
            for c, i in zip(calls, which, strict=True)
        ]
    done = run_chunks(_target_job, calls, executor, kw.get("scheduler"))
    out = []
    for (res, caught), i in zip(done, which, strict=True):

        def replay(res=res, caught=caught):
            for category, message in caught:
                warnings.warn(message, category, stacklevel=2)
            if isinstance(res, TlsnoiseError):
                raise res
            return res

        out.append(named(names[i], targets[i], replay))
    return out


def _planes(read: list, targets: list, names: list[str], prior: PolarPrior, kw: dict, named) -> list:
    """Every target's plane (:func:`_per_target`; ``auto``: on local processes where the targets
    hold more than :data:`PLANES_PARALLEL_POINTS` points together)."""
    n = sum(pts.size for pts, _, _, _ in read)
    plane_kw = {"observations": kw.get("observations", "polar"), "seed": kw.get("seed", 0)}
    calls = [(_plane, (pts, meta, roi, prior, plane_kw), {}) for pts, _info, meta, roi in read]
    return _per_target(calls, list(range(len(read))), targets, names, kw, named, n > PLANES_PARALLEL_POINTS)


def _plane(points: Points, meta: ScanMeta, roi: Any, prior: PolarPrior, kw: dict[str, Any]) -> PlaneAnalysis:
    """A target's plane as :func:`analyze_points` fits it."""
    plane = fit_points(points, prior, kw.get("observations", "polar"), seed=kw.get("seed", 0), roi=roi)
    check_not_rounding(points.xyz, plane.fit.normal, plane.fit.d, meta.source)
    return plane


def _summary_targets(
    read: list, targets: list, planes: list, which: list[int], kw: dict, names: list[str], named: Callable
) -> list:
    """The targets ``which`` (after the first with series: their lines feed their summaries only, at
    most :data:`SUMMARY_SERIES` of them) analysed by :func:`analyze_points`, one target per job
    (:func:`_per_target`), each serially inside its job."""
    inner = dict(kw, executor="serial", scheduler=None)
    calls = [
        (
            analyze_points,
            read[i][:3],
            dict(
                inner,
                region=targets[i].region,
                roi=read[i][3],
                sources=False,
                series_required=False,
                pooled=False,
                max_series=SUMMARY_SERIES,
                summary_only=True,
                plane=planes[i],
            ),
        )
        for i in which
    ]
    return _per_target(calls, which, targets, names, kw, named, True)


def _check_one_setting(
    targets: list[TargetSpec], scans: list[tuple[dict, ScanMeta]], f_laser: float | None
) -> None:
    """One instrument model needs one laser measuring frequency: the targets' files must agree on
    their angular step (always: a different step is a different setting, whatever ``f_laser`` says)
    and on their stated frequency (unless ``f_laser`` is given)."""
    fl = [meta.f_laser_hz for _, meta in scans]
    steps = [info.get("vertical_step_rad") for info, _ in scans]
    known = [a for a in fl if a is not None]
    step_differs = steps_differ(steps)
    f_differs = any(abs(a - known[0]) > 1e-6 * abs(known[0]) for a in known)
    if step_differs or (f_differs and f_laser is None):
        listing = "; ".join(
            f"{Path(t.path).name}: "
            + (f"{a:.0f} Hz" if a is not None else f"likely {info.get('likely_preset')}")
            + f", step {v:.3g} rad"
            for t, a, v, (info, _) in zip(targets, fl, steps, scans, strict=True)
        )
        remedy = (
            "analyse each setting on its own (tlsnoise calibrate compares them)"
            if step_differs
            else "give --f-laser if they share one, else analyse each setting on its own (tlsnoise "
            "calibrate compares them)"
        )
        raise TlsnoiseError(
            f"the targets were scanned at different settings ({listing}): one instrument model needs "
            f"one setting; {remedy}",
            field="f_laser",
        )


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


def _characterize_chunk(
    args: tuple[dict[str, list[np.ndarray]], float | None, dict[str, Any]],
) -> Characterization:
    series, f_laser, kw = args
    return characterize(series, f_laser, **kw)


CHUNK_SERIES_MAX = 25_000  # series per chunk: many short lines still make several chunks


def line_chunks(lengths: np.ndarray, chunk_lines: int | None, chunk_samples: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of consecutive chunks of series: ``chunk_lines`` series each when given, else
    as many series as fill about ``chunk_samples`` samples, at most :data:`CHUNK_SERIES_MAX`
    (batches large enough to amortise the
    per-batch work, small enough to bound memory)."""
    n = int(lengths.size)
    if chunk_lines is not None:
        if chunk_lines < 1:
            raise TlsnoiseError(f"chunk_lines must be >= 1, got {chunk_lines}", field="chunk_lines")
        return [(a, min(n, a + chunk_lines)) for a in range(0, n, chunk_lines)]
    if chunk_samples < 1:
        raise TlsnoiseError(f"chunk_samples must be >= 1, got {chunk_samples}", field="chunk_samples")
    out = []
    a = 0
    cum = np.cumsum(lengths)
    while a < n:
        base = cum[a - 1] if a else 0
        b = int(np.searchsorted(cum, base + chunk_samples, side="right"))
        b = min(max(b, a + 1), a + CHUNK_SERIES_MAX)
        out.append((a, min(b, n)))
        a = b
    return out


AUTO_PROCESSES_SAMPLES = 2_000_000
AUTO_PROCESSES_SERIES = 20_000  # many short series: the per-series work pays for a pool too


def resolve_executor(executor: str, n_samples: int, scheduler: str | None = None, n_series: int = 0) -> str:
    """``"auto"``: Dask when a ``scheduler`` is named; else local processes when there are several
    CPUs and more than :data:`AUTO_PROCESSES_SAMPLES` samples or :data:`AUTO_PROCESSES_SERIES`
    series (where a pool pays off), else serial.
    A ``scheduler`` with another executor is an error."""
    from .executors import EXECUTORS

    if executor not in EXECUTORS:
        raise TlsnoiseError(f"executor must be one of {EXECUTORS}, got {executor!r}", field="executor")
    if scheduler and executor not in ("auto", "dask"):
        raise TlsnoiseError(
            f"a Dask scheduler address needs --executor dask (got {executor!r})", field="scheduler"
        )
    if executor != "auto":
        return executor
    if scheduler:
        return "dask"
    cpus = os.cpu_count() or 1
    big = n_samples > AUTO_PROCESSES_SAMPLES or n_series > AUTO_PROCESSES_SERIES
    return "processes" if cpus > 1 and big else "serial"


def characterize_lines(
    series: LineSeries,
    f_laser: float | None,
    executor: str = "auto",
    scheduler: str | None = None,
    chunk_lines: int | None = None,
    chunk_samples: int = 1_000_000,
    **kw: Any,
) -> Characterization:
    """Noise characterisation of every line, in chunks (:func:`line_chunks`), on an executor.

    The numbers do not depend on the executor or the chunks (every estimator treats each series on
    its own; see :func:`tlsnoise.noise.estimators.batching.bucket_width`).  One exception, in the last
    bits only: a series with missing samples is evaluated through stored weights or by FFT depending
    on how many gapped series its chunk holds (:class:`~tlsnoise.noise.estimators.batching.GapBudget`);
    every executor uses the same chunks, so they agree bit for bit.
    """
    from .executors import concat_results, run_chunks

    data = {c: series.channel(c) for c in CHANNELS}
    executor = resolve_executor(executor, int(series.lengths.sum()), scheduler, len(series.segments))
    if executor != "serial":
        kw.setdefault("threads", 1)  # one thread per worker: the workers are the parallelism
    from ..progress import reporter

    bounds = line_chunks(series.lengths, chunk_lines, chunk_samples)
    reporter().start("noise", total=len(bounds), unit="chunks")
    if len(bounds) == 1 and executor != "dask":  # a named Dask cluster is used even for one chunk
        out = characterize(data, f_laser, **kw)
        reporter().advance(1)
        return out
    chunks = [({c: v[a:b] for c, v in data.items()}, f_laser, kw) for a, b in bounds]
    parts = run_chunks(_characterize_chunk, chunks, executor, scheduler)
    return concat_results(parts)
