"""The weighted Gauss-Helmert plane fit with a stochastic model, and the deformation test between
two epochs (docs/method.md, steps 10-11)."""

from .deformation import EpochComparison, compare_epochs, congruence_test
from .weighted import WeightedFit, fit_with_model, inlier_observations, precision_ratio, weighted_plane_fit

__all__ = [
    "EpochComparison",
    "WeightedFit",
    "compare_epochs",
    "congruence_test",
    "fit_with_model",
    "inlier_observations",
    "precision_ratio",
    "weighted_plane_fit",
]
