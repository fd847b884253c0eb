"""The stochastic model: its covariance (per channel white + fGn blocks, the phi/lam cross block,
the fully populated matrix per scanning line), structured linear algebra for it, the ``model.json``
schema, and the covariance of a fit under other model values (docs/method.md, steps 10-11)."""

from .linalg import BlockToeplitz, toeplitz_logdet, toeplitz_matvec, toeplitz_solve
from .schema import SCHEMA, load_model, validate_model
from .stochastic import ChannelModel, StochasticModel, channel_first_column, cross_first_column

__all__ = [
    "SCHEMA",
    "BlockToeplitz",
    "ChannelModel",
    "StochasticModel",
    "channel_first_column",
    "cross_first_column",
    "load_model",
    "toeplitz_logdet",
    "toeplitz_matvec",
    "toeplitz_solve",
    "validate_model",
]
