"""False alarms and power of the deformation test when the stochastic model is estimated.

    python validation/deformation_model.py [--pairs 200] [--workers 2] [--out docs/validation_deformation.md]

Two set-ups (SH preset, range noise 0.3 mm with R = 0.6, H = 0.95; angle noise 2" white):

- ``facing``: a 5 x 25 cm panel facing the scanner at 5 m (37 lines x 161 rows, about 4,800 points);
- ``yawed``: a 30 x 30 cm panel yawed 60 degrees at 5 m (about 17,000 points).

Per pair of epochs, seeded: a third, independent scan of the same set-up gives the model
(:func:`tlsnoise.pipeline.analysis.estimate_model`, what ``analyze`` writes to ``model.json``).  The second
epoch is moved along the panel's normal by 0, 0.1, 0.3 and 1 mm.  Each comparison is tested with
the known-model chi-square critical value and with the predictive one that carries the model's
estimation uncertainty (:func:`tlsnoise.adjustment.deformation.congruence_test`).  For reference, at no
movement: the true model, and a model estimated from each epoch (what ``deform`` does without
``--model``).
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.adjustment.deformation import compare_epochs
from tlsnoise.model.stochastic import ChannelModel, StochasticModel
from tlsnoise.pipeline.analysis import estimate_model
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

NOISE = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC),
    "lam": ChannelNoise(2 * ARCSEC),
}
TRUTH = StochasticModel(
    {
        "r": ChannelModel(0.3e-3, 0.6, 0.95),
        "phi": ChannelModel(2 * ARCSEC, 0.0, 0.5),
        "lam": ChannelModel(2 * ARCSEC, 0.0, 0.5),
    }
)
SETUPS = {
    "facing": {"width": 0.15, "height": 0.25, "yaw": 0.0, "seed": 1_000_000},
    "yawed": {"width": 0.3, "height": 0.3, "yaw": math.radians(60), "seed": 2_000_000},
}
SHIFTS_MM = (0.0, 0.1, 0.3, 1.0)
DISTANCE = 5.0


def _scan(setup: str, seed: int, shift: float = 0.0):
    s = SETUPS[setup]
    # moving the panel by shift along its normal moves its centre by shift / cos(yaw) along the ray
    return simulate_panel(
        PanelScenario(
            preset="SH",
            width=s["width"],
            height=s["height"],
            yaw=s["yaw"],
            noise=NOISE,
            distance=DISTANCE + shift / math.cos(s["yaw"]),
            seed=seed,
        )
    ).scan


def one_pair(setup: str, i: int) -> dict:
    from threadpoolctl import threadpool_limits

    base = SETUPS[setup]["seed"] + 10 * i
    with threadpool_limits(1):
        model = estimate_model(_scan(setup, base), "independent scan")
        e1 = _scan(setup, base + 1)
        est = (model.meta.get("estimation") or {}).get("names", [])
        out: dict = {
            "H": model.channels["r"].H,
            "R": model.channels["r"].R,
            "sigma": model.channels["r"].sigma,
            "identified": "r.sigma" in est,
        }
        for mm in SHIFTS_MM:
            r = compare_epochs(e1, _scan(setup, base + 2, 1e-3 * mm), model)
            out[mm] = {
                "predictive": r.full["reject"],
                "known": r.full.get("reject_known_model", r.full["reject"]),
                "offset": r.normal_offset["value"],
                "sd": r.normal_offset["sd"],
                "sd_predictive": r.normal_offset.get("sd_predictive", r.normal_offset["sd"]),
            }
        e2 = _scan(setup, base + 2)
        each = compare_epochs(e1, e2, [estimate_model(e1, "epoch 1"), estimate_model(e2, "epoch 2")])
        out["each"] = {
            "predictive": each.full["reject"],
            "known": each.full.get("reject_known_model", each.full["reject"]),
        }
        true = compare_epochs(e1, e2, TRUTH)
        out["true"] = {
            "known": true.full["reject"],
            "sd": true.normal_offset["sd"],
            "offset": true.normal_offset["value"],
        }
    return out


def wilson(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson interval of a binomial proportion."""
    z = 1.959964
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return c - h, c + h


