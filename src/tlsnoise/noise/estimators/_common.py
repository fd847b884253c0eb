"""Glue between input series and the engine: grouping by length, periodograms, merging."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..spectra import periodogram
from .batching import Spectra, as_groups, merge, spectra_groups
from .results import WhittleFit


def run_grouped(
    x: ArrayLike | Sequence[ArrayLike],
    fit: Callable[[NDArray[np.float64], NDArray[np.float64]], WhittleFit],
) -> WhittleFit:
    """Apply ``fit(series, periodogram)`` to every group of equal-length series and merge."""
    total, groups = as_groups(x)
    out = []
    for idx, arr in groups:
        _, I = periodogram(arr)
        out.append((idx, fit(arr, I)))
    return merge(out, total)


@dataclass(frozen=True)
class PreparedSpectra:
    """The periodograms of a set of series, batched once and shared by several estimators."""

    total: int
    groups: list[tuple[NDArray[np.int64], Spectra]]
    exact: bool


def prepare_spectra(
    x: ArrayLike | Sequence[ArrayLike], exact: bool = False, gap_weights: bool = True
) -> PreparedSpectra:
    """Batch the periodograms of ``x`` once (see :func:`~.batching.spectra_groups`)."""
    return PreparedSpectra(*spectra_groups(x, exact, gap_weights=gap_weights), exact)


def run_spectra(
    x: ArrayLike | Sequence[ArrayLike] | PreparedSpectra,
    fit: Callable[[Spectra], WhittleFit],
    exact: bool = False,
    gap_weights: bool = True,
) -> WhittleFit:
    """Apply ``fit(spectra)`` to the batches of :func:`~.batching.spectra_groups` and merge.

    ``x`` may be the series or their :class:`PreparedSpectra` (then batched as ``exact`` asks).
    """
    if isinstance(x, PreparedSpectra):
        if x.exact != exact:
            raise ValueError("prepared spectra batched differently from what the estimator needs")
        total, groups = x.total, x.groups
    else:
        total, groups = spectra_groups(x, exact, gap_weights=gap_weights)
    return merge([(idx, fit(S)) for idx, S in groups], total)
