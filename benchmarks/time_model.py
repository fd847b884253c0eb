"""What the time model costs: ``analyze_scan`` with the time model chosen (two joint fits, then the
continuous model's likelihood of the line sums in the source fit) against lines taken as independent,
in the same run.

    python benchmarks/time_model.py [--width 1.0] [--repeat 3]

A ``--width`` x ``--width`` m panel facing the scanner at 5 m (H preset: 0.5 m is 161 lines, 1 m
320), noise as ``tlsnoise simulate`` draws it, the flicker continuous in time (so that ``auto``
chooses the continuous model).  Medians of ``--repeat`` runs; the ratio is to ``lines_independent``.
"""

from __future__ import annotations

import argparse

from run import median_time  # benchmarks/run.py, beside this script

from tlsnoise.pipeline.analysis import analyze_scan
from tlsnoise.pipeline.options import AnalysisOptions
from tlsnoise.simulation import PanelScenario, simulate_panel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    sc = PanelScenario(
        preset="H", width=a.width, height=a.width, distance=5.0, seed=7, time_model="continuous"
    )
    scan = simulate_panel(sc).scan
    times = {}
    for tm in ("lines_independent", "auto"):
        kw = AnalysisOptions(preset="H", time_model=tm).pipeline_kwargs()
        times[tm] = median_time(lambda kw=kw: analyze_scan(scan, **kw), a.repeat)
    res = analyze_scan(scan, **AnalysisOptions(preset="H").pipeline_kwargs())
    chosen = res.sources.across.time["model"]
    n = int(scan.valid.sum())
    base = times["lines_independent"]
    print(f"panel {a.width} m at 5 m, H preset: {n} points; the time model chosen: {chosen}")
    for tm, t in times.items():
        print(f"  time model {tm:18s} {t:7.2f} s   ratio {t / base:5.2f}")


if __name__ == "__main__":
    main()
