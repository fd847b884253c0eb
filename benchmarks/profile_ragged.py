"""Profile the per-line characterisation on a realistic scan, where the residual runs have many lengths.

    python benchmarks/profile_ragged.py

EH preset, 0.4 x 0.4 m panel at 5 m (about 1 M points): extract the plane, cut the residual series
(gap policy split) and characterise them single-threaded under cProfile; prints the stage times and
the top functions.
"""

from __future__ import annotations

import cProfile
import pstats
import time

import numpy as np

from tlsnoise.extraction.target import extract_plane
from tlsnoise.noise.characterize import characterize
from tlsnoise.simulation import PanelScenario, simulate_panel


def main() -> None:
    sim = simulate_panel(PanelScenario(preset="EH", width=0.4, height=0.4, seed=3))
    t = time.perf_counter()
    plane = extract_plane(sim.scan)
    print(f"points {sim.scan.n_valid}, plane {time.perf_counter() - t:.1f} s")
    series = plane.series()
    lengths = series.lengths
    print(f"{lengths.size} series, {np.unique(lengths).size} distinct lengths")
    prof = cProfile.Profile()
    prof.enable()
    t = time.perf_counter()
    characterize({c: series.channel(c) for c in ("r", "phi", "lam")}, 1093752, threads=1)
    print(f"characterisation {time.perf_counter() - t:.1f} s")
    prof.disable()
    pstats.Stats(prof).sort_stats("tottime").print_stats(10)


if __name__ == "__main__":
    main()
