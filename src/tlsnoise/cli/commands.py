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
from .types import (
    finite_float,
    fraction,
    int_at_least,
    nonneg_float,
    open_fraction,
    positive_float,
    scheduler_address,
)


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
    g.add_argument("--f-laser", type=positive_float, default=None, help="laser measuring frequency [Hz]")
    g.add_argument("--width", type=positive_float, default=0.5, help="panel width [m] (default 0.5)")
    g.add_argument("--height", type=positive_float, default=0.5, help="panel height [m] (default 0.5)")
    g.add_argument(
        "--distance", type=positive_float, default=5.0, help="distance to the panel [m] (default 5)"
    )
    g.add_argument("--yaw", type=finite_float, default=0.0, help="tilt about the vertical axis [deg]")
    g.add_argument("--pitch", type=finite_float, default=0.0, help="tilt about the horizontal axis [deg]")
    n = p.add_argument_group("noise: sigma (sqrt(R) FN + sqrt(1-R) WN) per channel")
    n.add_argument("--sigma-range", type=nonneg_float, default=0.3, help="range sd [mm] (default 0.3)")
    n.add_argument("--sigma-angle", type=nonneg_float, default=2.0, help="angle sd [arcsec] (default 2)")
    n.add_argument("--sigma-phi", type=nonneg_float, default=None, help="vertical-angle sd [arcsec]")
    n.add_argument("--sigma-lam", type=nonneg_float, default=None, help="horizontal-angle sd [arcsec]")
    # one naming scheme: --sigma-*, --fn-share-*, --hurst; the first names (--R-*, --H, --d) still work
    for ch, name, default in (("range", "R_range", 0.5), ("phi", "R_phi", 0.6), ("lam", "R_lam", 0.55)):
        n.add_argument(
            f"--fn-share-{ch}",
            f"--R-{ch}",
            dest=name,
            type=finite_float,
            default=default,
            help=f"flicker share of the {ch} noise variance (0..1, default {default})",
        )
    n.add_argument(
        "--hurst", "--H", dest="H", type=open_fraction, default=0.95, help="Hurst exponent of the fGn"
    )
    n.add_argument(
        "--fn-d",
        "--d",
        dest="d",
        type=finite_float,
        default=None,
        help="use power-law FN with this d instead",
    )
    n.add_argument("--rho", type=finite_float, default=0.0, help="correlation of the phi/lam FN parts")
    n.add_argument(
        "--range-incidence",
        type=finite_float,
        default=0.0,
        metavar="KAPPA",
        help="range noise grows as (cos incidence)^-KAPPA (default 0; 1 = Soudarissanane's 1/cos)",
    )
    n.add_argument(
        "--range-intensity",
        type=finite_float,
        default=None,
        metavar="B",
        help="range noise as (I / I_median)^B with a Lambertian intensity 0.43 cos(incidence) "
        "(Wujanz et al.: B < 0)",
    )
    o = p.add_argument_group("outliers and output")
    o.add_argument(
        "--outlier-radius",
        type=nonneg_float,
        default=0.0,
        help="radius of the overexposed disc in the panel centre [m] (0 = none)",
    )
    o.add_argument("--seed", type=int_at_least(0), default=0, help="random seed (default 0)")


def angle_sds(args: argparse.Namespace) -> tuple[float, float]:
    """``--sigma-phi`` and ``--sigma-lam`` [arcsec], each ``--sigma-angle`` when not given."""
    s_phi = args.sigma_angle if args.sigma_phi is None else args.sigma_phi
    s_lam = args.sigma_angle if args.sigma_lam is None else args.sigma_lam
    return s_phi, s_lam


def scenario_from_args(args: argparse.Namespace) -> Any:
    from ..simulation import ChannelNoise, PanelScenario

    s_phi, s_lam = angle_sds(args)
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
        range_incidence_kappa=args.range_incidence,
        range_intensity_b=args.range_intensity or 0.0,
        intensity_lambertian=args.range_intensity is not None,
        outlier_radius=args.outlier_radius,
        seed=args.seed,
    )


def _sim_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output prefix (writes PREFIX.ptx, .npz, .truth.json)")
    add_simulation_options(p)
    p.add_argument(
        "--precision", type=int_at_least(0, 12), default=6, help="decimals in the PTX file (default 6)"
    )
    p.add_argument("--force", action="store_true", help="replace output files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the truth as JSON")


