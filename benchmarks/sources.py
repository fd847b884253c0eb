"""The joint source fit of three targets (range, phi, lam noise from the misclosures), and the
whole multi-target ``tlsnoise analyze`` as a user runs it.

    python benchmarks/sources.py [--repeat 3]

Three EH panels at 20 m (facing 0.5 m; yaw 70 and pitch 60, 0.6 m; 213,000 points), simulated once.
Times, medians of ``--repeat``: (1) ``fit_sources`` alone on the misclosures, with the default range
models (constant and incidence, chosen by BIC) and with the constant model only; (2) the whole
command ``tlsnoise analyze f.ptx y.ptx p.ptx --out D --preset EH --no-report`` in a subprocess, and
with the report.  Baseline measured in the same run: the per-target analysis without the source
fit (``analyze`` of the three targets' residual series, the work of the previous release), so the
ratio says what the source model adds.  Target (issue 16, item 8): the source fit of three targets
of 70,000-100,000 points in <= 30 s.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from run import median_time  # benchmarks/run.py, beside this script

from tlsnoise.noise.sources import combine, fit_sources, plane_source_data
from tlsnoise.pipeline.analysis import analyze_file
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation

A = 1e-5
DEG = math.pi / 180
CASES = [
    dict(width=0.5, height=0.5),
    dict(width=0.6, height=0.6, yaw=70 * DEG),
    dict(width=0.6, height=0.6, pitch=60 * DEG),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="tlsnoise-bench-sources-"))
    noise = {c: ChannelNoise(s, 0.6, 0.9) for c, s in (("r", 0.3e-3), ("phi", A), ("lam", A))}
    paths = []
    for i, c in enumerate(CASES):
        sim = simulate_panel(PanelScenario(preset="EH", distance=20.0, noise=noise, seed=i + 1, **c))
        paths.append(write_simulation(sim, tmp / f"t{i}")["ptx"])
    results = [analyze_file(p, sources=False) for p in paths]
    data = combine([plane_source_data(r.plane, name=str(i)) for i, r in enumerate(results)])
    prior = {"r": 0.3e-3, "phi": A, "lam": A}
    print(f"three EH targets at 20 m, {data.m} points, {data.lengths.size} segments; medians of {a.repeat}")
    t_auto = median_time(lambda: fit_sources(data, prior=prior), a.repeat)
    t_const = median_time(lambda: fit_sources(data, prior=prior, range_models="constant"), a.repeat)
    print(f"  fit_sources, range models constant + incidence (default): {t_auto:6.2f} s (target <= 30 s)")
    print(f"  fit_sources, constant range model only:                   {t_const:6.2f} s")
    exe = [sys.executable, "-m", "tlsnoise.cli.main"]
    files = [str(p) for p in paths]

    def cmd(*extra: str) -> None:
        subprocess.run(
            [
                *exe,
                "analyze",
                *files,
                "--out",
                str(tmp / "D"),
                "--preset",
                "EH",
                "--quiet",
                "--force",
                *extra,
            ],
            check=True,
            capture_output=True,
        )

    t_base = median_time(lambda: [analyze_file(p, sources=False) for p in paths], a.repeat)
    t_cmd = median_time(lambda: cmd("--no-report"), a.repeat)
    t_rep = median_time(lambda: cmd(), a.repeat)
    print(f"  baseline: the three per-target analyses without the source fit (library): {t_base:6.2f} s")
    print(
        f"  tlsnoise analyze f y p --no-report (whole command):  {t_cmd:6.2f} s ({t_cmd / t_base:.2f}x baseline)"
    )
    print(
        f"  tlsnoise analyze f y p, report included:             {t_rep:6.2f} s ({t_rep / t_base:.2f}x baseline)"
    )


if __name__ == "__main__":
    main()
