"""``tlsnoise simulate``: write a simulated scan of a planar panel (PTX + NPZ + truth JSON)."""

from __future__ import annotations

import argparse

from .options import add_simulation_options, print_json, scenario_from_args
from .types import int_at_least

HELP = "write a simulated scan of a planar panel (PTX + NPZ + truth JSON)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output prefix (writes PREFIX.ptx, .npz, .truth.json)")
    add_simulation_options(p)
    p.add_argument(
        "--precision", type=int_at_least(0, 12), default=6, help="decimals in the PTX file (default 6)"
    )
    p.add_argument("--force", action="store_true", help="replace output files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the truth as JSON")


def run(args: argparse.Namespace) -> int:
    from ..simulation import simulate_panel, write_simulation

    sim = simulate_panel(scenario_from_args(args))
    paths = write_simulation(sim, args.out, precision=args.precision, force=args.force)
    if args.json:
        print_json({**sim.truth, "files": {k: str(v) for k, v in paths.items()}})
    else:
        t = sim.truth
        print(
            f"simulated {t['grid']['n_cols']} lines x {t['grid']['n_rows']} rows, "
            f"{t['n_valid']} points on the panel, {t['n_outliers']} outliers"
        )
        for k, v in paths.items():
            print(f"  {k}: {v}")
    return 0
