"""Simulated scenes: several planes (and a pillar) in one scan, for the patch finder and ``--scene``.

The scanner stands at the origin of a room (``"room"``: a 8 x 6 m box, 1.5 m above its floor, 1.5 m
below its ceiling, a pillar of radius 0.3 m in front of the front wall), a facade (``"facade"``: a
wall 25 m away, 30 m wide, with three rows of six windows, each recessed by its own depth (0.15 to
0.49 m), and the ground before it; open sky beside and above) or a hall (``"hall"``: a
18 x 12 x 9.5 m box, the scanner 1.5 m above the floor, 3 m from the back wall, on the centre line, no
pillar).  The grid covers a window of
horizontal angles ``lam`` and zenith angles ``phi`` at the preset's angular step; every ray hits the
nearest surface; each channel's noise is white + fGn per line as :func:`tlsnoise.simulation.
simulate_panel` draws it (distinct truth per source), the range noise optionally growing with the
incidence angle as ``(cos alpha)^-kappa``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..geometry.polar import polar_to_cartesian
from ..memory import check_allocation
from ..noise.generators import mixed_noise
from ..presets import angular_step, get_preset
from ..scan import Scan, ScanMeta
from .panel import ChannelNoise, SimulatedScan, _default_noise

__all__ = ["SCENES", "WINDOWS", "SceneScenario", "simulate_scene"]

# the boxes: (x_min, x_max, y_min, y_max, z_min, z_max) around the scanner [m], and the pillars
# (x, y, radius)
SCENES: dict[str, dict[str, Any]] = {
    "room": {"box": (-4.0, 4.0, -3.0, 3.0, -1.5, 1.5), "pillars": ((2.5, -0.8, 0.3),)},
    "hall": {"box": (-3.0, 15.0, -6.0, 6.0, -1.5, 8.0), "pillars": ()},
    # a facade 25 m away (30 m wide, 13.6 m high) with three rows of six windows, each recessed by its
    # own depth (0.15-0.49 m: eighteen planes), the ground in front of it; open sky above and beside
    "facade": {
        "box": None,
        "pillars": (),
        "quads": (
            # (axis, position, (first other axis, lo, hi), (second other axis, lo, hi))
            (2, -1.6, (0, 0.0, 25.0), (1, -20.0, 20.0)),
            (0, 25.0, (1, -15.0, 15.0), (2, -1.6, 12.0)),
        ),
        "holes": tuple(  # the windows: holes in the wall, their panes behind it
            (0, 25.0, 25.15 + 0.02 * (6 * k + j), (1, y, y + 2.0), (2, z, z + 2.0))
            for k, z in enumerate((1.0, 5.0, 9.0))
            for j, y in enumerate((-13.0, -8.0, -3.0, 2.0, 7.0, 12.0))
        ),
    },
}
# the window scanned when none is given: (lam0, lam1), (phi0, phi1) [deg]; the hall's sees the front wall
# at 15.8-18 m, the side wall at 12-18 m and 60-71 degrees incidence, the floor at 75-85 and the ceiling at
# 50-64 degrees
WINDOWS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "room": ((-20.0, 20.0), (70.0, 125.0)),
    "hall": ((18.0, 30.0), (50.0, 105.0)),
    "facade": ((-10.0, 10.0), (70.0, 95.0)),
}
BYTES_PER_CELL = 400


@dataclass(frozen=True)
class SceneScenario:
    """A simulated scene (module docstring).  Angles in degrees, as on the command line."""

    scene: str = "room"
    preset: str = "H"
    lam_deg: tuple[float, float] = (-20.0, 20.0)
    phi_deg: tuple[float, float] = (70.0, 125.0)
    noise: dict[str, ChannelNoise] = field(default_factory=_default_noise)
    range_incidence_kappa: float = 0.0
    seed: int = 0

    def validate(self) -> None:
        if self.scene not in SCENES:
            raise TlsnoiseError(f"must be one of {', '.join(SCENES)}, got {self.scene!r}", field="scene")
        for name, (lo, hi), lim in (("lam_deg", self.lam_deg, 180.0), ("phi_deg", self.phi_deg, 180.0)):
            if not (math.isfinite(lo) and math.isfinite(hi) and -lim <= lo < hi <= lim):
                raise TlsnoiseError(
                    f"expected LOW < HIGH within +-{lim:g} degrees, got {(lo, hi)}", field=name
                )
        if self.phi_deg[0] < 0:
            raise TlsnoiseError("zenith angles lie in [0, 180] degrees", field="phi_deg")
        for c, nz in self.noise.items():
            nz.validate(c)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _hits(u: NDArray[np.float64], scene: dict[str, Any]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distance along every unit ray ``u`` to the nearest surface, and that surface's unit normal."""
    t = np.full(u.shape[:-1], np.inf)
    nrm = np.zeros(u.shape)

    def plane_hit(axis, pos, *bounds, outside=()):
        nonlocal t, nrm
        tt = pos / u[..., axis]
        hit = (tt > 0) & (tt < t)
        for ax, lo, hi in bounds:
            c = tt * u[..., ax]
            hit &= (c >= lo) & (c <= hi)
        for ax1, lo1, hi1, ax2, lo2, hi2 in outside:  # holes in the plane
            c1, c2 = tt * u[..., ax1], tt * u[..., ax2]
            hit &= ~((c1 > lo1) & (c1 < hi1) & (c2 > lo2) & (c2 < hi2))
        t = np.where(hit, tt, t)
        e = np.zeros(3)
        e[axis] = 1.0 if pos > 0 else -1.0
        nrm = np.where(hit[..., None], e, nrm)

    with np.errstate(divide="ignore", invalid="ignore"):
        if scene.get("box") is not None:
            x0, x1, y0, y1, z0, z1 = scene["box"]
            for axis, lo, hi in ((0, x0, x1), (1, y0, y1), (2, z0, z1)):
                for wall in (hi, lo):
                    plane_hit(axis, wall)
        holes = scene.get("holes", ())
        for axis, pos, b1, b2 in scene.get("quads", ()):
            cut = tuple((*h[3], *h[4]) for h in holes if h[0] == axis and h[1] == pos)
            plane_hit(axis, pos, b1, b2, outside=cut)
        for axis, _, pane, b1, b2 in holes:  # the window panes behind the holes
            plane_hit(axis, pane, b1, b2)
        for cx, cy, R in scene["pillars"]:
            a = u[..., 0] ** 2 + u[..., 1] ** 2
            b = -2 * (u[..., 0] * cx + u[..., 1] * cy)
            c = cx * cx + cy * cy - R * R
            disc = b * b - 4 * a * c
            tc = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
            hit = (disc > 0) & (tc > 0) & (tc < t)
            t = np.where(hit, tc, t)
            p = tc[..., None] * u
            radial = np.stack([p[..., 0] - cx, p[..., 1] - cy, np.zeros(p.shape[:-1])], -1) / R
            nrm = np.where(hit[..., None], radial, nrm)
    return t, nrm


