"""The bias of the per-line white + fGn estimate of R, and its correction (tlsnoise.noise.bias).

    python validation/line_bias.py [--reps 16] [--out docs/validation_line_bias.md]

Lines of n samples (about 60,000 samples per replication, at least 30 lines) of white noise + fGn
with R = 0.5 and H = 0.95 or 0.8, centred as the residual series are; per replication the per-line
fits (:func:`tlsnoise.noise.estimators.fit_wn_fgn`), the debiased pooled fit, the bias at the pooled
model by the parametric bootstrap (1,000 simulated lines per length class) and the corrected lines.
The standard error is the spread of the replications' means over sqrt(reps).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.extraction.residuals import detrend
from tlsnoise.noise.bias import line_bias
from tlsnoise.noise.estimators import fit_pooled, fit_wn_fgn
from tlsnoise.simulation import mixed_noise


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=16)
    ap.add_argument("--out")
    a = ap.parse_args()
    rng = np.random.default_rng(7)
    t0 = time.perf_counter()
    rows = [
        "| true H | n | lines | mean per-line R | corrected | (corrected - 0.5) / SE | pooled R | "
        "lines at the H bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for H0 in (0.95, 0.8):
        for n in (128, 211, 512, 2048):
            L = max(30, 60000 // n)
            raw, cor, pool, bound = [], [], [], []
            for rep in range(a.reps):
                x = detrend(mixed_noise(1.0, 0.5, n, L, rng, H=H0))
                f = fit_wn_fgn(x)
                p = fit_pooled(list(x), "wn+fgn", debiased=True)
                b = line_bias(p["sigma2_wn"][0], p["sigma2_fn"][0], p["H"][0], np.full(L, n), seed=rep)
                raw.append(np.nanmean(f["R_model"]))
                cor.append(np.nanmean(b.correct(np.full(L, n), f["R_model"])))
                pool.append(float(p["R_model"][0]))
                bound.append(float(np.mean(f["H"] >= 0.989)))
            k = np.sqrt(a.reps)
            se_r, se_c = np.std(raw, ddof=1) / k, np.std(cor, ddof=1) / k
            rows.append(
                f"| {H0} | {n} | {L} | {np.mean(raw):.3f} +- {se_r:.3f} | {np.mean(cor):.3f} +- {se_c:.3f} | "
                f"{(np.mean(cor) - 0.5) / se_c:+.1f} | {np.mean(pool):.3f} | {100 * np.mean(bound):.0f} % |"
            )
            print(rows[-1], flush=True)
    body = "\n".join(
        [
            f"Produced by `python validation/line_bias.py --reps {a.reps}` (tlsnoise {__version__}, Python "
            f"{platform.python_version()}, {platform.machine()}, {time.perf_counter() - t0:.0f} s); seeded.",
            "",
            "R = 0.5 in every row; +- is the standard error of the mean over the replications. The",
            "corrected mean is what `result.json` gives as `summary.<channel>.R_model_joint_corrected`",
            "and `lines.csv` as `R_model_corrected`. H is not corrected per line",
            "(`tlsnoise.noise.bias`); the pooled H is the channel's estimate.",
            "",
            *rows,
        ]
    )
    if a.out:
        write_section(a.out, "# Validation of the per-line bias correction", "## R of the lines", body)
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
