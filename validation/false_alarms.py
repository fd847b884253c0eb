"""False alarms and power of the deformation test, fully populated vs diagonal VCM.

    python validation/false_alarms.py [--pairs 200] [--out docs/validation_deformation.md]
    python validation/false_alarms.py --time continuous [--pairs 100] [--out ...]

Pairs of simulated epochs of a 5 x 25 cm panel at 5 m (SH preset, 37 lines x 161 rows, about 4,800
points), range noise 0.3 mm with the given flicker share (H = 0.95), angle noise 2" white; the true
stochastic model is given to both fits.  No movement: the rejection rate is the false-alarm rate
(alpha = 0.05); a movement of k standard deviations of the full-VCM normal offset: the power.
With ``--time continuous`` the range flicker of each epoch is one process in time over the scan (the
lines one mirror revolution apart) while the test is given the same per-line model: what happens
when the scan is not what the model assumes.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.adjustment.deformation import compare_epochs
from tlsnoise.model.stochastic import ChannelModel, StochasticModel, TimeModel
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.simulation.panel import samples_per_line
from tlsnoise.units import ARCSEC


def run(
    R: float,
    pairs: int,
    shift_sd: float,
    seed0: int,
    time_model: str = "lines_independent",
    given_time: str = "lines_independent",
) -> tuple[float, float, float, float]:
    nz = {
        "r": ChannelNoise(0.3e-3, R, 0.95),
        "phi": ChannelNoise(2 * ARCSEC),
        "lam": ChannelNoise(2 * ARCSEC),
    }
    model = StochasticModel(
        {
            "r": ChannelModel(0.3e-3, R, 0.95),
            "phi": ChannelModel(2 * ARCSEC, 0.0, 0.5),
            "lam": ChannelModel(2 * ARCSEC, 0.0, 0.5),
        },
        time=TimeModel(given_time, samples_per_line(273438.0, 14.0) if given_time == "continuous" else None),
    )

    def ep(seed: int, dist: float = 5.0):
        return simulate_panel(
            PanelScenario(
                preset="SH",
                width=0.05,
                height=0.25,
                noise=nz,
                distance=dist,
                seed=seed,
                time_model=time_model,
            )
        ).scan

    sd = compare_epochs(ep(seed0 - 1), ep(seed0 - 2), model).normal_offset["sd"]
    full = diag = 0
    offs = []
    for i in range(pairs):
        r = compare_epochs(ep(seed0 + 2 * i), ep(seed0 + 2 * i + 1, 5.0 + shift_sd * sd), model)
        full += r.full["reject"]
        diag += r.diagonal["reject"]
        offs.append(r.normal_offset["value"])
    return full / pairs, diag / pairs, sd, float(np.std(offs))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument("--out")
    ap.add_argument("--time", choices=["lines_independent", "continuous"], default="lines_independent")
    a = ap.parse_args()
    if a.time == "continuous":
        return continuous(a)
    rows = [
        "| range FN share R | movement | pairs | rejected, full VCM | rejected, diagonal VCM | "
        "sd of offset: full-VCM prediction | empirical |",
        "|---|---|---|---|---|---|---|",
    ]
    t0 = time.perf_counter()
    for R, shift, seed in ((0.0, 0.0, 10_000), (0.6, 0.0, 20_000), (0.6, 3.0, 30_000), (0.6, 5.0, 40_000)):
        f, d, sd, emp = run(R, a.pairs, shift, seed)
        rows.append(
            f"| {R} | {shift:g} sd ({1e3 * shift * sd:.3f} mm) | {a.pairs} | {100 * f:.1f} % | "
            f"{100 * d:.1f} % | {1e3 * sd:.4f} mm | {1e3 * emp:.4f} mm |"
        )
    lines = [
        f"Produced by `python validation/false_alarms.py --pairs {a.pairs}` (tlsnoise {__version__}, "
        f"Python {platform.python_version()}, {platform.machine()}, "
        f"{time.perf_counter() - t0:.0f} s); seeded.",
        "",
        "alpha = 0.05, chi-square test with 3 degrees of freedom (Sec. 3.3 of the paper). With white noise",
        "(R = 0) both models are right and reject about 5 %; with correlated range noise the diagonal model",
        "sees movement that is not there, the fully populated VCM keeps the false-alarm rate near alpha",
        "and still detects a real movement of a few standard deviations.",
        "",
        *rows,
    ]
    text = "\n".join(lines) + "\n"
    if a.out:
        write_section(
            a.out, "# Validation of the deformation test", "## The true model given to the test", text
        )
    sys.stdout.write(text)
    return 0


def continuous(a: argparse.Namespace) -> int:
    rows = [
        "| model given | range FN share R | movement | pairs | rejected, full VCM | rejected, diagonal VCM | "
        "sd of offset: full-VCM prediction | empirical |",
        "|---|---|---|---|---|---|---|---|",
    ]
    t0 = time.perf_counter()
    for given in ("lines_independent", "continuous"):
        for R, shift, seed in ((0.6, 0.0, 50_000), (0.6, 3.0, 60_000)):
            f, d, sd, emp = run(R, a.pairs, shift, seed, "continuous", given)
            rows.append(
                f"| {given.replace('_', ' ')} | {R} | {shift:g} sd ({1e3 * shift * sd:.3f} mm) | {a.pairs} | "
                f"{100 * f:.1f} % | {100 * d:.1f} % | {1e3 * sd:.4f} mm | {1e3 * emp:.4f} mm |"
            )
    lines = [
        f"Produced by `python validation/false_alarms.py --time continuous --pairs {a.pairs}` (tlsnoise "
        f"{__version__}, Python {platform.python_version()}, {platform.machine()}, "
        f"{time.perf_counter() - t0:.0f} s); seeded.",
        "",
        "The epochs' range flicker (R 0.6, H 0.95) runs on in time across the lines (one mirror",
        "revolution, 19,531 samples at SH, apart); the test is given the true noise parameters, once",
        "with lines taken as independent (the per-line model) and once with the true time model,",
        "continuous (its covariance across lines included). The sd columns compare the offset's",
        "standard deviation the full VCM predicts with the one seen over the pairs.",
        "",
        *rows,
    ]
    text = "\n".join(lines) + "\n"
    if a.out:
        write_section(
            a.out,
            "# Validation of the deformation test",
            "## Flicker continuous in time, the true parameters given",
            text,
        )
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
