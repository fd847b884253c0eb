"""``tlsnoise series``: characterise residual series you already have (one column per channel)."""

from __future__ import annotations

import argparse

from .options import fmt, print_json
from .types import laser_frequency

HELP = "characterise residual series you already have (one column per channel)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="text/CSV (one column per channel, optional header) or .npy")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--f-laser", type=laser_frequency, default=None, help="laser measuring frequency [Hz]")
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


def run(args: argparse.Namespace) -> int:
    from ..noise.adequacy import LR_WHITE_95
    from ..pipeline.series import characterize_file
    from ..presets import resolve_f_laser

    f_laser = resolve_f_laser(args.preset, args.f_laser)
    out = characterize_file(
        args.file, f_laser, detrend=args.detrend, zero_phase=args.zero_phase, debiased=args.debiased
    )
    cross = out["cross"]
    if args.json:
        print_json(out)
        return 0
    print(
        f"{args.file}: {len(out['channels'])} channel(s)" + (f", f_laser {f_laser:.0f} Hz" if f_laser else "")
    )
    for name, ch in out["channels"].items():
        pa, jf, jp = ch["paper"], ch["joint_wn_fgn"], ch["joint_wn_powerlaw"]
        ad, bd = out["adequacy"][name], out["bounds"].get(name, {})
        print(f"\n[{name}]  n = {ch['n']}  best model (BIC): {ch['best_model']}")
        verdict = (
            "white + fGn model adequate" if ad["verdict"] == "adequate" else "white + fGn model NOT adequate"
        )
        print(
            f"  verdict: {verdict} (Milhoj p = {fmt(ad.get('milhoj_p'), '.2g')}, low band p = "
            f"{fmt(ad.get('low_band_p'), '.2g')})" + "".join(f"; {p_}" for p_ in ad["problems"])
        )
        for a_ in ad["advice"]:
            print(f"  try: {a_}")
        print(
            f"  paper (Butterworth):  R_FN/tot = {fmt(pa['R_fn_tot'], '.1f')} %  "
            f"fc = {fmt(pa['fc_cycles_per_sample'], '.4g')} cyc/sample"
            + (f" = {fmt(pa['fc_hz'], '.4g')} Hz" if pa["fc_hz"] is not None else "")
            + f"  raw slope {fmt(pa['alpha_raw'], '.3f')}"
            + (f"  flags: {', '.join(pa['flags'])}" if pa["flags"] else "")
        )
        if "R_upper" in bd:
            ub = bd["R_upper"]["bound"]
            print(
                f"  joint WN + fGn:       no flicker detected (likelihood ratio against white noise "
                f"{fmt(jf['gof']['flicker_lr'], '.2f')} < {LR_WHITE_95}): "
                + (f"R <= {100 * ub:.1f} % (95 %, profile likelihood)" if ub is not None else "R not bounded")
                + "; H not estimated"
            )
        elif "H_lower" in bd:
            lb = bd["H_lower"]["bound"]
            print(
                f"  joint WN + fGn:       R = {fmt(jf['R_fn_tot'], '.1f')} +- {fmt(jf['R_se'], '.1f')} %"
                f"  H at the upper bound {jf['H']:.2f}: "
                + (f"H >= {lb:.3f} (95 %, profile likelihood)" if lb is not None else "H not bounded")
            )
        else:
            print(
                f"  joint WN + fGn:       R = {fmt(jf['R_fn_tot'], '.1f')} +- {fmt(jf['R_se'], '.1f')} %"
                f"  H = {fmt(jf['H'], '.3f')} +- {fmt(jf['H_se'], '.3f')}"
                + (f"  flags: {', '.join(jf['flags'])}" if jf["flags"] else "")
            )
        print(
            f"  joint WN + power law: R = {fmt(jp['R_fn_tot'], '.1f')} +- {fmt(jp['R_se'], '.1f')} %"
            f"  d = {fmt(jp['d'], '.3f')} +- {fmt(jp['d_se'], '.3f')}"
            + (f"  flags: {', '.join(jp['flags'])}" if jp["flags"] else "")
        )
        wf, wp = ch["whittle_fgn"], ch["whittle_powerlaw"]
        print(
            f"  fGn alone: H = {fmt(wf['H'], '.3f')} +- {fmt(wf['H_se'], '.3f')}   "
            f"power law alone: d = {fmt(wp['d'], '.3f')} +- {fmt(wp['d_se'], '.3f')} "
            f"(alpha {fmt(wp['alpha'], '.3f')})"
        )
    if cross is not None:
        c = cross
        print(
            f"\n[phi,lam]  r_c = {fmt(c['r_c'], '.3f')}  sigma^2 = {fmt(c['sigma2'], '.4g')}  "
            f"lag-0 correlation = {fmt(c['corr0'], '.3f')}"
            + (f"  flags: {', '.join(c['flags'])}" if c["flags"] else "")
        )
    return 0
