"""What missing samples kept inside the series cost, against the same data complete, in the same run.

    python benchmarks/gaps.py [--lines 1000] [--n 1000] [--missing 0.01] [--repeat 3]

1. ``characterize`` (every per-line estimator, three channels) of ``--lines`` series of ``--n``
   samples of white noise + fGn: complete (the baseline), with a share ``--missing`` of the samples
   NaN (the default per-line fit: the first-order form of a gapped line's expected periodogram), and
   the same with the exact form (the debiased per-line fit, ``debiased=True``), whose complete
   baseline is timed too.
2. ``analyze_scan`` of a simulated 50 x 50 cm SH panel at 5 m (source model, pooled fits, per-line
   work): as simulated (the baseline) and with 2 % of its points lost at random, every line then
   holding gaps (``--gaps keep``).

Medians of ``--repeat`` runs; the ratio is to the complete baseline of the same row.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from run import median_time  # benchmarks/run.py, beside this script

from tlsnoise.noise.characterize import characterize
from tlsnoise.pipeline.analysis import analyze_scan
from tlsnoise.simulation import ChannelNoise, PanelScenario, mixed_noise, simulate_panel
from tlsnoise.units import ARCSEC


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1000)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--missing", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    x = {c: mixed_noise(1.0, 0.5, a.n, a.lines, rng, H=0.9) for c in ("r", "phi", "lam")}
    miss = rng.random((a.lines, a.n)) < a.missing
    xg = {c: np.where(miss, np.nan, v) for c, v in x.items()}
    print(f"characterize, {a.lines} lines x {a.n} samples x 3 channels, {100 * a.missing:g} % missing")
    print("| fit | complete [s] | with gaps [s] | ratio |")
    print("|---|---|---|---|")
    for name, deb in (("standard (first-order form for gaps)", False), ("debiased (exact form)", True)):
        t0 = median_time(lambda deb=deb: characterize(x, 273438.0, debiased=deb), a.repeat)
        t1 = median_time(lambda deb=deb: characterize(xg, 273438.0, debiased=deb), a.repeat)
        print(f"| {name} | {t0:.2f} | {t1:.2f} | {t1 / t0:.2f}x |", flush=True)

    angle = ChannelNoise(2 * ARCSEC)
    noise = {"r": ChannelNoise(0.3e-3, 0.5, 0.95), "phi": angle, "lam": angle}
    scan = simulate_panel(PanelScenario(preset="SH", width=0.5, height=0.5, noise=noise, seed=21)).scan
    drop = np.random.default_rng(4).random(scan.valid.shape) < 0.02
    gapped = dataclasses.replace(scan, valid=scan.valid & ~drop)
    t0 = median_time(lambda: analyze_scan(scan), a.repeat)
    t1 = median_time(lambda: analyze_scan(gapped), a.repeat)
    print("\nanalyze_scan of a 50 x 50 cm SH panel, every line with 2 % of its points lost")
    print(
        f"| as simulated [s] | with gaps [s] | ratio |\n|---|---|---|\n| {t0:.2f} | {t1:.2f} | {t1 / t0:.2f}x |"
    )


if __name__ == "__main__":
    main()
