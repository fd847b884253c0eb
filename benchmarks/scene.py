"""Calibration from the scene: the whole ``tlsnoise analyze hall.ptx --scene`` as a user runs it, and
the source fit of three ~100,000-point targets, against the source fit's previous path in the same
run.

    python benchmarks/scene.py [--repeat 3]

The hall of issue 27 (``tlsnoise simulate --scene hall --preset H``, distinct truth per source,
seed 1: 486,000 points, four patches) and three SH panels at 10 m (facing 1 m, yaw 70 and pitch 60
on 1 m panels: about 3 x 100,000 points).  Baseline, measured in the same run: the fit with its
previous path - every start of the multistart fitted on all the data (no coarse likelihood,
``fit.COARSE_POINTS`` beyond the data) and the quadratic tables only for Jacobians a quadratic
describes to 1e-6 (``POLY_TOL`` of before); the other changes of the same commit (one pass for the
range modulation's sums, one product per interval of H) cannot be switched off and are in both.
Targets (issue 27): the hall in <= 20 s (done-when) and <= 10 s (item 3) for the whole command; the
three-target fit in <= 3 s.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
from pathlib import Path

from run import median_time  # benchmarks/run.py, beside this script

from tlsnoise.extraction.target import Points, PolarPrior, fit_points
from tlsnoise.simulation import PanelScenario, simulate_panel

DEG = math.pi / 180
NOISE = [
    "--sigma-range", "0.3", "--fn-share-range", "0.5", "--hurst-range", "0.9",
    "--sigma-phi", "3.094", "--fn-share-phi", "0.7", "--hurst-phi", "0.95",
    "--sigma-lam", "1.650", "--fn-share-lam", "0.4", "--hurst-lam", "0.85",
]  # fmt: skip
# the previous path of the source fit, set before the command runs (see the module docstring)
OLD_PATH = (
    "import tlsnoise.noise.sources.fit as F, tlsnoise.noise.sources.modulation as M; "
    "F.COARSE_POINTS = 10**12; M.Design.build.__func__.__defaults__ = (1e-6,); "
)
MAIN = "from tlsnoise.cli.main import main; raise SystemExit(main())"


def old_path(on: bool) -> None:
    """Switch the source fit to its previous path in this process (or back)."""
    import tlsnoise.noise.sources.fit as F
    import tlsnoise.noise.sources.modulation as M

    F.COARSE_POINTS = 10**12 if on else 80_000
    M.Design.build.__func__.__defaults__ = (1e-6 if on else M.POLY_TOL,)


def run_cli(args: list[str], cwd: Path, old: bool = False) -> None:
    code = (OLD_PATH if old else "") + MAIN
    subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, check=True, capture_output=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        run_cli(["simulate", "--scene", "hall", "--preset", "H", *NOISE, "--seed", "1", "--out", "hall"], d)
        rows = []
        for old in (True, False):
            t = median_time(
                lambda old=old: run_cli(["analyze", "hall.ptx", "--scene", "--out", "o", "--force"], d, old),
                a.repeat,
            )
            rows.append(("`analyze hall.ptx --scene` (whole command)", old, t))
        # three SH panels at 10 m: their planes once, then the source fit alone
        from tlsnoise.noise.sources import combine, fit_sources, plane_source_data
        from tlsnoise.presets import get_preset
        from tlsnoise.simulation.panel import samples_per_line

        pre = get_preset("SH")
        planes = []
        for i, kw in enumerate(
            (dict(width=1.0, height=1.0), dict(width=1.0, height=1.0, yaw=70 * DEG), dict(pitch=60 * DEG))
        ):
            kw = {"width": 1.0, "height": 1.0, **kw}
            sim = simulate_panel(PanelScenario(preset="SH", distance=10.0, seed=10 + i, **kw))
            planes.append(fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(), seed=0))
        data = combine([plane_source_data(p, name=str(i)) for i, p in enumerate(planes)])
        P = samples_per_line(pre.f_laser_hz, 14.0)
        for old in (True, False):
            old_path(old)
            t = median_time(lambda: fit_sources(data, samples_per_line=P), a.repeat)
            rows.append((f"`fit_sources`, three SH targets ({data.m:,} samples)", old, t))
        old_path(False)
    base = {label: t for label, old, t in rows if old}
    print("| step | previous path [s] | current [s] | speed-up |")
    print("|---|---|---|---|")
    for label, old, t in rows:
        if not old:
            print(f"| {label} | {base[label]:.2f} | {t:.2f} | {base[label] / t:.2f}x |")


if __name__ == "__main__":
    main()
