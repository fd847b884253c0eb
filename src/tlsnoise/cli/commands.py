"""The verbs of the ``tlsnoise`` command.  Each is a pair ``(register(parser), run(args))``."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from ..errors import TlsnoiseError
from ..io.atomic import dumps
from ..units import ARCSEC, DEG, MM


def _print_json(obj: Any) -> None:
    sys.stdout.write(dumps(obj) + "\n")


def _fmt(v: Any, spec: str = ".6g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) else str(v)


# --------------------------------------------------------------------------------------- info
def _info_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scan", help="PTX, E57, LAS/LAZ, CSV/TXT or NPZ file")
    p.add_argument("--json", action="store_true", help="print JSON")


def _info(args: argparse.Namespace) -> int:
    from ..io import read_scans
    from ..scan import summarize

    scans = read_scans(args.scan)
    infos = [summarize(s) for s in scans]
    if args.json:
        _print_json({"file": args.scan, "n_scans": len(infos), "scans": infos})
        return 0
    print(f"{args.scan}: {len(infos)} scan(s), format {infos[0]['format']}")
    for s in infos:
        print(
            f"  scan {s['index']}: {s['n_cols']} columns (lines) x {s['n_rows']} rows, "
            f"{s['n_valid']} valid of {s['n_cells']} cells"
        )
        print(
            f"    angular step: vertical {_fmt(math.degrees(s['vertical_step_rad']), '.5f')} deg, "
            f"horizontal {_fmt(math.degrees(s['horizontal_step_rad']), '.5f')} deg"
        )
        print(f"    range: {_fmt(s['range_min_m'], '.3f')} .. {_fmt(s['range_max_m'], '.3f')} m")
        print(f"    likely preset: {_fmt(s['likely_preset'])}  f_laser: {_fmt(s['f_laser_hz'], '.0f')} Hz")
        if s["time_span_s"] is not None:
            print(f"    time span: {s['time_span_s']:.6g} s ({s['time_source']})")
        for n in s["notes"]:
            print(f"    note: {n}")
    return 0


# ----------------------------------------------------------------------------------- simulate
def add_simulation_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("panel and scanner")
    g.add_argument("--preset", default="SH", help="resolution preset (EH, UH, SH, H; default SH)")
    g.add_argument("--f-laser", type=float, default=None, help="laser measuring frequency [Hz]")
    g.add_argument("--width", type=float, default=0.5, help="panel width [m] (default 0.5)")
    g.add_argument("--height", type=float, default=0.5, help="panel height [m] (default 0.5)")
    g.add_argument("--distance", type=float, default=5.0, help="distance to the panel [m] (default 5)")
    g.add_argument("--yaw", type=float, default=0.0, help="tilt about the vertical axis [deg]")
    g.add_argument("--pitch", type=float, default=0.0, help="tilt about the horizontal axis [deg]")
    n = p.add_argument_group("noise: sigma (sqrt(R) FN + sqrt(1-R) WN) per channel")
    n.add_argument("--sigma-range", type=float, default=0.3, help="range sd [mm] (default 0.3)")
    n.add_argument("--sigma-angle", type=float, default=2.0, help="angle sd [arcsec] (default 2)")
    n.add_argument("--sigma-phi", type=float, default=None, help="vertical-angle sd [arcsec]")
    n.add_argument("--sigma-lam", type=float, default=None, help="horizontal-angle sd [arcsec]")
    n.add_argument("--R-range", type=float, default=0.5, help="FN share of the range noise (0..1)")
    n.add_argument("--R-phi", type=float, default=0.6, help="FN share of the phi noise (0..1)")
    n.add_argument("--R-lam", type=float, default=0.55, help="FN share of the lam noise (0..1)")
    n.add_argument("--H", type=float, default=0.95, help="Hurst exponent of the fGn part")
    n.add_argument("--d", type=float, default=None, help="use power-law FN with this d instead")
    n.add_argument("--rho", type=float, default=0.0, help="correlation of the phi/lam FN parts")
    o = p.add_argument_group("outliers and output")
    o.add_argument(
        "--outlier-radius",
        type=float,
        default=0.0,
        help="radius of the overexposed disc in the panel centre [m] (0 = none)",
    )
    o.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def scenario_from_args(args: argparse.Namespace) -> Any:
    from ..simulation import ChannelNoise, PanelScenario

    s_phi = args.sigma_angle if args.sigma_phi is None else args.sigma_phi
    s_lam = args.sigma_angle if args.sigma_lam is None else args.sigma_lam
    noise = {
        "r": ChannelNoise(args.sigma_range * MM, args.R_range, args.H, args.d),
        "phi": ChannelNoise(s_phi * ARCSEC, args.R_phi, args.H, args.d),
        "lam": ChannelNoise(s_lam * ARCSEC, args.R_lam, args.H, args.d),
    }
    return PanelScenario(
        preset=None if args.f_laser is not None else args.preset,
        f_laser_hz=args.f_laser,
        width=args.width,
        height=args.height,
        distance=args.distance,
        yaw=args.yaw * DEG,
        pitch=args.pitch * DEG,
        noise=noise,
        rho_phi_lam=args.rho,
        outlier_radius=args.outlier_radius,
        seed=args.seed,
    )


def _sim_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output prefix (writes PREFIX.ptx, .npz, .truth.json)")
    add_simulation_options(p)
    p.add_argument("--precision", type=int, default=6, help="decimals in the PTX file (default 6)")
    p.add_argument("--json", action="store_true", help="print the truth as JSON")


def _simulate(args: argparse.Namespace) -> int:
    from ..simulation import simulate_panel, write_simulation

    sim = simulate_panel(scenario_from_args(args))
    paths = write_simulation(sim, args.out, precision=args.precision)
    if args.json:
        _print_json({**sim.truth, "files": {k: str(v) for k, v in paths.items()}})
    else:
        t = sim.truth
        print(
            f"simulated {t['grid']['n_cols']} lines x {t['grid']['n_rows']} rows, "
            f"{t['n_valid']} points on the panel, {t['n_outliers']} outliers"
        )
        for k, v in paths.items():
            print(f"  {k}: {v}")
    return 0


# --------------------------------------------------------------------------------------- demo
def _demo_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="tlsnoise-demo", help="output folder (default ./tlsnoise-demo)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _demo(args: argparse.Namespace) -> int:
    from ..demo import run_demo

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise TlsnoiseError("exists and is not a folder", path=out)
    summary = run_demo(out)
    if args.json:
        _print_json(summary)
    else:
        print(summary["text"])
    return 0


COMMANDS = {
    "info": (_info_args, _info),
    "simulate": (_sim_args, _simulate),
    "demo": (_demo_args, _demo),
}
HELP = {
    "info": "describe a scan file: format, grid, valid points, steps, ranges, preset, time",
    "simulate": "write a simulated scan of a planar panel (PTX + NPZ + truth JSON)",
    "demo": "run the whole pipeline on a bundled, seeded simulated scan",
}


# ------------------------------------------------------------------------------------- series
def _series_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="text/CSV (one column per channel, optional header) or .npy")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--f-laser", type=float, default=None, help="laser measuring frequency [Hz]")
    g.add_argument("--preset", default=None, help="preset giving f_laser (EH, UH, SH, H)")
    p.add_argument(
        "--detrend",
        choices=["constant", "linear"],
        default="constant",
        help="remove the mean (default) or a straight line first",
    )
    p.add_argument("--zero-phase", action="store_true", help="zero-phase Butterworth (filtfilt)")
    p.add_argument("--debiased", action="store_true", help="debiased Whittle for the fGn fits")
    p.add_argument("--json", action="store_true", help="print JSON")


def _series(args: argparse.Namespace) -> int:
    from ..io.series import read_series
    from ..noise.characterize import characterize
    from ..presets import resolve_f_laser
    from ..residuals import detrend

    cols = read_series(args.file)
    f_laser = resolve_f_laser(args.preset, args.f_laser)
    series = {k: detrend(v, args.detrend, name=k) for k, v in cols.items()}
    res = characterize(series, f_laser, zero_phase=args.zero_phase, debiased=args.debiased)
    out = res.to_json(0)
    out["file"] = args.file
    out["f_laser_hz"] = f_laser
    if args.json:
        _print_json(out)
        return 0
    print(f"{args.file}: {len(cols)} channel(s)" + (f", f_laser {f_laser:.0f} Hz" if f_laser else ""))
    for name, ch in out["channels"].items():
        pa, jf, jp = ch["paper"], ch["joint_wn_fgn"], ch["joint_wn_powerlaw"]
        print(f"\n[{name}]  n = {ch['n']}  best model (BIC): {ch['best_model']}")
        print(
            f"  paper (Butterworth):  R_FN/tot = {_fmt(pa['R_fn_tot'], '.1f')} %  "
            f"fc = {_fmt(pa['fc_cycles_per_sample'], '.4g')} cyc/sample"
            + (f" = {_fmt(pa['fc_hz'], '.4g')} Hz" if pa["fc_hz"] is not None else "")
            + f"  raw slope {_fmt(pa['alpha_raw'], '.3f')}"
            + (f"  flags: {', '.join(pa['flags'])}" if pa["flags"] else "")
        )
        print(
            f"  joint WN + fGn:       R = {_fmt(jf['R_fn_tot'], '.1f')} +- {_fmt(jf['R_se'], '.1f')} %"
            f"  H = {_fmt(jf['H'], '.3f')} +- {_fmt(jf['H_se'], '.3f')}"
            + (f"  flags: {', '.join(jf['flags'])}" if jf["flags"] else "")
        )
        print(
            f"  joint WN + power law: R = {_fmt(jp['R_fn_tot'], '.1f')} +- {_fmt(jp['R_se'], '.1f')} %"
            f"  d = {_fmt(jp['d'], '.3f')} +- {_fmt(jp['d_se'], '.3f')}"
            + (f"  flags: {', '.join(jp['flags'])}" if jp["flags"] else "")
        )
        wf, wp = ch["whittle_fgn"], ch["whittle_powerlaw"]
        print(
            f"  fGn alone: H = {_fmt(wf['H'], '.3f')} +- {_fmt(wf['H_se'], '.3f')}   "
            f"power law alone: d = {_fmt(wp['d'], '.3f')} +- {_fmt(wp['d_se'], '.3f')} "
            f"(alpha {_fmt(wp['alpha'], '.3f')})"
        )
    for pair, c in out.get("cross", {}).items():
        print(
            f"\n[{pair}]  r_c = {_fmt(c['r_c'], '.3f')}  sigma^2 = {_fmt(c['sigma2'], '.4g')}  "
            f"lag-0 correlation = {_fmt(c['corr0'], '.3f')}"
            + (f"  flags: {', '.join(c['flags'])}" if c["flags"] else "")
        )
    return 0


COMMANDS["series"] = (_series_args, _series)
HELP["series"] = "characterise residual series you already have (one column per channel)"
