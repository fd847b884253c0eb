"""The deformation test under both time models, with models estimated as a user estimates them.

    python validation/time_models.py [--pairs 40] [--power-pairs 15] [--out docs/validation_deformation.md]

Pairs of simulated epochs of a 0.5 x 0.5 m panel facing the scanner at 5 m (H preset, 161 lines x
161 rows): range noise 0.3 mm (R 0.6, H 0.95), angles 2" (R 0.6 and 0.55, H 0.95), the flicker
either starting afresh at every line (``lines_independent``) or one process in time over the scan
(``continuous``, the lines one mirror revolution apart).  The test gets models estimated by
``tlsnoise analyze --preset H`` (:func:`tlsnoise.pipeline.analysis.estimate_model`, the time
model chosen by the data): each epoch's own model, or one model from an independent scan of the
same setting.  No movement: the rejection rate is the false-alarm rate (alpha = 0.05, with the
model's estimation uncertainty in the critical value as ``deform`` runs it); a movement of 3
standard deviations of the predicted normal offset: the power.  Wilson 95 % intervals.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.adjustment.deformation import compare_epochs
from tlsnoise.pipeline.analysis import estimate_model
from tlsnoise.pipeline.options import AnalysisOptions
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

ALPHA = 0.05
NOISE = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC, 0.6, 0.95),
    "lam": ChannelNoise(2 * ARCSEC, 0.55, 0.95),
}


def wilson(k: int, n: int) -> tuple[float, float]:
    z = 1.959964
    p = k / n
    den = 1 + z * z / n
    c = (p + z * z / (2 * n)) / den
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, c - h), min(1.0, c + h)


def scan(time_model: str, seed: int, distance: float = 5.0):
    sc = PanelScenario(
        preset="H", width=0.5, height=0.5, noise=NOISE, distance=distance, seed=seed, time_model=time_model
    )
    return simulate_panel(sc).scan


def model(s):
    return estimate_model(s, **AnalysisOptions(preset="H").pipeline_kwargs())


def run(time_model: str, pairs: int, power_pairs: int, seed0: int) -> list[dict]:
    indep = model(scan(time_model, seed0 - 1))
    out = {
        (src, mv): {"reject": 0, "n": 0, "kinds": []}
        for src in ("epochs", "independent scan")
        for mv in ("none", "3 sd")
    }
    sd = None
    sds: list[float] = []  # the predicted sd of the normal offset, unmoved pairs
    for i in range(pairs + power_pairs):
        moved = i >= pairs
        a = scan(time_model, seed0 + 2 * i)
        if moved and sd is None:
            sd = float(np.median(sds))
        b = scan(time_model, seed0 + 2 * i + 1, 5.0 + (3.0 * sd if moved else 0.0))
        ma, mb = model(a), model(b)
        mv = "3 sd" if moved else "none"
        for src, ms in (("epochs", [ma, mb]), ("independent scan", indep)):
            r = compare_epochs(a, b, ms, alpha=ALPHA, seed=i)
            o = out[(src, mv)]
            o["reject"] += bool(r.full["reject"])
            o["n"] += 1
            o["kinds"] += [ma.time.kind, mb.time.kind] if src == "epochs" else [indep.time.kind]
            if not moved and src == "independent scan":
                sds.append(r.normal_offset["sd"])
        print(time_model, i, mv, {k: v["reject"] for k, v in out.items()}, flush=True)
    rows = []
    for (src, mv), o in out.items():
        lo, hi = wilson(o["reject"], o["n"])
        cont = sum(k == "continuous" for k in o["kinds"]) / len(o["kinds"])
        rows.append(
            {
                "truth": time_model,
                "model": src,
                "movement": mv if mv == "none" else f"3 sd ({1e3 * 3 * sd:.3f} mm)",
                "rejected": o["reject"],
                "n": o["n"],
                "ci": (lo, hi),
                "continuous_share": cont,
            }
        )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=40)
    ap.add_argument("--power-pairs", type=int, default=15)
    ap.add_argument("--out")
    a = ap.parse_args()
    t0 = time.perf_counter()
    rows = []
    for tm, seed in (("lines_independent", 70_000), ("continuous", 80_000)):
        rows += run(tm, a.pairs, a.power_pairs, seed)
    table = [
        "| noise in time | model from | movement | rejected (full VCM) | rate [95 % interval] | "
        "models that chose continuous |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        table.append(
            f"| {r['truth']} | {r['model']} | {r['movement']} | {r['rejected']}/{r['n']} | "
            f"{r['rejected'] / r['n']:.3f} [{r['ci'][0]:.3f}, {r['ci'][1]:.3f}] | "
            f"{100 * r['continuous_share']:.0f} % |"
        )
    text = "\n".join(
        [
            f"Produced by `python validation/time_models.py --pairs {a.pairs} --power-pairs {a.power_pairs}` "
            f"(tlsnoise {__version__}, Python {platform.python_version()}, {platform.machine()}, "
            f"{time.perf_counter() - t0:.0f} s); seeded.",
            "",
            "A 0.5 x 0.5 m panel facing the scanner at 5 m, H preset (161 lines x 161 rows); range 0.3 mm",
            '(R 0.6, H 0.95), angles 2" (R 0.6 and 0.55, H 0.95). Models estimated as `tlsnoise analyze',
            "--preset H` estimates them, the time model chosen by the data; the test as `tlsnoise deform`",
            "runs it (alpha = 0.05, the models' estimation uncertainty in the critical value). The movement",
            "is along the panel's normal, 3 standard deviations of the normal offset the test predicts.",
            "",
            *table,
            "",
        ]
    )
    if a.out:
        write_section(
            a.out,
            "# Validation of the deformation test",
            "## Both time models, models estimated from the data",
            text,
        )
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
