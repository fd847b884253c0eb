"""Free-form surfaces and local deformations of a simulated target (change detection, ``tlsnoise
change``): a section of a vertical cylinder instead of the plane (a tunnel wall seen from inside, a
dam face or pillar from outside), a Gaussian bump and a step.

Heights are along the target's normal in its own coordinates ``a`` (across, horizontal) and ``b``
(up) [m], positive towards the scanner (a bulge; an M3C2 distance with normals facing the scanner is
positive there).  The scan's ranges follow the surface exactly: the ray of each cell is intersected
with it by a fixed-point iteration (:func:`intersect`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = ["FreeForm", "intersect"]


@dataclass(frozen=True)
class FreeForm:
    """The shape and the deformations of a simulated target; lengths in metres.

    Attributes
    ----------
    cylinder_radius
        0 for the plane; else the radius of a vertical cylinder through the target's centre,
        positive when it is concave towards the scanner (its sides come nearer), negative when
        convex.
    bump_height, bump_radius, bump_a, bump_b
        A Gaussian bump ``height exp(-((a - a0)^2 + (b - b0)^2) / (2 radius^2))`` towards the
        scanner (0: none).
    step_height, step_a
        The part of the target with ``a > step_a`` moved by ``step_height`` towards the scanner.
    """

    cylinder_radius: float = 0.0
    bump_height: float = 0.0
    bump_radius: float = 0.08
    bump_a: float = 0.0
    bump_b: float = 0.0
    step_height: float = 0.0
    step_a: float = 0.0

    def validate(self, width: float, height: float | None = None) -> None:
        """Raise, naming the field, on an impossible shape (``width``, ``height`` the target's)."""
        for k in ("cylinder_radius", "bump_height", "bump_a", "bump_b", "step_height", "step_a"):
            if not math.isfinite(getattr(self, k)):
                raise TlsnoiseError(f"must be a finite length [m], got {getattr(self, k)}", field=k)
        if self.cylinder_radius and abs(self.cylinder_radius) <= width / 2:
            raise TlsnoiseError(
                f"the cylinder's radius must exceed half the target's width ({width / 2:g} m), got "
                f"{self.cylinder_radius:g} m",
                field="cylinder_radius",
            )
        if not (math.isfinite(self.bump_radius) and self.bump_radius > 0):
            raise TlsnoiseError(f"must be a length > 0 [m], got {self.bump_radius}", field="bump_radius")
        for k in ("bump_height", "step_height"):
            if abs(getattr(self, k)) >= 0.1:
                raise TlsnoiseError(f"must be smaller than 0.1 m, got {getattr(self, k)}", field=k)
        # a deformation off the target deforms nothing
        half = {"bump_a": width / 2, "bump_b": None if height is None else height / 2}
        for k, h in half.items():
            if self.bump_height and h is not None and abs(getattr(self, k)) > h:
                raise TlsnoiseError(
                    f"the bump's centre must lie on the target (within {h:g} m of its centre), got "
                    f"{getattr(self, k):g} m",
                    field=k,
                )
        if self.step_height and abs(self.step_a) >= width / 2:
            raise TlsnoiseError(
                f"the step's edge must cross the target (within {width / 2:g} m of its centre), got "
                f"{self.step_a:g} m",
                field="step_a",
            )

    def towards(self, a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """The surface's height towards the scanner at ``(a, b)`` [m]."""
        h = np.zeros(np.broadcast(a, b).shape)
        Rc = self.cylinder_radius
        if Rc:
            s = math.copysign(1.0, Rc)
            h += s * (abs(Rc) - np.sqrt(np.maximum(Rc * Rc - a * a, 0.0)))
        if self.bump_height:
            d2 = (a - self.bump_a) ** 2 + (b - self.bump_b) ** 2
            h += self.bump_height * np.exp(-d2 / (2.0 * self.bump_radius**2))
        if self.step_height:
            h += np.where(a > self.step_a, self.step_height, 0.0)
        return h


def intersect(
    u: NDArray[np.float64],
    normal: NDArray[np.float64],
    centre: NDArray[np.float64],
    e_u: NDArray[np.float64],
    e_v: NDArray[np.float64],
    away,
    iterations: int = 8,
) -> NDArray[np.float64]:
    """Ranges ``(...)`` along the unit rays ``u`` ``(..., 3)`` to the surface lying ``away(a, b)``
    [m] beyond the plane through ``centre`` with unit ``normal`` (pointing away from the scanner),
    ``a``, ``b`` the coordinates along ``e_u``, ``e_v``: ``r <- r + (away(a, b) - w) / cos`` with
    ``w`` the current point's height above the plane (exact at convergence; the slopes of the
    surfaces here are far below 1, so a few iterations reach rounding)."""
    cosang = u @ normal
    d = float(normal @ centre)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(cosang > 0, d / cosang, np.nan)
    for _ in range(iterations):
        p = u * r[..., None]
        rel = p - centre
        a, b, w = rel @ e_u, rel @ e_v, rel @ normal
        r = r + (away(a, b) - w) / cosang
    return r
