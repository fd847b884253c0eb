"""The three polar observations of a terrestrial laser scanner, in the order used everywhere.

``r`` is the range [m], ``phi`` the vertical angle from the zenith [rad] and ``lam`` the horizontal
angle [rad] (docs/method.md, step 1).  The residual channels of a plane fit and the noise sources of
the source model carry the same names: one tuple, :data:`CHANNELS`.
"""

from __future__ import annotations

__all__ = ["CHANNELS"]

CHANNELS: tuple[str, str, str] = ("r", "phi", "lam")
