"""White noise: ``S(w) = sigma^2 / (2 pi)``, closed-form Whittle estimate ``sigma^2 = 2 pi mean(I)``."""

from __future__ import annotations

from collections.abc import Sequence

from numpy.typing import ArrayLike

from ._base import WhittleFit
from ._common import run_spectra
from ._engine import fit_white_spectra

__all__ = ["fit_white"]


def fit_white(x: ArrayLike | Sequence[ArrayLike]) -> WhittleFit:
    """Whittle fit of white noise to each series (last axis = time)."""
    return run_spectra(x, fit_white_spectra)
