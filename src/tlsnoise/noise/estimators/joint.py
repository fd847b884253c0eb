"""Joint white + coloured noise estimators (beyond the paper; SPEC section 4).

``S(w) = sigma^2 [(1 - rho)/(2 pi) + rho g(w)]`` with ``g`` the unit-variance fGn spectrum (Hurst H) or
a power law ``|2 sin(w/2)|^(-2d) / (2 pi)``.  Reported: H (or d), the white and coloured variances,
and the flicker share of the spectrum over the observed frequencies,
``R = sum_k S_FN(w_k) / sum_k S(w_k)`` (a share of the sample variance by Parseval, finite even at
d = 1/2), each with a standard error.  For fGn ``R_model = rho`` is the share of the model variance.

White noise is fGn with H = 1/2 and a power law with d = 0, so by default the coloured part is
restricted to long memory, ``H in [0.5, 0.99]`` and ``d in [0, 1.49]``: otherwise white noise could be
split arbitrarily between the two components.  An estimate at the lower bound is flagged (the
"flicker" part is then white as well).

H and R trade off along a ridge; the fit starts from the best point of a 21 x 25 grid (evaluated for
all series in one matrix product) and refines by damped Fisher scoring with box constraints.
"""

from __future__ import annotations

from collections.abc import Sequence

from numpy.typing import ArrayLike

from ._base import WhittleFit
from ._common import run_grouped
from ._engine import fgn_shape, fit_coloured_group, powerlaw_shape

__all__ = ["fit_wn_fgn", "fit_wn_powerlaw"]


def fit_wn_fgn(
    x: ArrayLike | Sequence[ArrayLike],
    *,
    bounds: tuple[float, float] = (0.5, 0.99),
    debiased: bool = False,
) -> WhittleFit:
    """Joint Whittle fit of white noise + fGn to each series (debiased Whittle as an option)."""
    shape = fgn_shape(bounds, debiased)
    return run_grouped(x, lambda a, I: fit_coloured_group(a, I, shape, mixture=True))


def fit_wn_powerlaw(
    x: ArrayLike | Sequence[ArrayLike], *, bounds: tuple[float, float] = (0.0, 1.49)
) -> WhittleFit:
    """Joint Whittle fit of white noise + power-law noise to each series; ``alpha = 2 d`` added."""
    shape = powerlaw_shape(bounds)
    fit = run_grouped(x, lambda a, I: fit_coloured_group(a, I, shape, mixture=True))
    fit.estimates["alpha"] = 2.0 * fit.estimates["d"]
    fit.se["alpha"] = 2.0 * fit.se["d"]
    return fit
