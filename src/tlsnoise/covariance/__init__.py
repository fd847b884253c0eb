"""Fully populated covariance models (docs/method.md, step 10) and structured linear algebra for them."""

from .linalg import BlockToeplitz, toeplitz_logdet, toeplitz_matvec, toeplitz_solve
from .models import StochasticModel, channel_first_column, cross_first_column

__all__ = [
    "BlockToeplitz",
    "StochasticModel",
    "channel_first_column",
    "cross_first_column",
    "toeplitz_logdet",
    "toeplitz_matvec",
    "toeplitz_solve",
]
