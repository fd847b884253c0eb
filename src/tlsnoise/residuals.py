"""Residual series per scanning line (SPEC section 3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import TlsnoiseError

__all__ = ["detrend"]


def detrend(x: ArrayLike, kind: str = "constant", name: str | None = None) -> NDArray[np.float64]:
    """Remove the mean (``"constant"``) or a least-squares straight line (``"linear"``), last axis."""
    x = np.asarray(x, float)
    if x.shape[-1] < 2:
        raise TlsnoiseError(f"a series needs at least 2 samples, got {x.shape[-1]}", field=name)
    if kind == "constant":
        return x - x.mean(axis=-1, keepdims=True)
    if kind == "linear":
        n = x.shape[-1]
        t = np.arange(n) - (n - 1) / 2.0
        xc = x - x.mean(axis=-1, keepdims=True)
        slope = (xc * t).sum(axis=-1, keepdims=True) / (t * t).sum()
        return xc - slope * t
    raise TlsnoiseError(f"detrend must be 'constant' or 'linear', got {kind!r}", field="detrend")
