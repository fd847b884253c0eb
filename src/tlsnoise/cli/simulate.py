"""``tlsnoise simulate``: write a simulated scan of a planar panel (PTX + NPZ + truth JSON)."""

from __future__ import annotations

import argparse
import math

from .options import print_json
from .sim_options import add_simulation_options, scenario_from_args
from .types import int_at_least, positive_float

HELP = "write a simulated scan of a planar panel (PTX + NPZ + truth JSON)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output prefix (writes PREFIX.ptx, .npz, .truth.json)")
    add_simulation_options(p)
    sc = p.add_argument_group("a scene instead of a panel")
    sc.add_argument(
        "--scene",
        choices=["room", "hall", "facade"],
        default=None,
        help="several planes in one scan: a room (8 x 6 x 3 m, a pillar), a hall (18 x 12 x 9.5 m) or a "
        "facade (25 m away, recessed windows, the ground); the panel options are then ignored, the "
        "noise options apply",
    )
    sc.add_argument(
        "--window",
        default=None,
        metavar="LAM0:LAM1,PHI0:PHI1",
        help="with --scene: the horizontal and zenith angles scanned [deg] (default: room -20:20,70:125; "
        "hall 18:30,50:105, the front wall at 15.8-18 m, a side wall at 60-71 degrees incidence, floor "
        "and ceiling; facade -10:10,70:95)",
    )
    p.add_argument(
        "--precision", type=int_at_least(0, 12), default=6, help="decimals in the PTX file (default 6)"
    )
    p.add_argument(
        "--ascii",
        type=positive_float,
        metavar="STEP_MM",
        help="also write PREFIX.txt, the scan as Z+F LaserControl exports it (//X Y Z R G B Intensity, "
        "points in scan order, no indices), coordinates rounded to STEP_MM (e.g. 0.1)",
    )
    p.add_argument("--force", action="store_true", help="replace output files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the truth as JSON")


def run(args: argparse.Namespace) -> int:
    from ..simulation import simulate_panel

    if args.scene is not None:
        return run_scene(args)
    if "window" in getattr(args, "given", {}):
        from ..errors import TlsnoiseError

        raise TlsnoiseError(
            "--window is the scanned window of a --scene: give it with --scene", field="window"
        )
    sim = simulate_panel(scenario_from_args(args))
    t = sim.truth
    if t["n_valid"] == 0:
        from ..errors import TlsnoiseError

        step = t["grid"]["step_rad"]
        raise TlsnoiseError(
            f"no point falls on the panel at the angular step of {math.degrees(step):.3g} deg "
            f"(f_laser {t['f_laser_hz']:g} Hz): choose a higher --f-laser (or a --preset), or a larger "
            "or nearer panel (--width, --height, --distance)",
            field="f_laser" if args.f_laser is not None else "panel",
        )
    return _write(
        args,
        sim,
        f"simulated {t['grid']['n_cols']} lines x {t['grid']['n_rows']} rows, "
        f"{t['n_valid']} points on the panel, {t['n_outliers']} outliers",
    )


def _write(args: argparse.Namespace, sim, summary: str) -> int:
    """Write the simulation's files and print the truth (``--json``) or the summary and the files."""
    from ..simulation import write_simulation

    step = None if getattr(args, "ascii", None) is None else args.ascii * 1e-3
    paths = write_simulation(sim, args.out, precision=args.precision, force=args.force, ascii_step=step)
    if args.json:
        print_json({**sim.truth, "files": {k: str(v) for k, v in paths.items()}})
    else:
        print(summary)
        for k, v in paths.items():
            print(f"  {k}: {v}")
    return 0


# what simulate --scene uses: the scene, its window and preset, the noise of the channels (sigma,
# flicker share, H, d), the range's incidence exponent, the seed and the writing options
SCENE_OPTIONS = frozenset(
    {"out", "scene", "window", "preset", "seed", "precision", "force", "json", "range_incidence", "d"}
    | {"sigma_range", "sigma_angle", "sigma_phi", "sigma_lam", "fn_share", "H"}
    | {f"{k}_{c}" for k in ("R", "H") for c in ("range", "phi", "lam")}
)


def run_scene(args: argparse.Namespace) -> int:
    """``simulate --scene``: the scene's scan with the noise options (tlsnoise.simulation.scene)."""
    from ..errors import TlsnoiseError
    from ..simulation.scene import WINDOWS, SceneScenario, simulate_scene
    from .given import refuse_unused
    from .options import channel_noise

    # the panel's options and the ones the scene's simulation does not model are refused, not ignored
    refuse_unused(args, SCENE_OPTIONS, "simulate --scene", "scene")
    if args.window is None:
        lam, phi = WINDOWS[args.scene]
    else:
        try:
            lam, phi = (tuple(float(x) for x in part.split(":")) for part in args.window.split(","))
            if len(lam) != 2 or len(phi) != 2:
                raise ValueError
        except ValueError:
            raise TlsnoiseError(
                f"expected LAM0:LAM1,PHI0:PHI1 in degrees, got {args.window!r}", field="window"
            ) from None
    sc = SceneScenario(
        args.scene,
        args.preset,
        lam,
        phi,
        channel_noise(args, args.d),
        args.range_incidence,
        args.seed,
    )
    sim = simulate_scene(sc)
    g = sim.truth["grid"]
    return _write(
        args,
        sim,
        f"simulated the {args.scene}: {g['n_cols']} lines x {g['n_rows']} rows, "
        f"{sim.truth['n_valid']} points",
    )
