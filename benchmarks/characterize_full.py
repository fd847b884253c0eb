"""The full per-line characterisation as ``tlsnoise analyze`` runs it, next to the subset that
section a of ``benchmarks/run.py`` times (paper's method + joint WN + fGn + r_c), in the same run.

    python benchmarks/characterize_full.py [--lines 1000] [--n 1000] [--repeat 3]

``characterize`` adds the one-component Whittle fits, the joint WN + power law and the five-model
AIC/BIC comparison (:func:`tlsnoise.noise.estimators.compare_models`) to the subset; the ratio says
how much more the command does per line than the kernel figure of section a.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from run import median_time  # benchmarks/run.py, beside this script
from threadpoolctl import threadpool_limits

from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.characterize import characterize
from tlsnoise.noise.crosscorr import cross_correlation
from tlsnoise.noise.estimators import fit_wn_fgn
from tlsnoise.simulation import fgn


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lines", type=int, default=1000)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    X = {
        c: np.sqrt(0.6) * fgn(0.95, a.n, a.lines, rng) + np.sqrt(0.4) * rng.standard_normal((a.lines, a.n))
        for c in ("r", "phi", "lam")
    }
    X["lam"] = 0.5 * X["phi"] + np.sqrt(0.75) * X["lam"]

    def subset() -> None:  # section a's jobs, on two threads
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(2) as ex:
            futs = [ex.submit(cross_correlation, X["phi"], X["lam"])]
            futs += [ex.submit(lambda c=c: (paper_separation(X[c]), fit_wn_fgn(X[c]))) for c in X]
            for f in futs:
                f.result()

    t_sub = median_time(subset, a.repeat)
    t_full = median_time(lambda: characterize(X, 273438.0), a.repeat)
    print(f"{a.lines} lines x {a.n} samples x 3 channels, medians of {a.repeat}:")
    print(f"  paper + joint WN+fGn + r_c (section a's subset): {t_sub:.2f} s")
    print(f"  characterize, as analyze runs it:                {t_full:.2f} s ({t_full / t_sub:.2f}x)")


if __name__ == "__main__":
    main()
