"""``tlsnoise campaign``.

Analyse several settings (scans at several laser frequencies) in one run: Table 2 and Fig. 5.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..units import ARCSEC, MM
from .options import fmt, print_json
from .types import int_at_least, scheduler_address

HELP = "analyse several settings (scans at several laser frequencies) in one run: Table 2 and Fig. 5"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="campaign file (TOML: [options] and [[setting]] tables; see docs/guide.md)")
    p.add_argument(
        "--out", required=True, help="output folder: one analysis folder per setting, campaign.html"
    )
    p.add_argument(
        "--executor",
        choices=["processes", "serial", "dask"],
        default="processes",
        help="where the settings run, one task each (default processes)",
    )
    p.add_argument("--workers", type=int_at_least(1), help="processes or Dask workers (default: CPUs)")
    p.add_argument(
        "--scheduler",
        type=scheduler_address,
        help="address of a running Dask scheduler, tcp://HOST:PORT (with --executor dask)",
    )
    p.add_argument("--force", action="store_true", help="replace files in --out that tlsnoise did not write")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print campaign.json to stdout")


def run(args: argparse.Namespace) -> int:
    from ..pipeline.campaign import read_campaign, run_campaign

    if args.scheduler:
        from ..pipeline.analysis import resolve_executor
        from ..pipeline.executors import check_scheduler

        resolve_executor(args.executor, 0, args.scheduler)
        check_scheduler(args.scheduler)  # before any work
    camp = read_campaign(args.file)
    doc = run_campaign(
        camp,
        args.out,
        executor=args.executor,
        workers=args.workers,
        scheduler=args.scheduler,
        force=args.force,
        command=args.argv,
    )
    if args.json:
        print_json(doc)
        return 0
    n_new = sum(not s["reused"] for s in doc["settings"])
    print(
        f"{args.file}: {len(doc['settings'])} settings ({n_new} analysed, "
        f"{len(doc['settings']) - n_new} reused unchanged) -> {args.out}"
    )
    print("  noise of the observations (source model; n.i.: not identified by the setting's targets):")
    print(
        f"  {'setting':10} {'f_laser [kHz]':>13} {'range [mm]':>16} {'phi [arcsec]':>16} {'lam [arcsec]':>16}"
    )
    for s in doc["settings"]:
        cells = []
        for c, scale in (("r", 1 / MM), ("phi", 1 / ARCSEC), ("lam", 1 / ARCSEC)):
            p = s["sources"].get(c) or {}
            if not (p.get("identified") or {}).get("sigma"):
                cells.append("n.i.")
            else:
                cells.append(f"{p['sigma'] * scale:.3g} +- {p['se']['sigma'] * scale:.1g}")
        print(f"  {s['name']:10} {s['f_laser_hz'] / 1e3:13.1f} {cells[0]:>16} {cells[1]:>16} {cells[2]:>16}")
    cal = doc.get("calibration")
    if cal is not None:
        for c in ("phi", "lam"):
            ln = cal["channels"][c]["fc_hz"]
            print(
                f"  {c} fc [Hz] = {fmt(ln['intercept'], '.4g')} + {fmt(ln['slope'], '.4g')} * f_laser"
                f"  (R^2 {fmt(ln['r2'], '.3f')}, {ln['n']} settings)"
            )
        if "warning" in cal["r_c"]:
            print(f"  note: {cal['r_c']['warning']}")
    for n in doc["notes"]:
        print(f"  note: {n}")
    print(f"  report: {Path(args.out) / 'campaign.html'}")
    return 0
