"""``tlsnoise plan``.

Which targets identify the range and encoder noise: expected standard errors before scanning.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from ..units import ARCSEC, DEG, MM
from .options import add_noise_options, channel_noise, fmt, print_json
from .types import laser_frequency, positive_float

HELP = "which targets identify the range and encoder noise: expected standard errors before scanning"


def _planned_target(text: str) -> Any:
    from ..simulation.plan import PlannedTarget

    parts = text.split(",")
    if len(parts) != 5:
        raise argparse.ArgumentTypeError(
            f"expected DISTANCE,WIDTH,HEIGHT,YAW,PITCH [m, m, m, deg, deg], got {text!r}"
        )
    try:
        d, w, h, yaw, pitch = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected five numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in (d, w, h, yaw, pitch)) or min(d, w, h) <= 0:
        raise argparse.ArgumentTypeError(f"expected positive distance and size, finite tilts, got {text!r}")
    return PlannedTarget(d, w, h, yaw * DEG, pitch * DEG)


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="SH", help="resolution preset (EH, UH, SH, H; default SH)")
    g.add_argument("--f-laser", type=laser_frequency, help="laser measuring frequency [Hz]")
    p.add_argument(
        "--target",
        type=_planned_target,
        action="append",
        required=True,
        metavar="D,W,H,YAW,PITCH",
        help="a planned target: distance, width, height [m], yaw, pitch [deg]; repeat for several",
    )
    add_noise_options(p, "assumed noise (the same names and defaults as tlsnoise simulate)", positive_float)
    p.add_argument(
        "--range-model",
        choices=["auto", "constant"],
        default="auto",
        help="auto (default): as analyze, angles are confounded where range noise growing with "
        "incidence would take their place; constant: the range noise does not depend on incidence",
    )
    p.add_argument("--json", action="store_true", help="print the plan as JSON instead of text")
    p.add_argument("--json-out", metavar="FILE", help="also write the plan to this JSON file")
    p.add_argument("--force", action="store_true", help="replace an existing --json-out file")


OPTION_OF = {
    "sigma_r": "--sigma-range",
    "sigma_phi": "--sigma-phi/--sigma-angle",
    "sigma_lam": "--sigma-lam/--sigma-angle",
    "H_r": "--hurst",
    "H_phi": "--hurst",
    "H_lam": "--hurst",
    "range_incidence": "--range-incidence",
    "rho": "--rho",
    "target": "--target",
}


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..errors import TlsnoiseError
    from ..io.atomic import write_json
    from ..simulation.plan import plan_targets

    noise = channel_noise(args)
    if args.json_out and Path(args.json_out).exists() and not args.force:
        raise TlsnoiseError(
            "exists; tlsnoise plan does not replace a file it may not have written (--force replaces it)",
            path=args.json_out,
        )
    try:
        plan = plan_targets(
            args.target,
            noise,
            None if args.f_laser else args.preset,
            args.f_laser,
            args.rho,
            kappa=args.range_incidence,
            range_model=args.range_model,
        )
    except TlsnoiseError as exc:  # the library's field names as the options that set them
        raise TlsnoiseError(
            exc.message, path=exc.path, field=OPTION_OF.get(exc.field or "", exc.field)
        ) from None
    if args.json_out:
        write_json(args.json_out, plan)
    if args.json:
        print_json(plan)
        return 0
    setting = f"f_laser = {args.f_laser:.0f} Hz" if args.f_laser else f"preset {args.preset}"
    print(f"plan at {setting}: {plan['n_points']} points in {plan['n_segments']} line segments")
    for i, t in enumerate(plan["targets"], 1):
        print(
            f"  target {i}: {t['distance_m']:g} m, {t['width_m']:g} x {t['height_m']:g} m, yaw "
            f"{t['yaw_deg']:g} deg, pitch {t['pitch_deg']:g} deg: {t['n_points']} points on "
            f"{t['n_lines']} lines"
        )
    print("  expected standard errors (Cramer-Rao bound) at the assumed noise:")
    for s, label, scale, unit in (
        ("r", "range", MM, "mm"),
        ("phi", "phi", ARCSEC, "arcsec"),
        ("lam", "lam", ARCSEC, "arcsec"),
    ):
        q = plan["sources"][s]
        se, idf = q["se"], q["identified"]
        rel = se["sigma"] / q["sigma"] if se["sigma"] is not None else math.inf
        verdict = "identified" if idf["sigma"] else "NOT identified"
        if rel > 1e3:
            print(f"    {label:6} sigma: SE more than 1000 times sigma: NOT identified")
        else:
            print(
                f"    {label:6} sigma: SE {fmt(se['sigma'] / scale, '.2g')} {unit} "
                f"({fmt(100 * rel, '.3g')} %) {verdict}; R: SE {fmt(se['R'], '.2g')}"
                f"{'' if idf['R'] else ' (not identified)'}; H: SE {fmt(se['H'], '.2g')}"
                f"{'' if idf['H'] else ' (not identified)'}"
            )
        if not idf["sigma"]:
            print(f"           {q.get('note', '')}")
    if args.json_out:
        print(f"  written to {args.json_out}")
    return 0
