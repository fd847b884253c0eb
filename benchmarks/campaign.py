"""``tlsnoise campaign`` of four simulated settings with one worker against two (issue 15).

    python benchmarks/campaign.py [--repeat 3] [--size 0.2]

The same panel (yawed 60 degrees at 10 m, 0.3 mm range noise) is simulated at EH, UH, SH and H, its
size doubling with the angular step (``--size`` at EH) so that every setting holds about the same
number of points (31,000 at the default).  The whole command (imports, reading, four analyses with
their reports, the campaign page, the calibration figure) runs ``--repeat`` times with
``--workers 1`` and with ``--workers 2``, alternately, in fresh output folders; the medians of the
wall times are compared (target: two workers twice as fast as one).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SETTINGS = ("EH", "UH", "SH", "H")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--size", type=float, default=0.2, help="panel size at EH [m]")
    args = ap.parse_args()
    exe = str(Path(sys.executable).with_name("tlsnoise"))
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(tmp)
        toml = ['title = "four simulated settings"', "[options]", "min_length = 64"]
        for i, name in enumerate(SETTINGS):
            size = args.size * 2**i
            geometry = ["--distance", "10", "--yaw", "60", "--width", str(size), "--height", str(size)]
            subprocess.run(
                [exe, "simulate", "--out", str(w / name), "--preset", name, *geometry, "--seed", str(i)],
                check=True,
                capture_output=True,
            )
            toml += ["[[setting]]", f'name = "{name}"', f'preset = "{name}"', f'scans = ["{name}.ptx"]']
        (w / "campaign.toml").write_text("\n".join(toml) + "\n")
        times: dict[int, list[float]] = {1: [], 2: []}
        for k in range(args.repeat):
            for n in (1, 2):
                t = time.perf_counter()
                subprocess.run(
                    [exe, "campaign", "campaign.toml", "--out", f"o{n}-{k}", "--workers", str(n), "--quiet"],
                    check=True,
                    cwd=w,
                    capture_output=True,
                )
                times[n].append(time.perf_counter() - t)
    m1, m2 = statistics.median(times[1]), statistics.median(times[2])
    print(f"tlsnoise campaign, 4 settings, medians of {args.repeat} runs (wall time of the whole command):")
    print("| workers | median [s] | runs [s] | speed-up |")
    print("|---|---|---|---|")
    print(f"| 1 | {m1:.2f} | {', '.join(f'{t:.2f}' for t in times[1])} | 1 |")
    print(f"| 2 | {m2:.2f} | {', '.join(f'{t:.2f}' for t in times[2])} | {m1 / m2:.2f}x (target 2x) |")


if __name__ == "__main__":
    main()
