"""The whole ``tlsnoise analyze`` of one panel against a naive per-line SciPy pipeline of the
paper's method and the joint fit on the same residual series, in the same run (issue 27, item 3).

    python benchmarks/panel_vs_naive.py [--width 1.0] [--height 1.0] [--repeat 3] [--subset 20]

The panel: ``tlsnoise simulate --preset SH --width W --height H`` (1 x 1 m at 5 m: 382,825 points).
``tlsnoise analyze`` is timed as a user runs it (a fresh process: imports, reading, the plane, the
per-line characterisation, the source model, the adequacy tests, the bias bootstrap, figures and
files; median of ``--repeat``).  The baseline is what a per-line script of the paper's method does
with the residual series of that analysis: for every series and channel the paper's separation
(``scipy.signal`` Butterworth filter, bisection of its cut-off by bounded scalar searches) and the
joint white + fGn fit (L-BFGS-B with two starts), and r_c per series
(:mod:`tlsnoise.noise._reference`), timed on ``--subset`` series and scaled to all of them; it
leaves out the plane, reading and everything else ``analyze`` does, so the ratio is a lower bound.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tlsnoise.noise._reference import naive_joint, naive_paper, naive_rc
from tlsnoise.pipeline.analysis import analyze_file


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=float, default=1.0)
    ap.add_argument("--height", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--subset", type=int, default=20)
    a = ap.parse_args()
    exe = [sys.executable, "-m", "tlsnoise.cli.main"]
    with tempfile.TemporaryDirectory() as tmp:
        scan = Path(tmp) / "panel"
        sim = [
            "simulate",
            "--preset",
            "SH",
            "--width",
            str(a.width),
            "--height",
            str(a.height),
            "--out",
            str(scan),
        ]
        subprocess.run([*exe, *sim], check=True, capture_output=True)
        ptx = f"{scan}.ptx"
        walls = []
        for i in range(a.repeat):
            t0 = time.perf_counter()
            cmd = [*exe, "analyze", ptx, "--out", f"{tmp}/o{i}", "--quiet"]
            subprocess.run(cmd, check=True, capture_output=True)
            walls.append(time.perf_counter() - t0)
        res = analyze_file(ptx)
    series = {c: res.series.channel(c) for c in ("r", "phi", "lam")}
    n_series = len(series["r"])
    pick = np.linspace(0, n_series - 1, min(a.subset, n_series)).round().astype(int)
    t0 = time.perf_counter()
    for c in series:
        for i in pick:
            x = series[c][i]
            if np.isnan(x).any():  # a series with gaps: the naive script fills them by interpolation
                ok = np.isfinite(x)
                x = np.interp(np.arange(x.size), np.flatnonzero(ok), x[ok])
            naive_paper(x)
            naive_joint(x)
    for i in pick:
        naive_rc(np.nan_to_num(series["phi"][i]), np.nan_to_num(series["lam"][i]))
    t_naive = (time.perf_counter() - t0) * n_series / pick.size
    wall = statistics.median(walls)
    print(
        f"panel {a.width} x {a.height} m, SH at 5 m: {res.plane.n_points} points, {n_series} residual series"
    )
    print(
        f"  tlsnoise analyze (whole command), median of {a.repeat}: {wall:.2f} s (runs {', '.join(f'{w:.2f}' for w in walls)})"
    )
    print(f"  naive per-line SciPy pipeline (timed on {pick.size} series, scaled): {t_naive:.1f} s")
    print(f"  ratio: {t_naive / wall:.0f}x (target >= 100x)")


if __name__ == "__main__":
    main()
