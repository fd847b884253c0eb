"""Several targets, one instrument noise model: every target's plane and residual statistics, the
source model fitted to all of them (docs/method.md, step 9).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import MAX_GAP
from ..extraction.roi import Region, criteria_mask
from ..extraction.target import PlaneAnalysis, Points, PolarPrior, fit_points
from ..extraction.timing import scan_timing
from ..presets import steps_differ
from ..scan import Scan, ScanMeta, summarize
from .result import AnalysisResult
from .sameness import _check_no_shared_points
from .single import _raise_empty, analyze_points, check_not_rounding, laser_frequency, read_points
from .sourcefit import source_fit, source_gap
from .spec import TargetSpec


def _shortest(results: list[Any]) -> str:
    """The series length the targets asked for (one number, or their range)."""
    ls = sorted({r.series.min_length for r in results})
    return str(ls[0]) if len(ls) == 1 else f"{ls[0]}-{ls[-1]}"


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

    Each target is analysed as by :func:`~tlsnoise.pipeline.single.analyze_file` (its residual
    statistics are kept in ``targets``); the source model is fitted to the misclosures of all
    targets jointly.  The targets must share the laser measuring frequency (``f_laser`` given, or
    the same in every file).  The result is the first target's analysis with ``sources`` and
    ``targets`` of all.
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
