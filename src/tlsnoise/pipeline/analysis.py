"""The analysis pipeline's public names, gathered from its stages (kept for the imports of
``tlsnoise.pipeline.analysis``):

- :mod:`tlsnoise.pipeline.single`: one target, read to result (``analyze_file``, ``analyze_points``);
- :mod:`tlsnoise.pipeline.multi`: several targets, one source model (``analyze_targets``);
- :mod:`tlsnoise.pipeline.sourcefit`: the source model of planes and of repeated scans;
- :mod:`tlsnoise.pipeline.lines`: the per-line work on an executor.
"""

from __future__ import annotations

from ..extraction.timing import scan_timing
from .lines import characterize_lines, line_chunks, resolve_executor
from .multi import SUMMARY_SERIES, HeldScan, analyze_targets, scan_key
from .partial import estimate_model
from .result import AnalysisResult, aggregate, aggregate_bounded
from .sameness import _check_no_shared_points, same_content
from .single import (
    analyze_file,
    analyze_points,
    analyze_scan,
    check_not_rounding,
    coordinate_step,
    laser_frequency,
    pooled_fits,
    read_points,
    scan_points,
)
from .sourcefit import repeat_source_fit, source_fit, source_gap
from .spec import TargetSpec

__all__ = [
    "SUMMARY_SERIES",
    "AnalysisResult",
    "HeldScan",
    "TargetSpec",
    "_check_no_shared_points",
    "aggregate",
    "aggregate_bounded",
    "analyze_file",
    "analyze_points",
    "analyze_scan",
    "analyze_targets",
    "characterize_lines",
    "check_not_rounding",
    "coordinate_step",
    "estimate_model",
    "laser_frequency",
    "line_chunks",
    "pooled_fits",
    "read_points",
    "repeat_source_fit",
    "resolve_executor",
    "same_content",
    "scan_key",
    "scan_points",
    "scan_timing",
    "source_fit",
    "source_gap",
]
