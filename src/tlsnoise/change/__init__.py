"""Change detection on any surface (M3C2 through py4dgeo) with a level of detection from the fully
populated stochastic model: :func:`detect_change`."""

from .detect import ChangeOptions, ChangeResult, RangeModel, detect_change, given_model
from .epoch import EpochPoints, epoch_points, grid_corepoints
from .multiple import FDR_METHODS, fdr_reject, two_sided_p

__all__ = [
    "FDR_METHODS",
    "ChangeOptions",
    "ChangeResult",
    "EpochPoints",
    "RangeModel",
    "detect_change",
    "epoch_points",
    "fdr_reject",
    "given_model",
    "grid_corepoints",
    "two_sided_p",
]
