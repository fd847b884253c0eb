"""Coverage of the source fit's 95 % intervals: the Wald ones (delta method) and the profile ones.

    OMP_NUM_THREADS=1 python validation/intervals.py [--seeds 48] [--continuous-seeds 24] \
        [--out docs/validation_intervals.md]

The default panel of ``tlsnoise simulate`` (0.5 x 0.5 m facing the scanner at 10 m, SH preset,
range 0.3 mm R 0.5 H 0.95, angles 2"), the truth exactly of the source model: the flicker of each
line independent (``lines_independent``) and, as a second case, one process in time over the scan
(``continuous``).  Each seed is fitted as ``tlsnoise analyze`` fits it (:func:`fit_sources` with
``samples_per_line`` = f_laser / mirror revolutions); the range's ``sigma``, ``R`` and ``H`` are
checked against the truth: the share of seeds whose interval holds it (Wilson 95 % intervals of
the share), the SD of the estimates over seeds against the mean standard error, and the cost of
the profile intervals against the rest of the fit (CPU seconds, one thread).  Seeded; one process.

References
----------
Wilson, E. B. (1927). Probable inference, the law of succession, and statistical inference.
Journal of the American Statistical Association 22(158), 209-212.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.extraction.target import extract_plane
from tlsnoise.noise.sources import fit as fit_module
from tlsnoise.noise.sources import fit_sources, plane_source_data
from tlsnoise.simulation import PanelScenario, simulate_panel

TRUTH = {"sigma": 0.3e-3, "R": 0.5, "H": 0.95}
TITLE = "# Validation: intervals that cover (source fit, range noise)"


def wilson(k: int, n: int) -> tuple[float, float]:
    """The Wilson 95 % interval of ``k`` successes in ``n`` trials."""
    if n == 0:
        return (0.0, 1.0)
    z = 1.959964
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


class Timed:
    """:func:`~tlsnoise.noise.sources.intervals.profile_intervals` with its CPU time recorded."""

    def __init__(self, fn: Any) -> None:
        self.fn, self.seconds = fn, 0.0

    def __call__(self, *a: Any, **k: Any) -> int:
        t0 = time.process_time()
        try:
            return self.fn(*a, **k)
        finally:
            self.seconds += time.process_time() - t0


def run_case(time_model: str, seeds: range) -> list[dict[str, Any]]:
    """One record per seed: the range's estimates, both intervals, the SEs, the costs."""
    timed = Timed(fit_module.profile_intervals)
    fit_module.profile_intervals = timed
    rows = []
    try:
        for seed in seeds:
            sc = PanelScenario(distance=10.0, seed=seed, time_model=time_model)
            pl = extract_plane(simulate_panel(sc).scan)
            data = plane_source_data(pl)
            before = timed.seconds
            t0 = time.process_time()
            f = fit_sources(data, samples_per_line=sc.resolved_f_laser() / sc.mirror_rev_per_s)
            total = time.process_time() - t0
            prof = timed.seconds - before
            p = f.params["r"]
            rows.append(
                {
                    "seed": seed,
                    "p": p,
                    "likelihood": f.likelihood,
                    "fit_s": total - prof,
                    "profile_s": prof,
                }
            )
            print(
                f"{time_model} seed {seed}: sigma {1e3 * p['sigma']:.4f} mm R {p['R']:.3f} "
                f"H {p['H']:.3f}; fit {total - prof:.2f} s + profile {prof:.2f} s",
                flush=True,
            )
    finally:
        fit_module.profile_intervals = timed.fn
    return rows


