"""The source model's parameters, their bounds and the identifiability rule's thresholds."""

from __future__ import annotations

import math

from ...observations import CHANNELS as SOURCES  # noqa: F401 - the sources are the observation channels

UNITS = {"r": "m", "phi": "rad", "lam": "rad"}
RANGE_MODELS = ("constant", "incidence", "intensity", "incidence+intensity")
NAMES = ("a_r", "c_r", "H_r", "a_phi", "c_phi", "H_phi", "a_lam", "c_lam", "H_lam", "c_x", "kappa", "b")
IDX = {n: i for i, n in enumerate(NAMES)}
H_LO, H_HI = 0.01, 0.99
H_HOLD = 0.9  # a detected range flicker with H above this whose sigma is not identified: H held at H_HI
KAPPA_RANGE = (-2.0, 4.0)
B_RANGE = (-3.0, 3.0)
RHO_MAX = 0.999
REL_SE_SIGMA = 0.3  # identified: relative SE of sigma at most this
SE_SHAPE = 0.15  # identified: SE of R, H, rho at most this
LR_WHITE = 5.991  # chi-square(2) 95 % quantile: flicker (c, H) against white noise
DEBIAS_MAX_N = 1024  # segments up to this length get the expected periodogram (debiased Whittle)
DEBIAS_MAX_ENTRIES = 20_000_000  # at most this many weights (160 MB) for the debiasing
INCIDENCE_SPREAD_MIN = 0.02  # SD of log(1/cos incidence) below which "auto" leaves the incidence term out
MAX_POINTS = 4_000_000  # points used by the fit (whole segments, evenly spread, above this)
TWO_PI = 2.0 * math.pi
GEOMETRY_HINT = {
    "r": "more lines of a flat target (a larger region)",
    "phi": "a target pitched by 60-75 degrees (tilted about the horizontal axis) at 10-20 m",
    "lam": "a target yawed by 60-75 degrees (turned about the vertical axis) at 10-20 m",
}
