"""Many short lines, as a user runs them: ``tlsnoise analyze`` of 100,000 lines x 10 rows.

Targets (issue 14): <= 60 s wall and <= 1 GB peak memory, result.json compact.  The baseline measured
in the same run is 20,000 lines of the same kind: the ratio of times (and of memory) shows whether
the cost grows linearly with the number of lines (5x the lines should cost <= ~5x the time).

    python benchmarks/many_lines.py [--lines 100000] [--baseline 20000] [--rows 10]

The scan: an NPZ of ``line, row, x, y, z`` of a plane at 5 m facing the scanner, 0.3 mm range noise.
Peak memory is the largest resident set of the command and its worker processes (``ru_maxrss`` of
the children).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def write_scan(path: Path, n_lines: int, n_rows: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    line = np.repeat(np.arange(n_lines), n_rows)
    row = np.tile(np.arange(n_rows), n_lines)
    lam = np.radians(-5 + 10 * line / n_lines)
    phi = np.radians(85 + 0.01 * row)
    r = 5 / (np.sin(phi) * np.cos(lam)) + rng.normal(0, 3e-4, line.size)
    x, y, z = r * np.sin(phi) * np.cos(lam), r * np.sin(phi) * np.sin(lam), r * np.cos(phi)
    np.savez(path, line=line, row=row, x=x, y=y, z=z)


def run(scan: Path, out: Path) -> tuple[float, float, int]:
    """Wall time [s], peak RSS [GB] and result.json size [bytes] of one analyze command."""
    exe = Path(sys.executable).with_name("tlsnoise")
    cmd = [str(exe), "analyze", str(scan), "--out", str(out), "--min-length", "8", "--quiet"]
    # the children's ru_maxrss is the largest of all finished children: run each in its own process
    probe = (
        "import resource, subprocess, sys, time; t = time.perf_counter(); "
        "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL); "
        "print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    res = subprocess.run([sys.executable, "-c", probe, *cmd], capture_output=True, text=True, check=True)
    wall, kib = res.stdout.split()
    return float(wall), int(kib) * 1024 / 1e9, (out / "result.json").stat().st_size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=100_000)
    ap.add_argument("--baseline", type=int, default=20_000)
    ap.add_argument("--rows", type=int, default=10)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for n in (a.baseline, a.lines):
            scan = Path(tmp) / f"s{n}.npz"
            write_scan(scan, n, a.rows)
            t0 = time.perf_counter()
            wall, gb, size = run(scan, Path(tmp) / f"o{n}")
            rows.append((n, wall, gb, size))
            print(
                f"{n:>7} lines x {a.rows} rows: {wall:6.1f} s wall, {gb:5.2f} GB peak, "
                f"result.json {size / 1e6:.1f} MB  (incl. figures and report; {time.perf_counter() - t0:.0f} s)"
            )
        (nb, tb, mb, _), (nl, tl, ml, _) = rows
        print(f"ratio {nl // nb}x the lines: {tl / tb:.2f}x the time, {ml / mb:.2f}x the memory")
        print(
            f"targets: <= 60 s ({'met' if tl <= 60 else 'MISSED'}), <= 1 GB ({'met' if ml <= 1 else 'MISSED'})"
        )


if __name__ == "__main__":
    main()
