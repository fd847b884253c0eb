"""A flicker at the upper bound of its H: what the data identify, and how the answer moves with the bound.

Where a source's H is held at the upper bound of its box (:data:`~tlsnoise.noise.sources.params`
``H_HI``), the fit's sigma and R are not results but functions of the bound: near H = 1 the part
of the fGn variance ``c`` that a series of ``n`` samples shows about its mean is
``c (1 - n^(2H - 2))`` (the variance of the mean of fGn is ``c n^(2H - 2)``; Beran 1994, Eq. 2.2),
which vanishes as H -> 1, so the same data imply an ever larger ``c``.  What the data do identify
is the variance within the lines,

``v_n = a (1 - 1/n) + c (1 - n^(2H - 2))``

(``a`` the white variance), and holding ``v_n`` and ``a`` the sigma at another bound ``H'`` is
``sqrt(a + (v_n - a (1 - 1/n)) / (1 - n^(2H' - 2)))``.  ``n`` is the points-weighted mean length
of the series (``sum n_i^2 / sum n_i``).  The record this module adds to the source's parameters
says so; the terminal prints sigma and R as conditional on the bound, without standard errors.

Reference: Beran, J. (1994), *Statistics for Long-Memory Processes*, Chapman & Hall.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["BOUNDS", "annotate_bounds", "sigma_at_bound", "within_line_variance"]

BOUNDS = (0.98, 0.99, 0.995)  # the bounds the record shows sigma at


def within_line_variance(a: float, c: float, H: float, n: float) -> float:
    """``v_n``: the expected variance of a series of ``n`` samples about its mean, white variance
    ``a`` and fGn variance ``c`` of Hurst exponent ``H``."""
    return a * (1.0 - 1.0 / n) + c * (1.0 - n ** (2.0 * H - 2.0))


def sigma_at_bound(v_n: float, a: float, n: float, H: float) -> float:
    """The sigma that gives the within-line variance ``v_n`` with white variance ``a`` and the
    flicker's H at ``H`` (NaN where ``v_n`` leaves no flicker)."""
    c = (v_n - a * (1.0 - 1.0 / n)) / (1.0 - n ** (2.0 * H - 2.0))
    return math.sqrt(a + c) if c >= 0 else math.nan


def annotate_bounds(params: dict[str, dict[str, Any]], lengths: ArrayLike) -> None:
    """Add ``conditional_on_bound`` to every source whose H is at its bound (origin ``"bound"``):
    the bound, the within-line SD the data identify, the series' mean length and sigma at each of
    :data:`BOUNDS` (module docstring)."""
    n_i = np.asarray(lengths, float)
    if n_i.size == 0 or n_i.sum() <= 0:
        return
    n = float(np.sum(n_i**2) / np.sum(n_i))
    for p in params.values():
        if p.get("origin", {}).get("H") != "bound":
            continue
        s2 = float(p["sigma"]) ** 2
        R, H = float(p["R"]), float(p["H"])
        a, c = s2 * (1.0 - R), s2 * R
        v = within_line_variance(a, c, H, n)
        p["conditional_on_bound"] = {
            "H_bound": H,
            "within_line_sd": math.sqrt(v),
            "mean_length": n,
            "sigma_by_bound": {f"{b:g}": sigma_at_bound(v, a, n, b) for b in BOUNDS},
            "note": "sigma and R follow the bound of H, not the data: the data identify the variance "
            "within the lines; sigma at other bounds holds it and the white part",
        }
