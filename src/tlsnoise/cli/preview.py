"""``tlsnoise preview``.

A picture of the scan grid with the region and numbered candidate planes, and their region flags.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import TlsnoiseError
from .options import (
    add_patch_options,
    add_region_options,
    patch_options,
    print_json,
    region_from_args,
    relative_se_text,
)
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
    p.add_argument(
        "--max-patches",
        type=int_at_least(1),
        default=6,
        help="with --scene: the patches analyze --scene would use at most (default 6)",
    )
    add_patch_options(p)
    p.add_argument("--force", action="store_true", help="replace a picture tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the candidates as JSON")


def run(args: argparse.Namespace) -> int:
    from ..extraction.roi import region_overview
    from ..io import read_scan
    from ..io.transaction import OutputFiles
    from ..report.figures import preview_figure, save_figure

    if not args.scene and "max_patches" in getattr(args, "given", {}):
        raise TlsnoiseError(
            "--max-patches chooses among the patches of --scene: give it with --scene", field="max_patches"
        )
    patches = patch_options(args)
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise TlsnoiseError("expected a picture file ending in .png", path=out, field="out")
    files = OutputFiles([out], force=args.force)  # checked before any work
    scan = read_scan(args.scan, args.scan_index, origin=args.origin, columns=args.columns)
    region = region_from_args(args)
    search = choice = None
    if args.scene:
        from ..extraction.patches import find_patches

        if not region.is_empty():
            raise TlsnoiseError(
                "--scene finds the patches itself: give no region options with it", field="scene"
            )
        search = find_patches(scan, patches)
        if search.patches:
            from ..extraction.target import PolarPrior
            from ..noise.sources.choice import choose_patches

            pr = PolarPrior()
            choice = choose_patches(
                [(scan, p) for p in search.patches],
                {"r": pr.range_a, "phi": pr.phi, "lam": pr.lam},
                args.max_patches,
            )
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
        f"{args.scan}: planar patches numbered (largest first), their cells outlined in white; "
        "analyze --scene would use the red ones"
        if search is not None
        else f"{args.scan}: candidate planes numbered"
    )
    with files:
        chosen = None if choice is None else [k in choice.chosen for k in range(len(ov.candidates))]
        save_figure(preview_figure(ov, title, chosen=chosen), files.tmp(out), "png")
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
        for k, (c, p) in enumerate(zip(cands, search.patches, strict=True)):
            c.update(
                flags=f"analyze --scene (patch {c['index']})",
                incidence_deg=list(p.incidence_deg),
                range_m=list(p.range_m),
                rms_m=p.rms_m,
            )
            if choice is not None:
                c.update(
                    chosen=k in choice.chosen,
                    order=choice.chosen.index(k) + 1 if k in choice.chosen else None,
                    identifies_alone=choice.alone[k],
                    information_gain=choice.gain[k],
                    reason=choice.reasons.get(k),
                )
    rejected = search.rejected if search is not None else []
    if args.json:
        extra = {} if choice is None else {"crb_relative_se": choice.se}
        print_json(
            {"file": args.scan, "picture": str(out), "candidates": cands, "rejected": rejected, **extra}
        )
        return 0
    kind = "planar patch(es)" if search is not None else "candidate plane(s)"
    print(f"{out}: {scan.n_cols} columns x {scan.n_rows} rows, {len(cands)} {kind}")
    for c in cands:
        short = (
            " (lines shorter than 32 points: too short for the source model's series)"
            if c["median_points_per_line"] < 32
            else ""
        )
        print(
            f"  {c['index']}: {c['n_points']} points on {c['n_lines']} lines, median "
            f"{c['median_points_per_line']:.0f} per line{short}; region: {c['flags']}"
        )
        if c.get("identifies_alone") is not None:
            names = {"r": "range", "phi": "phi", "lam": "lam"}
            alone = [names[s] for s, v in c["identifies_alone"].items() if v]
            what = f"alone it identifies {', '.join(alone)}" if alone else "alone it identifies no sigma"
            use = (
                f"chosen {_ordinal(c['order'])} (lowers the sum of log relative SEs of the sigmas by "
                f"{c['information_gain']:.2f})"
                if c["chosen"]
                else f"not chosen: {c['reason']}"
            )
            print(f"     {use}; {what}")
    if choice is not None:
        se = ", ".join(
            f"{n} {relative_se_text(choice.se[s])}"
            for s, n in (("r", "range"), ("phi", "phi"), ("lam", "lam"))
        )
        print(
            f"  with the chosen patches, at the default prior (0.3 mm, 2 arcsec; R 0.5, H 0.9): "
            f"relative Cramer-Rao SE of the sigmas {se} (above 30 %: not identified)"
        )
    for r in rejected:
        print(f"  not a target: columns {r['cols'][0]}-{r['cols'][1]}, {r['n_points']} points: {r['reason']}")
    return 0


def _ordinal(k: int) -> str:
    return f"{k}{'st' if k == 1 else 'nd' if k == 2 else 'rd' if k == 3 else 'th'}"
