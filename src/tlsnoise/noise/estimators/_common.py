"""Glue between input series and the engine: grouping by length, periodograms, merging."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..spectra import periodogram
from ._base import WhittleFit
from ._engine import Spectra, as_groups, merge, spectra_groups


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


def run_spectra(
    x: ArrayLike | Sequence[ArrayLike], fit: Callable[[Spectra], WhittleFit], exact: bool = False
) -> WhittleFit:
    """Apply ``fit(spectra)`` to the batches of :func:`~._engine.spectra_groups` and merge."""
    total, groups = spectra_groups(x, exact)
    return merge([(idx, fit(S)) for idx, S in groups], total)
