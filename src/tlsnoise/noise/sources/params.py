"""The source model's parameters, their bounds and the identifiability rule's thresholds.

The parameter vector ``theta`` (:data:`NAMES`): per source ``s`` the white variance ``a_s =
sigma_s^2 (1 - R_s)``, the flicker variance ``c_s = sigma_s^2 R_s`` and the Hurst exponent ``H_s``;
the phi/lam flicker cross covariance ``c_x``; the range model's ``kappa`` (incidence) and ``b``
(intensity).  The expected periodogram is linear in the variances, which keeps the Fisher scoring
well conditioned.  :class:`Theta` is the named view of such a vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ...observations import CHANNELS as SOURCES  # the sources are the observation channels

UNITS = {"r": "m", "phi": "rad", "lam": "rad"}
from ...choices import RANGE_MODELS  # noqa: E402 - the names, in a module without NumPy

NAMES = ("a_r", "c_r", "H_r", "a_phi", "c_phi", "H_phi", "a_lam", "c_lam", "H_lam", "c_x", "kappa", "b")
IDX = {n: i for i, n in enumerate(NAMES)}
# the flicker of a source is persistent (H in [0.5, 1): white at 0.5); anti-persistent fGn, whose
# spectrum rises with frequency, is no noise model of these instruments and would let an unidentified
# source mimic white noise that grows along the lines
H_LO, H_HI = 0.5, 0.99
KAPPA_RANGE = (-2.0, 4.0)
B_RANGE = (-3.0, 3.0)
RHO_MAX = 0.999
# the plausible range of an angle's noise: sigma at most this (20.6 arcseconds, above the encoder noise
# of survey-grade scanners).  An angle the geometry does not identify stays free within it (a nuisance
# whose effect on the other sources is bounded by it); an estimate at the bound is not identified.
ANGLE_MAX = 1e-4
# the noise the source model can be asked about or start from [m, rad]: a range noise of 10 nm to 10 cm,
# an angle's up to ANGLE_MAX
SIGMA_RANGE = {"r": (1e-8, 0.1), "phi": (1e-9, ANGLE_MAX), "lam": (1e-9, ANGLE_MAX)}
REL_SE_SIGMA = 0.3  # identified: relative SE of sigma at most this
SE_SHAPE = 0.15  # identified: SE of R, H, rho at most this
CONFOUND_CORR = 0.9  # an angle variance correlated this much with kappa or b is confounded with them
MULTIMODAL_DL = 6.0  # other optima within this many units of -2 log L are reported
INCIDENCE_SPREAD_MIN = 0.02  # SD of log(1/cos incidence) below which "auto" leaves the incidence term out
MIN_SEGMENT = 32  # fewest observed samples of a segment the source model uses (its mean and 15 frequencies)
# points the fit uses at most (whole segments, evenly spread): above this the standard errors fall
# below the approximation's own bias (2 M points of a 1 m panel at 10 m, EH: the range's H 0.0037
# high against an SE of 0.0018, docs/validation_sources.md) while the cost grows (155 s at 2 M)
MAX_POINTS = 600_000
# the approximation's own bias where the statistical SE no longer hides it, added to the reported SE
# in quadrature (a systematic uncertainty): the range's H was 0.004 above the truth at 0.6 and 2 M
# points (1.5-2 of its SE; docs/validation_sources.md, case large); sigma and R stayed within theirs
SYSTEMATIC_SE = {"H": 0.004}
P_INDEPENDENT = 0.01  # the line means enter the likelihood while the across-line test's p is at least this
TWO_PI = 2.0 * math.pi
GEOMETRY_HINT = {
    "r": "more lines of a flat target (a larger region)",
    "phi": "a target pitched by 60-75 degrees (tilted about the horizontal axis) at 10-20 m",
    "lam": "a target yawed by 60-75 degrees (turned about the vertical axis) at 10-20 m",
}
CONFOUNDED_HINT = (
    "confounded with incidence-dependent range noise (at one distance the two add the same "
    "variance to a tilted target's misclosures): add a target at another distance, or give "
    "--range-model constant if the range noise does not depend on the incidence angle"
)

__all__ = [
    "GEOMETRY_HINT",
    "H_HI",
    "H_LO",
    "IDX",
    "NAMES",
    "RANGE_MODELS",
    "SOURCES",
    "UNITS",
    "Theta",
]


@dataclass(frozen=True)
class Theta:
    """A named view of a parameter vector (:data:`NAMES`)."""

    values: NDArray[np.float64]

    @classmethod
    def from_sources(
        cls,
        sources: dict[str, tuple[float, float, float]],
        rho: float = 0.0,
        kappa: float = 0.0,
        b: float = 0.0,
    ) -> Theta:
        """From ``{s: (sigma, R, H)}`` and the cross correlation ``rho`` of the flicker parts."""
        t = np.zeros(len(NAMES))
        for s, (sigma, R, H) in sources.items():
            t[IDX[f"a_{s}"]] = sigma * sigma * (1.0 - R)
            t[IDX[f"c_{s}"]] = sigma * sigma * R
            t[IDX[f"H_{s}"]] = H
        t[IDX["c_x"]] = rho * math.sqrt(t[IDX["c_phi"]] * t[IDX["c_lam"]])
        t[IDX["kappa"]] = kappa
        t[IDX["b"]] = b
        return cls(t)

    def a(self, s: str) -> float:
        """White variance of source ``s``."""
        return float(self.values[IDX[f"a_{s}"]])

    def c(self, s: str) -> float:
        """Flicker variance of source ``s``."""
        return float(self.values[IDX[f"c_{s}"]])

    def H(self, s: str) -> float:
        """Hurst exponent of source ``s``'s flicker."""
        return float(self.values[IDX[f"H_{s}"]])

    def variance(self, s: str) -> float:
        """``sigma_s^2 = a_s + c_s``."""
        return self.a(s) + self.c(s)

    def sigma(self, s: str) -> float:
        """``sigma_s``."""
        return math.sqrt(max(self.variance(s), 0.0))

    def R(self, s: str) -> float:
        """Flicker share ``c_s / (a_s + c_s)`` (0 without variance)."""
        v = self.variance(s)
        return self.c(s) / v if v > 0 else 0.0

    @property
    def rho(self) -> float:
        """Correlation of the phi and lam flicker parts."""
        den = math.sqrt(max(self.c("phi"), 0.0) * max(self.c("lam"), 0.0))
        return float(self.values[IDX["c_x"]]) / den if den > 0 else 0.0

    @property
    def kappa(self) -> float:
        return float(self.values[IDX["kappa"]])

    @property
    def b(self) -> float:
        return float(self.values[IDX["b"]])

    def gradients(self, s: str) -> dict[str, NDArray[np.float64]]:
        """Gradients of ``sigma_s``, ``R_s`` and ``H_s`` with respect to ``theta`` (the delta method)."""
        p = len(NAMES)
        a, c = self.a(s), self.c(s)
        v = a + c
        ia, ic, ih = IDX[f"a_{s}"], IDX[f"c_{s}"], IDX[f"H_{s}"]
        g_sig, g_R, g_H = np.zeros(p), np.zeros(p), np.zeros(p)
        if v > 0:
            g_sig[ia] = g_sig[ic] = 0.5 / math.sqrt(v)
            g_R[ia] = -c / v**2
            g_R[ic] = a / v**2
        g_H[ih] = 1.0
        return {"sigma": g_sig, "R": g_R, "H": g_H}

    def rho_gradient(self) -> NDArray[np.float64]:
        """Gradient of :attr:`rho`."""
        g = np.zeros(len(NAMES))
        cp, cl = self.c("phi"), self.c("lam")
        den = math.sqrt(cp * cl) if cp > 0 and cl > 0 else 0.0
        if den > 0:
            r = self.rho
            g[IDX["c_x"]] = 1.0 / den
            g[IDX["c_phi"]] = -0.5 * r / cp
            g[IDX["c_lam"]] = -0.5 * r / cl
        return g

    def free_mask(self, kind: str, cross: bool) -> NDArray[np.bool_]:
        """Free parameters of the range model ``kind``: every source's three, ``c_x`` when
        ``cross``, ``kappa`` and ``b`` as the kind has them."""
        m = np.ones(len(NAMES), bool)
        m[IDX["c_x"]] = cross
        m[IDX["kappa"]] = "incidence" in kind
        m[IDX["b"]] = "intensity" in kind
        return m


def with_values(theta: NDArray[np.float64], **kw: float) -> NDArray[np.float64]:
    """A copy of ``theta`` with the named parameters (:data:`IDX`) set."""
    t = theta.copy()
    for k, v in kw.items():
        t[IDX[k]] = v
    return t
