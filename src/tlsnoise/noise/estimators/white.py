"""White noise: ``S(w) = sigma^2 / (2 pi)``, closed-form Whittle estimate ``sigma^2 = 2 pi mean(I)``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ._common import run_spectra
from .batching import Spectra, spectra_flags
from .results import WhittleFit
from .shapes import U

__all__ = ["fit_white"]


def fit_white(x: ArrayLike | Sequence[ArrayLike]) -> WhittleFit:
    """Whittle fit of white noise to each series (last axis = time)."""
    return run_spectra(x, fit_white_spectra)


def fit_white_spectra(S: Spectra) -> WhittleFit:
    """White noise on a batch of spectra: ``sigma^2 = 2 pi mean(I)``."""
    B = S.I.shape[0]
    flags, ok = spectra_flags(S)
    m = S.m
    with np.errstate(divide="ignore", invalid="ignore"):
        sig2 = np.where(ok, 2.0 * np.pi * S.I.sum(axis=-1) / m, np.nan)
        nll = m * np.log(sig2 * U) + m
    ones = np.ones(B)
    se_fac = 1.0 / np.sqrt(np.maximum(m, 1))
    est = {"sigma2": sig2, "rho": 0 * ones, "sigma2_wn": sig2, "sigma2_fn": 0 * ones, "R": 0 * ones}
    se = {"sigma2": sig2 * se_fac, "sigma2_wn": sig2 * se_fac, "R": 0 * ones}
    return WhittleFit(
        "wn", None, S.n.copy(), m.astype(np.int64), est, se, nll, 1, flags, np.zeros(B, np.int64)
    )