def summary(rows: list[dict[str, Any]], label: str) -> str:
    """The Markdown table of one case."""
    n = len(rows)
    out = [
        f"{label}: {n} seeds ({rows[0]['seed']}-{rows[-1]['seed']}); likelihoods used: "
        + ", ".join(f"{k} {v}" for k, v in _count(r["likelihood"] for r in rows).items())
        + ".",
        "",
        "| parameter | estimated in | mean - truth | SD over seeds | mean SE | SD / mean SE | "
        "Wald covers | profile covers | Wald mean width | profile mean width |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, tru in TRUTH.items():
        sel = [r["p"] for r in rows if name in r["p"].get("ci95", {}) and "ci95_wald" in r["p"]]
        if not sel:
            out.append(f"| {name} | 0/{n} | | | | | | | | |")
            continue
        f = 1e3 if name == "sigma" else 1.0
        x = np.array([p[name] for p in sel])
        se = np.array([p["se"][name] for p in sel])
        kw = sum(p["ci95_wald"][name][0] <= tru <= p["ci95_wald"][name][1] for p in sel)
        kp = sum(p["ci95"][name][0] <= tru <= p["ci95"][name][1] for p in sel)
        ww = np.mean([p["ci95_wald"][name][1] - p["ci95_wald"][name][0] for p in sel]) * f
        wp = np.mean([p["ci95"][name][1] - p["ci95"][name][0] for p in sel]) * f
        m = len(sel)
        lw, hw = wilson(kw, m)
        lp, hp = wilson(kp, m)
        sd = x.std(ddof=1) if m > 1 else math.nan
        out.append(
            f"| {name}{' [mm]' if name == 'sigma' else ''} | {m}/{n} | {f * (x.mean() - tru):+.4f} | "
            f"{f * sd:.4f} | {f * se.mean():.4f} | {sd / se.mean():.2f} | "
            f"{kw}/{m} = {kw / m:.2f} [{lw:.2f}, {hw:.2f}] | {kp}/{m} = {kp / m:.2f} [{lp:.2f}, {hp:.2f}] | "
            f"{ww:.4f} | {wp:.4f} |"
        )
    short = {"within-line spectra and line means": "means", "within-line spectra": "within"}
    out.append("")
    for name, tru in TRUTH.items():
        miss = [
            f"{r['seed']} ({short.get(r['likelihood'], 'continuous')})"
            for r in rows
            if name in r["p"].get("ci95", {})
            and not r["p"]["ci95"][name][0] <= tru <= r["p"]["ci95"][name][1]
        ]
        out.append(f"- profile interval of {name} misses in seeds: {', '.join(miss) or 'none'}")
    out.append(
        "  (the likelihood of each: means = within-line spectra and line means, within = without "
        "the means, continuous = with the exact likelihood of the line sums)"
    )
    fit_s = np.array([r["fit_s"] for r in rows])
    prof_s = np.array([r["profile_s"] for r in rows])
    out += [
        "",
        f"Cost (CPU, one thread): the fit without the profile intervals {fit_s.mean():.2f} s per seed, the "
        f"profile intervals {prof_s.mean():.2f} s (x{(fit_s + prof_s).sum() / fit_s.sum():.2f} of the fit).",
        "",
    ]
    return "\n".join(out)


def _count(it: Any) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in it:
        out[k] = out.get(k, 0) + 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=48)
    ap.add_argument("--continuous-seeds", type=int, default=24)
    ap.add_argument("--out", default="docs/validation_intervals.md")
    a = ap.parse_args()
    t0 = time.process_time()
    body = [
        f"`OMP_NUM_THREADS=1 python validation/intervals.py --seeds {a.seeds} --continuous-seeds "
        f"{a.continuous_seeds}` (tlsnoise {__version__}, Python {platform.python_version()}, "
        f"NumPy {np.__version__}). Truth: range 0.3 mm, R 0.5, H 0.95. Wald: the delta method on the "
        "cluster-robust covariance (`ci95_wald`); profile: `ci95` (`ci95_method`).",
        "",
        summary(run_case("lines_independent", range(a.seeds)), "Lines independent"),
    ]
    if a.continuous_seeds:
        body.append(summary(run_case("continuous", range(a.continuous_seeds)), "Flicker continuous in time"))
    body.append(f"Total CPU {time.process_time() - t0:.0f} s.")
    write_section(a.out, TITLE, "## Coverage", "\n".join(body))
    print("\n".join(body))


if __name__ == "__main__":
    main()
