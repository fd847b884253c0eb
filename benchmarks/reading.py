"""Close to the reading limit: each format read alone against the whole ``analyze`` of the same file.

    python benchmarks/reading.py [--sizes 0.5,1.0] [--repeat 3]

For one simulated target per size (a square panel of that side at 5 m, SH preset), written as PTX,
LAS (0.1 mm steps, ``gps_time``), a Z+F-like ASCII export (0.1 mm, no indices) and NPZ: the time of
``tlsnoise.io.read_scans`` alone (in this process, the median of ``--repeat`` runs) and of the whole
command ``tlsnoise analyze FILE --out DIR --no-report --quiet`` (a fresh process, as a user runs
it; median), and their ratio (the goal: analyze within 3x of reading for a one-target scan).  The
baseline measured in the same run is ``numpy.loadtxt`` of the PTX's point block.  One BLAS thread.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tlsnoise.io import read_scans
from tlsnoise.io.ascii import write_ascii
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


def _las(path: Path, scan) -> None:
    import laspy

    col, row = np.nonzero(scan.valid)
    hdr = laspy.LasHeader(point_format=1, version="1.4")
    hdr.scales = np.array([1e-4, 1e-4, 1e-4])
    hdr.offsets = np.zeros(3)
    las = laspy.LasData(hdr)
    p = scan.xyz[col, row]
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    las.gps_time = (col * (273438 / 14) + row) / 273438.0
    las.write(str(path))


def _median(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="0.5,1.0", help="panel sides [m], comma-separated")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    exe = [sys.executable, "-m", "tlsnoise.cli.main"]
    print("| points | format | MB | read [s] | analyze [s] | analyze / read | loadtxt of the PTX block [s] |")
    print("|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for side in (float(x) for x in a.sizes.split(",")):
            sim = simulate_panel(PanelScenario(width=side, height=side, distance=5.0, seed=1))
            n = sim.scan.n_valid
            files = write_simulation(sim, tmp / "t", force=True)
            paths = {"PTX": files["ptx"], "NPZ": files["npz"]}
            write_ascii(tmp / "t.txt", sim.scan, 1e-4)
            paths["ASCII"] = tmp / "t.txt"
            try:
                _las(tmp / "t.las", sim.scan)
                paths["LAS"] = tmp / "t.las"
            except ImportError:
                pass
            with open(paths["PTX"]) as fh:
                block = fh.read().split("\n", 10)[10]
            from io import StringIO

            base = _median(lambda b=block: np.loadtxt(StringIO(b)), a.repeat)
            for name, p in paths.items():
                rd = _median(lambda p=p: read_scans(p), a.repeat)

                def whole(p=p, name=name):
                    out = tmp / f"o_{name}"
                    r = subprocess.run(
                        [*exe, "analyze", str(p), "--out", str(out), "--no-report", "--quiet", "--force",
                         "--preset", "SH"],
                        env=env, capture_output=True, text=True,
                    )  # fmt: skip
                    if r.returncode != 0:
                        raise SystemExit(f"{name}: {r.stderr}")

                an = _median(whole, a.repeat)
                mb = os.path.getsize(p) / 1e6
                print(
                    f"| {n} | {name} | {mb:.1f} | {rd:.2f} | {an:.2f} | {an / rd:.1f} | {base:.2f} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
