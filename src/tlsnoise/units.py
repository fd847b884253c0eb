"""Unit conversions used at the edges (CLI options and reports).  Inside: radians and metres."""

from __future__ import annotations

import math

ARCSEC = math.pi / 180.0 / 3600.0  #: one arcsecond in radians
MM = 1e-3  #: one millimetre in metres
DEG = math.pi / 180.0  #: one degree in radians
