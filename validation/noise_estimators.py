"""Validation of the noise estimators on seeded simulations with known truth.

Writes the tables of docs/validation_noise.md:

    python validation/noise_estimators.py [--series 500] [--exact] [--out docs/validation_noise.md]

--exact adds exact Gaussian maximum likelihood (dense Cholesky, L-BFGS-B) on 60 series of
WN + fGn (R = 0.8, H = 0.9, n = 1000) for comparison with the Whittle estimators (a few minutes).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

from tlsnoise import __version__
from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.crb import cramer_rao_wn_fgn, whittle_crb
from tlsnoise.noise.estimators import fit_whittle_fgn, fit_wn_fgn
from tlsnoise.noise.spectra import fgn_sd, fourier_frequencies
from tlsnoise.simulation import fgn


def mixture(R: float, H: float, n: int, B: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if R == 1.0:
        return fgn(H, n, B, rng)
    return np.sqrt(R) * fgn(H, n, B, rng) + np.sqrt(1 - R) * rng.standard_normal((B, n))


def grid_share(R: float, H: float, n: int) -> float:
    w = fourier_frequencies(n)
    g = fgn_sd(w, H)
    return float(R * g.sum() / ((1 - R) / (2 * np.pi) * w.size + R * g.sum()))


def timed(f, *a, **k):
    t = time.perf_counter()
    out = f(*a, **k)
    return out, time.perf_counter() - t


def table_fgn(B: int) -> list[str]:
    rows = [
        "| true H | n | mean H | bias | sd | asymptotic sd (median SE) | sd / asymptotic | ms per line |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for H in (0.3, 0.7, 0.9, 0.95):
        x = mixture(1.0, H, 1000, B, int(100 * H))
        fit, dt = timed(fit_whittle_fgn, x)
        est, se = fit["H"], float(np.median(fit.se["H"]))
        rows.append(
            f"| {H} | 1000 | {est.mean():.4f} | {est.mean() - H:+.4f} | {est.std(ddof=1):.4f} | {se:.4f} | "
            f"{est.std(ddof=1) / se:.2f} | {1e3 * dt / B:.3f} |"
        )
    return rows


def table_joint(B: int) -> list[str]:
    rows = [
        "| true R | H | n | mean R_model | bias | sd | CRB sd(R) | sd / CRB | mean H | sd H | CRB sd(H) "
        "| grid R true | mean grid R | ms per line |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for R, H, n in (
        (0.8, 0.9, 1000),
        (0.8, 0.9, 4000),
        (0.4, 0.95, 1000),
        (0.7, 0.95, 1000),
        (0.6, 0.95, 250),
    ):
        b = B if n <= 1000 else max(B // 2, 100)
        x = mixture(R, H, n, b, int(1000 * R + n))
        fit, dt = timed(fit_wn_fgn, x)
        crb = cramer_rao_wn_fgn(n, R, H) if n <= 2000 else whittle_crb(n, R, H)
        rm, hh = fit["R_model"], fit["H"]
        rows.append(
            f"| {R} | {H} | {n} | {rm.mean():.4f} | {rm.mean() - R:+.4f} | {rm.std(ddof=1):.4f} | "
            f"{crb['R']:.4f} | {rm.std(ddof=1) / crb['R']:.2f} | {hh.mean():.4f} | {hh.std(ddof=1):.4f} | "
            f"{crb['H']:.4f} | {grid_share(R, H, n):.4f} | {fit['R'].mean():.4f} | {1e3 * dt / b:.3f} |"
        )
    return rows


def table_paper(B: int) -> list[str]:
    rows = [
        "| true R (model) | H | n | paper R_FN/tot mean | sd | joint R_model mean | joint grid R mean | "
        "grid R true | paper ms per line |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for R in (0.4, 0.7):
        x = mixture(R, 0.95, 1000, B, int(10 * R))
        p, dt = timed(paper_separation, x)
        j = fit_wn_fgn(x)
        rows.append(
            f"| {100 * R:.0f} % | 0.95 | 1000 | {p.R_fn_tot.mean():.1f} % | {p.R_fn_tot.std(ddof=1):.1f} | "
            f"{100 * j['R_model'].mean():.1f} % | {100 * j['R'].mean():.1f} % | "
            f"{100 * grid_share(R, 0.95, 1000):.1f} % | {1e3 * dt / B:.3f} |"
        )
    return rows


def _row(name: str, R: np.ndarray, H: np.ndarray) -> str:
    return f"| {name} | {R.mean():.4f} | {R.std(ddof=1):.4f} | {H.mean():.4f} | {H.std(ddof=1):.4f} |"


def table_exact() -> list[str]:
    from scipy.linalg import cho_factor, cho_solve, toeplitz
    from scipy.optimize import minimize

    from tlsnoise.noise.acvf import fgn_acvf

    n, R, H, B = 1000, 0.8, 0.9, 60
    y = mixture(R, H, n, B, 11)
    lags = np.arange(n)
    one = np.ones(n)

    def nll(th, x):
        r, h = th
        c = cho_factor((1 - r) * np.eye(n) + r * toeplitz(fgn_acvf(h, lags)))
        a, b = cho_solve(c, one), cho_solve(c, x)
        e = x - (one @ b) / (one @ a)
        return n * np.log(e @ cho_solve(c, e) / n) + 2 * np.log(np.diag(c[0])).sum()

    est = []
    for i in range(B):
        best = min(
            (
                minimize(nll, s, args=(y[i],), bounds=[(0, 1), (0.01, 0.999)], method="L-BFGS-B")
                for s in ((0.5, 0.7), (0.8, 0.9), (0.95, 0.95))
            ),
            key=lambda r: r.fun,
        )
        est.append(best.x)
    est = np.array(est)
    w = fit_wn_fgn(y)
    return [
        "| estimator (same 60 series) | mean R | sd R | mean H | sd H |",
        "|---|---|---|---|---|",
        _row("exact Gaussian ML (mean by GLS)", est[:, 0], est[:, 1]),
        _row("joint Whittle (tlsnoise)", w["R_model"], w["H"]),
    ]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--series", type=int, default=500)
    ap.add_argument("--exact", action="store_true")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    B = a.series
    lines = [
        "# Validation of the noise estimators",
        "",
        f"Produced by `python validation/noise_estimators.py --series {B}{' --exact' if a.exact else ''}` "
        f"(tlsnoise {__version__}, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"{platform.machine()}); seeded, so the numbers repeat.",
        "",
        "## fGn Whittle estimator (exact fGn, Davies-Harte)",
        "",
        *table_fgn(B),
        "",
        "## Joint WN + fGn estimator",
        "",
        "`R_model` is the share of the model variance (the simulated R); `grid R` the share of the "
        "spectrum over the observed Fourier frequencies (`docs/method.md`), whose true value is given. "
        "CRB: exact Gaussian Cramér-Rao bound with the mean removed (n <= 2000) or its Whittle form.",
        "",
        *table_joint(B),
        "",
        "## The paper's Butterworth method next to the joint estimator",
        "",
        *table_paper(B),
    ]
    if a.exact:
        lines += [
            "",
            "## Exact Gaussian maximum likelihood for comparison (R = 0.8, H = 0.9, n = 1000)",
            "",
            *table_exact(),
        ]
    text = "\n".join(lines) + "\n"
    if a.out:
        Path(a.out).write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
