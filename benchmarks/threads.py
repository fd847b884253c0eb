"""Why the batches are as large as they are: two threads against one, for two batch sizes.

    python benchmarks/threads.py

Six batches of 500 lines x 1000 samples (white + fGn), fitted one after the other and on two
threads (BLAS on one thread), for the joint WN + fGn fit (periodogram ordinates per batch:
``spectra_groups(max_elements=...)``) and the paper's method (ordinates per block of the Newton slope
fits: ``powerlaw_slope(block_elements=...)``).  Small batches mean many short NumPy calls, and two
threads then mostly wait for each other's GIL; the defaults are the larger sizes printed here.
"""

from __future__ import annotations

import functools
import statistics
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from tlsnoise.noise import butterworth
from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.estimators import _common, batching, fit_wn_fgn
from tlsnoise.noise.estimators import whittle_powerlaw as wp
from tlsnoise.simulation import fgn


def timings(f, X, repeat=3):
    serial, two = [], []
    for _ in range(repeat):
        t = time.perf_counter()
        for x in X:
            f(x)
        serial.append(time.perf_counter() - t)
        t = time.perf_counter()
        with ThreadPoolExecutor(2) as ex:
            list(ex.map(f, X))
        two.append(time.perf_counter() - t)
    return statistics.median(serial), statistics.median(two)


def main() -> None:
    rng = np.random.default_rng(0)
    X = [
        np.sqrt(0.6) * fgn(0.95, 1000, 500, rng) + np.sqrt(0.4) * rng.standard_normal((500, 1000))
        for _ in range(6)
    ]
    groups = batching.spectra_groups
    slope = wp.powerlaw_slope
    print("| part | ordinates per batch | one thread [s] | two threads [s] | speed-up |")
    print("|---|---|---|---|---|")
    with threadpool_limits(limits=1, user_api="blas"):
        for size in (1 << 15, 1 << 18):
            _common.spectra_groups = functools.partial(groups, max_elements=size)
            s, t = timings(fit_wn_fgn, X)
            print(f"| joint WN + fGn | 2^{size.bit_length() - 1} | {s:.2f} | {t:.2f} | {s / t:.2f}x |")
        _common.spectra_groups = groups
        for size in (1 << 15, 1 << 17):
            butterworth.powerlaw_slope = functools.partial(slope, block_elements=size)
            s, t = timings(paper_separation, X)
            print(f"| paper's method | 2^{size.bit_length() - 1} | {s:.2f} | {t:.2f} | {s / t:.2f}x |")
        butterworth.powerlaw_slope = slope


if __name__ == "__main__":
    main()