def _simulate(args: argparse.Namespace) -> int:
    from ..simulation import simulate_panel, write_simulation

    sim = simulate_panel(scenario_from_args(args))
    paths = write_simulation(sim, args.out, precision=args.precision, force=args.force)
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
    p.add_argument("--force", action="store_true", help="replace files in --out that tlsnoise did not write")
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _demo(args: argparse.Namespace) -> int:
    from ..pipeline.demo import run_demo

    summary = run_demo(Path(args.out), args.argv, force=args.force, svg=args.svg)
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
    g.add_argument("--f-laser", type=positive_float, default=None, help="laser measuring frequency [Hz]")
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
    import numpy as np

    from ..extraction.residuals import detrend
    from ..io.series import read_series
    from ..noise.adequacy import LR_WHITE_95, series_adequacy
    from ..noise.characterize import characterize
    from ..noise.intervals import edge_bounds
    from ..presets import resolve_f_laser

    cols = read_series(args.file)
    f_laser = resolve_f_laser(args.preset, args.f_laser)
    for k, v in cols.items():
        if v.size < 8:
            raise TlsnoiseError(
                f"only {v.size} samples; expected a series of at least 8", path=args.file, field=k
            )
        if not np.ptp(v) > 0:
            raise TlsnoiseError(
                "the series is constant (no variance): nothing to estimate", path=args.file, field=k
            )
    series = {k: detrend(v, args.detrend, name=k) for k, v in cols.items()}
    res = characterize(series, f_laser, zero_phase=args.zero_phase, debiased=args.debiased)
    # the layout of one line of result.json ("lines"): channels, cross (phi, lam) and r_c
    doc = res.to_json(0)
    cross = doc.get("cross", {}).get("phi,lam")
    n = next(iter(doc["channels"].values()))["n"]
    out = {"file": args.file, "f_laser_hz": f_laser, "n": n, "channels": doc["channels"]}
    for ch in out["channels"].values():
        # the short-line bias correction needs a pooled model of many lines (tlsnoise.noise.bias)
        ch["joint_wn_fgn"]["R_model_corrected"] = None
    out["cross"] = cross
    out["r_c"] = cross["r_c"] if cross else None
    # beyond a line of result.json: the verdict on the model and, where an estimate sits at a bound,
    # its one-sided profile bound
    out["adequacy"] = {k: series_adequacy(ch["joint_wn_fgn"]) for k, ch in out["channels"].items()}
    out["bounds"] = {}
    for k, ch in out["channels"].items():
        jf = ch["joint_wn_fgn"]
        if jf["H"] is None:
            continue
        out["bounds"][k] = edge_bounds(
            series[k],
            jf["R_model"] / 100,
            jf["H"],
            "at_upper_bound" in jf["flags"],
            jf["gof"]["flicker_lr"] if jf["gof"]["flicker_lr"] is not None else math.nan,
        )
    if args.json:
        _print_json(out)
        return 0
    print(f"{args.file}: {len(cols)} channel(s)" + (f", f_laser {f_laser:.0f} Hz" if f_laser else ""))
    for name, ch in out["channels"].items():
        pa, jf, jp = ch["paper"], ch["joint_wn_fgn"], ch["joint_wn_powerlaw"]
        ad, bd = out["adequacy"][name], out["bounds"].get(name, {})
        print(f"\n[{name}]  n = {ch['n']}  best model (BIC): {ch['best_model']}")
        verdict = (
            "white + fGn model adequate" if ad["verdict"] == "adequate" else "white + fGn model NOT adequate"
        )
        print(
            f"  verdict: {verdict} (Milhoj p = {_fmt(ad['milhoj_p'], '.2g')}, low band p = "
            f"{_fmt(ad['low_band_p'], '.2g')})" + "".join(f"; {p_}" for p_ in ad["problems"])
        )
        for a_ in ad["advice"]:
            print(f"  try: {a_}")
        print(
            f"  paper (Butterworth):  R_FN/tot = {_fmt(pa['R_fn_tot'], '.1f')} %  "
            f"fc = {_fmt(pa['fc_cycles_per_sample'], '.4g')} cyc/sample"
            + (f" = {_fmt(pa['fc_hz'], '.4g')} Hz" if pa["fc_hz"] is not None else "")
            + f"  raw slope {_fmt(pa['alpha_raw'], '.3f')}"
            + (f"  flags: {', '.join(pa['flags'])}" if pa["flags"] else "")
        )
        if "R_upper" in bd:
            ub = bd["R_upper"]["bound"]
            print(
                f"  joint WN + fGn:       no flicker detected (likelihood ratio against white noise "
                f"{_fmt(jf['gof']['flicker_lr'], '.2f')} < {LR_WHITE_95}): "
                + (f"R <= {100 * ub:.1f} % (95 %, profile likelihood)" if ub is not None else "R not bounded")
                + "; H not estimated"
            )
        elif "H_lower" in bd:
            lb = bd["H_lower"]["bound"]
            print(
                f"  joint WN + fGn:       R = {_fmt(jf['R_fn_tot'], '.1f')} +- {_fmt(jf['R_se'], '.1f')} %"
                f"  H at the upper bound {jf['H']:.2f}: "
                + (f"H >= {lb:.3f} (95 %, profile likelihood)" if lb is not None else "H not bounded")
            )
        else:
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
    if cross is not None:
        c = cross
        print(
            f"\n[phi,lam]  r_c = {_fmt(c['r_c'], '.3f')}  sigma^2 = {_fmt(c['sigma2'], '.4g')}  "
            f"lag-0 correlation = {_fmt(c['corr0'], '.3f')}"
            + (f"  flags: {', '.join(c['flags'])}" if c["flags"] else "")
        )
    return 0


COMMANDS["series"] = (_series_args, _series)
HELP["series"] = "characterise residual series you already have (one column per channel)"


# ------------------------------------------------------------------------------------ analyze
def _pair(text: str, name: str, cast=float) -> tuple:
    try:
        a, b = text.split(":")
        return (cast(a), cast(b))
    except ValueError:
        raise TlsnoiseError(f"expected LOW:HIGH, got {text!r}", field=name) from None


def _origin(text: str) -> tuple:
    from ..io.checks import parse_origin

    try:
        return tuple(parse_origin(text))
    except TlsnoiseError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None


def _box(text: str) -> tuple:
    parts = text.split(",")
    if len(parts) != 3:
        raise TlsnoiseError(f"expected XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX, got {text!r}", field="box")
    return tuple(_pair(p, "box") for p in parts)


def add_analysis_options(p: argparse.ArgumentParser) -> None:
    """The options of analyze (and of deform, which estimates a model from each epoch)."""
    add_region_options(p)
    add_estimation_options(p)


def add_region_options(p: argparse.ArgumentParser) -> None:
    """Where the target is: the options every command that fits a plane takes."""
    r = p.add_argument_group("region of interest (all given criteria must hold)")
    r.add_argument("--scan-index", type=int_at_least(0), default=0, help="scan number in a multi-scan file")
    r.add_argument("--cols", help="column window START:STOP (0-based, stop excluded)")
    r.add_argument("--rows", help="row window START:STOP")
    r.add_argument("--lam", help="horizontal-angle window LO:HI [deg]")
    r.add_argument("--phi", help="vertical-angle window LO:HI [deg, from the zenith]")
    r.add_argument("--box", help="xyz box XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX [m, scanner frame]")
    r.add_argument("--auto-plane", action="store_true", help="keep only the largest plane (RANSAC)")
    r.add_argument(
        "--origin",
        type=_origin,
        help="scanner position X,Y,Z [m] in the file's coordinates (for georeferenced LAS/CSV)",
    )
    r.add_argument(
        "--auto-threshold", type=positive_float, default=5.0, help="RANSAC distance threshold [mm]"
    )
    r.add_argument("--seed", type=int_at_least(0), default=0, help="seed of LMedS (default 0)")


