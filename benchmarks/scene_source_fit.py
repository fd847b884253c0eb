"""The source fit of ``analyze --scene`` on one scan, alone: the time of ``fit_sources`` on the
misclosures the command gives it (where the source fit's share of the large-scan row of
BENCHMARKS.md goes).

    python benchmarks/scene_source_fit.py SCAN.ptx [--max-patches 20] [--repeat 3]

Runs :func:`tlsnoise.pipeline.targets.scene_targets` and
:func:`tlsnoise.pipeline.analysis.analyze_targets` once as ``tlsnoise analyze SCAN --scene`` does,
keeps the data and options its source fit was called with, then times
:func:`tlsnoise.noise.sources.fit_sources` on them alone in this process (one BLAS thread, as the
command runs it beside the per-line work), the median of ``--repeat``, and prints what it chose.
To compare two versions, run the script of each on the same file in the same session.
"""

from __future__ import annotations

import argparse
import pickle
import statistics
import tempfile
import time
from pathlib import Path

from threadpoolctl import threadpool_limits

import tlsnoise.noise.sources as sources
from tlsnoise.pipeline.analysis import analyze_targets
from tlsnoise.pipeline.targets import scene_targets


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan")
    ap.add_argument("--max-patches", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    fit_sources = sources.fit_sources
    kept = Path(tempfile.mkdtemp(prefix="tlsnoise-bench-")) / "call.pkl"

    def keep(data, **kw):
        # the command's call, kept in a file: the source fit runs in a forked side job, and the
        # pipeline imports fit_sources at call time
        if not kept.exists():
            kept.write_bytes(pickle.dumps((data, kw)))
        return fit_sources(data, **kw)

    sources.fit_sources = keep
    try:
        specs, _scene, _pictures, scans = scene_targets([a.scan], 0, a.max_patches)
        analyze_targets(specs, scans=scans)
    finally:
        sources.fit_sources = fit_sources
    data, kw = pickle.loads(kept.read_bytes())
    kept.unlink()
    kept.parent.rmdir()
    times = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        with threadpool_limits(1, user_api="blas"):
            fit = fit_sources(data, **kw)
        times.append(time.perf_counter() - t0)
    tm = (fit.across.time or {}).get("model", "not judged")
    print(
        f"{data.m} samples in {data.lengths.size} segments of {fit.n_targets} targets "
        f"({fit.n_points} fitted: whole segments, evenly spread)"
    )
    print(
        f"fit_sources: {statistics.median(times):.2f} s (median of {a.repeat}: {', '.join(f'{t:.2f}' for t in times)})"
    )
    print(f"range model {fit.range_model['kind']}, time model {tm}, {fit.iterations} Fisher steps")
    for s in ("r", "phi", "lam"):
        p = fit.params[s]
        print(
            f"  {s}: sigma {p['sigma']:.6g} +- {p['se']['sigma']:.3g}, identified {p['identified']['sigma']}"
        )


if __name__ == "__main__":
    main()
