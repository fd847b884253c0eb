"""The source model of the targets' planes (:mod:`tlsnoise.noise.sources`), and of repeated scans
of one target (their Helmert contrasts, the surface term and each repeat's own fit).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from ..errors import TlsnoiseError
from ..extraction.target import PlaneAnalysis, PolarPrior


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
