"""Peak memory of ``tlsnoise series`` on a long series, under the default and a 1 GiB budget.

    python benchmarks/series_memory.py [--n 1000000]

The baseline, measured in the same run, is the peak of a process that only imports tlsnoise and
reads the same file (what holding the data costs); the ratio says what the estimators add.  Before
the start-grid table of the Whittle fits was made block by block within a quarter of the budget,
10^6 samples of three channels peaked at 4.7 GB whatever --max-memory said.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def peak_rss(cmd: list[str]) -> tuple[float, float, int, str]:
    """(peak RSS [bytes], wall time [s], exit code, last stderr line) of ``cmd`` (/usr/bin/time -v)."""
    t = time.perf_counter()
    res = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    wall = time.perf_counter() - t
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", res.stderr)
    last = [ln for ln in res.stderr.splitlines() if ln.startswith("tlsnoise")]
    return (int(m[1]) * 1024 if m else float("nan")), wall, res.returncode, (last[-1] if last else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    args = ap.parse_args()
    exe = str(Path(sys.executable).with_name("tlsnoise"))
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "s.npy"
        rng = np.random.default_rng(0)
        np.save(f, rng.normal(size=(args.n, 3)) * [3e-4, 1e-5, 1e-5])
        base, _, _, _ = peak_rss(
            [sys.executable, "-c", f"import tlsnoise.io.series as s; s.read_series({str(f)!r})"]
        )
        print(f"series of {args.n} samples x 3 channels ({f.stat().st_size / 1e6:.0f} MB on disk)")
        print(f"baseline (import and read only): peak {base / 1e6:.0f} MB")
        for budget in (None, "1G"):
            cmd = [exe, *(["--max-memory", budget] if budget else []), "series", str(f), "--preset", "SH"]
            peak, wall, code, last = peak_rss(cmd)
            print(
                f"budget {budget or 'default (25 % of RAM)'}: peak {peak / 1e6:.0f} MB "
                f"({peak / base:.1f}x the baseline), {wall:.0f} s, exit {code} {last}"
            )


if __name__ == "__main__":
    main()
