"""Stage times and peak memory of ``analyze --scene`` on one scan (where the time of the large-scan
row of BENCHMARKS.md goes).

    python benchmarks/scene_stages.py SCAN.ptx [--max-patches 20]

Runs :func:`tlsnoise.pipeline.targets.scene_targets` and
:func:`tlsnoise.pipeline.analysis.analyze_targets` as ``tlsnoise analyze SCAN --scene`` does, with a
progress callback, and prints the seconds since the start at each stage and the peak RSS of this
process so far (worker processes are not counted); outputs are not written.  The stages of the
targets after the first are not reported one by one (they run as jobs: ``targets``).
"""

from __future__ import annotations

import argparse
import resource
import time

from tlsnoise.pipeline.analysis import analyze_targets
from tlsnoise.pipeline.targets import scene_targets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan")
    ap.add_argument("--max-patches", type=int, default=20)
    a = ap.parse_args()
    t0 = time.perf_counter()
    last = {"name": None}

    def stage(name: str) -> None:
        if name == last["name"]:
            return
        last["name"] = name
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        print(f"{time.perf_counter() - t0:7.1f} s  {name:<12} peak RSS {rss:.0f} MB", flush=True)

    stage("start")
    specs, _scene, _pictures, scans = scene_targets([a.scan], 0, a.max_patches)
    stage(f"scene: {len(specs)} targets")
    res = analyze_targets(specs, progress=stage, scans=scans)
    stage("done")
    print(
        f"{len(res.targets)} targets, {sum(t['plane']['n_points'] for t in res.targets)} points on their planes"
    )


if __name__ == "__main__":
    main()
