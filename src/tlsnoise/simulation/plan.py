"""Experiment design: what a planned set of targets will identify (``tlsnoise plan``).

For each planned target (distance, size, yaw, pitch) the grid of the preset is laid on the panel as
the simulator does (:func:`tlsnoise.simulation.panel.simulate_panel`, without noise), the condition
Jacobians of its points are formed, and the Whittle Fisher information of the source model
(:func:`tlsnoise.noise.sources.source_information`) at the assumed noise gives the Cramer-Rao
standard error of every source parameter, and whether the rule of :mod:`tlsnoise.noise.sources`
would call it identified.  A user learns before scanning which tilt and distance identify the
encoder noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..geometry.ghm import condition_rows
from ..noise.sources import combine, source_data, source_information
from .panel import ChannelNoise, PanelScenario, simulate_panel

__all__ = ["PlannedTarget", "plan_targets"]


@dataclass(frozen=True)
class PlannedTarget:
    """A planned target: panel centre at ``distance`` [m] on a horizontal line of sight, ``width`` x
    ``height`` [m], turned by ``yaw`` about the vertical axis and ``pitch`` about the horizontal one
    [rad]."""

    distance: float
    width: float = 0.5
    height: float = 0.5
    yaw: float = 0.0
    pitch: float = 0.0

    def to_dict(self) -> dict[str, float]:
        """The planned target in metres and degrees."""
        return {
            "distance_m": self.distance,
            "width_m": self.width,
            "height_m": self.height,
            "yaw_deg": math.degrees(self.yaw),
            "pitch_deg": math.degrees(self.pitch),
        }


def plan_targets(
    targets: list[PlannedTarget],
    noise: dict[str, ChannelNoise],
    preset: str | None = "SH",
    f_laser_hz: float | None = None,
    rho: float = 0.0,
    min_length: int = 32,
    kappa: float = 0.0,
    range_model: str = "auto",
) -> dict[str, Any]:
    """Expected standard errors of the source parameters for the planned ``targets``.

    Parameters
    ----------
    targets
        The planned targets.
    noise
        The assumed noise ``{"r" | "phi" | "lam": ChannelNoise(sigma, R, H)}`` (e.g. the prior or a
        datasheet).
    preset, f_laser_hz
        The scanner setting (grid step and time order of the points).
    rho
        Assumed correlation of the phi and lam flicker parts (0: not estimated).
    min_length
        Shortest segment the fit would use.
    kappa
        Assumed incidence exponent of the range noise (``sigma_r (cos alpha)^-kappa``), estimated
        with the rest when not 0.
    range_model
        ``"auto"``: as the fit, an angle is confounded where freeing the incidence term multiplies its
        SE more than five-fold; ``"constant"``: the range noise asserted not to depend on the
        incidence (``analyze --range-model constant``).

    Returns
    -------
    dict
        ``targets`` (with their point counts), ``sources`` (``se``, ``identified`` per parameter at
        the assumed values), ``cross``, ``assumed``.

    Examples
    --------
    One facing panel at 10 m identifies the range noise; the angles need tilted targets.

    >>> from tlsnoise.simulation import ChannelNoise
    >>> from tlsnoise.simulation.plan import PlannedTarget, plan_targets
    >>> noise = {c: ChannelNoise(s, 0.5, 0.95) for c, s in (("r", 3e-4), ("phi", 1e-5), ("lam", 1e-5))}
    >>> plan = plan_targets([PlannedTarget(10.0, 0.5, 0.5, 0.0, 0.0)], noise, "SH")
    >>> [plan["sources"][c]["identified"]["sigma"] for c in ("r", "phi", "lam")]
    [True, False, False]
    """
    if not targets:
        raise TlsnoiseError("plan needs at least one target", field="target")
    parts = []
    rows_out = []
    for i, t in enumerate(targets):
        zero = {c: ChannelNoise(0.0, 0.0, 0.5) for c in ("r", "phi", "lam")}
        sc = PanelScenario(
            preset=preset if f_laser_hz is None else None,
            f_laser_hz=f_laser_hz,
            width=t.width,
            height=t.height,
            distance=t.distance,
            yaw=t.yaw,
            pitch=t.pitch,
            noise=zero,
        )
        sim = simulate_panel(sc)
        valid = sim.scan.valid
        cols, rws = np.nonzero(valid)
        l = np.stack([sim.polar_true[c][cols, rws] for c in ("r", "phi", "lam")], axis=1)
        normal = np.asarray(sim.truth["plane"]["normal"], float)
        _, B = condition_rows("polar", l, normal)
        try:
            parts.append(source_data(cols, rws, np.zeros(cols.size), B, None, min_length, f"target {i + 1}"))
        except TlsnoiseError:
            raise TlsnoiseError(
                f"target {i + 1} gives no line of {min_length} points or more at this setting: make it "
                "larger or nearer",
                field="target",
            ) from None
        rows_out.append({**t.to_dict(), "n_points": int(cols.size), "n_lines": int(np.unique(cols).size)})
    data = combine(parts)
    values = {c: {"sigma": n.sigma, "R": n.R, "H": n.H} for c, n in noise.items()}
    for c, v in values.items():
        if not v["sigma"] > 0:
            raise TlsnoiseError(f"the assumed {c} noise must be positive", field=f"sigma_{c}")
    info = source_information(data, values, rho=rho, kappa=kappa, range_model=range_model)
    return {
        "schema": "tlsnoise.plan/1",
        "preset": preset if f_laser_hz is None else None,
        "f_laser_hz": f_laser_hz,
        "targets": rows_out,
        "assumed": {**values, "rho": rho, "kappa": kappa, "range_model": range_model},
        **info,
        "units": "metres, radians",
        "note": "Cramer-Rao standard errors of the Whittle likelihood of the source model at the assumed "
        "noise; 'identified' by the rule of tlsnoise.noise.sources",
    }
