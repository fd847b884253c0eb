"""The options of ``tlsnoise simulate``: the panel, its surface, free forms and checkerboard, as a
:class:`~tlsnoise.simulation.PanelScenario`."""

from __future__ import annotations

import argparse
import math
from typing import Any

from ..errors import TlsnoiseError
from ..units import DEG, MM
from .options import add_noise_options, channel_noise
from .types import (
    finite_float,
    int_at_least,
    laser_frequency,
    nonneg_float,
    positive_float,
)


def add_simulation_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("panel and scanner")
    g.add_argument("--preset", default="SH", help="resolution preset (EH, UH, SH, H; default SH)")
    g.add_argument("--f-laser", type=laser_frequency, default=None, help="laser measuring frequency [Hz]")
    g.add_argument("--width", type=positive_float, default=0.5, help="panel width [m] (default 0.5)")
    g.add_argument("--height", type=positive_float, default=0.5, help="panel height [m] (default 0.5)")
    g.add_argument(
        "--distance", type=positive_float, default=5.0, help="distance to the panel [m] (default 5)"
    )
    g.add_argument("--yaw", type=finite_float, default=0.0, help="tilt about the vertical axis [deg]")
    g.add_argument("--pitch", type=finite_float, default=0.0, help="tilt about the horizontal axis [deg]")
    g.add_argument(
        "--shift",
        type=finite_float,
        default=0.0,
        metavar="MM",
        help="move the panel along its normal by MM millimetres (a second epoch for tlsnoise deform)",
    )
    g.add_argument(
        "--time",
        choices=["lines_independent", "continuous"],
        default="lines_independent",
        help="the flicker of each line starts afresh (default), or is one process in time over the "
        "scan with the lines one mirror revolution (f_laser / 14 samples) apart",
    )
    g.add_argument(
        "--surface",
        type=str,
        default=None,
        metavar="SD_MM,LENGTH_MM",
        help="a repeatable surface on the panel: a Gaussian process along its normal, sd SD_MM and "
        "correlation length LENGTH_MM (covariance sd^2 exp(-d^2 / (2 length^2))); the same in every "
        "scan with the same --surface-seed",
    )
    g.add_argument("--surface-seed", type=int_at_least(0), default=0, help="seed of the surface (default 0)")
    g.add_argument(
        "--checker",
        default=None,
        metavar="FIELD_MM[,OFFSET_MM[,FACTOR]]",
        help="a black/white checkerboard of square fields of FIELD_MM: the dark fields reflect 15 %% of "
        "the bright ones' intensity, lie OFFSET_MM farther in range (default 0) and have FACTOR times "
        "the range noise (default 1)",
    )
    g.add_argument(
        "--cylinder",
        type=finite_float,
        default=None,
        metavar="RADIUS_M",
        help="a section of a vertical cylinder instead of the plane (a tunnel wall: RADIUS_M > 0, "
        "concave towards the scanner; a dam face or pillar: < 0, convex)",
    )
    g.add_argument(
        "--bump",
        default=None,
        metavar="HEIGHT_MM,RADIUS_MM[,A_MM,B_MM]",
        help="a Gaussian bump towards the scanner (sd RADIUS_MM), at the centre or at A_MM across and "
        "B_MM up from it (a local deformation for tlsnoise change)",
    )
    g.add_argument(
        "--step",
        default=None,
        metavar="HEIGHT_MM[,A_MM]",
        help="the part of the target beyond A_MM across (default 0) moved HEIGHT_MM towards the scanner",
    )
    n = add_noise_options(p, "noise: sigma (sqrt(R) FN + sqrt(1-R) WN) per channel", nonneg_float)
    n.add_argument(
        "--fn-d",
        "--d",
        dest="d",
        type=finite_float,
        default=None,
        help="use power-law FN with this d instead",
    )
    n.add_argument(
        "--range-intensity",
        type=finite_float,
        default=None,
        metavar="B",
        help="range noise as (I / I_median)^B with a Lambertian intensity 0.43 cos(incidence) "
        "(Wujanz et al.: B < 0)",
    )
    o = p.add_argument_group("outliers and output")
    o.add_argument(
        "--outlier-radius",
        type=nonneg_float,
        default=0.0,
        help="radius of the overexposed disc in the panel centre [m] (0 = none)",
    )
    o.add_argument("--seed", type=int_at_least(0), default=0, help="random seed (default 0)")


