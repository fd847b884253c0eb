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
from ..noise.sources import H_HI, H_LO, combine, source_data, source_information
from ..noise.sources.params import KAPPA_RANGE, SIGMA_RANGE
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


# the largest target plan simulates (grid cells, bounded from its size and distance: EH 1.9 x 1.9 m
# at 5 m; the source fit uses at most 600,000 points anyway)
MAX_PLAN_CELLS = 50_000_000


# what the source model can be asked about: SIGMA_RANGE, H in the model's range (at 0.5 the flicker is
# white, its share not identifiable)


def _check_assumed(noise: dict[str, ChannelNoise], kappa: float, rho: float) -> None:
    """Refuse an assumed noise the source model has no likelihood for (before any simulation)."""
    for c, (lo, hi) in SIGMA_RANGE.items():
        n = noise[c]
        if not lo <= n.sigma <= hi:
            raise TlsnoiseError(
                f"the assumed {c} noise {n.sigma:.3g} {'m' if c == 'r' else 'rad'} is outside "
                f"[{lo:g}, {hi:g}], the range of the source model",
                field=f"sigma_{c}",
            )
        if not H_LO < n.H <= H_HI:
            raise TlsnoiseError(
                f"the assumed Hurst exponent {n.H} of {c} is outside ({H_LO}, {H_HI}]: at 0.5 the "
                "flicker is white noise and its share cannot be told from the white part",
                field=f"H_{c}",
            )
        if not 0.0 <= n.R <= 1.0:
            raise TlsnoiseError(f"the assumed flicker share {n.R} of {c} is outside [0, 1]", field=f"R_{c}")
    if not KAPPA_RANGE[0] <= kappa <= KAPPA_RANGE[1]:
        raise TlsnoiseError(
            f"the incidence exponent {kappa} is outside {list(KAPPA_RANGE)}, the range of the source model",
            field="range_incidence",
        )
    if not -1.0 <= rho <= 1.0:
        raise TlsnoiseError(f"must lie in [-1, 1], got {rho}", field="rho")


def _check_size(sc: PanelScenario, i: int) -> None:
    """Refuse, before simulating, a target that reaches the scanner or spans an enormous grid."""
    from ..presets import angular_step

    rad = 0.5 * math.hypot(sc.width, sc.height)  # every point of the panel within rad of its centre
    if rad >= 0.9 * sc.distance:
        raise TlsnoiseError(
            f"target {i} ({sc.width:g} x {sc.height:g} m at {sc.distance:g} m) reaches to within 10 % of "
            "the scanner: plan a smaller or farther target",
            field="target",
        )
    step = angular_step(sc.resolved_f_laser(), sc.mirror_rev_per_s)
    n = 2.0 * math.asin(rad / sc.distance) / step
    cells = n * n  # inf rather than OverflowError at an absurd frequency
    if cells > MAX_PLAN_CELLS:
        raise TlsnoiseError(
            f"target {i} spans up to {cells:.3g} grid cells at this setting (plan simulates at most "
            f"{MAX_PLAN_CELLS:.3g}; the source fit uses 600,000 points anyway): plan a smaller or "
            "farther target, or a coarser setting",
            field="target",
        )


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
    _check_assumed(noise, kappa, rho)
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
        _check_size(sc, i + 1)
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
