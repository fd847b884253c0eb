"""Spectral shapes of the profile-Whittle engine: the white level ``U``, fGn (its spectral density,
or its expected periodogram for the debiased Whittle likelihood) and the power law, each with its
derivative in the shape parameter and its start grid.  The model is ``S(w) = sigma^2 s(w)``,
``s = (1 - rho) U + rho g_p(w)`` (:mod:`tlsnoise.noise.estimators.optimiser`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...errors import TlsnoiseError
from ..acvf import fgn_acvf, fgn_acvf_dH
from ..missing import MaskGroup
from ..spectra import fgn_basis, fgn_expected_periodogram, fgn_sd_and_dH

U = 1.0 / (2.0 * np.pi)  # white-noise shape: unit variance per rad/sample
MIN_LENGTH = 128  # recommended minimum series length (docs/method.md, step 5)
EDGE = 1e-6  # a parameter this close to a bound of its box counts as at the bound


@dataclass(frozen=True)
class Shape:
    """A family ``g_p(w)`` of coloured spectra with its parameter box and start grid."""

    name: str
    param: str
    lo: float
    hi: float
    grid: NDArray[np.float64]
    fn: Callable[
        [NDArray[np.float64], int, NDArray[np.float64], dict],
        tuple[NDArray[np.float64], NDArray[np.float64]],
    ]
    # how series with missing samples are treated (tlsnoise.noise.missing, gapped_values): "acf" their
    # exact expected periodogram from the autocovariance, "leak" its first order for isolated gaps,
    # "none" the shape as it is
    gaps: str = "none"

    def values(
        self, w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``g_p(w)`` and ``d g_p / dp`` for parameters ``p`` of shape ``(k, 1)``.

        ``cache``: a dict that belongs to ``w``, where the parameter-free parts are kept between calls.
        """
        return self.fn(w, n, p, {} if cache is None else cache)


def _fgn_fast(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    if "fgn" not in cache:
        cache["fgn"] = fgn_basis(w)
    return fgn_sd_and_dH(w, p, cache["fgn"])


def _fgn_debiased(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    return fgn_expected_periodogram(n, p, deriv=True)


def _powerlaw(w: NDArray[np.float64], n: int, p: NDArray[np.float64], cache: dict):
    if "powerlaw" not in cache:
        cache["powerlaw"] = {"lg": np.log(np.abs(2.0 * np.sin(w / 2.0)))}
    lg = cache["powerlaw"]["lg"]
    g = U * np.exp(-2.0 * p * lg)
    return g, (-2.0 * lg) * g


def _start_grid(lo: float, hi: float, white: float) -> NDArray[np.float64]:
    """25 start values in ``[lo, hi]`` without the parameter at which the shape is white noise:
    there the mixture weight is not identified (every ``rho`` fits alike), a poor place to start."""
    grid = np.linspace(lo, hi, 25)
    return grid[np.abs(grid - white) > 1e-9 * max(1.0, abs(hi - lo))]


def fgn_shape(
    bounds: tuple[float, float] = (0.01, 0.99), debiased: bool = False, gaps: str | None = None
) -> Shape:
    """The fGn shape for the engine: the spectral density of unit-variance fGn (Hurwitz zeta form,
    :func:`tlsnoise.noise.spectra.fgn_sd_and_dH`) or, ``debiased``, its expected periodogram at each
    series' length (Sykulski et al. 2019); ``bounds`` of H.

    ``gaps``: how a series with missing samples is treated (:func:`gapped_values`); by default the
    debiased shape takes its exact expected periodogram (``"acf"``) and the spectral density its
    first-order form (``"leak"``): per line, the difference is a fifth of a line's standard error
    or less, the exact form costs 3-6.5 times as much (``docs/validation_gaps.md``), and the lines'
    mean is bias-corrected by simulating the same estimator (:mod:`tlsnoise.noise.bias`)."""
    lo, hi = _check_bounds(bounds, 0.0, 1.0, "H")
    grid = _start_grid(lo, hi, 0.5)
    return Shape(
        "fgn_debiased" if debiased else "fgn",
        "H",
        lo,
        hi,
        grid,
        _fgn_debiased if debiased else _fgn_fast,
        gaps or ("acf" if debiased else "leak"),
    )


def gapped_values(
    shape: Shape,
    p: NDArray[np.float64],
    g: NDArray[np.float64],
    dg: NDArray[np.float64],
    gaps: tuple[tuple[NDArray[np.int64], MaskGroup], ...] | None,
    miss: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``g_p`` and its derivative for the series of a batch that have missing samples.

    ``shape.gaps == "acf"``: their exact expected periodogram
    (:func:`tlsnoise.noise.missing.masked_expected_periodogram`); ``"leak"``: its first order for
    isolated gaps, ``(1 - q) g + q U`` with ``q`` the missing share (a missing sample moves a share
    ``1/n`` of the variance onto a white floor; the centring's effect at low frequencies is left
    out); ``"none"`` (the power law, which has no autocovariance for ``d >= 1/2``) leaves every
    series as it is: its fits ignore the gaps.  ``miss``: the batch's missing shares.
    ``gaps``: ``(rows, masks)`` per length (:class:`~tlsnoise.noise.estimators.batching.Spectra`);
    ``p`` is ``(B,)``, ``g`` and ``dg`` ``(B, M)`` (``M`` at least each series' own number of
    frequencies; the padding is left as it is).
    """
    if shape.gaps == "none" or not gaps:
        return g, dg
    g, dg = g.copy(), dg.copy()
    if shape.gaps == "leak":
        # first order for isolated gaps: a share q of the variance leaks onto a white floor
        rows = np.flatnonzero(miss > 0)
        q = miss[rows, None]
        g[rows] = (1.0 - q) * g[rows] + q * U
        dg[rows] = (1.0 - q) * dg[rows]
        return g, dg
    # the autocovariances of every gapped series at once (to the longest length), then per length
    every = np.concatenate([rows for rows, _ in gaps])
    lags = np.arange(max(grp.n for _, grp in gaps))
    H = p[every, None]
    acv = np.stack([fgn_acvf(H, lags), fgn_acvf_dH(H, lags)])  # (2, rows, lags)
    a = 0
    for rows, grp in gaps:
        m = (grp.n - 1) // 2
        e = grp.expected(acv[:, a : a + rows.size, : grp.n])
        g[rows, :m], dg[rows, :m] = e[0], e[1]
        a += rows.size
    return g, dg


def powerlaw_shape(bounds: tuple[float, float] = (-0.49, 1.49)) -> Shape:
    """The power-law shape ``|2 sin(w/2)|^(-2d)`` (Hosking's fractionally integrated noise, unit
    variance of the white driver), ``bounds`` of ``d``."""
    lo, hi = _check_bounds(bounds, -np.inf, np.inf, "d")
    grid = _start_grid(lo, hi, 0.0)
    return Shape("powerlaw", "d", lo, hi, grid, _powerlaw)


def _check_bounds(b: tuple[float, float], lo: float, hi: float, name: str) -> tuple[float, float]:
    a, c = float(b[0]), float(b[1])
    if not (lo < a < c < hi):
        raise TlsnoiseError(f"bounds must satisfy {lo} < low < high < {hi}, got {b}", field=name)
    return a, c