def simulate_scene(sc: SceneScenario) -> SimulatedScan:
    """One scan of the scene (module docstring)."""
    sc.validate()
    pre = get_preset(sc.preset)
    step = angular_step(pre.f_laser_hz, 14.0)
    lam = np.radians(sc.lam_deg[0]) + step * np.arange(
        int(np.radians(sc.lam_deg[1] - sc.lam_deg[0]) / step) + 1
    )
    phi = np.radians(sc.phi_deg[0]) + step * np.arange(
        int(np.radians(sc.phi_deg[1] - sc.phi_deg[0]) / step) + 1
    )
    n_cols, n_rows = lam.size, phi.size
    check_allocation(
        n_cols * n_rows * BYTES_PER_CELL,
        f"the simulated scene of {n_cols} x {n_rows} cells",
        "choose a smaller --window or a coarser --preset",
        field="scene",
    )
    L, P = np.meshgrid(lam, phi, indexing="ij")
    u = polar_to_cartesian(1.0, P, L)
    t, nrm = _hits(u, SCENES[sc.scene])
    valid = np.isfinite(t)
    r_t = np.where(valid, t, 1.0)
    cosi = np.clip(np.abs(np.sum(u * nrm, axis=-1)), 1e-3, 1.0)
    rng = np.random.default_rng(sc.seed)
    noise = {
        c: mixed_noise(nz.sigma, nz.R, n_rows, n_cols, rng, H=nz.H, d=nz.d) for c, nz in sc.noise.items()
    }
    if sc.range_incidence_kappa:
        noise["r"] = noise["r"] * cosi ** (-sc.range_incidence_kappa)
    r = r_t + noise["r"]
    xyz = polar_to_cartesian(r, P + noise["phi"], L + noise["lam"])
    xyz[~valid] = 0.0
    inten = np.where(valid, 0.43 * cosi, 0.5)
    scan = Scan(
        xyz,
        valid,
        inten,
        None,
        ScanMeta(source="simulated scene", format="simulated", f_laser_hz=pre.f_laser_hz, preset=sc.preset),
    )
    truth = {
        "schema": "tlsnoise.truth/1",
        "scenario": sc.to_dict(),
        "scene": {k: list(v) if isinstance(v, tuple) else v for k, v in SCENES[sc.scene].items()},
        "grid": {"n_cols": int(n_cols), "n_rows": int(n_rows), "step_rad": step},
        "n_valid": int(valid.sum()),
        "f_laser_hz": pre.f_laser_hz,
        "units": "metres, radians, seconds",
    }
    return SimulatedScan(
        scan,
        truth,
        {"r": r_t, "phi": P, "lam": L},
        {"r": r, "phi": P + noise["phi"], "lam": L + noise["lam"]},
        noise,
        np.zeros(valid.shape, bool),
    )
