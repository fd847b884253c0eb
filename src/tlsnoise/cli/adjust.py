"""``tlsnoise adjust``: plane fit with the fully populated VCM next to the diagonal one."""

from __future__ import annotations

import argparse

from .options import add_region_options, load_stochastic_model, print_json, region_from_args

HELP = "plane fit with the fully populated VCM next to the diagonal one"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scan", help="scan of the target")
    p.add_argument("--model", required=True, help="model.json (tlsnoise analyze): the prior and the VCM")
    add_region_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    from ..adjustment.weighted import weighted_plane_fit
    from ..io import read_scan

    model = load_stochastic_model(args.model, need=("r", "phi", "lam"), command="tlsnoise adjust")
    scan = read_scan(args.scan, args.scan_index, origin=args.origin, columns=args.columns)
    res = weighted_plane_fit(scan, model, region_from_args(args), seed=args.seed)
    d = res.to_dict()
    if args.json:
        print_json(d)
        return 0
    print(f"{args.scan}: {d['n_points']} points on {d['n_lines']} lines")
    for name in ("full", "diagonal"):
        f = d[name]
        print(
            f"  {name:8} VCM: normal ({', '.join(f'{v:.7f}' for v in f['normal'])}), d = {f['d']:.6f} m, "
            f"sd(d) = {1e3 * f['sd_d']:.4f} mm"
        )
    r = d["precision_ratio"]
    print(
        f"  sd(full) / sd(diagonal): distance {r['d']:.2f}, tilt {r['tilt']:.2f} "
        "(how much the diagonal model overstates the precision)"
    )
    return 0
