"""Model comparison by AIC and BIC among WN, fGn, power law, WN + fGn and WN + power law."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._common import prepare_spectra
from .batching import merge
from .joint import fit_wn_fgn, fit_wn_powerlaw
from .results import WhittleFit
from .white import fit_white_spectra
from .whittle_fgn import fit_whittle_fgn
from .whittle_powerlaw import fit_whittle_powerlaw

__all__ = ["MODELS", "ModelComparison", "compare_models"]

MODELS = ("wn", "fgn", "powerlaw", "wn+fgn", "wn+powerlaw")


@dataclass(frozen=True)
class ModelComparison:
    """All five fits, and per series the model with the smallest BIC (and AIC)."""

    fits: dict[str, WhittleFit]

    def _best(self, crit: str) -> NDArray[np.str_]:
        vals = np.stack([getattr(self.fits[m], crit) for m in MODELS], axis=1)
        vals = np.where(np.isfinite(vals), vals, np.inf)
        return np.array(MODELS)[np.argmin(vals, axis=1)]

    @cached_property
    def best_bic(self) -> NDArray[np.str_]:
        """Per series the model with the smallest BIC."""
        return self._best("bic")

    @cached_property
    def best_aic(self) -> NDArray[np.str_]:
        """Per series the model with the smallest AIC."""
        return self._best("aic")


def compare_models(
    x: ArrayLike | Sequence[ArrayLike], debiased: bool = False, models: Sequence[str] = MODELS
) -> ModelComparison:
    """Fit the five models of docs/method.md, step 7 to each series (periodograms computed once);
    ``models``: only those (each fit is the same as among all five; the best-model choice then needs
    all five)."""
    unknown = set(models) - set(MODELS)
    if unknown:
        raise ValueError(f"unknown models {sorted(unknown)}; expected some of {MODELS}")
    prep = prepare_spectra(x)
    fgn_prep = prepare_spectra(x, exact=True) if debiased else prep
    fitters = {
        "wn": lambda: merge([(i, fit_white_spectra(S)) for i, S in prep.groups], prep.total),
        "fgn": lambda: fit_whittle_fgn(fgn_prep, debiased=debiased),
        "powerlaw": lambda: fit_whittle_powerlaw(prep),
        "wn+fgn": lambda: fit_wn_fgn(fgn_prep, debiased=debiased),
        "wn+powerlaw": lambda: fit_wn_powerlaw(prep),
    }
    return ModelComparison({m: fitters[m]() for m in MODELS if m in models})
