"""``tlsnoise change``: M3C2 distances between two epochs of any surface (py4dgeo) with a level of
detection from the fully populated stochastic model (tlsnoise.change)."""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from typing import Any

from ..errors import TlsnoiseError, TlsnoiseWarning
from ..units import ARCSEC, MM
from .options import COLUMNS_HELP, EXIT_MOVED, _columns, _origin, print_json
from .types import finite_float, int_at_least, open_fraction, positive_float

HELP = "did a free-form surface change? M3C2 distances with a LoD from the stochastic model"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("epoch1", help="scan of the first epoch (PTX, E57, LAS, NPZ, ...)")
    p.add_argument("epoch2", help="scan of the second epoch (in the same registered frame)")
    m = p.add_argument_group("the stochastic model (one of --model or --sigma-range)")
    m.add_argument(
        "--model",
        nargs="+",
        metavar="MODEL_JSON",
        help="model.json of tlsnoise analyze, for both epochs, or one for each",
    )
    m.add_argument("--sigma-range", type=positive_float, help="given range sd [mm]")
    m.add_argument("--sigma-angle", type=positive_float, help="given sd of both angles [arcsec]")
    m.add_argument("--sigma-phi", type=positive_float, help="given vertical-angle sd [arcsec]")
    m.add_argument("--sigma-lam", type=positive_float, help="given horizontal-angle sd [arcsec]")
    m.add_argument(
        "--fn-share",
        type=finite_float,
        default=None,
        help="flicker share of the given noise (0..1, default 0)",
    )
    m.add_argument(
        "--hurst", type=open_fraction, default=None, help="Hurst exponent of the flicker (default 0.95)"
    )
    m.add_argument(
        "--time-model",
        choices=["continuous", "lines_independent"],
        default=None,
        help="with given sigmas: the flicker one process in time over the scan (default) or each line afresh",
    )
    m.add_argument(
        "--preset", help="resolution preset giving f_laser (default: from the scan's angular step)"
    )
    g = p.add_argument_group("M3C2 (lengths in metres)")
    g.add_argument("--corepoints", help="core points file (.npz xyz, .las, or text x y z); default: a grid")
    g.add_argument("--spacing", type=positive_float, help="core-point grid [m] (default 0.02)")
    g.add_argument("--radius", type=positive_float, default=0.025, help="cylinder radius [m] (default 0.025)")
    g.add_argument(
        "--normal-radius",
        default="0.05",
        metavar="R[,R...]",
        help="radii of the multi-scale normals [m] (default 0.05)",
    )
    g.add_argument(
        "--max-distance", type=positive_float, default=0.05, help="cylinder half-length [m] (default 0.05)"
    )
    g.add_argument(
        "--min-points", type=int_at_least(1), default=5, help="fewest points per cylinder tested (default 5)"
    )
    g.add_argument(
        "--m3c2ep",
        action="store_true",
        help="also py4dgeo's M3C2EP LoD from the model's sigmas (lod_m3c2ep_m; slow: about 7 ms per "
        "core point)",
    )
    t = p.add_argument_group("tests")
    t.add_argument("--alpha", type=open_fraction, default=0.05, help="level of each test (default 0.05)")
    t.add_argument(
        "--fdr",
        choices=["none", "bh", "by"],
        default="bh",
        help="which core points are significant (and the exit code): bh, the Benjamini-Hochberg "
        "false-discovery rate at --alpha (default); by, Benjamini-Yekutieli (holds under any "
        "dependence); none, each core point at --alpha (alpha of an unmoved surface's core points are "
        "flagged on average)",
    )
    p.add_argument(
        "--scan-index", default="0", metavar="I[,J]", help="scan number in a multi-scan file (one per epoch)"
    )
    p.add_argument(
        "--origin",
        metavar="X,Y,Z[;X,Y,Z]",
        help="scanner position in the files' coordinates (LAS files without a grid; one per epoch): the "
        "points keep the files' coordinates",
    )
    p.add_argument("--columns", type=_columns, help=COLUMNS_HELP)
    p.add_argument("--out", default="change", help="output folder (default change)")
    p.add_argument("--force", action="store_true", help="replace files tlsnoise did not write")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def _radii(text: str) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if not v or not all(x > 0 and x < float("inf") for x in v):
        raise TlsnoiseError(
            f"expected radii > 0 in metres, comma separated, got {text!r}", field="--normal-radius"
        )
    return v


