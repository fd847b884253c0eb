"""Stage times and peak memory of the analysis of one scan file (where the time of section d goes).

    python benchmarks/stages.py SCAN.ptx [--f-laser HZ]

Runs :func:`tlsnoise.pipeline.analysis.analyze_file` with a progress callback and prints, at the start of each
stage, the seconds since the start and the peak RSS of this process so far (worker processes are
not counted); outputs are not written.
"""

from __future__ import annotations

import argparse
import resource
import time

from tlsnoise.pipeline.analysis import analyze_file


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("scan")
    ap.add_argument("--f-laser", type=float, default=1093752.0, help="default: the EH preset")
    a = ap.parse_args()
    t0 = time.perf_counter()

    def stage(name: str) -> None:
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{time.perf_counter() - t0:7.1f} s  {name:<7} peak RSS {rss:.0f} MB", flush=True)

    res = analyze_file(a.scan, progress=stage, f_laser=a.f_laser)
    stage("done")
    print(f"{len(res.series.segments)} series, {int(res.series.lengths.sum())} samples per channel")


if __name__ == "__main__":
    main()
