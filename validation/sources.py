"""Validation of the source model (the noise of range, phi and lam from the misclosures).

    python validation/sources.py [--reps 20] [--workers 2] [--cases a,b] [--out docs/validation_sources.md]

(one section per case, rewritten by each run that names it)

Seeded simulations with known truth (tlsnoise's simulator), analysed as ``tlsnoise analyze`` does
(LMedS, Gauss-Helmert plane with the prior, misclosures at 4 robust scales, the source fit with the
default range models), over a grid that leaves the path the estimator was first validated on:
distinct truths per source (sigma_phi != sigma_lam, R and H different per source, H 0.8-0.97),
priors off by 0.3x and 3x, SH, UH and EH, 5-20 m, range noise growing with incidence at one and at
two distances, lines of 60-400 samples, flicker continuous in time across lines, and a target of
more than a million points.  The line period is the preset's (one mirror revolution), so the time
model is chosen as in ``tlsnoise analyze``.  Each section
says its set-up.  Per parameter: mean and bias, the spread of the estimates against the mean
reported SE and the Cramer-Rao bound of ``tlsnoise plan`` for the same geometry, the coverage of the
reported 95 % intervals over the runs that call the parameter identified (with its binomial SE),
and the share of runs that call it identified.  A parameter called identified should cover its
truth in at least 90 % of the runs (the check column), or the case's notes say why not.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from tlsnoise import __version__
from tlsnoise.extraction.target import Points, PolarPrior, fit_points
from tlsnoise.noise import sources as S
from tlsnoise.presets import get_preset
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.simulation.panel import samples_per_line
from tlsnoise.simulation.plan import PlannedTarget, plan_targets

A = 1e-5
DEG = math.pi / 180
ARCSEC = math.pi / 180 / 3600
# the validation of before: one truth for every source
SAME = {"r": (0.3e-3, 0.6, 0.9), "phi": (A, 0.6, 0.9), "lam": (A, 0.6, 0.9)}
# distinct truths per source (the hall of the issue "Calibration from the scene")
DISTINCT = {"r": (0.3e-3, 0.5, 0.9), "phi": (1.5e-5, 0.7, 0.95), "lam": (8e-6, 0.4, 0.85)}
# the SH case (the simulator's defaults)
SH_TRUTH = {"r": (0.3e-3, 0.5, 0.95), "phi": (A, 0.6, 0.95), "lam": (A, 0.55, 0.95)}
HIGH_H = {"r": (0.5e-3, 0.3, 0.97), "phi": (2e-5, 0.8, 0.8), "lam": (1.2e-5, 0.6, 0.97)}


def _t(d, w, h=None, yaw=0.0, pitch=0.0):
    return dict(distance=d, width=w, height=w if h is None else h, yaw=yaw * DEG, pitch=pitch * DEG)


THREE_20 = [_t(20, 0.5), _t(20, 0.6, yaw=70), _t(20, 0.6, pitch=60)]
TWO_DISTANCES = [
    _t(20, 0.5),
    _t(10, 0.3, yaw=70),
    _t(20, 0.6, yaw=70),
    _t(10, 0.3, pitch=60),
    _t(20, 0.6, pitch=60),
]
SH_10 = [_t(10, 0.5), _t(10, 1.0, yaw=70), _t(10, 1.0, pitch=60)]

# name: preset, targets, truth, simulator options, fit options, prior scale, description
CASES = {
    "facing": ("EH", [_t(20, 0.5)], SAME, {}, {}, 1.0, "one 0.5 m panel facing the scanner at 20 m, EH"),
    "three": (
        "EH",
        THREE_20,
        SAME,
        {},
        {},
        1.0,
        "facing 0.5 m + yaw 70 + pitch 60 (0.6 m panels), all at 20 m, EH",
    ),
    "three_constant": (
        "EH",
        THREE_20,
        SAME,
        {},
        {"range_models": "constant"},
        1.0,
        "the same with --range-model constant (the range noise asserted not to depend on incidence)",
    ),
    "sh_yaw75": (
        "SH",
        [_t(5, 0.5, yaw=75)],
        SAME,
        {},
        {},
        1.0,
        "one 0.5 m panel yawed 75 degrees at 5 m, SH",
    ),
    "sh10": (
        "SH",
        SH_10,
        SH_TRUTH,
        {},
        {},
        1.0,
        "the issue's case: facing 0.5 m, yaw 70 and pitch 60 on 1 m panels at 10 m, SH",
    ),
    "sh10_prior_0.3": ("SH", SH_10, SH_TRUTH, {}, {}, 0.3, "the same, the prior 0.3 times the truth"),
    "sh10_prior_3": ("SH", SH_10, SH_TRUTH, {}, {}, 3.0, "the same, the prior 3 times the truth"),
    "distinct_two_distances": (
        "EH",
        TWO_DISTANCES,
        DISTINCT,
        {},
        {},
        3.0,
        "distinct truths; facing at 20 m, yaw 70 and pitch 60 at 10 m (0.3 m) and 20 m (0.6 m), EH; prior 3x",
    ),
    "incidence_two_distances": (
        "EH",
        TWO_DISTANCES,
        SAME,
        {"range_incidence_kappa": 1.0},
        {},
        1.0,
        "range noise growing as 1/cos(incidence) (kappa = 1), the two-distance targets, EH",
    ),
    "incidence_one_distance": (
        "EH",
        THREE_20,
        SAME,
        {"range_incidence_kappa": 0.6},
        {},
        1.0,
        "range noise growing as cos(incidence)^-0.6 at one distance (the three targets at 20 m): the "
        "angles are confounded with it",
    ),
    "uh_short_lines": (
        "UH",
        [_t(15, 0.5), _t(15, 0.6, yaw=70), _t(15, 0.6, pitch=60), _t(7, 0.4, yaw=70), _t(7, 0.12, pitch=60)],
        HIGH_H,
        {},
        {},
        0.3,
        "high and distinct H (0.8-0.97); UH, 15 m and 7 m, the pitched panels with lines of 125 and 60 "
        "samples; prior 0.3x",
    ),
    "continuous_distinct": (
        "SH",
        SH_10,
        DISTINCT,
        {"time_model": "continuous"},
        {},
        0.3,
        "off the estimator's path: distinct truths per source, the flicker of every source continuous "
        "in time across the lines, the SH targets at 10 m, prior 0.3x",
    ),
    "h_mixed_prior_2": (
        "H",
        [_t(12, 1.0), _t(6, 1.2, yaw=60), _t(8, 1.5, pitch=55)],
        {"r": (0.5e-3, 0.3, 0.85), "phi": (2.5e-5, 0.5, 0.9), "lam": (1.2e-5, 0.7, 0.95)},
        {},
        {},
        2.0,
        "off the estimator's path (added with the coarse multistart): the H preset, truths unlike the "
        "others (range 0.5 mm R 0.3 H 0.85, phi 5.16 arcsec R 0.5 H 0.9, lam 2.48 arcsec R 0.7 H 0.95), "
        "targets at 6, 8 and 12 m, prior 2x",
    ),
    "eh_prior_half": (
        "EH",
        [_t(15, 0.6), _t(12, 0.8, yaw=65), _t(18, 0.8, pitch=60)],
        {"r": (0.4e-3, 0.4, 0.92), "phi": (1.2e-5, 0.65, 0.88), "lam": (7e-6, 0.5, 0.93)},
        {},
        {},
        0.5,
        "off the estimator's path (added with the large-scan work): the EH preset, other truths "
        "(range 0.4 mm R 0.4 H 0.92, phi 2.48 arcsec R 0.65 H 0.88, lam 1.44 arcsec R 0.5 H 0.93), "
        "targets at 12, 15 and 18 m, prior half the truth",
    ),
    "large": (
        "EH",
        [_t(10, 1.0), _t(12, 1.0, yaw=65)],
        DISTINCT,
        {},
        {},
        1.0,
        "a facing 1 m panel at 10 m (1.5 M points) and a yawed one at 12 m, EH",
    ),
}


def _noise(truth) -> dict[str, ChannelNoise]:
    return {c: ChannelNoise(*v) for c, v in truth.items()}


def one(args: tuple[str, int]) -> dict:
    case, seed = args
    preset, targets, truth, extra, fit_kw, scale, _ = CASES[case]
    parts = []
    prior_s = {s: truth[s][0] * scale for s in S.SOURCES}
    for i, t in enumerate(targets):
        base = 1000 * seed + 100 * list(CASES).index(case)  # independent seeds per case and run
        sim = simulate_panel(PanelScenario(preset=preset, noise=_noise(truth), seed=base + i, **t, **extra))
        pa = fit_points(
            Points.from_mask(sim.scan, sim.scan.valid),
            PolarPrior(prior_s["r"], 0.0, prior_s["phi"], prior_s["lam"]),
            seed=seed,
        )
        parts.append(S.plane_source_data(pa, name=str(i)))
    t0 = time.perf_counter()
    data = S.combine(parts)
    # the line period as analyze knows it from the preset (one mirror revolution, 1/14 s): the time
    # model is judged as in a real run
    P = samples_per_line(get_preset(preset).f_laser_hz, 14.0)
    fit = S.fit_sources(data, prior=prior_s, samples_per_line=P, **fit_kw)
    return {
        "seconds": time.perf_counter() - t0,
        "params": fit.params,
        "range_model": fit.range_model,
        "n_points": fit.n_points,
        "likelihood": fit.likelihood,
        "p_independent": fit.across.p_independent,
        "time_model": (fit.across.time or {}).get("model", "not judged"),
        "multimodal": fit.multimodal,
        "lengths": (int(np.min(data.lengths)), int(np.max(data.lengths))),
    }


def crb(case: str) -> dict:
    preset, targets, truth, extra, fit_kw, _, _ = CASES[case]
    planned = [PlannedTarget(t["distance"], t["width"], t["height"], t["yaw"], t["pitch"]) for t in targets]
    return plan_targets(
        planned,
        _noise(truth),
        preset=preset,
        kappa=extra.get("range_incidence_kappa", 0.0),
        range_model=fit_kw.get("range_models", "auto"),
    )


def _plan_word(q: dict) -> str:
    if q.get("confounded"):
        return "confounded"
    return "identified" if q["identified"]["sigma"] else "not identified"


def summarize(case: str, runs: list[dict]) -> tuple[list[str], list[str]]:
    """The case's section and its failed checks."""
    truth, desc = CASES[case][2], CASES[case][6]
    plan = crb(case)
    lo = min(r["lengths"][0] for r in runs)
    hi = max(r["lengths"][1] for r in runs)
    indep = np.mean([r["likelihood"] == "within-line spectra and line means" for r in runs])
    cont = np.mean([r.get("time_model") == "continuous" for r in runs])
    lines = [
        f"### `{case}`",
        "",
        f"{desc}. Truth: "
        + "; ".join(
            f"{s} sigma {truth[s][0] / (1e-3 if s == 'r' else ARCSEC):.3g} {'mm' if s == 'r' else 'arcsec'}, "
            f"R {truth[s][1]}, H {truth[s][2]}"
            for s in S.SOURCES
        )
        + f". {len(runs)} runs, {runs[0]['n_points']} points and segments of {lo}-{hi} samples per run; "
        f"source fit {np.median([r['seconds'] for r in runs]):.2f} s (median); the line means used "
        f"(independence not rejected) in {100 * indep:.0f} % of the runs; the time model chosen "
        f"continuous in {100 * cont:.0f} %.",
        "",
        "| source | parameter | truth | mean estimate | bias | SD of estimates | mean SE | CRB (plan) "
        "| 95 % coverage | check | identified |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    failed = []
    for s in S.SOURCES:
        for k, name in enumerate(("sigma", "R", "H")):
            tr = truth[s][k]
            ident = [r for r in runs if r["params"][s]["identified"][name]]
            share = len(ident) / len(runs)
            bound = plan["sources"][s]["se"][name]
            bound_txt = f"{bound:.3g}" if bound is not None and bound < 1e3 * max(tr, 1e-3) else "∞"
            if not ident:
                lines.append(
                    f"| {s} | {name} | {tr:.3g} | – | – | – | – | {bound_txt} | – | – | {100 * share:.0f} % |"
                )
                continue
            est = np.array([r["params"][s][name] for r in ident])
            se = np.array([r["params"][s]["se"][name] for r in ident], dtype=float)
            cover = []
            for r in ident:
                ci = r["params"][s].get("ci95", {}).get(name)
                if ci is not None:
                    cover.append(ci[0] <= tr <= ci[1])
            bias = est.mean() - tr
            bias_txt = f"{100 * bias / tr:+.1f} %" if name == "sigma" else f"{bias:+.3f}"
            sd = est.std(ddof=1) if len(est) > 1 else 0.0
            mean_se = np.nanmean(se) if np.isfinite(se).any() else float("nan")
            if cover:
                c = float(np.mean(cover))
                cse = math.sqrt(max(c * (1 - c), 0.05 * 0.95) / len(cover))
                cov_txt = f"{100 * c:.0f} % ± {100 * cse:.0f}"
                ok = c + 2 * cse >= 0.90  # at least 90 %, within two binomial SE
                check = "ok" if ok else "**low**"
                if not ok:
                    failed.append(f"{case}: {s} {name} coverage {100 * c:.0f} % of {len(cover)}")
            else:
                cov_txt, check = "–", "–"
            lines.append(
                f"| {s} | {name} | {tr:.3g} | {est.mean():.4g} | {bias_txt} | {sd:.3g} "
                f"| {mean_se:.3g} | {bound_txt} | {cov_txt} | {check} | {100 * share:.0f} % |"
            )
    kinds = [r["range_model"]["kind"] for r in runs]
    kap = [r["range_model"]["kappa"] for r in runs if "incidence" in r["range_model"]["kind"]]
    conf = {s: np.mean([bool(r["params"][s].get("confounded")) for r in runs]) for s in ("phi", "lam")}
    lines += [
        "",
        "Range model chosen (BIC): "
        + ", ".join(f"{k} in {kinds.count(k)}" for k in sorted(set(kinds)))
        + (
            f"; kappa mean {np.mean(kap):.3f}, SD {np.std(kap, ddof=1) if len(kap) > 1 else 0:.3f}"
            if kap
            else ""
        )
        + f". Angles called confounded with the range model: phi {100 * conf['phi']:.0f} %, lam "
        f"{100 * conf['lam']:.0f} % of the runs; plan calls them "
        + ", ".join(f"{s} {_plan_word(plan['sources'][s])}" for s in ("phi", "lam"))
        + f". Multimodal likelihood reported in {sum(r['multimodal'] for r in runs)} runs.",
        "",
    ]
    return lines, failed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--reps-large", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--out", default="docs/validation_sources.md")
    a = ap.parse_args(argv)
    from _sections import write_section

    title = "\n".join(
        [
            "# Validation of the source model",
            "",
            "The noise of the observations themselves (range, phi, lam), estimated from the misclosures "
            "of one or several planes (docs/method.md, step 9). Each section is written by "
            "`python validation/sources.py --cases NAME` (its command, the versions and the run time "
            "are at its end).",
            "",
            __doc__.split("\n\n", 2)[2].strip(),
            "",
            "'identified' is the share of runs in which the rule of `tlsnoise.noise.sources` (relative "
            "SE of sigma <= 0.3; SE of R, H <= 0.15; an angle not confounded with the range model) calls "
            "the parameter identified; the other columns are over those runs. Coverage: share of the "
            "reported 95 % intervals that hold the truth, ± its binomial SE; 'check' is ok when it "
            "reaches 90 % within two SE. CRB: the Cramer-Rao bound `tlsnoise plan` prints for the "
            "geometry, at the truth (with the line means).",
        ]
    )
    with ProcessPoolExecutor(a.workers) as pool:
        for case in a.cases.split(","):
            t0 = time.time()
            reps = a.reps_large if case == "large" else a.reps
            runs = list(pool.map(one, [(case, s) for s in range(1, reps + 1)]))
            body, failed = summarize(case, runs)
            body = body[2:]  # the heading is the section's
            body += [
                "Checks: "
                + (
                    "every parameter called identified covers its truth in at least 90 % of the runs "
                    "(within two binomial SE)."
                    if not failed
                    else "below 90 % coverage: " + "; ".join(failed) + "."
                ),
                "",
                f"`python validation/sources.py --cases {case} --reps {reps}`: {time.time() - t0:.0f} s on "
                f"{a.workers} worker processes (tlsnoise {__version__}, Python {platform.python_version()}, "
                f"NumPy {np.__version__}).",
            ]
            write_section(a.out, title, f"## `{case}`", "\n".join(body))
            print(f"{case}: {reps} runs done ({time.time() - t0:.0f} s)", file=sys.stderr)
    print(f"written {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
