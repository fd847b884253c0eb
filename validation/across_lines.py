"""The test of independent lines against simulated truth: false alarms (lines independent) and power
(flicker continuous in time, lines one mirror revolution apart).

    python validation/across_lines.py [--seeds 15] [--out docs/validation_across_lines.md]
    python validation/across_lines.py --given-continuous 8   # the SE under the continuous model

A 0.5 x 0.5 m panel facing the scanner at 5 m, H preset (161 lines x 161 rows, about 26,000
points); the source model and its test of independent lines as ``tlsnoise analyze --preset H`` runs
them.  Two noise settings: the simulator's default (range 0.3 mm R 0.5, angles 2" R 0.6/0.55, every
H 0.95) and a strong flicker (R 0.8 in every channel).  Each seed is one scan; the rejection rate at
alpha is the share of scans with ``p_independent < alpha`` (Wilson 95 % intervals).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.pipeline.analysis import analyze_scan
from tlsnoise.pipeline.options import AnalysisOptions
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

NOISE = {
    "default": None,
    "strong flicker (R 0.8)": {
        "r": ChannelNoise(0.3e-3, 0.8, 0.95),
        "phi": ChannelNoise(2 * ARCSEC, 0.8, 0.95),
        "lam": ChannelNoise(2 * ARCSEC, 0.8, 0.95),
    },
}
ALPHAS = (0.01, 0.05)


def one(time_model: str, noise: dict | None, seed: int) -> tuple[float, float, str, float, float]:
    kw = {} if noise is None else {"noise": noise}
    sc = PanelScenario(
        preset="H", width=0.5, height=0.5, distance=5.0, seed=seed, time_model=time_model, **kw
    )
    res = analyze_scan(simulate_panel(sc).scan, **AnalysisOptions(preset="H").pipeline_kwargs())
    a = res.to_dict()["across_lines"]
    r = res.sources.params["r"]
    chosen = (a.get("time_model") or {}).get("model", "not judged")
    return float(a["p_independent"]), float(a["line_mean_acf"][0]), chosen, r["sigma"], r["se"]["sigma"]


def rate(k: int, n: int) -> str:
    ci = binomtest(k, n).proportion_ci(method="wilson")
    return f"{k}/{n} = {k / n:.2f} [{ci.low:.2f}, {ci.high:.2f}]"


def given_continuous(args: argparse.Namespace) -> None:
    """The range sigma's standardised errors under the continuous model given (seeds 1000 ...)."""
    t0 = time.time()
    rows = ["| seed | sigma [mm] | SE [mm] | H | z |", "|---|---|---|---|---|"]
    zs = []
    for s in range(args.given_continuous):
        sc = PanelScenario(
            preset="H", width=0.5, height=0.5, distance=5.0, seed=1000 + s, time_model="continuous"
        )
        opts = AnalysisOptions(preset="H", time_model="continuous")
        r = analyze_scan(simulate_panel(sc).scan, **opts.pipeline_kwargs()).sources.params["r"]
        z = (r["sigma"] - 0.3e-3) / r["se"]["sigma"]
        zs.append(z)
        rows.append(
            f"| {1000 + s} | {1e3 * r['sigma']:.4f} | {1e3 * r['se']['sigma']:.4f} | "
            f"{r['H']:.3f} | {z:+.2f} |"
        )
        print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"Command: `python validation/across_lines.py --given-continuous {args.given_continuous}`; "
            f"tlsnoise {__version__}, Python {platform.python_version()}, NumPy {np.__version__}; "
            f"{time.time() - t0:.0f} s.",
            "",
            "The panel of the section above with flicker continuous in time (default noise), analysed "
            "with `--time-model continuous` (the true time model given): the range sigma against its "
            "reported SE.",
            "",
            *rows,
            "",
            f"Mean z {np.mean(zs):+.2f}, SD {np.std(zs, ddof=1):.2f}; within 2 SE in "
            f"{int(np.sum(np.abs(zs) <= 2))} of {len(zs)}.",
        ]
    )
    write_section(
        args.out,
        "# Validation: the test of independent lines",
        "## The range noise's SE under the continuous model",
        body,
    )
    print(body)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=15)
    ap.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "validation_across_lines.md")
    )
    ap.add_argument(
        "--given-continuous",
        type=int,
        default=0,
        metavar="N",
        help="instead: N continuous scans (default noise) analysed with --time-model continuous, the "
        "range sigma's standardised errors (sigma - 0.3 mm) / SE",
    )
    args = ap.parse_args()
    if args.given_continuous:
        return given_continuous(args)
    t0 = time.time()
    rows = []
    for label, noise in NOISE.items():
        for tm in ("lines_independent", "continuous"):
            ps, acfs, chosen, zs, rs = [], [], [], [], []
            for s in range(args.seeds):
                p, acf, ch, r, se = one(tm, noise, 1000 + s)
                ps.append(p)
                acfs.append(acf)
                chosen.append(ch)
                rs.append(r)
                zs.append((r - 0.3e-3) / se)
                print(label, tm, s, f"p={p:.3g} acf1={acf:+.2f} time model {ch} r {1e3 * r:.4f}", flush=True)
            ps_a = np.array(ps)
            right = sum(c == tm for c in chosen)
            cover = int(np.sum(np.abs(zs) <= 2))
            rows.append(
                f"| {label} | {tm} | "
                + " | ".join(rate(int((ps_a < a).sum()), ps_a.size) for a in ALPHAS)
                + f" | {np.median(ps_a):.2g} | {np.mean(acfs):+.2f} | {rate(right, len(chosen))} | "
                f"{1e3 * np.mean(rs):.4f} | {cover}/{len(zs)} |"
            )
    body = "\n".join(
        [
            f"Command: `python validation/across_lines.py --seeds {args.seeds}`; tlsnoise {__version__}, "
            f"Python {platform.python_version()}, NumPy {np.__version__}; {time.time() - t0:.0f} s.",
            "",
            "The scene: " + " ".join(__doc__.split("\n\n")[2].split()),
            "",
            "| noise | time model of the truth | rejected at 0.01 | rejected at 0.05 | median p | "
            "mean lag-1 acf of the line means | time model chosen right | mean range sigma [mm] | "
            "range within 2 SE of 0.3 mm |",
            "|---|---|---|---|---|---|---|---|---|",
            *rows,
            "",
            "With independent lines the rejection rate is the false-alarm rate (its interval should hold "
            "alpha); with flicker continuous in time it is the power. The time model is chosen by the "
            "likelihood (within-line spectra and line sums, each model at its optimum); the range noise "
            "is the source fit's under the chosen model (true 0.3 mm).",
        ]
    )
    write_section(args.out, "# Validation: the test of independent lines", "## Rejection rates", body)
    print(body)


if __name__ == "__main__":
    main()
