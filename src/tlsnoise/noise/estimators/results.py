"""Shared result type and flags of the Whittle estimators."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Flag", "WhittleFit", "finite_or_none", "flag_names"]


def finite_or_none(v: Any) -> float | None:
    """A float for JSON, or None where the estimate is undefined (NaN, inf)."""
    v = float(v)
    return v if np.isfinite(v) else None


class Flag(enum.IntFlag):
    """Why an estimate should not be read as a plain number.  Stored as a bit mask per series."""

    NONE = 0
    AT_LOWER = 1  #: the shape parameter (H or d) sits at its lower bound
    AT_UPPER = 2  #: the shape parameter sits at its upper bound
    R_AT_ZERO = 4  #: the flicker share sits at 0: white noise only, H (or d) undetermined
    R_AT_ONE = 8  #: the flicker share sits at 1: no white noise found
    NOT_CONVERGED = 16  #: the optimiser stopped before its tolerance
    SHORT = 32  #: fewer samples than the recommended minimum (128)
    CONSTANT = 64  #: the series has no variance: nothing to estimate
    SINGULAR = 128  #: the Fisher information is singular: a standard error is undefined
    RAW_ABOVE_TARGET = 256  #: paper's method: the raw series already has slope >= target (R = 100)
    TARGET_NOT_REACHED = 512  #: paper's method: even the lowest cut-off stays below target (R = 0)
    UNDEFINED = 1024  #: cross-correlation: the lag-0 cross-covariance is negligible


_NAMES = {
    Flag.AT_LOWER: "at_lower_bound",
    Flag.AT_UPPER: "at_upper_bound",
    Flag.R_AT_ZERO: "R_at_zero",
    Flag.R_AT_ONE: "R_at_one",
    Flag.NOT_CONVERGED: "not_converged",
    Flag.SHORT: "short_series",
    Flag.CONSTANT: "constant_series",
    Flag.SINGULAR: "singular_information",
    Flag.RAW_ABOVE_TARGET: "raw_slope_at_or_above_target",
    Flag.TARGET_NOT_REACHED: "target_slope_not_reached",
    Flag.UNDEFINED: "undefined",
}


def flag_names(mask: int) -> list[str]:
    """Names of the flags set in ``mask``."""
    return [name for f, name in _NAMES.items() if int(mask) & int(f)]


@dataclass(frozen=True)
class WhittleFit:
    """Result of a batched Whittle fit of ``S(w) = sigma^2 [(1 - rho)/(2 pi) + rho g_p(w)]``.

    One entry per series along the first axis.

    Attributes
    ----------
    model
        ``"wn"``, ``"fgn"``, ``"powerlaw"``, ``"wn+fgn"`` or ``"wn+powerlaw"``.
    param
        Name of the shape parameter: ``"H"`` (fGn) or ``"d"`` (power law); ``None`` for white noise.
    n
        Series lengths.
    n_freq
        Number of Fourier frequencies used, ``floor((n - 1)/2)``.
    estimates, se
        ``sigma2`` (total scale), ``rho`` (model weight of the coloured part), the shape parameter,
        ``sigma2_wn``, ``sigma2_fn``, ``R`` (the coloured share of the spectrum summed over the
        observed frequencies, a share of the sample variance by Parseval; docs/method.md, step 7) and, for
        fGn-based models, ``R_model = rho`` (share of the model variance).  Standard errors from the
        Whittle Fisher information ``F_ab = sum_k d_a log S d_b log S``, derived quantities by the
        delta method.
    neg_loglik
        Whittle objective ``sum_k [log S(w_k) + I(w_k) / S(w_k)]`` at the optimum.
    k_params
        Number of free parameters (for AIC/BIC).
    flags
        Bit masks of :class:`Flag`.
    iterations
        Optimiser iterations per series.
    """

    model: str
    param: str | None
    n: NDArray[np.int64]
    n_freq: NDArray[np.int64]
    estimates: dict[str, NDArray[np.float64]]
    se: dict[str, NDArray[np.float64]]
    neg_loglik: NDArray[np.float64]
    k_params: int
    flags: NDArray[np.int64]
    iterations: NDArray[np.int64]
    options: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.n.shape[0])

    @cached_property
    def aic(self) -> NDArray[np.float64]:
        """``2 k + 2 * neg_loglik``."""
        return 2.0 * self.k_params + 2.0 * self.neg_loglik

    @cached_property
    def bic(self) -> NDArray[np.float64]:
        """``k log m + 2 * neg_loglik`` with ``m`` the number of frequencies."""
        return self.k_params * np.log(np.maximum(self.n_freq, 1)) + 2.0 * self.neg_loglik

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.estimates[name]

    def flag_names(self, i: int) -> list[str]:
        """The names of the flags set for series ``i``."""
        return flag_names(int(self.flags[i]))
