"""``tlsnoise preview``.

A picture of the scan grid with the region and numbered candidate planes, and their region flags.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import TlsnoiseError
from .options import add_region_options, print_json, region_from_args
from .types import int_at_least

HELP = "a picture of the scan grid with the region and numbered candidate planes, and their region flags"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scan", help="PTX, E57, LAS/LAZ, CSV/TXT or NPZ file")
    p.add_argument("--out", required=True, help="the picture to write (.png)")
    add_region_options(p)
    p.add_argument("--intensity", action="store_true", help="show intensity instead of range")
    p.add_argument(
        "--planes", type=int_at_least(0), default=5, help="candidate planes to look for (default 5)"
    )
    p.add_argument(
        "--min-points", type=int_at_least(3), default=1000, help="smallest candidate plane (default 1000)"
    )
    p.add_argument(
        "--scene",
        action="store_true",
        help="draw the planar patches analyze --scene would use (found on the grid) instead of the "
        "RANSAC candidates",
    )
    p.add_argument("--force", action="store_true", help="replace a picture tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the candidates as JSON")


def run(args: argparse.Namespace) -> int:
    from ..extraction.roi import region_overview
    from ..io import read_scan
    from ..io.transaction import OutputFiles
    from ..report.figures import preview_figure, save_figure

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise TlsnoiseError("expected a picture file ending in .png", path=out, field="out")
    files = OutputFiles([out], force=args.force)  # checked before any work
    scan = read_scan(args.scan, args.scan_index, origin=args.origin)
    region = region_from_args(args)
    search = None
    if args.scene:
        from ..extraction.patches import find_patches

        if not region.is_empty():
            raise TlsnoiseError(
                "--scene finds the patches itself: give no region options with it", field="scene"
            )
        search = find_patches(scan)
    ov = region_overview(
        scan,
        region,
        "intensity" if args.intensity else "range",
        threshold=region.auto_threshold,
        max_planes=args.planes,
        min_points=args.min_points,
        seed=args.seed,
        scene=search,
    )
    title = (
        f"{args.scan}: planar patches numbered (largest first), their cells outlined in white"
        if search is not None
        else f"{args.scan}: candidate planes numbered"
    )
    with files:
        save_figure(preview_figure(ov, title), files.tmp(out), "png")
    cands = [
        {
            "index": i,
            "flags": c.flags(),
            "n_points": c.n_points,
            "n_lines": c.n_lines,
            "median_points_per_line": c.median_points_per_line,
            "normal": list(c.normal),
            "d_m": c.d,
        }
        for i, c in enumerate(ov.candidates, start=1)
    ]
    if search is not None:
        for c, p in zip(cands, search.patches, strict=True):
            c.update(
                flags=f"analyze --scene (patch {c['index']})",
                incidence_deg=list(p.incidence_deg),
                range_m=list(p.range_m),
                rms_m=p.rms_m,
            )
    rejected = search.rejected if search is not None else []
    if args.json:
        print_json({"file": args.scan, "picture": str(out), "candidates": cands, "rejected": rejected})
        return 0
    kind = "planar patch(es)" if search is not None else "candidate plane(s)"
    print(f"{out}: {scan.n_cols} columns x {scan.n_rows} rows, {len(cands)} {kind}")
    for c in cands:
        short = (
            " (lines shorter than the default --min-length 128)" if c["median_points_per_line"] < 128 else ""
        )
        print(
            f"  {c['index']}: {c['n_points']} points on {c['n_lines']} lines, median "
            f"{c['median_points_per_line']:.0f} per line{short}; region: {c['flags']}"
        )
    for r in rejected:
        print(f"  not a target: columns {r['cols'][0]}-{r['cols'][1]}, {r['n_points']} points: {r['reason']}")
    return 0
