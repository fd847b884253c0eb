"""The profile Whittle objective of the engine and the inference at its optimum: estimates of the
derived quantities (white and flicker variances, R, R_model), standard errors from the Whittle
Fisher information ``F = sum_k D_k D_k^T`` (delta method), flags (at a bound, singular information)
and the goodness-of-fit entries (Milhoj's test and the low band, :mod:`tlsnoise.noise.adequacy`).

``sigma^2`` is profiled out in closed form, ``sigma^2(rho, p) = mean_k I_k / s_k``, leaving

    l(rho, p) = m log sigma^2 + sum_k log s_k + m,   m = number of Fourier frequencies,

which equals ``sum_k [log S_k + I_k / S_k]`` at the profiled scale.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..adequacy import low_band_p, milhoj_p
from ..spectra import fourier_frequencies
from .batching import Spectra
from .results import Flag
from .shapes import EDGE, Shape, U, gapped_values


def _values(S: Spectra, shape: Shape, p: NDArray[np.float64]):
    g, dg = shape.values(S.w, S.n_shared, p[:, None], S.cache)
    if S.miss is not None:  # series with missing samples (tlsnoise.noise.missing)
        g, dg = gapped_values(shape, p, g, dg, S.gaps, S.miss)
    return g, dg


def evaluate(S: Spectra, shape: Shape, rho, p):
    """The profile Whittle objective and its pieces at ``(rho, p)`` for every series of ``S``.

    Returns ``(nll, sigma2, g, dg, s, q)``: the objective ``l(rho, p)``, the profiled scale
    ``sigma^2 = mean I / s``, the shape ``g_p`` and its derivative, ``s = (1 - rho) U + rho g_p`` and
    ``q = I / s`` (all per series and frequency)."""
    g, dg = _values(S, shape, p)
    s = (1.0 - rho)[:, None] * U + rho[:, None] * g
    q = S.I / s
    sig2 = q.sum(axis=-1) / S.m
    nll = S.m * np.log(sig2) + S.fsum(np.log(s)) + S.m
    return nll, sig2, g, dg, s, q


# goodness-of-fit entries of a coloured fit's estimates (no standard errors): Milhoj's statistic and
# its p-value, the low band's share of sum I/S and its p-value
GOF = ("gof_T", "gof_p", "gof_low_share", "gof_low_p")


def finish_fit(S: Spectra, shape: Shape, mixture: bool, rho, p, ok, flags):
    """Estimates, standard errors and flags at the optimum ``(rho, p)`` of every series.

    The derived quantities (``sigma2``, ``rho``, the shape parameter, ``sigma2_wn``, ``sigma2_fn``,
    ``R`` = the flicker share of the observed spectrum, and for fGn ``R_model`` = ``rho``) with
    delta-method standard errors from the inverse Whittle Fisher information
    ``F = sum_k D_k D_k^T``, ``D = d log S / d(log sigma^2, [rho], p)``; where ``F`` is singular the
    shape parameter's SE is NaN and ``singular_information`` is set; estimates within :data:`EDGE`
    of a bound are flagged.  The goodness-of-fit entries :data:`GOF` come from the standardised
    periodogram ``I / S`` (:func:`tlsnoise.noise.adequacy.milhoj_p`,
    :func:`~tlsnoise.noise.adequacy.low_band_p`).
    Series not ``ok`` keep NaN.  Returns ``(estimates, standard errors, negative log-likelihoods)``."""
    B = S.I.shape[0]
    names = ["sigma2", "rho", shape.param, "sigma2_wn", "sigma2_fn", "R"]
    if shape.param == "H":
        names.append("R_model")
    est = {k: np.full(B, np.nan) for k in [*names, *GOF]}
    se = {k: np.full(B, np.nan) for k in [*names, *GOF]}  # none for the tests' entries
    nll = np.full(B, np.nan)
    a = np.flatnonzero(ok)
    if a.size == 0:
        return est, se, nll
    Sa = S.take(a)
    m = Sa.m
    r, pp = rho[a], p[a]
    nl, sig2, g, dg, s, q = evaluate(Sa, shape, r, pp)
    nll[a] = nl
    # goodness of fit on the standardised periodogram I / S (tlsnoise.noise.adequacy)
    z = q / sig2[:, None]
    est["gof_T"][a], est["gof_p"][a] = milhoj_p(z, Sa.mask)
    est["gof_low_share"][a], est["gof_low_p"][a] = low_band_p(z, Sa.m)
    d_p = r[:, None] * dg / s
    cols = [np.ones_like(s)]
    if mixture:
        cols.append((g - U) / s)
    cols.append(d_p)
    D = Sa.masked(np.stack(cols, axis=1))  # (b, k, M) for phi = (log sigma2, [rho], p)
    F = np.einsum("bkm,blm->bkl", D, D)
    ev = np.linalg.eigvalsh(F)
    singular = ev[:, 0] <= 1e-12 * ev[:, -1]
    cov = np.linalg.pinv(F, hermitian=True)
    Gs = Sa.fsum(g)
    Gd = Sa.fsum(dg)
    Ss = Sa.fsum(s)
    R = r * Gs / Ss
    zero = np.zeros_like(sig2)
    if mixture:
        grads = {
            "sigma2": np.stack([sig2, zero, zero], 1),
            "rho": np.stack([zero, 1 + zero, zero], 1),
            shape.param: np.stack([zero, zero, 1 + zero], 1),
            "sigma2_wn": np.stack([sig2 * (1 - r), -sig2, zero], 1),
            "sigma2_fn": np.stack([sig2 * r, sig2, zero], 1),
            "R": np.stack([zero, Gs * m * U / Ss**2, r * (1 - r) * m * U * Gd / Ss**2], 1),
        }
    else:
        grads = {
            "sigma2": np.stack([sig2, zero], 1),
            "rho": np.stack([zero, zero], 1),
            shape.param: np.stack([zero, 1 + zero], 1),
            "sigma2_wn": np.stack([zero, zero], 1),
            "sigma2_fn": np.stack([sig2, zero], 1),
            "R": np.stack([zero, zero], 1),
        }
    if shape.param == "H":
        grads["R_model"] = grads["rho"]
    vals = {
        "sigma2": sig2,
        "rho": r,
        shape.param: pp,
        "sigma2_wn": sig2 * (1 - r),
        "sigma2_fn": sig2 * r,
        "R": R,
        "R_model": r,
    }
    for k in names:
        est[k][a] = vals[k]
        gk = grads[k]
        var = np.einsum("bk,bkl,bl->b", gk, cov, gk)
        se[k][a] = np.sqrt(np.maximum(var, 0.0))
    # where the information is singular the shape parameter is not identified
    sing = a[singular]
    se[shape.param][sing] = np.nan
    flags[sing] |= int(Flag.SINGULAR)
    f = flags[a]
    f |= np.where(pp <= shape.lo + EDGE, int(Flag.AT_LOWER), 0)
    f |= np.where(pp >= shape.hi - EDGE, int(Flag.AT_UPPER), 0)
    if mixture:
        f |= np.where(r <= EDGE, int(Flag.R_AT_ZERO), 0)
        f |= np.where(r >= 1 - EDGE, int(Flag.R_AT_ONE), 0)
    flags[a] = f
    return est, se, nll


def profile_objective(
    I: NDArray[np.float64], n: int, shape: Shape, rho: ArrayLike, p: ArrayLike
) -> NDArray[np.float64]:
    """The profile Whittle objective ``l(rho, p)`` for every series at the given parameters."""
    I = np.atleast_2d(np.asarray(I, float))
    B = I.shape[0]
    w = fourier_frequencies(n)
    S = Spectra(np.full(B, n), np.full(B, float(w.size)), I, w, None, np.ones(B), w, n)
    rho = np.broadcast_to(np.asarray(rho, float), (B,))
    p = np.broadcast_to(np.asarray(p, float), (B,))
    return evaluate(S, shape, rho, p)[0]
