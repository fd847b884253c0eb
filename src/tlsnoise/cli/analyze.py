"""``tlsnoise analyze``: scan -> plane -> residual series per line -> noise model, figures and report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import TlsnoiseError
from ..units import ARCSEC, MM
from .options import (
    add_analysis_options,
    add_patch_options,
    analysis_kwargs,
    fmt,
    patch_options,
    relative_se_text,
)
from .types import int_at_least

HELP = "scan -> plane -> residual series per line -> noise model, figures and report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..choices import RANGE_MODELS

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
    p.add_argument(
        "--scene",
        action="store_true",
        help="find the planar patches of the scan(s) on the grid and use them as the targets of one source "
        "model (written as targets.toml in --out, re-runnable with --targets)",
    )
    p.add_argument(
        "--max-patches",
        type=int_at_least(1),
        default=6,
        help="with --scene: the patches used at most (default 6), chosen by what each adds to the "
        "information of the source sigmas at the prior (the Cramer-Rao bound of tlsnoise plan)",
    )
    add_patch_options(p)
    p.add_argument(
        "--repeat",
        action="store_true",
        help="the scans are repeated scans of one unmoved target from one scanner position: the noise is "
        "fitted to their differences and a repeatable surface term (unevenness) is estimated beside it",
    )
    p.add_argument(
        "--time-model",
        choices=["auto", "continuous", "lines_independent"],
        default="auto",
        help="how the noise runs across lines: flicker continuous in time over the scan, lines "
        "independent, or auto (default: chosen by the likelihood of the line sums)",
    )
    add_analysis_options(p)
    p.add_argument("--force", action="store_true", help="replace files in --out that tlsnoise did not write")
    p.add_argument("--no-report", action="store_true", help="skip figures and report.html")
    p.add_argument("--svg", action="store_true", help="write each figure as SVG too (PNG always)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--verbose",
        action="store_true",
        help="also print the notes, the residual tests behind each verdict, the flags of the per-line "
        "fits and the identifiability warnings",
    )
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


def _targets_origin(path: str, given: Any) -> Any:
    """The scanner position of a run with ``--targets``: the one the file records (``analyze --scene
    --origin`` wrote it), the same as ``--origin`` if that is given too."""
    import numpy as np

    from ..pipeline.targets import targets_origin

    recorded = targets_origin(path)
    if recorded is None:
        return given
    if given is not None and not np.allclose(given, recorded, rtol=0, atol=1e-9):
        raise TlsnoiseError(
            f"--origin {given} differs from the origin {recorded} the targets file records (its planes "
            "are in those coordinates): leave --origin out",
            path=path,
            field="origin",
        )
    return recorded


def _print_repeats(doc: dict | None) -> None:
    """Each repeat's own sigmas, their consistency and the pooled value (pipeline/repeats.py)."""
    if doc is None:
        return
    print(f"  {doc['verdict']}")
    from ..noise.sources.results import UNIT_SCALE

    for s, label in (("r", "range"), ("phi", "phi"), ("lam", "lam")):
        t = doc["tests"].get(s, {}).get("sigma")
        if t is None:
            continue
        f, u = UNIT_SCALE[s]
        each = ", ".join(
            f"{p['sources'][s]['value']['sigma'] * f:.4g} ± {p['sources'][s]['se']['sigma'] * f:.2g}"
            for p in doc["repeats"]
            if p["sources"] is not None  # a repeat whose own fit failed: named in the verdict
        )
        inflated = "" if t["agree"] else f", SE x {t['birge']:.2g} (Birge ratio)"
        print(
            f"    {label:6} sigma per repeat {each}{u}: chi-square {t['chi2']:.3g} "
            f"({t['dof']} dof, p {t['p']:.2g}); pooled {t['pooled'] * f:.4g} ± "
            f"{t['pooled_se'] * f:.2g}{u}{inflated}"
        )


def _print_systematics(targets: list[dict]) -> None:
    """One line per black/white target: its dark fields' range offset (taken out before the fit)."""
    for t in targets:
        off = (t.get("systematics") or {}).get("intensity_offset")
        if off is None:
            continue
        ratio = f"; dark range noise {off['noise_ratio']:.2f}x bright" if off.get("noise_ratio") else ""
        print(
            f"  {t['name']}: dark and bright fields: the dark ones {1e3 * off['value']:+.3f} ± "
            f"{1e3 * off['se']:.3f} mm in range ({off['n_dark']} dark, {off['n_bright']} bright, "
            f"{off['n_boundary']} boundary points left out){ratio}; taken out before the noise fit"
        )


