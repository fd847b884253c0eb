"""The deformation test when each epoch's model is estimated from the epoch itself and the models differ.

    OMP_NUM_THREADS=1 python validation/deform_models.py [--pairs 70] [--power-pairs 25] \
        [--out docs/validation_deformation.md]

Pairs of simulated epochs of a 15 x 25 cm panel facing the scanner at 5 m (SH preset, 99 lines x
161 rows): range noise 0.3 mm (R 0.6, H 0.95), angles 2" (R 0.6 and 0.55, H 0.95), the flicker one
process in time over the scan (``continuous``, the lines one mirror revolution apart).  Each epoch's
model is estimated from the epoch (what ``tlsnoise deform`` does without ``--model``); with 99 lines
the data choose the time model less reliably than with 161, so the two epochs' models sometimes
differ.  Each pair is tested as ``deform`` tests it, once as before (each epoch fitted with its own
model: ``models_differ.own_models``) and once with the conservative test of
:mod:`tlsnoise.adjustment.agreement` (each model applied to both epochs, the larger p-value decides),
from the same fits.  No movement: the false-alarm rate (alpha = 0.05, the models' estimation
uncertainty in the critical value); 0.15 mm along the normal: the power.  Wilson 95 % intervals.
Seeded; one process.
"""

from __future__ import annotations

import argparse
import math
import platform
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.adjustment.deformation import compare_epochs
from tlsnoise.pipeline.analysis import estimate_model
from tlsnoise.pipeline.options import AnalysisOptions
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

ALPHA = 0.05
SHIFT = 0.15e-3  # the movement of the power pairs [m]
NOISE = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC, 0.6, 0.95),
    "lam": ChannelNoise(2 * ARCSEC, 0.55, 0.95),
}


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


def rate(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]" if n else "-"


def scan(seed: int, distance: float = 5.0):
    sc = PanelScenario(
        preset="SH",
        width=0.15,
        height=0.25,
        noise=NOISE,
        distance=distance,
        seed=seed,
        time_model="continuous",
    )
    return simulate_panel(sc).scan


def model(s):
    return estimate_model(s, **AnalysisOptions(preset="SH").pipeline_kwargs())


def run(pairs: int, power_pairs: int, seed0: int) -> list[dict]:
    out = []
    for i in range(pairs + power_pairs):
        moved = i >= pairs
        a = scan(seed0 + 2 * i)
        b = scan(seed0 + 2 * i + 1, 5.0 + (SHIFT if moved else 0.0))
        ma, mb = model(a), model(b)
        r = compare_epochs(a, b, [ma, mb], alpha=ALPHA, seed=i)
        d = r.models_differ
        before = d.own_models if d is not None else r.full
        out.append(
            {
                "moved": moved,
                "kinds": (ma.time.kind, mb.time.kind),
                "differ": d is not None,
                "time_differs": ma.time.kind != mb.time.kind,
                "before": bool(before["reject"]),
                "after": bool(r.full["reject"]),
                "sd_before": before.get("offset_sd_predictive", before["offset_sd"])
                if d is not None
                else r.normal_offset.get("sd_predictive", r.normal_offset["sd"]),
                "sd_after": r.normal_offset.get("sd_predictive", r.normal_offset["sd"]),
                "offset": r.normal_offset["value"],
            }
        )
        o = out[-1]
        print(
            i,
            "moved" if moved else "none",
            o["kinds"],
            "differ" if o["differ"] else "agree",
            o["before"],
            o["after"],
            f"{1e3 * o['offset']:+.4f} mm sd {1e3 * o['sd_before']:.4f} -> {1e3 * o['sd_after']:.4f}",
            flush=True,
        )
    return out


def table(rows: list[dict]) -> list[str]:
    lines = [
        "| movement | pairs | models | rejected before (each epoch its own model) | rejected now |",
        "|---|---|---|---|---|",
    ]
    for moved, label in ((False, "none"), (True, f"{1e3 * SHIFT:.2f} mm")):
        sel = [r for r in rows if r["moved"] == moved]
        for which, sub in (
            ("all", sel),
            ("agree", [r for r in sel if not r["differ"]]),
            ("differ", [r for r in sel if r["differ"]]),
            ("time model differs", [r for r in sel if r["time_differs"]]),
            ("both continuous", [r for r in sel if r["kinds"] == ("continuous", "continuous")]),
            (
                "both lines independent",
                [r for r in sel if r["kinds"] == ("lines_independent", "lines_independent")],
            ),
        ):
            n = len(sub)
            lines.append(
                f"| {label} | {n} | {which} | {rate(sum(r['before'] for r in sub), n)} | "
                f"{rate(sum(r['after'] for r in sub), n)} |"
            )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=70)
    ap.add_argument("--power-pairs", type=int, default=25)
    ap.add_argument("--out")
    a = ap.parse_args()
    t0 = time.perf_counter()
    rows = run(a.pairs, a.power_pairs, 90_000)
    ru = resource.getrusage(resource.RUSAGE_SELF)
    cpu = ru.ru_utime + ru.ru_stime
    epochs = [k for r in rows for k in r["kinds"]]
    cont = sum(k == "continuous" for k in epochs)
    unmoved = [r for r in rows if not r["moved"]]
    med = sorted(r["sd_after"] for r in unmoved)[len(unmoved) // 2]
    text = "\n".join(
        [
            f"Produced by `OMP_NUM_THREADS=1 python validation/deform_models.py --pairs {a.pairs} "
            f"--power-pairs {a.power_pairs}` (tlsnoise {__version__}, Python {platform.python_version()}, "
            f"{platform.machine()}, one process, {time.perf_counter() - t0:.0f} s, {cpu:.0f} s CPU); seeded.",
            "",
            "A 15 x 25 cm panel facing the scanner at 5 m, SH preset (99 lines x 161 rows); range 0.3 mm",
            '(R 0.6, H 0.95), angles 2" (R 0.6 and 0.55, H 0.95), the flicker continuous in time. Each',
            "epoch's model estimated from the epoch (`tlsnoise deform` without `--model`, the time model",
            f"chosen by the data: continuous for {cont} of {len(epochs)} epochs). *Before*: each epoch fitted",
            "with its own model; *now*: when the models differ (time model, range model, or a sigma",
            "beyond 3 joint SEs), each model applied to both epochs and the larger p-value decides. Both",
            "from the same fits; alpha = 0.05 with the models' estimation uncertainty; in brackets the",
            f"Wilson 95 % interval. Median predicted sd of the normal offset (now): {1e3 * med:.4f} mm.",
            "",
            *table(rows),
            "",
        ]
    )
    if a.out:
        write_section(
            a.out,
            "# Validation of the deformation test",
            "## Models estimated from each epoch that differ (continuous flicker)",
            text,
        )
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