def _models(
    args: argparse.Namespace, scans: list[Any], steps: list[float]
) -> tuple[tuple[Any, Any], tuple[Any, Any], dict[str, Any]]:
    """The two epochs' models and range models, and what the report says of them."""
    from ..change import RangeModel, given_model
    from ..change.epoch import line_samples
    from ..model.schema import SIGMA_RANGE, load_model
    from ..model.stochastic import StochasticModel

    given = args.sigma_range is not None
    if bool(args.model) == given:
        raise TlsnoiseError(
            "give the stochastic model: --model model.json (from tlsnoise analyze) or the noise with "
            "--sigma-range MM and --sigma-angle ARCSEC (not both)",
            field="model",
        )
    noise = ("sigma_angle", "sigma_phi", "sigma_lam", "fn_share", "hurst", "time_model", "preset")
    unused = [f"--{k.replace('_', '-')}" for k in noise if getattr(args, k) is not None]
    if args.model and unused:
        raise TlsnoiseError(
            f"{', '.join(unused)} describe given noise; with --model the model file sets it: leave them "
            "out, or leave out --model",
            field="model",
        )
    if args.model:
        if len(args.model) > 2:
            raise TlsnoiseError("expected one model for both epochs or one for each", field="--model")
        docs = [load_model(p) for p in args.model]
        ms = [StochasticModel.from_dict(d) for d in docs]
        for p, mm in zip(args.model, ms, strict=True):
            missing = [c for c in ("r", "phi", "lam") if c not in mm.channels]
            if missing:
                raise TlsnoiseError(
                    f"the model has no {', '.join(missing)}: change needs the noise of r, phi and lam",
                    path=p,
                    field="sources",
                )
        rms = [RangeModel.from_dict(d.get("range_model")) for d in docs]
        if len(ms) == 1:
            ms, rms = ms * 2, rms * 2
        desc = f"from {', '.join(args.model)}"
    else:
        ang = args.sigma_angle
        s_phi = args.sigma_phi if args.sigma_phi is not None else ang
        s_lam = args.sigma_lam if args.sigma_lam is not None else ang
        if s_phi is None or s_lam is None:
            raise TlsnoiseError(
                "give the angles' noise: --sigma-angle ARCSEC (or --sigma-phi and --sigma-lam)",
                field="sigma_angle",
            )
        for opt, v, c, unit in (
            ("--sigma-range", args.sigma_range, "r", MM),
            ("--sigma-phi", s_phi, "phi", ARCSEC),
            ("--sigma-lam", s_lam, "lam", ARCSEC),
        ):
            lo, hi, _ = SIGMA_RANGE[c]  # the bounds of a model file's sigma, in the option's unit
            if not lo <= v * unit <= hi:
                name = "--sigma-angle" if c != "r" and args.sigma_angle == v else opt
                what = "mm" if c == "r" else "arcsec"
                raise TlsnoiseError(
                    f"expected a noise sd in [{lo / unit:.3g}, {hi / unit:.3g}] {what}, got {v:g}", field=name
                )
        if args.preset is not None:
            from ..presets import get_preset

            get_preset(args.preset)  # an unknown (or empty) preset is refused, not taken for none
        continuous = (args.time_model or "continuous") == "continuous"
        # the line period of each epoch's own scan (its preset, time stamps or angular step)
        spl = [
            line_samples(sc, args.preset, st)[0] if continuous else None
            for sc, st in zip(scans, steps, strict=True)
        ]
        mm = [
            given_model(
                args.sigma_range * MM,
                s_phi * ARCSEC,
                s_lam * ARCSEC,
                0.0 if args.fn_share is None else args.fn_share,
                0.95 if args.hurst is None else args.hurst,
                args.time_model or "continuous",
                p,
            )
            for p in spl
        ]
        ms, rms = mm, [RangeModel(), RangeModel()]
        desc = "given on the command line"
    return (ms[0], ms[1]), (rms[0], rms[1]), {"description": desc}


