"""``tlsnoise demo``: run the whole pipeline on a bundled, seeded simulated scan."""

from __future__ import annotations

import argparse
from pathlib import Path

from .options import print_json

HELP = "run the whole pipeline on a bundled, seeded simulated scan"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="tlsnoise-demo", help="output folder (default ./tlsnoise-demo)")
    p.add_argument("--force", action="store_true", help="replace files in --out that tlsnoise did not write")
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from ..pipeline.demo import run_demo

    summary = run_demo(Path(args.out), args.argv, force=args.force, svg=args.svg)
    if args.json:
        print_json(summary)
    else:
        print(summary["text"])
    return 0
