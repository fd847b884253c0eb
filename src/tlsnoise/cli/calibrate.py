"""``tlsnoise calibrate``: straight lines of fc, R_FN/tot and r_c against f_laser; predict a setting."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..errors import TlsnoiseError
from .options import fmt, print_json

HELP = "straight lines of fc, R_FN/tot and r_c against f_laser; predict a setting"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "inputs",
        nargs="+",
        help="result.json files (or folders) at different f_laser; with --predict: one calibration file",
    )
    p.add_argument("--out", help="calibration file to write (default calibration.json)")
    p.add_argument("--predict", help="preset key or frequency [Hz] to predict the model at")
    p.add_argument("--force", action="store_true", help="replace output files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    from ..io.atomic import write_json
    from ..pipeline.calibration import calibrate, predict
    from ..presets import get_preset
    from ..report.outputs import load_result

    if args.predict:
        if len(args.inputs) != 1:
            raise TlsnoiseError("--predict takes exactly one calibration file", field="predict")
        from ..io.atomic import read_json

        cal = read_json(args.inputs[0], "a calibration file of tlsnoise calibrate")
        try:
            f = float(args.predict)
        except ValueError:
            f = get_preset(args.predict).f_laser_hz
        if not (math.isfinite(f) and f > 0):
            raise TlsnoiseError(
                f"expected a preset key or a positive frequency in Hz, got {args.predict!r}", field="predict"
            )
        pr = predict(cal, f)
        if args.json:
            print_json(pr)
            return 0
        print(f"prediction at f_laser = {f:.0f} Hz" + (" (extrapolated)" if pr["extrapolated"] else ""))
        for c, q in pr["channels"].items():
            print(
                f"  {c:4} fc = {fmt(q.get('fc_hz'), '.4g')} Hz   "
                f"R_FN/tot = {fmt(q.get('R_fn_tot'), '.1f')} %   "
                f"joint R = {fmt(q.get('R_joint'), '.1f')} %   H = {fmt(q.get('H'), '.3f')}"
            )
        print(f"  r_c = {fmt(pr['r_c'], '.3f')}")
        return 0
    from ..io.transaction import OutputFiles
    from ..report.figures import calibration_figure, save_figure

    out = Path(args.out or "calibration.json")
    figs = {ext: out.with_suffix(f".{ext}") for ext in ("png", "svg")}
    files = OutputFiles([out, *figs.values()], force=args.force)  # checked before any work
    docs = [load_result(p) for p in args.inputs]
    cal = calibrate(docs, [str(p) for p in args.inputs])
    with files:
        write_json(files.tmp(out), cal)
        fig = calibration_figure(cal)
        for ext, p in figs.items():
            save_figure(fig, files.tmp(p), ext)
    fig = {ext: str(p) for ext, p in figs.items()}
    if args.json:
        print_json(cal)
        return 0
    print(f"calibration from {len(docs)} settings written to {out} (figure {fig['png']})")
    for c in ("phi", "lam", "r"):
        ln = cal["channels"][c]["fc_hz"]
        print(
            f"  {c:4} fc [Hz] = {fmt(ln['intercept'], '.4g')} + {fmt(ln['slope'], '.4g')} * f_laser"
            f"  (R^2 {fmt(ln['r2'], '.3f')})"
        )
    ln = cal["r_c"]
    print(
        f"  r_c = {fmt(ln['intercept'], '.4g')} + {fmt(ln['slope'], '.4g')} * f_laser "
        f"(R^2 {fmt(ln['r2'], '.3f')})"
    )
    if "warning" in ln:
        print(f"  note: {ln['warning']}")
    for c, qs in cal.get("sources", {}).items():
        ln = qs["sigma"]
        unit = "m" if c == "r" else "rad"
        if ln["slope"] is None:
            print(f"  source {c}: sigma identified in {ln['n']} setting(s): no line")
            continue
        fit = "" if ln.get("p_line") is None else f", straight line p = {fmt(ln['p_line'], '.2g')}"
        print(
            f"  source {c}: sigma [{unit}] = {fmt(ln['intercept'], '.4g')} + ({fmt(ln['slope'], '.4g')} "
            f"+- {fmt(ln['slope_se'], '.2g')}) * f_laser ({ln['n']} settings, weighted by their SEs{fit})"
        )
    return 0