def pct(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f} % ({100 * lo:.1f}-{100 * hi:.1f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--setups", default="facing,yawed")
    ap.add_argument("--out")
    a = ap.parse_args()
    t0 = time.perf_counter()
    body = [
        f"Produced by `python validation/deformation_model.py --pairs {a.pairs}` (tlsnoise {__version__}, "
        f"Python {platform.python_version()}, {platform.machine()}, {a.workers} workers, "
        "{elapsed}); seeded.",
        "",
        "The model is estimated from a third, independent scan of the same set-up for every pair of epochs",
        "(what `tlsnoise analyze` writes to `model.json`, given to `deform --model`); range noise 0.3 mm,",
        'R = 0.6, H = 0.95, angles 2" white, SH preset at 5 m. *Known model*: the chi-square critical value,',
        "as if the estimate were the truth. *Predictive* (the default of `deform`): the critical value of T",
        "averaged over 2,000 models drawn from the estimate's normal distribution (its Fisher information,",
        "`model.json` `estimation`), the plane's covariance under each drawn model by the sandwich",
        "(`tlsnoise.model.propagation`). alpha = 0.05; in brackets the 95 % Wilson interval.",
        "",
    ]
    for setup in a.setups.split(","):
        with ProcessPoolExecutor(a.workers) as ex:
            res = list(ex.map(one_pair, [setup] * a.pairs, range(a.pairs)))
        n = len(res)
        idf = [r for r in res if r["identified"]]
        H = np.array([r["H"] for r in idf])
        R = np.array([r["R"] for r in idf])
        s = SETUPS[setup]
        body += [
            f"### {setup}: {100 * s['width']:.0f} x {100 * s['height']:.0f} cm panel, yaw "
            f"{math.degrees(s['yaw']):.0f} degrees",
            "",
            f"The independent scan identified the range noise in {len(idf)} of {n} pairs; in the others the "
            "model holds the prior (white noise, the analysis' prior sigma) and says so in `model.json`. "
            f"Estimated range H where identified: median {np.median(H):.3f} "
            f"(5-95 %: {np.quantile(H, 0.05):.3f}-"
            f"{np.quantile(H, 0.95):.3f}), R: median {np.median(R):.3f} ({np.quantile(R, 0.05):.3f}-"
            f"{np.quantile(R, 0.95):.3f}); truth 0.95, 0.6. Sd of the normal offset with the true model: "
            f"{1e3 * np.median([r['true']['sd'] for r in res]):.4f} mm, empirical "
            f"{1e3 * np.std([r['true']['offset'] for r in res]):.4f} mm.",
            "",
            "| model | movement along the normal | pairs | rejected, known model | rejected, predictive | "
            "mean offset found |",
            "|---|---|---|---|---|---|",
            f"| true model | 0 mm | {n} | {pct(sum(r['true']['known'] for r in res), n)} | - | - |",
            f"| estimated from each epoch | 0 mm | {n} | {pct(sum(r['each']['known'] for r in res), n)} | "
            f"{pct(sum(r['each']['predictive'] for r in res), n)} | - |",
        ]
        for mm in SHIFTS_MM:
            body.append(
                f"| independent scan | {mm:g} mm | {n} | {pct(sum(r[mm]['known'] for r in res), n)} | "
                f"{pct(sum(r[mm]['predictive'] for r in res), n)} | "
                f"{1e3 * np.mean([r[mm]['offset'] for r in res]):+.4f} mm |"
            )
        rest = [r for r in res if not r["identified"]]
        for label, sub in (
            ("independent scan, range identified", idf),
            ("independent scan, range a prior", rest),
        ):
            if sub and len(sub) < n:
                k = len(sub)
                body.append(
                    f"| {label} | 0 mm | {k} | {pct(sum(r[0.0]['known'] for r in sub), k)} | "
                    f"{pct(sum(r[0.0]['predictive'] for r in sub), k)} | - |"
                )
        body.append("")
    elapsed = f"{time.perf_counter() - t0:.0f} s"
    body[0] = body[0].replace("{elapsed}", elapsed)
    text = "\n".join(body)
    if a.out:
        write_section(
            a.out,
            "# Validation of the deformation test",
            "## A model estimated from an independent scan",
            text,
        )
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