def _print_sources(res: Any) -> None:
    """The noise of the observations: the verdict per source first, numbers only where identified."""
    fit = res.sources
    n_t = len(res.to_targets())
    if fit is None:
        print(f"  noise of the observations: no source fit ({res.source_error})")
        return
    if fit.across is not None:
        print(f"  across lines: {fit.across.verdict}")
    if fit.surface is not None:
        print(f"  repeated scans: {fit.surface['note']}")
        print(f"  {fit.surface['attribution']['verdict']}")
        _print_repeats(fit.surface.get("repeats"))
    print(
        f"  noise of the observations (source model, {fit.n_points} points of {n_t} target(s), "
        f"{fit.n_segments} segments):"
    )
    for s, label in (("r", "range"), ("phi", "phi"), ("lam", "lam")):
        est = fit[s]
        if not est.identified["sigma"]:
            print(f"    {label:6} {est.note or 'not identified'}; the VCM uses the prior")
            continue
        c = est.cells()
        print(f"    {label:6} sigma {c['sigma']:<20} R {c['R']:<18} H {c['H']}")
        cb = fit.params[s].get("conditional_on_bound")
        if cb is not None:  # what the data identify instead (noise/sources/bound.py)
            from ..noise.sources.results import UNIT_SCALE

            f, u = UNIT_SCALE[s]
            by = cb["sigma_by_bound"]
            print(
                "           not a result: the data identify the sd within the lines, "
                f"{cb['within_line_sd'] * f:.4g}{u} "
                f"(series of {cb['mean_length']:.0f} samples); sigma at the bounds {' / '.join(by)} of H: "
                f"{' / '.join(f'{v * f:.3g}' for v in by.values())}{u}"
            )
    if fit.cross is not None and fit.cross["identified"]["rho"]:
        print(f"    rho (phi, lam flicker) = {fit.cross['rho']:.3f} +- {fit.cross['se']['rho']:.3f}")
    few = fit.few_lines
    if few is not None:
        print(f"    caution: {few['caution']}; the ± carry the correction G/(G-1), intervals t with G-1 dof")
    rm = fit.range_model
    if rm["kind"] != "constant":
        print(
            f"    range model {rm['kind']}: kappa = {rm['kappa']:.3f}, b = {rm['b']:.3f} "
            "(sigma_r at normal incidence)"
        )


def _unique_notes(res: Any) -> list[str]:
    """The source fit's notes, each once, without what the source lines above already say."""
    out: list[str] = []
    for note in res.sources.notes if res.sources is not None else []:
        if note.startswith("across lines:") or " noise is not identified" in note or note in out:
            continue
        out.append(note)
    return out


def _print_details(view: list[dict], doc: dict, res: Any, notes: list[str], warns: list[str]) -> None:
    """``--verbose``: the notes, the residual tests behind each verdict, the lines' R, r_c, the
    flags of the per-line fits and the identifiability warnings."""
    for note in notes:
        print(f"  note: {note}")
    print("  white + fGn model of the residual series, per channel (verdict first):")
    for v in view:
        if v["verdict"] == "adequate":
            print(f"    {v['channel']:5} adequate: {v['evidence']}")
        else:
            print(f"    {v['channel']:5} {v['verdict']}:")
            for p_ in v["problems"]:
                print(f"          {p_}")
        print(f"          {v['pooled_evidence']}")
        for a_ in v["advice"]:
            print(f"          try: {a_}")
    for v in view:
        print(f"    {v['channel']:5} H of the lines: {v['H_lines']}; R of the lines: {v['R_lines']}")
    if "r_c" in doc:
        print(f"  r_c (phi, lam) = {fmt(doc['r_c']['mean'], '.3f')}")
    n_lines = len(res.series.segments)
    for c in ("r", "phi", "lam"):
        for est, counts in doc[c]["flag_counts"].items():
            if counts:
                txt = ", ".join(f"{k} in {v} of {n_lines} lines" for k, v in sorted(counts.items()))
                print(f"  flags {c} {est}: {txt}")
    for w in warns:
        print(f"  warning: {w}")


