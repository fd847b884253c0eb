"""``tlsnoise deform``: did the target move between two epochs? congruence test, full vs diagonal VCM."""

from __future__ import annotations

import argparse

from ..errors import TlsnoiseError
from .options import (
    EXIT_MOVED,
    add_analysis_options,
    analysis_kwargs,
    estimation_options_given,
    load_stochastic_model,
    print_json,
)
from .types import int_at_least, open_fraction

HELP = "did the target move between two epochs? congruence test, full vs diagonal VCM"


def add_arguments(p: argparse.ArgumentParser) -> None:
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


def run(args: argparse.Namespace) -> int:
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
    columns = kw.pop("columns", None)
    model = (
        load_stochastic_model(args.model, need=("r", "phi", "lam"), command="tlsnoise deform")
        if args.model
        else None
    )  # checked before the scans are read
    scans = [
        read_scan(p, args.scan_index, origin=origin, columns=columns) for p in (args.epoch1, args.epoch2)
    ]
    if model is not None:
        models = model
    else:
        models = [
            estimate_model(s, path, args.allow_partial, **kw)
            for s, path in zip(scans, (args.epoch1, args.epoch2), strict=True)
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
        print_json(d)
        return moved
    for note in d["notes"]:
        print(note if note.startswith("time model:") else f"warning: {note}")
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
        pv = (
            f"p < {t['p_resolution']:.2g} (no drawn T reached it)"
            if t.get("p_below_resolution")
            else f"p = {t['p']:.3g}"
        )
        print(
            f"  {label:20}: {verdict}: T = {t['T']:.3f} {'>' if t['reject'] else '<='} k = {t['k']:.3f} "
            f"({how}; alpha {t['alpha']}), {pv}"
        )
    if d["full"]["reject"] != d["diagonal"]["reject"]:
        print(
            "  The two models disagree: trust the fully populated one; the diagonal model ignores the "
            "correlation of the noise and overstates the precision."
        )
    return moved