def add_estimation_options(p: argparse.ArgumentParser) -> None:
    """How the noise is estimated: prior model, series, estimators, execution."""
    s = p.add_argument_group("instrument and prior model")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--preset", help="resolution preset (EH, UH, SH, H) giving f_laser")
    g.add_argument("--f-laser", type=positive_float, help="laser measuring frequency [Hz]")
    s.add_argument(
        "--sigma-range", type=positive_float, default=0.3, help="prior range sd a [mm] (default 0.3)"
    )
    s.add_argument("--sigma-range-ppm", type=nonneg_float, default=0.0, help="prior range sd b [ppm of r]")
    s.add_argument(
        "--sigma-angle", type=positive_float, default=2.0, help="prior angle sd [arcsec] (default 2)"
    )
    s.add_argument("--sigma-phi", type=positive_float, help="prior vertical-angle sd [arcsec]")
    s.add_argument("--sigma-lam", type=positive_float, help="prior horizontal-angle sd [arcsec]")
    s.add_argument(
        "--rescale-prior",
        action="store_true",
        help="estimate the prior's scale (sigma0 of a first plane fit) and refit with every prior "
        "sd times it; recorded in result.json (options.prior_rescale)",
    )
    s.add_argument(
        "--observations",
        choices=["polar", "cartesian"],
        default="polar",
        help="fit polar (default) or Cartesian observations",
    )
    a = p.add_argument_group("series and estimators")
    a.add_argument("--gaps", choices=["split", "concat"], default="split", help="gap policy (default split)")
    a.add_argument("--min-length", type=int_at_least(8), default=128, help="shortest series (default 128)")
    a.add_argument(
        "--detrend",
        choices=["constant", "linear"],
        default="constant",
        help="remove each series' mean (default) or its least-squares straight line before the "
        "estimators (a trend along the line would otherwise pass for flicker noise)",
    )
    a.add_argument(
        "--paper-method",
        choices=["time", "frequency"],
        default="time",
        help="Butterworth search on the series (default) or on the periodogram",
    )
    a.add_argument("--zero-phase", action="store_true", help="zero-phase Butterworth filter")
    a.add_argument("--debiased", action="store_true", help="debiased Whittle for the fGn fits")
    x = p.add_argument_group("execution")
    x.add_argument(
        "--executor",
        choices=["auto", "serial", "processes", "dask"],
        default="auto",
        help="where the per-line analysis runs (default auto: processes above 2 M samples, else serial)",
    )
    x.add_argument(
        "--scheduler",
        type=scheduler_address,
        help="address of a running Dask scheduler, tcp://HOST:PORT (with --executor dask)",
    )
    x.add_argument(
        "--chunk-lines",
        type=int_at_least(1),
        help="lines per task (default: about a million samples per task)",
    )


def estimation_options_given(args: argparse.Namespace) -> list[str]:
    """The estimation options of ``args`` that differ from their defaults, as ``--flag`` names."""
    q = argparse.ArgumentParser(add_help=False)
    add_estimation_options(q)
    defaults = vars(q.parse_args([]))
    return ["--" + k.replace("_", "-") for k, v in defaults.items() if getattr(args, k, v) != v]