def _print_scene(scene: dict) -> None:
    """One line: the patches found, those chosen (in the order chosen) and the bound at the prior."""
    pats = [p for p in scene["patches"] if "patch" in p]
    chosen = sorted((p for p in pats if p["chosen"]), key=lambda p: p["order"])
    se = scene["crb_relative_se"]
    print(
        f"  scene: {len(pats)} planar patch(es) found, {len(chosen)} chosen by the information they add "
        f"(patch {', '.join(str(p['patch']) for p in chosen)}; targets.toml); Cramer-Rao bound at the "
        f"prior: relative SE of the sigmas range {relative_se_text(se['r'])}, phi "
        f"{relative_se_text(se['phi'])}, lam {relative_se_text(se['lam'])}"
    )


SCENE_SCRATCH = "tlsnoise-scene-"  # the scene's picture is drawn in a scratch folder of this prefix


def run(args: argparse.Namespace) -> int:
    from ..report.outputs import SCENE_OUTPUTS, output_folder

    kw = analysis_kwargs(args)
    scene = scans = drawing = drawn = None
    patches = patch_options(args)
    if not args.scene and "max_patches" in getattr(args, "given", {}):
        raise TlsnoiseError(
            "--max-patches chooses among the patches of --scene: give it with --scene", field="max_patches"
        )
    if args.scene:
        from ..pipeline.targets import scene_targets

        if args.targets or not kw["region"].is_empty() or args.repeat:
            raise TlsnoiseError(
                "--scene finds the targets itself: give no --targets, region options or --repeat with it",
                field="scene",
            )
        if not args.scan:
            raise TlsnoiseError("--scene needs one or more scans", field="scan")
        from ..io.scratch import remove_stale_scratch, scratch_folder

        remove_stale_scratch(SCENE_SCRATCH)  # left by runs killed with SIGKILL
        # checked before any work
        folder = output_folder(args.out, args.force, list(args.scan), namespace=SCENE_OUTPUTS)
        specs, scene, pictures, scans = scene_targets(
            list(args.scan),
            args.scan_index,
            args.max_patches,
            kw["origin"],
            patches,
            kw.get("prior"),
            kw.get("columns"),
        )
        if not args.no_report:  # the scan's picture drawn beside the analysis (a forked process)
            from ..pipeline.executors import SideJob
            from ..report.figures import scene_figures

            drawn = scratch_folder(SCENE_SCRATCH)
            drawing = SideJob([(scene_figures, (pictures, drawn.name), {})])
    else:
        specs = target_specs(args, kw["region"])
        if args.targets:
            kw["origin"] = _targets_origin(args.targets, kw["origin"])
        if args.repeat and len(specs) < 2:
            raise TlsnoiseError("--repeat needs two or more scans of the target", field="repeat")
        inputs = [t.path for t in specs] + ([args.targets] if args.targets else [])
        folder = output_folder(args.out, args.force, inputs)  # checked before any work
    from ..progress import reporter

    prog = reporter()
    try:
        with folder:
            res, paths = _analyse(args, kw, specs, scene, scans, folder, prog, drawing)
    finally:
        if drawing is not None:
            drawing.close()
            drawn.cleanup()
    paths = {k: folder.final(v) for k, v in paths.items()}
    prog.close()
    return _print_run(args, res, paths, specs, scene)


def _analyse(
    args: argparse.Namespace,
    kw: dict,
    specs: list,
    scene: Any,
    scans: Any,
    folder: Any,
    prog: Any,
    drawing: Any,
) -> tuple[Any, dict[str, Path]]:
    """The analysis and its files in the staged ``folder``: ``(result, paths)``."""
    from ..pipeline.analysis import analyze_file, analyze_targets
    from ..pipeline.partial import require_sources
    from ..report.outputs import write_output_files

    if len(specs) == 1 and not args.targets and not args.scene:
        res = analyze_file(specs[0].path, args.scan_index, progress=prog, **kw)
    else:
        kw.pop("region")
        res = analyze_targets(specs, progress=prog, repeat=args.repeat, scans=scans, **kw)
    require_sources(res, args.allow_partial)  # before any file is written
    prog("write")
    extra = figs = None
    if scene is not None:
        from ..io.atomic import atomic_write
        from ..pipeline.targets import targets_toml

        with atomic_write(folder.path / "targets.toml", "w", encoding="utf-8") as fh:
            fh.write(targets_toml(specs, Path(args.out), kw.get("origin")))
        extra = {"scene": scene}
        if drawing is not None:
            figs = _moved(drawing.results()[0], folder.path / "figures")
    paths = write_output_files(
        res,
        folder.path,
        ", ".join(t.path for t in specs),
        args.argv,
        figures=not args.no_report,
        svg=args.svg,
        extra=extra,
        extra_figures=figs,
    )
    return res, paths


