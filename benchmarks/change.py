"""``tlsnoise change`` as a user runs it against py4dgeo's M3C2 alone on the same epochs and core
points (issue: the whole command within 2x of it).

    python benchmarks/change.py [--repeat 3] [--side 3.2] [--spacing 0.032]

Two epochs of a wavy surface ``--side`` metres square at 10 m (SH: about 1 M points each for 3.2 m),
core points on a ``--spacing`` grid (about 10,000 for 3.2 cm), flicker continuous in time in the
model.  Timed, each the median of ``--repeat`` runs in fresh processes, the two alternately:

- ``py4dgeo M3C2 alone``: a Python process that reads the two PTX files with tlsnoise's reader,
  imports py4dgeo, builds its epochs and runs M3C2 (normals and distances) on the core points;
- ``tlsnoise change``: the whole command (reading, M3C2, the model's LoD for both epochs, the
  outputs and the report).

Both read the same files, so the ratio is what the model's LoD, the outputs and the report cost on
top of M3C2.  Prints the times and the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ALONE = """
import sys, numpy as np, py4dgeo, logging
from tlsnoise.io import read_scan
from tlsnoise.change import epoch_points
from tlsnoise.change.epoch import read_corepoints
logging.getLogger("py4dgeo").setLevel(logging.WARNING)
e1, e2 = (epoch_points(read_scan(p)) for p in sys.argv[1:3])
core = read_corepoints(sys.argv[3])
m = py4dgeo.M3C2(epochs=(py4dgeo.Epoch(e1.xyz), py4dgeo.Epoch(e2.xyz)), corepoints=core,
                 cyl_radius=0.025, normal_radii=[0.05], max_distance=0.05)
d, u = m.run()
print(int(np.isfinite(d).sum()))
"""


def timed(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        sys.exit(f"{' '.join(cmd)} failed: {r.stderr}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--side", type=float, default=3.2)
    ap.add_argument("--spacing", type=float, default=0.032)
    a = ap.parse_args()
    exe = str(Path(sys.executable).with_name("tlsnoise"))
    work = Path(tempfile.mkdtemp(prefix="tlsnoise-bench-change-"))
    sim = ["--width", str(a.side), "--height", str(a.side), "--distance", "10", "--surface", "4,150"]
    for k, seed in (("e1", 1), ("e2", 2)):
        subprocess.run(
            [exe, "simulate", "--out", k, "--seed", str(seed), *sim],
            cwd=work,
            check=True,
            capture_output=True,
        )
    import numpy as np

    from tlsnoise.change import epoch_points, grid_corepoints
    from tlsnoise.io import read_scan

    e1 = epoch_points(read_scan(work / "e1.ptx"))
    core = grid_corepoints(e1.xyz, a.spacing)
    np.savez(work / "core.npz", xyz=core)
    print(f"epochs of {e1.m} points, {core.shape[0]} core points ({work})", flush=True)
    change_cmd = [
        exe, "change", "e1.ptx", "e2.ptx", "--corepoints", "core.npz", "--sigma-range", "0.3",
        "--sigma-angle", "2", "--fn-share", "0.6", "--preset", "SH", "--out", "c", "--force",
    ]  # fmt: skip
    alone, change = [], []
    for _ in range(a.repeat):  # alternately, so that a change in the machine's load hits both alike
        alone.append(timed([sys.executable, "-c", ALONE, "e1.ptx", "e2.ptx", "core.npz"], work))
        change.append(timed(change_cmd, work))
    ta, tc = statistics.median(alone), statistics.median(change)
    print(f"py4dgeo M3C2 alone (read + M3C2): median {ta:.2f} s  {[round(t, 2) for t in alone]}")
    print(f"tlsnoise change (whole command):  median {tc:.2f} s  {[round(t, 2) for t in change]}")
    print(f"ratio: {tc / ta:.2f}x")


if __name__ == "__main__":
    main()
