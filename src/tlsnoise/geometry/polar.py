"""Polar <-> Cartesian conversion of TLS observations (Eq. 2 of Kermarrec & Hartmann 2021).

Conventions: ``phi`` is the vertical angle from the zenith (0 = up, pi/2 = horizontal), ``lam`` the
horizontal angle (azimuth, from +x towards +y).  Radians and metres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["cartesian_to_polar", "polar_jacobian", "polar_to_cartesian", "wrap_angle"]


def polar_to_cartesian(r: ArrayLike, phi: ArrayLike, lam: ArrayLike) -> NDArray[np.float64]:
    """Cartesian coordinates from polar observations, Eq. (2).

    ``x = r sin(phi) cos(lam)``, ``y = r sin(phi) sin(lam)``, ``z = r cos(phi)``.

    Returns
    -------
    ndarray, shape ``(..., 3)``
    """
    r, phi, lam = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float), np.asarray(lam, float))
    sp = np.sin(phi)
    return np.stack([r * sp * np.cos(lam), r * sp * np.sin(lam), r * np.cos(phi)], axis=-1)


def cartesian_to_polar(
    xyz: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Range, vertical angle from the zenith and azimuth of points ``(..., 3)``.

    ``r = |P|``, ``phi = atan2(sqrt(x^2 + y^2), z)``, ``lam = atan2(y, x)`` (docs/method.md, step 1).
    """
    p = np.asarray(xyz, float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    rho = np.hypot(x, y)
    return np.sqrt(rho * rho + z * z), np.arctan2(rho, z), np.arctan2(y, x)


def wrap_angle(a: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to ``(-pi, pi]``."""
    a = np.asarray(a, float)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def polar_jacobian(r: ArrayLike, phi: ArrayLike, lam: ArrayLike) -> NDArray[np.float64]:
    """Jacobian ``dP / d(r, phi, lam)`` of Eq. (2), shape ``(..., 3, 3)`` (rows x, y, z)."""
    r, phi, lam = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float), np.asarray(lam, float))
    sp, cp, sl, cl = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
    j = np.empty((*r.shape, 3, 3))
    j[..., 0, 0] = sp * cl
    j[..., 1, 0] = sp * sl
    j[..., 2, 0] = cp
    j[..., 0, 1] = r * cp * cl
    j[..., 1, 1] = r * cp * sl
    j[..., 2, 1] = -r * sp
    j[..., 0, 2] = -r * sp * sl
    j[..., 1, 2] = r * sp * cl
    j[..., 2, 2] = 0.0
    return j