def _moved(figs: dict[str, dict[str, str]], dest: Path) -> dict[str, dict[str, str]]:
    """The figure files ``figs`` (``{name: {format: path}}``) moved into ``dest``."""
    import shutil

    dest.mkdir(parents=True, exist_ok=True)
    out: dict[str, dict[str, str]] = {}
    for name, files in figs.items():
        out[name] = {}
        for kind, src in files.items():
            target = dest / Path(src).name
            shutil.move(src, target)
            out[name][kind] = str(target)
    return out


def _print_run(args: argparse.Namespace, res: Any, paths: dict[str, Path], specs: list, scene: Any) -> int:
    """What the terminal shows of the run (or result.json with --json)."""
    if args.json:
        sys.stdout.write(paths["result"].read_text())
        return 0
    doc = res.residual_summary()
    ser = res.series.summary()
    tg = res.to_targets(doc)
    n_pts = sum(t["plane"]["n_points"] for t in tg)
    src = res.options.get("f_laser_source", "")
    if res.f_laser:
        f_l = f"f_laser {res.f_laser:.0f} Hz" + ("" if src in ("given", "file", "") else f" ({src})")
    else:
        f_l = "f_laser unknown (give --preset or --f-laser)"
    print(f"{len(tg)} target(s), {n_pts} points on the plane(s), {f_l}")
    if scene is not None:
        _print_scene(scene)
    _print_sources(res)
    _print_systematics(tg)
    # the planes, one line each; the series of the target whose statistics are shown below
    for i, t in enumerate(tg):
        pl = t["plane"]
        line = (
            f"  plane {t['name']}: {pl['n_points']} points, {pl['n_outliers']} outliers, sigma0 = "
            f"{pl['sigma0']:.3f}, {t['n_series']} residual series"
        )
        if i == 0:
            line += (
                f" from {ser['n_lines_used']} of {ser['n_lines']} lines (median length "
                f"{ser['length_median']:.0f}"
            )
            if ser.get("n_missing"):
                line += (
                    f"; {ser['n_missing']} missing samples kept as gaps inside {ser['n_segments_with_gaps']}"
                )
            line += ")"
        print(line)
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
        implied = fmt(pc["implied_range_a_m"] / MM, ".3g")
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
    from ..report.outputs import load_result
    from ..report.residuals import residual_channels_view

    view = residual_channels_view(load_result(paths["result"]))
    first = tg[0]["name"] if len(tg) > 1 else specs[0].path
    print(f"  residual series of {first} (the paper's Table 2 view; they describe the misclosure):")
    print(f"    {'':5} {'R_FN/tot':>9} {'fc [kHz]':>9}  {'R (pooled)':<18} {'H (pooled)':<32} verdict")
    for v in view:
        fc = doc[v["channel"]]["fc_hz"]["mean"]
        verdict = {"adequate": "adequate", "not adequate": "NOT adequate"}.get(
            v["verdict"], "adequate per line, not pooled"
        )
        print(
            f"    {v['channel']:5} {v['R_paper']:>7} % {fmt(None if fc is None else fc / 1e3, '.1f'):>9}  "
            f"{v['R']:<18} {v['H']:<32} {verdict}"
        )
    notes = _unique_notes(res)
    warns = list(res.plane.identifiability.warnings)
    n_flags = sum(bool(c) for ch in ("r", "phi", "lam") for c in doc[ch]["flag_counts"].values())
    if args.verbose:
        _print_details(view, doc, res, notes, warns)
    elif notes or warns or n_flags:
        print(
            f"  {len(notes)} note(s), {len(warns)} warning(s), the residual tests' details and the flags of "
            "the per-line fits: --verbose (all in result.json and the report)"
        )
    out_dir = paths["result"].parent
    print(f"  written: {out_dir}/ ({', '.join(p.name for p in paths.values())})")
    return 0