def freeform_option(args: argparse.Namespace) -> Any:
    """``--cylinder``, ``--bump`` and ``--step`` as a :class:`~tlsnoise.simulation.freeform.FreeForm`
    (None without any)."""
    from ..simulation.freeform import FreeForm

    cyl, bump, step = (getattr(args, k, None) for k in ("cylinder", "bump", "step"))
    if cyl is None and bump is None and step is None:
        return None
    kw: dict[str, float] = {"cylinder_radius": cyl or 0.0}
    if bump is not None:
        v = _numbers(bump, "--bump", (2, 4), "HEIGHT_MM,RADIUS_MM[,A_MM,B_MM]")
        kw.update(bump_height=v[0] * MM, bump_radius=v[1] * MM)
        if len(v) == 4:
            kw.update(bump_a=v[2] * MM, bump_b=v[3] * MM)
    if step is not None:
        v = _numbers(step, "--step", (1, 2), "HEIGHT_MM[,A_MM]")
        kw.update(step_height=v[0] * MM, step_a=(v[1] if len(v) == 2 else 0.0) * MM)
    return FreeForm(**kw)


def _numbers(text: str, option: str, counts: tuple[int, ...], form: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) not in counts or not all(math.isfinite(x) for x in v):
        raise TlsnoiseError(f"expected {form} (numbers in millimetres), got {text!r}", field=option)
    return v


def surface_option(text: str | None, seed: int) -> dict[str, Any]:
    """``--surface SD_MM,LENGTH_MM`` as the scenario's ``surface_sigma``, ``surface_length`` [m]."""
    if text is None:
        return {}
    parts = text.split(",")
    try:
        sd, length = (float(x) for x in parts)
    except ValueError:
        raise TlsnoiseError(
            f"expected SD_MM,LENGTH_MM (two numbers in millimetres), got {text!r}", field="surface"
        ) from None
    if not (math.isfinite(sd) and math.isfinite(length) and sd >= 0 and length > 0):
        raise TlsnoiseError(f"expected an sd >= 0 and a length > 0 [mm], got {text!r}", field="surface")
    return {"surface_sigma": sd * MM, "surface_length": length * MM, "surface_seed": seed}


def scenario_from_args(args: argparse.Namespace) -> Any:
    from ..simulation import PanelScenario

    noise = channel_noise(args, args.d)
    return PanelScenario(
        preset=None if args.f_laser is not None else args.preset,
        f_laser_hz=args.f_laser,
        width=args.width,
        height=args.height,
        distance=args.distance,
        yaw=args.yaw * DEG,
        pitch=args.pitch * DEG,
        shift=args.shift * MM,
        noise=noise,
        rho_phi_lam=args.rho,
        range_incidence_kappa=args.range_incidence,
        range_intensity_b=args.range_intensity or 0.0,
        intensity_lambertian=args.range_intensity is not None,
        outlier_radius=args.outlier_radius,
        seed=args.seed,
        time_model=getattr(args, "time", "lines_independent"),
        freeform=freeform_option(args),
        **surface_option(getattr(args, "surface", None), getattr(args, "surface_seed", 0)),
        **checker_option(getattr(args, "checker", None)),
    )


def checker_option(text: str | None) -> dict[str, Any]:
    """``--checker FIELD_MM[,OFFSET_MM[,FACTOR]]`` as the scenario's ``checker``,
    ``dark_range_offset`` [m] and ``dark_noise_factor``."""
    if text is None:
        return {}
    v = _numbers(text, "checker", (1, 2, 3), "FIELD_MM[,OFFSET_MM[,FACTOR]]")
    out: dict[str, Any] = {"checker": v[0] * MM}
    if len(v) > 1:
        out["dark_range_offset"] = v[1] * MM
    if len(v) > 2:
        out["dark_noise_factor"] = v[2]
    return out