def region_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~tlsnoise.extraction.roi.Region` of the region options (units converted here)."""
    from ..extraction.roi import Region

    return Region(
        cols=_pair(args.cols, "cols", int) if args.cols else None,
        rows=_pair(args.rows, "rows", int) if args.rows else None,
        lam=tuple(v * DEG for v in _pair(args.lam, "lam")) if args.lam else None,
        phi=tuple(v * DEG for v in _pair(args.phi, "phi")) if args.phi else None,
        box=_box(args.box) if args.box else None,
        auto_plane=args.auto_plane,
        auto_threshold=args.auto_threshold * MM,
    )


def analysis_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    from ..extraction.target import PolarPrior
    from ..presets import resolve_f_laser

    region = region_from_args(args)
    if args.scheduler:
        from ..pipeline.analysis import resolve_executor
        from ..pipeline.executors import check_scheduler

        resolve_executor(args.executor, 0, args.scheduler)
        check_scheduler(args.scheduler)  # before any work
    s_phi, s_lam = angle_sds(args)
    prior = PolarPrior(args.sigma_range * MM, args.sigma_range_ppm * 1e-6, s_phi * ARCSEC, s_lam * ARCSEC)
    return {
        "region": region,
        "prior": prior,
        "f_laser": resolve_f_laser(args.preset, args.f_laser),
        "gaps": args.gaps,
        "min_length": args.min_length,
        "detrend": args.detrend,
        "observations": args.observations,
        "seed": args.seed,
        "paper_method": args.paper_method,
        "zero_phase": args.zero_phase,
        "debiased": args.debiased,
        "rescale_prior": args.rescale_prior,
        "executor": args.executor,
        "scheduler": args.scheduler,
        "chunk_lines": args.chunk_lines,
        "origin": args.origin,
    }


def progress_reporter(quiet: bool) -> Any:
    """Bars on a terminal (tqdm), nothing in logs, pipes or with ``--quiet``."""
    from ..progress import Reporter, TqdmReporter

    return TqdmReporter() if (not quiet and sys.stderr.isatty()) else Reporter()


def _analyze_args(p: argparse.ArgumentParser) -> None:
    from ..noise.sources import RANGE_MODELS

    p.add_argument(
        "scan",
        nargs="*",
        help="PTX, E57, LAS/LAZ, CSV/TXT or NPZ scan(s) of planar targets: one plane per scan, one "
        "instrument noise model for all (same laser measuring frequency)",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--targets",
        help="TOML file of targets ([[target]] tables: scan, name, cols, rows, lam, phi, box, "
        "scan_index), for several planes in one scan or a region per scan",
    )
    p.add_argument(
        "--range-model",
        choices=["auto", *RANGE_MODELS],
        default="auto",
        help="range noise against incidence angle and intensity (default auto: chosen by BIC)",
    )
    add_analysis_options(p)
    p.add_argument("--force", action="store_true", help="replace files in --out that tlsnoise did not write")
    p.add_argument("--no-report", action="store_true", help="skip figures and report.html")
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print result.json to stdout too")


def target_specs(args: argparse.Namespace, region: Any) -> list[Any]:
    """The targets of ``analyze``: each SCAN with the command line's region, then the targets file's."""
    from ..pipeline.analysis import TargetSpec
    from ..pipeline.targets import read_targets

    specs = [TargetSpec(str(s), region, args.scan_index) for s in args.scan]
    if args.targets:
        specs += read_targets(args.targets)
    if not specs:
        raise TlsnoiseError("give one or more scans or --targets FILE", field="scan")
    return specs


def _print_sources(res: Any) -> None:
    """The noise of the observations: the verdict per source first, numbers only where identified."""
    fit = res.sources
    n_t = len(res.to_targets())
    if fit is None:
        print(f"  noise of the observations: no source fit ({res.source_error})")
        return
    print(
        f"  noise of the observations (source model, {fit.n_points} points of {n_t} target(s), "
        f"{fit.n_segments} segments):"
    )
    for s, label in (("r", "range"), ("phi", "phi"), ("lam", "lam")):
        p = fit.params[s]
        idf = p["identified"]
        if not idf["sigma"]:
            print(f"    {label:6} {p.get('note', 'not identified')}; the VCM uses the prior")
            continue
        if s == "r":
            sig = f"{p['sigma'] / MM:.4g} +- {p['se']['sigma'] / MM:.2g} mm"
        else:
            sig = f"{p['sigma'] / ARCSEC:.4g} +- {p['se']['sigma'] / ARCSEC:.2g} arcsec"
        if "flicker" in p:
            R = "no flicker detected (white noise)"
        elif idf["R"]:
            R = f"R = {100 * p['R']:.1f} +- {100 * p['se']['R']:.1f} %"
        else:
            R = "R not identified"
        H = f"H = {p['H']:.3f} +- {p['se']['H']:.3f}" if idf["H"] else "H not identified"
        print(f"    {label:6} sigma = {sig}, {R}, {H}")
    if fit.cross is not None and fit.cross["identified"]["rho"]:
        print(f"    rho (phi, lam flicker) = {fit.cross['rho']:.3f} +- {fit.cross['se']['rho']:.3f}")
    rm = fit.range_model
    if rm["kind"] != "constant":
        print(
            f"    range model {rm['kind']}: kappa = {rm['kappa']:.3f}, b = {rm['b']:.3f} "
            "(sigma_r at normal incidence)"
        )


def _analyze(args: argparse.Namespace) -> int:
    from ..pipeline.analysis import analyze_file, analyze_targets
    from ..report.outputs import output_folder, write_output_files

    kw = analysis_kwargs(args)
    specs = target_specs(args, kw["region"])
    folder = output_folder(args.out, args.force, [t.path for t in specs])  # checked before any work
    from ..progress import reporter

    prog = reporter()
    with folder:
        if len(specs) == 1 and not args.targets:
            res = analyze_file(
                specs[0].path, args.scan_index, progress=prog, range_model=args.range_model, **kw
            )
        else:
            kw.pop("region")
            res = analyze_targets(specs, progress=prog, range_model=args.range_model, **kw)
        prog("write")
        paths = write_output_files(
            res,
            folder.path,
            ", ".join(t.path for t in specs),
            args.argv,
            figures=not args.no_report,
            svg=args.svg,
        )
    paths = {k: folder.final(v) for k, v in paths.items()}
    prog.close()
    if args.json:
        sys.stdout.write(paths["result"].read_text())
        return 0
    doc = res.summary()
    ser = res.series.summary()
    print(
        f"{specs[0].path}: {res.plane.n_points} points on the plane, {res.plane.n_outliers} outliers, "
        f"{len(res.series.segments)} residual series from {ser['n_lines_used']} of {ser['n_lines']} lines "
        f"(median length {ser['length_median']:.0f}), sigma0 = {res.plane.fit.sigma0:.3f}"
    )
    pc = res.plane.prior_check()
    rs = res.options.get("prior_rescale")
    if rs:
        g, u = rs["prior_given"], rs["prior_used"]
        print(
            f"  prior rescaled by sigma0 = {rs['factor']:.3f} of a first fit (--rescale-prior): range "
            f"{g['range_a_m'] / MM:.3g} -> {u['range_a_m'] / MM:.3g} mm, phi {g['phi_rad'] / ARCSEC:.3g} -> "
            f'{u["phi_rad"] / ARCSEC:.3g}", lam {g["lam_rad"] / ARCSEC:.3g} -> {u["lam_rad"] / ARCSEC:.3g}"; '
            f"sigma0 now {rs['sigma0_after']:.3f}"
        )
    elif pc["rescale"]:
        lo, hi = pc["ci95"]
        implied = _fmt(pc["implied_range_a_m"] / MM, ".3g")
        print(
            f"  warning: sigma0 = {pc['sigma0']:.3f} lies outside its 95 % interval [{lo:.3f}, {hi:.3f}] "
            f"for a right prior: the prior standard deviations are "
            f"{'too small' if pc['sigma0'] > hi else 'too large'}; with the angles' prior right, the "
            f"data imply a range noise of about {implied} mm (--sigma-range {implied}, or --rescale-prior "
            "to scale every prior sd by sigma0)"
        )
    if ser["n_lines_used"] < 0.5 * ser["n_lines"]:
        print(
            f"  warning: only {ser['n_lines_used']} of the {ser['n_lines']} lines on the plane hold a "
            f"series of --min-length {ser['min_length']} samples or more; the others were skipped: lower "
            "--min-length (8 at the least; shorter series give larger standard errors), use --gaps "
            "concat, or choose a region with longer lines (tlsnoise preview shows them)"
        )
    _print_sources(res)
    for note in res.sources.notes if res.sources is not None else []:
        if " noise is not identified by this geometry" not in note:  # said per source above
            print(f"  note: {note}")
    if len(specs) > 1:
        print("  the residual statistics below are the first target's; every target's are in result.json")
    from ..report.outputs import load_result
    from ..report.residuals import residual_channels_view

    view = residual_channels_view(load_result(paths["result"]))
    print("  white + fGn model of the residual series, per channel (verdict first):")
    for v in view:
        if v["verdict"] == "adequate":
            print(f"    {v['channel']:5} adequate: {v['evidence']}")
        else:
            print(f"    {v['channel']:5} {v['verdict'].upper()}:")
            for p_ in v["problems"]:
                print(f"          {p_}")
        print(f"          {v['pooled_evidence']}")
        for a_ in v["advice"]:
            print(f"          try: {a_}")
    print("  statistics of the residual series (the paper's Table 2; they describe the misclosure;")
    print("  R and H of one white + fGn fit pooled over the lines):")
    head = f"  {'channel':8} {'R_FN/tot (paper)':>17} {'fc [Hz]':>10}   {'R (pooled)':<26}"
    print(head + f" {'H (pooled)':<32} H (lines)")
    for v in view:
        row = f"  {v['channel']:8} {v['R_paper']:>15} % {v['fc_hz']:>10}   {v['R']:<26}"
        print(row + f" {v['H']:<32} {v['H_lines']}")
    print("  R of the lines: " + "; ".join(f"{v['channel']} {v['R_lines']}" for v in view))
    if "r_c" in doc:
        print(f"  r_c (phi, lam) = {_fmt(doc['r_c']['mean'], '.3f')}")
    n_lines = len(res.series.segments)
    for c in ("r", "phi", "lam"):
        for est, counts in doc[c]["flag_counts"].items():
            if counts:
                txt = ", ".join(f"{k} in {v} of {n_lines} lines" for k, v in sorted(counts.items()))
                print(f"  flags {c} {est}: {txt}")
    for w in res.plane.identifiability.warnings:
        print(f"  warning: {w}")
    for k, v in paths.items():
        print(f"  {k}: {v}")
    return 0


def _report_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="a folder written by tlsnoise analyze (or its result.json)")
    p.add_argument(
        "--force", action="store_true", help="replace a report or figures that tlsnoise did not write"
    )
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")


def _report(args: argparse.Namespace) -> int:
    from ..model.schema import validate_model
    from ..report import write_report
    from ..report.outputs import REPORT_OUTPUTS, load_result, output_folder

    doc = load_result(args.dir)
    folder = Path(args.dir) if Path(args.dir).is_dir() else Path(args.dir).parent
    model = doc.get("model")
    if model is not None:
        validate_model(model, str(folder / "result.json"))
    out = output_folder(folder, args.force, namespace=REPORT_OUTPUTS)
    with out:
        try:
            p = out.final(write_report(doc, out.path, model, args.svg))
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


def _calibrate_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "inputs",
        nargs="+",
        help="result.json files (or folders) at different f_laser; with --predict: one calibration file",
    )
    p.add_argument("--out", help="calibration file to write (default calibration.json)")
    p.add_argument("--predict", help="preset key or frequency [Hz] to predict the model at")
    p.add_argument("--force", action="store_true", help="replace output files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print JSON")


def _calibrate(args: argparse.Namespace) -> int:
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
            _print_json(pr)
            return 0
        print(f"prediction at f_laser = {f:.0f} Hz" + (" (extrapolated)" if pr["extrapolated"] else ""))
        for c, q in pr["channels"].items():
            print(
                f"  {c:4} fc = {_fmt(q.get('fc_hz'), '.4g')} Hz   "
                f"R_FN/tot = {_fmt(q.get('R_fn_tot'), '.1f')} %   "
                f"joint R = {_fmt(q.get('R_joint'), '.1f')} %   H = {_fmt(q.get('H'), '.3f')}"
            )
        print(f"  r_c = {_fmt(pr['r_c'], '.3f')}")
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
        _print_json(cal)
        return 0
    print(f"calibration from {len(docs)} settings written to {out} (figure {fig['png']})")
    for c in ("phi", "lam", "r"):
        ln = cal["channels"][c]["fc_hz"]
        print(
            f"  {c:4} fc [Hz] = {_fmt(ln['intercept'], '.4g')} + {_fmt(ln['slope'], '.4g')} * f_laser"
            f"  (R^2 {_fmt(ln['r2'], '.3f')})"
        )
    ln = cal["r_c"]
    print(
        f"  r_c = {_fmt(ln['intercept'], '.4g')} + {_fmt(ln['slope'], '.4g')} * f_laser "
        f"(R^2 {_fmt(ln['r2'], '.3f')})"
    )
    for c, qs in cal.get("sources", {}).items():
        ln = qs["sigma"]
        unit = "m" if c == "r" else "rad"
        if ln["slope"] is None:
            print(f"  source {c}: sigma identified in {ln['n']} setting(s): no line")
            continue
        print(
            f"  source {c}: sigma [{unit}] = {_fmt(ln['intercept'], '.4g')} + {_fmt(ln['slope'], '.4g')} "
            f"* f_laser ({ln['n']} settings)"
        )
    return 0


COMMANDS["analyze"] = (_analyze_args, _analyze)
HELP["analyze"] = "scan -> plane -> residual series per line -> noise model, figures and report"
COMMANDS["report"] = (_report_args, _report)
HELP["report"] = "regenerate figures and report.html from a result.json"
COMMANDS["calibrate"] = (_calibrate_args, _calibrate)
HELP["calibrate"] = "straight lines of fc, R_FN/tot and r_c against f_laser; predict a setting"


# ------------------------------------------------------------------------- vcm, adjust, deform
DENSE_EXPORT_MAX = 6000  # rows of the largest dense matrix `tlsnoise vcm` writes


def _load_stochastic_model(path: str, shrink: float | None = None) -> Any:
    from ..model.schema import load_model
    from ..model.stochastic import StochasticModel

    m = StochasticModel.from_dict(load_model(path))
    if shrink is not None:
        m = m.shrink_cross(shrink)
    return m


def _vcm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="model.json written by tlsnoise analyze")
    p.add_argument(
        "--n", type=int_at_least(1), required=True, help="observations per channel (points of one line)"
    )
    p.add_argument("--out", required=True, help="output file: .npz or .mat")
    p.add_argument("--channels", default="r,phi,lam", help="channels, comma separated (default r,phi,lam)")
    p.add_argument(
        "--ordering",
        choices=["channel", "point"],
        default="channel",
        help="rows by channel (all r, then phi, ...) or by point (r, phi, lam of each point)",
    )
    p.add_argument("--shrink-cross", type=fraction, default=None, help="scale the phi/lam cross block (0..1)")
    p.add_argument("--structured", action="store_true", help="write first columns even when dense would fit")
    p.add_argument("--force", action="store_true", help="replace an output file tlsnoise did not write")


def _vcm(args: argparse.Namespace) -> int:
    import numpy as np
    from scipy.io import savemat

    from ..io.transaction import OutputFiles
    from ..memory import check_allocation

    chans = tuple(c.strip() for c in args.channels.split(","))
    if not all(chans) or len(set(chans)) != len(chans) or not set(chans) <= {"r", "phi", "lam"}:
        raise TlsnoiseError(
            f"expected a comma-separated list of distinct channels among r, phi, lam, got {args.channels!r}",
            field="channels",
        )
    m = _load_stochastic_model(args.model, args.shrink_cross)
    out = Path(args.out)
    if out.suffix.lower() not in (".npz", ".mat"):
        raise TlsnoiseError("expected an output file ending in .npz or .mat", path=out, field="out")
    files = OutputFiles([out], force=args.force)  # checked before any work
    size = len(chans) * args.n
    dense = size <= DENSE_EXPORT_MAX and not args.structured
    k = len(chans)
    check_allocation(
        (size * size if dense else k * k * args.n) * 8 * 2,
        f"the covariance of {k} channel(s) x {args.n} observations",
        "choose a smaller --n (the blocks are Toeplitz: the first columns of n observations describe "
        "every shorter line too)",
        field="n",
    )
    m.check_spd(args.n, chans)
    if dense:
        data = {"covariance": m.dense(args.n, chans, args.ordering)}
    else:
        data = {"first_columns": m.blocks(args.n, chans)}
    if not all(np.isfinite(v).all() for v in data.values()):
        raise TlsnoiseError("the covariance has non-finite entries (a sigma out of range?)", path=args.model)
    data["channels"] = np.array(chans)
    data["ordering"] = np.array(args.ordering if dense else "blocks (k, k, n): first columns")
    with files, open(files.tmp(out), "wb") as fh:
        if out.suffix.lower() == ".npz":
            np.savez(fh, **data)
        else:
            savemat(fh, data)
    kind = (
        f"dense {size} x {size}"
        if dense
        else f"structured: (k, k, n) = ({len(chans)}, {len(chans)}, {args.n}) first columns"
    )
    print(f"{out}: {kind} covariance of channels {', '.join(chans)}")
    return 0


def _adjust_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scan", help="scan of the target")
    p.add_argument("--model", required=True, help="model.json (tlsnoise analyze): the prior and the VCM")
    add_region_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print JSON")


def _adjust(args: argparse.Namespace) -> int:
    from ..adjustment.weighted import weighted_plane_fit
    from ..io import read_scan

    model = _load_stochastic_model(args.model)
    scan = read_scan(args.scan, args.scan_index, origin=args.origin)
    res = weighted_plane_fit(scan, model, region_from_args(args), seed=args.seed)
    d = res.to_dict()
    if args.json:
        _print_json(d)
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


EXIT_MOVED = 1  # deform: the fully populated VCM rejects "no deformation" (like grep's "found")


def _deform_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("epoch1", help="scan of the first epoch")
    p.add_argument("epoch2", help="scan of the second epoch")
    p.add_argument("--model", help="model.json for both epochs (default: estimate one from each epoch)")
    p.add_argument("--alpha", type=open_fraction, default=0.05, help="significance level (default 0.05)")
    p.add_argument(
        "--known-model",
        action="store_true",
        help="take the model as known: the chi-square critical value, without the model's estimation "
        "uncertainty (default: the predictive critical value, docs/validation_deformation.md)",
    )
    p.add_argument(
        "--draws",
        type=int_at_least(100),
        default=2000,
        help="models drawn from the estimation distribution for the predictive critical value (default 2000)",
    )
    add_analysis_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="print JSON")


def _deform(args: argparse.Namespace) -> int:
    from ..adjustment.deformation import compare_epochs
    from ..io import read_scan
    from ..pipeline.analysis import estimate_model

    if args.model and (given := estimation_options_given(args)):
        raise TlsnoiseError(
            f"{', '.join(given)} only shape the models estimated from the epochs; with --model they "
            "would have no effect: leave them out, or leave out --model",
            field="model",
        )
    kw = analysis_kwargs(args)
    origin = kw.pop("origin")
    scans = [read_scan(p, args.scan_index, origin=origin) for p in (args.epoch1, args.epoch2)]
    if args.model:
        models = _load_stochastic_model(args.model)
    else:
        models = [
            estimate_model(s, path, **kw) for s, path in zip(scans, (args.epoch1, args.epoch2), strict=True)
        ]
    res = compare_epochs(
        scans[0],
        scans[1],
        models,
        kw["region"],
        alpha=args.alpha,
        seed=kw["seed"],
        model_uncertainty=not args.known_model,
        draws=args.draws,
    )
    d = res.to_dict()
    moved = EXIT_MOVED if d["full"]["reject"] else 0  # the verdict of the fully populated VCM
    if args.json:
        _print_json(d)
        return moved
    for note in d["notes"]:
        print(f"warning: {note}")
    off = d["normal_offset"]
    print(
        f"offset along the normal: {1e3 * off['value']:+.4f} mm "
        f"(sd {1e3 * off['sd']:.4f} mm with the full VCM, "
        f"{1e3 * d['normal_offset_diagonal']['sd']:.4f} mm with the diagonal one)"
    )
    for name, label in (("full", "fully populated VCM"), ("diagonal", "diagonal VCM")):
        t = d[name]
        verdict = "the target MOVED (H0 rejected)" if t["reject"] else "no significant movement (H0 accepted)"
        how = (
            "predictive, with the model's estimation uncertainty; "
            f"chi2 would give k = {t['k_known_model']:.3f}"
            if "k_known_model" in t
            else f"chi2, {t['df']} dof, the model taken as known"
        )
        print(
            f"  {label:20}: {verdict}: T = {t['T']:.3f} {'>' if t['reject'] else '<='} k = {t['k']:.3f} "
            f"({how}; alpha {t['alpha']}), p = {t['p']:.3g}"
        )
    if d["full"]["reject"] != d["diagonal"]["reject"]:
        print(
            "  The two models disagree: trust the fully populated one; the diagonal model ignores the "
            "correlation of the noise and overstates the precision."
        )
    return moved


def _preview_args(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--force", action="store_true", help="replace a picture tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the candidates as JSON")


def _preview(args: argparse.Namespace) -> int:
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
    ov = region_overview(
        scan,
        region,
        "intensity" if args.intensity else "range",
        threshold=region.auto_threshold,
        max_planes=args.planes,
        min_points=args.min_points,
        seed=args.seed,
    )
    with files:
        save_figure(preview_figure(ov, f"{args.scan}: candidate planes numbered"), files.tmp(out), "png")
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
    if args.json:
        _print_json({"file": args.scan, "picture": str(out), "candidates": cands})
        return 0
    print(f"{out}: {scan.n_cols} columns x {scan.n_rows} rows, {len(cands)} candidate plane(s)")
    for c in cands:
        short = (
            " (lines shorter than the default --min-length 128)" if c["median_points_per_line"] < 128 else ""
        )
        print(
            f"  {c['index']}: {c['n_points']} points on {c['n_lines']} lines, median "
            f"{c['median_points_per_line']:.0f} per line{short}; region: {c['flags']}"
        )
    return 0


COMMANDS["preview"] = (_preview_args, _preview)
HELP["preview"] = (
    "a picture of the scan grid with the region and numbered candidate planes, and their region flags"
)
COMMANDS["vcm"] = (_vcm_args, _vcm)
HELP["vcm"] = "export the covariance matrix of a model (dense below a size limit, else first columns)"
COMMANDS["adjust"] = (_adjust_args, _adjust)
HELP["adjust"] = "plane fit with the fully populated VCM next to the diagonal one"
COMMANDS["deform"] = (_deform_args, _deform)
HELP["deform"] = "did the target move between two epochs? congruence test, full vs diagonal VCM"


# examples printed at the end of each command's --help
# ------------------------------------------------------------------------- plan
def _planned_target(text: str) -> Any:
    from ..simulation.plan import PlannedTarget

    parts = text.split(",")
    if len(parts) != 5:
        raise argparse.ArgumentTypeError(
            f"expected DISTANCE,WIDTH,HEIGHT,YAW,PITCH [m, m, m, deg, deg], got {text!r}"
        )
    try:
        d, w, h, yaw, pitch = (float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected five numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in (d, w, h, yaw, pitch)) or min(d, w, h) <= 0:
        raise argparse.ArgumentTypeError(f"expected positive distance and size, finite tilts, got {text!r}")
    return PlannedTarget(d, w, h, yaw * DEG, pitch * DEG)


def _plan_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--preset", default="SH", help="resolution preset (EH, UH, SH, H; default SH)")
    g.add_argument("--f-laser", type=positive_float, help="laser measuring frequency [Hz]")
    p.add_argument(
        "--target",
        type=_planned_target,
        action="append",
        required=True,
        metavar="D,W,H,YAW,PITCH",
        help="a planned target: distance, width, height [m], yaw, pitch [deg]; repeat for several",
    )
    p.add_argument(
        "--sigma-range", type=positive_float, default=0.3, help="assumed range sd [mm] (default 0.3)"
    )
    p.add_argument(
        "--sigma-angle", type=positive_float, default=2.0, help="assumed angle sd [arcsec] (default 2)"
    )
    p.add_argument("--sigma-phi", type=positive_float, help="assumed vertical-angle sd [arcsec]")
    p.add_argument("--sigma-lam", type=positive_float, help="assumed horizontal-angle sd [arcsec]")
    p.add_argument(
        "--fn-share", type=fraction, default=0.5, help="assumed flicker share of every source (default 0.5)"
    )
    p.add_argument("--hurst", type=open_fraction, default=0.9, help="assumed Hurst exponent (default 0.9)")
    p.add_argument("--rho", type=finite_float, default=0.0, help="assumed phi/lam flicker correlation")
    p.add_argument(
        "--range-incidence",
        type=finite_float,
        default=0.0,
        metavar="KAPPA",
        help="assume range noise growing as (cos incidence)^-KAPPA, estimated with the rest (default 0: "
        "constant range noise)",
    )
    p.add_argument("--json", dest="json_out", help="also write the plan to this JSON file")


def _plan(args: argparse.Namespace) -> int:
    from ..io.atomic import write_json
    from ..simulation import ChannelNoise
    from ..simulation.plan import plan_targets

    s_phi, s_lam = angle_sds(args)
    noise = {
        "r": ChannelNoise(args.sigma_range * MM, args.fn_share, args.hurst),
        "phi": ChannelNoise(s_phi * ARCSEC, args.fn_share, args.hurst),
        "lam": ChannelNoise(s_lam * ARCSEC, args.fn_share, args.hurst),
    }
    plan = plan_targets(
        args.target,
        noise,
        None if args.f_laser else args.preset,
        args.f_laser,
        args.rho,
        kappa=args.range_incidence,
    )
    if args.json_out:
        write_json(args.json_out, plan)
    setting = f"f_laser = {args.f_laser:.0f} Hz" if args.f_laser else f"preset {args.preset}"
    print(f"plan at {setting}: {plan['n_points']} points in {plan['n_segments']} line segments")
    for i, t in enumerate(plan["targets"], 1):
        print(
            f"  target {i}: {t['distance_m']:g} m, {t['width_m']:g} x {t['height_m']:g} m, yaw "
            f"{t['yaw_deg']:g} deg, pitch {t['pitch_deg']:g} deg: {t['n_points']} points on "
            f"{t['n_lines']} lines"
        )
    print("  expected standard errors (Cramer-Rao bound) at the assumed noise:")
    for s, label, scale, unit in (
        ("r", "range", MM, "mm"),
        ("phi", "phi", ARCSEC, "arcsec"),
        ("lam", "lam", ARCSEC, "arcsec"),
    ):
        q = plan["sources"][s]
        se, idf = q["se"], q["identified"]
        rel = se["sigma"] / q["sigma"] if se["sigma"] is not None else math.inf
        verdict = "identified" if idf["sigma"] else "NOT identified"
        if rel > 1e3:
            print(f"    {label:6} sigma: SE more than 1000 times sigma: NOT identified")
        else:
            print(
                f"    {label:6} sigma: SE {_fmt(se['sigma'] / scale, '.2g')} {unit} "
                f"({_fmt(100 * rel, '.3g')} %) {verdict}; R: SE {_fmt(se['R'], '.2g')}"
                f"{'' if idf['R'] else ' (not identified)'}; H: SE {_fmt(se['H'], '.2g')}"
                f"{'' if idf['H'] else ' (not identified)'}"
            )
        if not idf["sigma"]:
            print(f"           {q.get('note', '')}")
    if args.json_out:
        print(f"  written to {args.json_out}")
    return 0


COMMANDS["plan"] = (_plan_args, _plan)
HELP["plan"] = "which targets identify the range and encoder noise: expected standard errors before scanning"


# ------------------------------------------------------------------------------------- campaign
def _campaign_args(p: argparse.ArgumentParser) -> None:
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


def _campaign(args: argparse.Namespace) -> int:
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
        _print_json(doc)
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
                f"  {c} fc [Hz] = {_fmt(ln['intercept'], '.4g')} + {_fmt(ln['slope'], '.4g')} * f_laser"
                f"  (R^2 {_fmt(ln['r2'], '.3f')}, {ln['n']} settings)"
            )
    for n in doc["notes"]:
        print(f"  note: {n}")
    print(f"  report: {Path(args.out) / 'campaign.html'}")
    return 0


COMMANDS["campaign"] = (_campaign_args, _campaign)
HELP["campaign"] = (
    "analyse several settings (scans at several laser frequencies) in one run: Table 2 and Fig. 5"
)


EXAMPLES = {
    "info": ["tlsnoise info scan.ptx", "tlsnoise info pump.e57 --json"],
    "simulate": [
        "tlsnoise simulate --out panel --preset EH --distance 20 --yaw 70 --seed 1",
        "tlsnoise simulate --out flat --sigma-range 0.5 --fn-share-range 0.3 --hurst 0.9",
    ],
    "demo": ["tlsnoise demo", "tlsnoise demo --out /tmp/demo --svg"],
    "series": ["tlsnoise series residuals.csv --preset SH", "tlsnoise series v.npy --f-laser 273438 --json"],
    "analyze": [
        "tlsnoise analyze scan.ptx --out result --preset SH --cols 120:480",
        "tlsnoise analyze pump.e57 --out floor --cols 0:128 --box -10:10,-10:10,-1.95:-1.75 --sigma-range 1",
        "tlsnoise analyze site.las --out o --origin 512034.2,5402117.9,301.5 --preset UH",
        "tlsnoise analyze facing.ptx yawed.ptx pitched.ptx --out sources --preset EH",
        "tlsnoise analyze --targets targets.toml --out sources --preset EH",
    ],
    "report": ["tlsnoise report result", "tlsnoise report result --svg"],
    "calibrate": [
        "tlsnoise calibrate eh/ uh/ sh/ h/ --out calibration.json",
        "tlsnoise calibrate calibration.json --predict SH",
    ],
    "vcm": [
        "tlsnoise vcm result/model.json --n 500 --out vcm.npz",
        "tlsnoise vcm result/model.json --n 100000 --out blocks.npz --structured",
    ],
    "adjust": ["tlsnoise adjust scan.ptx --model result/model.json --cols 120:480"],
    "plan": [
        "tlsnoise plan --preset EH --target 20,0.5,0.5,0,0",
        "tlsnoise plan --preset EH --target 20,0.5,0.5,0,0 --target 20,0.6,0.6,70,0 --target 20,0.6,0.6,0,60",
        "tlsnoise plan --preset SH --target 5,0.5,0.5,75,0 --sigma-angle 3 --json plan.json",
    ],
    "preview": [
        "tlsnoise preview pump.e57 --out pump.png",
        "tlsnoise preview pump.e57 --out floor.png --cols 0:128 --intensity",
    ],
    "campaign": [
        "tlsnoise campaign campaign.toml --out campaign",
        "tlsnoise campaign campaign.toml --out campaign --workers 2 --quiet",
    ],
    "deform": [
        "tlsnoise deform epoch1.ptx epoch2.ptx --preset SH --cols 100:400",
        "tlsnoise deform e1.ptx e2.ptx --model result/model.json --json > test.json  # exit 1: moved",
    ],
}
