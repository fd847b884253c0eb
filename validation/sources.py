"""Validation of the source model (the noise of range, phi and lam from the misclosures).

    python validation/sources.py [--reps 50] [--workers 2] [--out docs/validation_sources.md]

Seeded simulations with known truth (tlsnoise's simulator), analysed as ``tlsnoise analyze`` does
(LMedS, Gauss-Helmert plane with the prior, misclosures at 4 robust scales, source fit):

- ``facing``: one 0.5 m panel facing the scanner at 20 m, EH;
- ``three``: facing 0.5 m + yaw 70 + pitch 60 (0.6 m panels), all at 20 m, EH (the issue's case);
- ``sh_yaw75``: one 0.5 m panel yawed 75 degrees at 5 m, SH;
- ``incidence``: range noise growing as 1/cos(incidence) (kappa = 1), facing at 20 m and yaw 70 /
  pitch 60 at 10 m (0.3 m panels) and at 20 m (0.6 m), EH;
- ``intensity``: the same targets, range noise ``sigma_r (I / 0.43)^-0.5`` (Wujanz et al. 2017)
  with a Lambertian intensity ``0.43 cos(incidence)``: the intensity and incidence models describe it
  alike (``log I`` is ``log cos`` plus a constant here), either may be chosen; a fitted intensity
  model's sigma_r (at the median intensity) is converted to normal incidence for the table.

Truth: sigma_r 0.3 mm, angle noise 1e-5 rad (2.06"), every source R = 0.6, H = 0.9.  Per parameter:
mean and bias, the spread of the estimates against the mean reported SE and the Cramer-Rao bound of
``tlsnoise plan`` for the same geometry, the coverage of the reported 95 % intervals (over the runs
that call the parameter identified), and the share of runs that call it identified.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tlsnoise import __version__
from tlsnoise.extraction.target import Points, PolarPrior, fit_points
from tlsnoise.noise import sources as S
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.simulation.plan import PlannedTarget, plan_targets

A = 1e-5
DEG = math.pi / 180
TRUTH = {"r": (0.3e-3, 0.6, 0.9), "phi": (A, 0.6, 0.9), "lam": (A, 0.6, 0.9)}
# facing at 20 m; yawed 70 and pitched 60 degrees at 10 m (0.3 m panels) and at 20 m (0.6 m)
TWO_DISTANCES = [
    dict(distance=20.0, width=0.5, height=0.5),
    dict(distance=10.0, width=0.3, height=0.3, yaw=70 * DEG),
    dict(distance=20.0, width=0.6, height=0.6, yaw=70 * DEG),
    dict(distance=10.0, width=0.3, height=0.3, pitch=60 * DEG),
    dict(distance=20.0, width=0.6, height=0.6, pitch=60 * DEG),
]
CASES = {
    "facing": ("EH", [dict(distance=20.0, width=0.5, height=0.5)], {}),
    "three": (
        "EH",
        [
            dict(distance=20.0, width=0.5, height=0.5),
            dict(distance=20.0, width=0.6, height=0.6, yaw=70 * DEG),
            dict(distance=20.0, width=0.6, height=0.6, pitch=60 * DEG),
        ],
        {},
    ),
    "sh_yaw75": ("SH", [dict(distance=5.0, width=0.5, height=0.5, yaw=75 * DEG)], {}),
    "incidence": ("EH", TWO_DISTANCES, {"range_incidence_kappa": 1.0}),
    "intensity": ("EH", TWO_DISTANCES, {"range_intensity_b": -0.5, "intensity_lambertian": True}),
}


def _noise() -> dict[str, ChannelNoise]:
    return {c: ChannelNoise(*v) for c, v in TRUTH.items()}


def one(args: tuple[str, int]) -> dict:
    case, seed = args
    preset, targets, extra = CASES[case]
    parts = []
    for i, t in enumerate(targets):
        base = 1000 * seed + 100 * list(CASES).index(case)  # independent seeds per case and run
        sim = simulate_panel(PanelScenario(preset=preset, noise=_noise(), seed=base + i, **t, **extra))
        pa = fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(0.3e-3, 0.0, A, A), seed=seed)
        parts.append(S.plane_source_data(pa, name=str(i)))
    t0 = time.perf_counter()
    data = S.combine(parts)
    fit = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A})
    rm = fit.range_model
    if "intensity" in rm["kind"]:
        # the fit's sigma_r is at the median intensity of the points, the simulator's at normal
        # incidence (I = 0.43): sigma_r(0.43) = sigma_r(I_median) (0.43 / I_median)^b
        f = (0.43 / float(np.exp(np.median(data.log_int)))) ** rm["b"]
        p = fit.params["r"]
        p["sigma"] *= f
        p["se"]["sigma"] *= f
        if "ci95" in p:
            p["ci95"]["sigma"] = [v * f for v in p["ci95"]["sigma"]]
    return {
        "seconds": time.perf_counter() - t0,
        "params": fit.params,
        "range_model": fit.range_model,
        "n_points": fit.n_points,
    }


def crb(case: str) -> dict:
    preset, targets, extra = CASES[case]
    planned = [
        PlannedTarget(t["distance"], t["width"], t["height"], t.get("yaw", 0.0), t.get("pitch", 0.0))
        for t in targets
    ]
    return plan_targets(planned, _noise(), preset=preset, kappa=extra.get("range_incidence_kappa", 0.0))


def summarize(case: str, runs: list[dict]) -> list[str]:
    plan = crb(case)
    lines = [
        f"### `{case}`",
        "",
        f"{len(runs)} runs, {runs[0]['n_points']} points per run; source fit "
        f"{np.median([r['seconds'] for r in runs]):.2f} s (median).",
        "",
        "| source | parameter | truth | mean estimate | bias | SD of estimates | mean SE | CRB (plan) "
        "| 95 % coverage | identified |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in S.SOURCES:
        for k, name in enumerate(("sigma", "R", "H")):
            truth = TRUTH[s][k]
            ident = [r for r in runs if r["params"][s]["identified"][name]]
            share = len(ident) / len(runs)
            bound = plan["sources"][s]["se"][name]
            bound_txt = f"{bound:.3g}" if bound is not None and bound < 1e3 * max(truth, 1e-3) else "∞"
            if not ident:
                lines.append(
                    f"| {s} | {name} | {truth:.3g} | – | – | – | – | {bound_txt} | – | {100 * share:.0f} % |"
                )
                continue
            est = np.array([r["params"][s][name] for r in ident])
            se = np.array([r["params"][s]["se"][name] for r in ident], dtype=float)  # None -> nan
            cover = []
            for r in ident:
                ci = r["params"][s].get("ci95", {}).get(name)
                if ci is not None:
                    cover.append(ci[0] <= truth <= ci[1])
            bias = est.mean() - truth
            bias_txt = f"{100 * bias / truth:+.1f} %" if name == "sigma" else f"{bias:+.3f}"
            sd = est.std(ddof=1) if len(est) > 1 else 0.0
            mean_se = np.nanmean(se) if np.isfinite(se).any() else float("nan")
            cov_txt = f"{100 * np.mean(cover):.0f} %" if cover else "–"
            lines.append(
                f"| {s} | {name} | {truth:.3g} | {est.mean():.4g} | {bias_txt} | {sd:.3g} "
                f"| {mean_se:.3g} | {bound_txt} | {cov_txt} | {100 * share:.0f} % |"
            )
    kinds = [r["range_model"]["kind"] for r in runs]
    kap = [r["range_model"]["kappa"] for r in runs if "incidence" in r["range_model"]["kind"]]
    bb = [r["range_model"]["b"] for r in runs if "intensity" in r["range_model"]["kind"]]
    lines += [
        "",
        "Range model chosen (BIC): "
        + ", ".join(f"{k} in {kinds.count(k)}" for k in sorted(set(kinds)))
        + (
            f"; kappa mean {np.mean(kap):.3f}, SD {np.std(kap, ddof=1) if len(kap) > 1 else 0:.3f}"
            if kap
            else ""
        )
        + (f"; b mean {np.mean(bb):.3f}, SD {np.std(bb, ddof=1) if len(bb) > 1 else 0:.3f}" if bb else "")
        + ".",
        "",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--reps-incidence", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--out", default="docs/validation_sources.md")
    a = ap.parse_args(argv)
    t0 = time.time()
    out = [
        "# Validation of the source model",
        "",
        "The noise of the observations themselves (range, phi, lam), estimated from the misclosures "
        "of one or several planes (docs/method.md, *Source model*). Written by "
        f"`python validation/sources.py --reps {a.reps} --reps-incidence {a.reps_incidence}` "
        f"(tlsnoise {__version__}, Python {platform.python_version()}, NumPy {np.__version__}).",
        "",
        __doc__.split("\n\n", 2)[2].split("\n\nTruth")[0].strip(),
        "",
        "Truth: sigma_r 0.3 mm, angle noise 1e-5 rad (2.06 arcsec), every source R = 0.6, H = 0.9. "
        "'identified' is the share of runs in which the rule of `tlsnoise.noise.sources` (relative SE "
        "of sigma <= 0.3; SE of R, H <= 0.15) calls the parameter identified; the other columns are "
        "over those runs. Coverage: share of the reported 95 % intervals that hold the truth. CRB: "
        "the Cramer-Rao bound `tlsnoise plan` prints for the geometry, at the truth.",
        "",
    ]
    with ProcessPoolExecutor(a.workers) as pool:
        for case in a.cases.split(","):
            reps = a.reps_incidence if case in ("incidence", "intensity") else a.reps
            runs = list(pool.map(one, [(case, s) for s in range(1, reps + 1)]))
            out += summarize(case, runs)
            print(f"{case}: {reps} runs done ({time.time() - t0:.0f} s)", file=sys.stderr)
    out.append(f"Total run time {time.time() - t0:.0f} s on {a.workers} worker processes.")
    Path(a.out).write_text("\n".join(out) + "\n")
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
