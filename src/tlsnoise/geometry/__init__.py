"""Geometry: polar/Cartesian conversion, regions of interest, robust and rigorous plane fits."""

from .polar import cartesian_to_polar, polar_to_cartesian, wrap_angle

__all__ = ["cartesian_to_polar", "polar_to_cartesian", "wrap_angle"]
