"""Whittle estimators (one module each) sharing :class:`WhittleFit`."""

from .compare import MODELS, ModelComparison, compare_models
from .joint import fit_pooled, fit_wn_fgn, fit_wn_powerlaw
from .results import Flag, WhittleFit, flag_names
from .white import fit_white
from .whittle_fgn import fit_whittle_fgn
from .whittle_powerlaw import fit_whittle_powerlaw, powerlaw_slope

__all__ = [
    "MODELS",
    "Flag",
    "ModelComparison",
    "WhittleFit",
    "compare_models",
    "fit_pooled",
    "fit_white",
    "fit_whittle_fgn",
    "fit_whittle_powerlaw",
    "fit_wn_fgn",
    "fit_wn_powerlaw",
    "flag_names",
    "powerlaw_slope",
]
