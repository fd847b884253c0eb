"""The noise of the observations themselves, estimated from the misclosures of one or several planes.

With one condition per point (the plane, Eq. 1), the residuals of a point are multiples of its
misclosure, so the residual series of section 3 describe the misclosure, not the range and angle
noise.  This package estimates the noise of each observation (range ``r``, vertical angle ``phi``,
horizontal angle ``lam``) from the misclosures ``w_i = n^T P(l_i) - d`` of the inliers of one or
several targets (docs/method.md, step 9).

Model
-----
``w_i = B_r,i e_r,i + B_phi,i e_phi,i + B_lam,i e_lam,i`` with ``B`` the condition Jacobian
(:func:`tlsnoise.geometry.ghm.condition_rows`).  Each source ``s`` is stationary in time along a
scanning line (rows are time; gaps are real gaps; lines are independent, which the across-line
test checks, :mod:`~tlsnoise.noise.sources.across`): white noise + fractional Gaussian noise,
autocovariance ``sigma_s^2 [(1 - R_s) delta(tau) + R_s gamma_H_s(tau)]`` (the corrected Eq. 7).  The
flicker parts of ``phi`` and ``lam`` may be correlated with coefficient ``rho`` (cross
autocovariance ``rho sigma_phi sigma_lam sqrt(R_phi R_lam) gamma_Hx(tau)``, ``Hx = (H_phi + H_lam) /
2``, ``|rho|`` within the coherence limit of the two H so that the model is positive definite).  The
range noise may depend on the incidence angle ``alpha`` and the intensity ``I`` of the return::

    sigma_r,i = sigma_r (cos alpha_i)^(-kappa) (I_i / I_ref)^b

(``kappa = 1`` is the ``1 / cos alpha`` growth of Soudarissanane et al. 2011; ``b`` the exponent of
the intensity model ``sigma = a I^b`` of Wujanz et al. 2017); ``cos alpha_i = |B_r,i|`` (the normal
against the ray), ``I_ref`` the median intensity of the points used.  ``sigma_r`` is then the range noise
at normal incidence and the median intensity.

Estimator
---------
Maximum likelihood in the Whittle form over every segment (contiguous run of a line, gaps of a few
samples kept inside) of every line of every target, with each segment's exact expected
periodogram: the Jacobians modulate the sources' noise along the segment
(:mod:`~tlsnoise.noise.sources.modulation`), the gaps mask it.  The segments' means (frequency 0)
enter the likelihood while the lines are independent: for flicker with H near 1 on short lines they
carry most of what identifies its variance.  Several starts (:mod:`~tlsnoise.noise.sources.fit`),
the best optimum kept; standard errors from the cluster-robust covariance (lines the units) or the
Fisher information, whichever is larger; ``-2 log L`` is on the scale of the exact Gaussian
likelihood :func:`exact_neg2loglik` (the tests compare differences of the two).

Identifiability (documented rule, judged in the full model at its optimum)
---------------------------------------------------------------------------
``sigma_s`` is *identified* when its relative standard error is at most 0.3; ``R_s`` and ``H_s`` when
their standard error is at most 0.15 and ``sigma_s`` is identified; ``rho`` when its standard error is
at most 0.15 and both angles' flicker is.  An angle whose variance correlates with the range model's
``kappa`` or ``b`` by more than 0.9 is *confounded* with it and not identified.  A source that is not
identified stays free in the fit and reports the prior (``origin`` "prior"); :data:`GEOMETRY_HINT`
names the geometry that identifies each angle.
"""

from __future__ import annotations

from ...errors import TlsnoiseError  # noqa: F401 - part of the package's namespace
from .across import AcrossLines, across_line_test
from .data import SourceData, combine, normalise_intensity, plane_source_data, source_data, thin  # noqa: F401
from .exact import exact_neg2loglik, source_information
from .fit import fit_sources, moment_variances
from .params import GEOMETRY_HINT, H_HI, H_LO, NAMES, RANGE_MODELS, SOURCES, Theta
from .results import Origin, SourceEstimate, SourceFit, estimation_covariance  # noqa: F401
from .view import LabelledMatrix, Parameter, SourceSummary

__all__ = [
    "GEOMETRY_HINT",
    "H_HI",
    "H_LO",
    "NAMES",
    "RANGE_MODELS",
    "SOURCES",
    "AcrossLines",
    "LabelledMatrix",
    "Origin",
    "Parameter",
    "SourceData",
    "SourceEstimate",
    "SourceFit",
    "SourceSummary",
    "Theta",
    "across_line_test",
    "exact_neg2loglik",
    "fit_sources",
    "moment_variances",
    "plane_source_data",
    "source_data",
    "source_information",
]
