"""``tlsnoise report``: regenerate figures and report.html from a result.json."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from ..errors import TlsnoiseError

HELP = "regenerate figures and report.html from a result.json"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a folder written by tlsnoise analyze (or its result.json)")
    p.add_argument(
        "--force", action="store_true", help="replace a report or figures that tlsnoise did not write"
    )
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")


def run(args: argparse.Namespace) -> int:
    from ..model.schema import validate_model
    from ..report import write_report
    from ..report.figures import make_figures
    from ..report.outputs import REPORT_OUTPUTS, load_result, output_folder

    doc = load_result(args.dir)
    folder = Path(args.dir) if Path(args.dir).is_dir() else Path(args.dir).parent
    model = doc.get("model")
    if model is not None:
        validate_model(model, str(folder / "result.json"))
    # the pictures of analyze --scene's patches cannot be drawn again from result.json: kept, and shown
    kept = sorted(
        f for f in (folder / "figures").glob("scene*") if re.fullmatch(r"scene(-\d+)?\.(png|svg)", f.name)
    )
    out = output_folder(folder, args.force, kept, namespace=REPORT_OUTPUTS)
    with out:
        try:
            figs = make_figures(doc, out.path / "figures", args.svg)
            figs.update({f.stem: {"png": str(f)} for f in kept if f.suffix == ".png"})
            p = out.final(write_report(doc, out.path, model, args.svg, figures=figs))
        except TlsnoiseError:
            raise
        except (KeyError, TypeError, IndexError, ValueError, AttributeError) as exc:
            what = f"field {exc.args[0]!r} missing" if isinstance(exc, KeyError) else "malformed content"
            raise TlsnoiseError(
                f"{what}: this result.json was not written by tlsnoise analyze, or was edited",
                path=folder / "result.json",
            ) from None
    print(f"report: {p}")
    return 0