def _per_epoch(text: str | None, option: str, parse: Any) -> list[Any]:
    """``A`` or ``A;B`` (``,`` for integers): one value for both epochs or one for each."""
    if text is None:
        return [None, None]
    parts = text.split(";") if ";" in text or option == "--origin" else text.split(",")
    if len(parts) not in (1, 2) or not all(p.strip() for p in parts):
        raise TlsnoiseError(f"expected one value for both epochs or one for each, got {text!r}", field=option)
    try:
        vals = [parse(p.strip()) for p in parts]
    except argparse.ArgumentTypeError as exc:
        raise TlsnoiseError(str(exc), field=option) from None
    return vals * 2 if len(vals) == 1 else vals


def _index(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise TlsnoiseError(f"expected a scan number >= 0, got {text!r}", field="--scan-index")
    return v


def _read_epochs(args: argparse.Namespace) -> list[Any]:
    """The two epochs' scans; with ``--origin`` each scan's pose carries its origin back, so that the
    points keep the files' coordinates while their polar observations are the scanner's."""
    import numpy as np

    from ..io import read_scan

    origins = _per_epoch(args.origin, "--origin", _origin)
    index = _per_epoch(args.scan_index, "--scan-index", _index)
    scans = []
    for path, i, o in zip((args.epoch1, args.epoch2), index, origins, strict=True):
        sc = read_scan(path, i, origin=o, columns=args.columns)
        if o is not None:
            T = np.eye(4)
            T[:3, 3] = o
            sc.meta.transform = np.asarray(sc.meta.transform, float) @ T
        scans.append(sc)
    return scans


def _check_period(scan: Any, model: Any, step: float) -> None:
    """Warn where a model's line period is not the scan's (its angular step gives 2 pi / step)."""
    import math

    if not model.time.continuous:
        return
    if math.isfinite(step) and step > 0:
        own = 2.0 * math.pi / step
        P = float(model.time.samples_per_line)
        if abs(P - own) > 0.05 * own:
            warnings.warn(
                f"{scan.meta.source}: the model's line period of {P:.6g} samples is not this scan's "
                f"({own:.6g} samples per revolution from its angular step): another setting?",
                TlsnoiseWarning,
                stacklevel=2,
            )


def _warn_settings(args: argparse.Namespace, steps: list[float], models: tuple[Any, Any]) -> None:
    """One model for two epochs of other scan settings, or a model of another setting than its epoch's:
    the flicker's correlation per sample belongs to one angular step (f_laser)."""
    from ..presets import guess_preset, steps_differ

    if steps_differ(steps) and (not args.model or len(args.model) == 1):
        warnings.warn(
            f"{args.epoch1} and {args.epoch2} were scanned at other angular steps "
            f"({steps[0] * 206264.806:.3g} and {steps[1] * 206264.806:.3g} arcsec): one model describes "
            "only one of them; give a model for each (--model M1 M2)",
            TlsnoiseWarning,
            stacklevel=2,
        )
    for path, step, m in zip((args.epoch1, args.epoch2), steps, models, strict=True):
        gp, mp = guess_preset(step), m.meta.get("preset")
        if gp is not None and isinstance(mp, str) and mp.upper() != gp.key:
            warnings.warn(
                f"the model of {path} was estimated at preset {mp}; the scan's angular step says {gp.key}",
                TlsnoiseWarning,
                stacklevel=2,
            )


def _warn_same_points(a: str, b: str, eps: list[Any]) -> None:
    """Two files of the same points (a PTX and its NPZ, a copy): the comparison with itself."""
    from ..pipeline.sameness import SAME_SHARE, same_points

    if os.path.samefile(a, b):
        return  # warned about before reading
    share = same_points(eps[0].xyz, eps[1].xyz)
    if share > SAME_SHARE:
        warnings.warn(
            f"{a} and {b} hold the same points ({100 * share:.0f} % of those looked up coincide: one "
            "scan in two files, e.g. a PTX and its NPZ): every distance is 0 (a test of the set-up, "
            "not a change)",
            TlsnoiseWarning,
            stacklevel=2,
        )


def _model_doc(model: Any, rm: Any, desc: dict[str, Any]) -> dict[str, Any]:
    src = {}
    for c, ch in model.channels.items():
        text = f"{ch.sigma / MM:.4g} mm" if c == "r" else f'{ch.sigma / ARCSEC:.4g}"'
        src[c] = {
            "sigma": ch.sigma,
            "R": ch.R,
            "H": ch.H,
            "sigma_text": text,
            "unit": "m" if c == "r" else "rad",
        }
    tm = "flicker continuous in time over the scan" if model.time.continuous else "lines independent"
    return {
        "description": f"{desc['description']}; {tm}",
        "sources": src,
        "time": model.time.to_dict(),
        "range_model": {"kappa": rm.kappa, "b": rm.b},
    }


def run(args: argparse.Namespace) -> int:
    from .._version import __version__
    from ..change import ChangeOptions, detect_change, epoch_points
    from ..change.epoch import check_lines, read_corepoints
    from ..change.output import CHANGE_OUTPUTS, write_change_outputs
    from ..report.outputs import output_folder

    if args.spacing is not None and args.corepoints:
        raise TlsnoiseError(
            "sets the grid of core points; with --corepoints the file gives them: leave one out",
            field="--spacing",
        )
    opts = ChangeOptions(
        radius=args.radius,
        normal_radii=_radii(args.normal_radius),
        max_distance=args.max_distance,
        spacing=0.02 if args.spacing is None else args.spacing,
        alpha=args.alpha,
        fdr=args.fdr,
        min_points=args.min_points,
        m3c2ep=args.m3c2ep,
    )
    opts.validate()
    if args.fn_share is not None and not 0.0 <= args.fn_share <= 1.0:
        raise TlsnoiseError(f"must lie in [0, 1], got {args.fn_share}", field="--fn-share")
    inputs = [args.epoch1, args.epoch2, *(args.model or []), *([args.corepoints] if args.corepoints else [])]
    folder = output_folder(args.out, args.force, inputs, namespace=CHANGE_OUTPUTS)  # checked before any work
    with folder:  # staged before any work: an unwritable --out stops here
        core = read_corepoints(args.corepoints) if args.corepoints else None
        same_index = len(set(_per_epoch(args.scan_index, "--scan-index", _index))) == 1
        if (
            same_index
            and os.path.exists(args.epoch1)
            and os.path.exists(args.epoch2)
            and os.path.samefile(args.epoch1, args.epoch2)
        ):
            warnings.warn(
                f"{args.epoch1} is compared with itself: every distance is 0 (a test of the set-up, not "
                "a change)",
                TlsnoiseWarning,
                stacklevel=2,
            )
        scans = _read_epochs(args)
        steps = [sc.angular_steps()[0] for sc in scans]  # once: each is a median over the grid
        models, rms, desc = _models(args, scans, steps)
        _warn_settings(args, steps, models)
        for sc, mm, st in zip(scans, models, steps, strict=True):
            check_lines(sc, mm.time.samples_per_line if mm.time.continuous else None)
            _check_period(sc, mm, st)
        eps = [epoch_points(s) for s in scans]
        _warn_same_points(args.epoch1, args.epoch2, eps)
        res = detect_change(eps[0], eps[1], models, opts, core, rms)
        s = res.summary
        changed = s["n_significant"] > 0
        verdict = (
            f"{s['n_significant']} of {s['n_tested']} core points changed significantly"
            if changed
            else f"no significant change at any of {s['n_tested']} core points"
        )
        doc = {
            "schema": "tlsnoise.change/1",
            "tlsnoise_version": __version__,
            "command": ["tlsnoise", *sys.argv[1:]],
            "epochs": [args.epoch1, args.epoch2],
            "verdict": verdict,
            "summary": s,
            "model": _model_doc(models[0], rms[0], desc),
            "model_epoch2": _model_doc(models[1], rms[1], desc),
            "units": "metres, radians",
        }
        write_change_outputs(res, doc, folder.path)
    if args.json:
        print_json(doc)
    else:
        for line in summary_lines(doc, args.out):
            print(line)
    return EXIT_MOVED if changed else 0


def _model_lines(doc: dict[str, Any]) -> list[str]:
    """The model line (one per epoch where the epochs' models differ)."""

    def text(m: dict[str, Any]) -> str:
        return ", ".join(
            f"{c} {v['sigma_text']} (R {v['R']:.2f}, H {v['H']:.3f})" for c, v in m["sources"].items()
        )

    m1, m2 = doc["model"], doc["model_epoch2"]
    if m1 == m2:
        return [f"  model: {m1['description']}: {text(m1)}"]
    return [
        f"  model, epoch 1: {m1['description']}: {text(m1)}",
        f"  model, epoch 2: {m2['description']}: {text(m2)}",
    ]


def summary_lines(doc: dict[str, Any], out: str) -> list[str]:
    """What ``tlsnoise change`` prints (from its document)."""
    s = doc["summary"]
    o = s["options"]
    n = s["n_tested"]

    def mm(v: float | None) -> str:
        return "–" if v is None else f"{v * 1e3:.3f} mm"

    grid = f"a {o['spacing_m'] * 100:g} cm grid" if o["spacing_m"] else "given"
    rules = {
        "none": f"each core point at alpha {s['alpha']:g}",
        "bh": f"false-discovery rate {s['alpha']:g}, Benjamini-Hochberg",
        "by": f"false-discovery rate {s['alpha']:g}, Benjamini-Yekutieli",
    }
    share = f"{100 * s['n_significant'] / n:.1f} %" if n else "–"
    lines = [
        f"change {doc['epochs'][0]} -> {doc['epochs'][1]}: {s['n_core']} core points ({grid}), "
        f"cylinders {o['radius_m'] * 100:g} cm, {n} tested (>= {o['min_points']} points in each epoch)",
        *_model_lines(doc),
        f"  {doc['verdict']} ({share}; {rules[s['fdr']]})",
        f"  median LoD: {mm(s['median_lod_m'])} with the fully populated model; "
        f"{mm(s['median_lod_independent_m'])} with every point independent, "
        f"{mm(s['median_lod_m3c2_m'])} py4dgeo's (roughness)",
        f"  beyond each LoD (each core point at alpha {s['alpha']:g}): {s['n_exceeding_lod']} (full model; "
        f"{s['expected_false_alarms']:.1f} expected if nothing moved, in clusters with correlated noise), "
        f"{s['n_exceeding_lod_independent']} (independent points), {s['n_exceeding_lod_m3c2']} (py4dgeo)",
    ]
    if s.get("median_lod_m3c2ep_m") is not None:
        lines.append(
            f"  py4dgeo's M3C2EP: median LoD {mm(s['median_lod_m3c2ep_m'])}, "
            f"{s['n_exceeding_lod_m3c2ep']} core points beyond it"
        )
    if s["significant_distance_m"] is not None:
        q = s["significant_distance_m"]
        lines.append(
            f"  significant distances: median {q['median'] * 1e3:+.3f} mm, from {q['min'] * 1e3:+.3f} to "
            f"{q['max'] * 1e3:+.3f} mm (+: towards the scanner)"
        )
    for note in s.get("notes", []):
        lines.append(f"  note: {note}")
    if s["cylinder_count_mismatch"]:
        lines.append(
            f"  note: {s['cylinder_count_mismatch']} cylinder(s) hold other point counts than py4dgeo's "
            "(a point exactly on the boundary of two of py4dgeo's cylinder slabs, e.g. a core point "
            "that is a point of the cloud)"
        )
    lines.append(f"  written: {out}/ (change.csv, change.npz, change.las, change.json, report.html)")
    return lines
