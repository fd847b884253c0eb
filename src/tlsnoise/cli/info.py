"""``tlsnoise info``: describe a scan file: format, grid, valid points, steps, ranges, preset, time."""

from __future__ import annotations

import argparse
import math

from .options import COLUMNS_HELP, _columns, fmt, print_json

HELP = "describe a scan file: format, grid, valid points, steps, ranges, preset, time"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scan", help="PTX, E57, LAS/LAZ, CSV/TXT or NPZ file")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--columns", type=_columns, help=COLUMNS_HELP)


def run(args: argparse.Namespace) -> int:
    from ..io import read_scans
    from ..scan import summarize

    scans = read_scans(args.scan, columns=args.columns)
    infos = [summarize(s) for s in scans]
    if args.json:
        print_json({"file": args.scan, "n_scans": len(infos), "scans": infos})
        return 0
    print(f"{args.scan}: {len(infos)} scan(s), format {infos[0]['format']}")
    for s in infos:
        print(
            f"  scan {s['index']}: {s['n_cols']} columns (lines) x {s['n_rows']} rows, "
            f"{s['n_valid']} valid of {s['n_cells']} cells"
        )
        print(
            f"    angular step: vertical {fmt(math.degrees(s['vertical_step_rad']), '.5f')} deg, "
            f"horizontal {fmt(math.degrees(s['horizontal_step_rad']), '.5f')} deg"
        )
        print(f"    range: {fmt(s['range_min_m'], '.3f')} .. {fmt(s['range_max_m'], '.3f')} m")
        if "xyz_min_m" in s:
            lo, hi = s["xyz_min_m"], s["xyz_max_m"]
            print(
                "    extent: "
                + ", ".join(f"{a} {lo[i]:.3f} .. {hi[i]:.3f}" for i, a in enumerate("xyz"))
                + " m"
                "  (--box "
                + ",".join(
                    f"{math.floor(100 * lo[i]) / 100:.2f}:{math.ceil(100 * hi[i]) / 100:.2f}"
                    for i in range(3)
                )
                + ")"
            )
            ph, la = (tuple(math.degrees(v) for v in s[k]) for k in ("phi_range_rad", "lam_range_rad"))
            print(
                f"    angles: phi {ph[0]:.3f} .. {ph[1]:.3f} deg from the zenith, "
                f"lam {la[0]:.3f} .. {la[1]:.3f} deg"
            )
        print(f"    likely preset: {fmt(s['likely_preset'])}  f_laser: {fmt(s['f_laser_hz'], '.0f')} Hz")
        if s["time_span_s"] is not None:
            print(f"    time span: {s['time_span_s']:.6g} s ({s['time_source']})")
        for n in s["notes"]:
            print(f"    note: {n}")
    return 0
