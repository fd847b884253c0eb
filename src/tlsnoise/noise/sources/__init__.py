"""The noise of the observations themselves, estimated from the misclosures of one or several planes.

With one condition per point (the plane, Eq. 1), the residuals of a point are multiples of its
misclosure, so the residual series of section 3 describe the misclosure, not the range and angle
noise.  This module estimates the noise of each observation (range ``r``, vertical angle ``phi``,
horizontal angle ``lam``) from the misclosures ``w_i = n^T P(l_i) - d`` of the inliers of one or
several targets (docs/method.md, step 9).

Model
-----
``w_i = B_r,i e_r,i + B_phi,i e_phi,i + B_lam,i e_lam,i`` with ``B`` the condition Jacobian
(:func:`tlsnoise.geometry.ghm.condition_rows`).  Each source ``s`` is stationary in time along a
scanning line (rows are time; gaps are real gaps; lines are independent):
white noise + fractional Gaussian noise, autocovariance
``sigma_s^2 [(1 - R_s) delta(tau) + R_s gamma_H_s(tau)]`` (the corrected Eq. 7).  The flicker parts of
``phi`` and ``lam`` may be correlated with coefficient ``rho`` (cross autocovariance
``rho sigma_phi sigma_lam sqrt(R_phi R_lam) gamma_Hx(tau)``, ``Hx = (H_phi + H_lam) / 2``).  The range
noise may depend on the incidence angle ``alpha`` and the intensity ``I`` of the return::

    sigma_r,i = sigma_r (cos alpha_i)^(-kappa) (I_i / I_ref)^b

(``kappa = 1`` is the ``1 / cos alpha`` growth of Soudarissanane et al. 2011; ``b`` the exponent of
the intensity model ``sigma = a I^b`` of Wujanz et al. 2017); ``cos alpha_i = |B_r,i|`` (the normal
against the ray), ``I_ref`` the median intensity of the points used.  ``sigma_r`` is then the range noise
at normal incidence and the median intensity.

Estimator
---------
Maximum Whittle likelihood over every contiguous run (segment) of every line of every target.
``B`` varies slowly along a line, so a segment's misclosures are locally stationary with the spectral
density ``S(w) = sum_s beta_s S_s(w) + 2 beta_x S_x(w)``, ``beta_s`` the mean of ``B_s^2`` (times the
range model's factor) over the segment and ``beta_x`` the mean of ``B_phi B_lam`` (Dahlhaus 1997 for
locally stationary processes).  ``S`` is linear in the white and flicker variances, so the fit is a
damped Fisher scoring (Levenberg-Marquardt on the Whittle score and expected information) in
``(a_s, c_s, H_s, c_x, kappa, b)``, ``a = sigma^2 (1 - R)``, ``c = sigma^2 R``; standard errors from the
inverse Fisher information, by the delta method for ``sigma, R, rho``.  :func:`exact_neg2loglik`
is the exact Gaussian likelihood of the same model (dense, for small cases: the tests check that the
Whittle estimate lies within a fraction of a standard error of its maximum).

Identifiability (documented rule)
---------------------------------
``sigma_s`` is *identified* when its relative standard error is at most 0.3; ``R_s`` and ``H_s`` when
their standard error is at most 0.15 and ``sigma_s`` is identified; ``rho`` when its standard error is
at most 0.15 and both angle sources are identified.  A source whose ``sigma`` is not identified is
fixed at the prior (``sigma`` of the prior, white: ``R = 0``) and the others are refitted; the cross
term is dropped when ``rho`` is not identified.  :data:`GEOMETRY_HINT` names the geometry that
identifies each angle.
"""

from __future__ import annotations

from ...errors import TlsnoiseError  # noqa: F401 - part of the package's namespace
from .data import SourceData, combine, normalise_intensity, plane_source_data, source_data, thin  # noqa: F401
from .exact import exact_neg2loglik, source_information
from .fit import active_mask, fit_sources  # noqa: F401
from .params import GEOMETRY_HINT, H_HI, H_LO, RANGE_MODELS, SOURCES
from .results import SourceFit, estimation_covariance  # noqa: F401

__all__ = [
    "GEOMETRY_HINT",
    "H_HI",
    "H_LO",
    "RANGE_MODELS",
    "SOURCES",
    "SourceData",
    "SourceFit",
    "exact_neg2loglik",
    "fit_sources",
    "plane_source_data",
    "source_data",
    "source_information",
]
