"""PTX read throughput: full read and streaming read of a simulated scan.

    python benchmarks/ptx_read.py [--preset UH] [--size 1.0] [--repeat 3]

Prints MB/s of the full read (np.loadtxt per scan block) and of the streaming read
(iter_ptx_columns, 256 columns per block), with the peak memory of each (tracemalloc), and, as the
baseline measured in the same run, the throughput of numpy.loadtxt on the whole point block.
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from tlsnoise.io import iter_ptx_columns, read_ptx
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="UH")
    ap.add_argument("--size", type=float, default=1.0, help="panel side [m]")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_panel(PanelScenario(preset=a.preset, width=a.size, height=a.size, seed=1))
        paths = write_simulation(sim, Path(tmp) / "big")
        p = paths["ptx"]
        mb = os.path.getsize(p) / 1e6
        n_pts = sim.scan.n_cols * sim.scan.n_rows
        print(f"file: {mb:.1f} MB, {sim.scan.n_cols} x {sim.scan.n_rows} = {n_pts} cells")

        def full():
            return read_ptx(p)

        def stream():
            n = 0
            for _, _, blk in iter_ptx_columns(p, 256):
                n += blk.n_cols
            return n

        data = p.read_bytes()
        body = data.split(b"\n", 10)[10]

        def baseline():
            return np.loadtxt(io.BytesIO(body))

        for name, f in (
            ("numpy.loadtxt baseline", baseline),
            ("read_ptx (full)", full),
            ("iter_ptx_columns (stream)", stream),
        ):
            times = []
            for _ in range(a.repeat):
                t = time.perf_counter()
                f()
                times.append(time.perf_counter() - t)
            tracemalloc.start()
            f()
            peak = tracemalloc.get_traced_memory()[1] / 1e6
            tracemalloc.stop()
            med = statistics.median(times)
            print(f"{name:28s} median {med:6.2f} s  {mb / med:6.1f} MB/s  peak traced memory {peak:7.1f} MB")


if __name__ == "__main__":
    main()
