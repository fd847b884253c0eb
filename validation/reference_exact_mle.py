"""Recompute the exact maximum-likelihood values of tests/data/reference/reference.json from its series.

    python validation/reference_exact_mle.py [--files 21]

For every ``refNN.txt``: the exact Gaussian likelihood of fGn, and of ``s2 [(1 - R) I + R Gamma_H]``,
with the mean profiled out by generalised least squares and ``s2`` in closed form, the Toeplitz
covariance factorised densely (Cholesky, SciPy); H in [0.001, 0.999] (bounded scalar search) and
(R, H) in [0, 1] x [0.001, 0.999] (L-BFGS-B from a grid start).  Prints the values next to those of
the file and their largest differences.  An independent check of the reference set, in the
repository (the tests compare the estimators with the file's values).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve, toeplitz
from scipy.optimize import minimize, minimize_scalar

REF = Path(__file__).resolve().parents[1] / "tests" / "data" / "reference"


def fgn_acvf(H: float, n: int) -> np.ndarray:
    k = np.arange(n, dtype=float)
    return 0.5 * (np.abs(k + 1) ** (2 * H) - 2 * k ** (2 * H) + np.abs(k - 1) ** (2 * H))


def neg2loglik(x: np.ndarray, R: float, H: float) -> tuple[float, float]:
    """-2 log L (constants dropped) and s2 for the correlation ``(1 - R) I + R Gamma_H``."""
    n = x.size
    c = R * fgn_acvf(H, n)
    c[0] += 1.0 - R
    cf = cho_factor(toeplitz(c), lower=True)
    one = np.ones(n)
    ri_x, ri_1 = cho_solve(cf, x), cho_solve(cf, one)
    mu = (one @ ri_x) / (one @ ri_1)
    e = x - mu
    s2 = float(e @ cho_solve(cf, e)) / n
    logdet = 2.0 * float(np.sum(np.log(np.diag(cf[0]))))
    return n * np.log(s2) + logdet, s2


def mle_fgn(x: np.ndarray) -> dict:
    r = minimize_scalar(
        lambda h: neg2loglik(x, 1.0, h)[0], bounds=(0.001, 0.999), method="bounded", options={"xatol": 1e-7}
    )
    return {"H": float(r.x), "sigma2": neg2loglik(x, 1.0, r.x)[1]}


def mle_wn_fgn(x: np.ndarray) -> dict:
    grid = [(R, H) for R in np.linspace(0.05, 1.0, 8) for H in np.linspace(0.1, 0.95, 8)]
    start = min(grid, key=lambda p: neg2loglik(x, *p)[0])
    r = minimize(
        lambda p: neg2loglik(x, *p)[0],
        start,
        method="L-BFGS-B",
        bounds=[(0.0, 1.0), (0.001, 0.999)],
        options={"ftol": 1e-12, "gtol": 1e-8},
    )
    R, H = map(float, r.x)
    return {"R": R, "H": H, "sigma2": neg2loglik(x, R, H)[1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--files", type=int, default=None, help="only the first N files")
    a = ap.parse_args()
    doc = json.loads((REF / "reference.json").read_text())
    worst = {"fgn H": 0.0, "wn+fgn H": 0.0, "wn+fgn R": 0.0, "wn+fgn -2logL": 0.0}
    print("file       fGn H: here / file      WN+fGn (R, H): here / file, -2 log L here minus at the file's")
    for s in doc["series"][: a.files]:
        x = np.loadtxt(REF / s["file"])
        f, j = mle_fgn(x), mle_wn_fgn(x)
        ef, ej = s["exact_mle_fgn"], s["exact_mle_wn_fgn"]
        worst["fgn H"] = max(worst["fgn H"], abs(f["H"] - ef["H"]))
        # -2 log L here minus at the file's estimate: <= 0 means this search found as good a point
        dl = neg2loglik(x, j["R"], j["H"])[0] - neg2loglik(x, ej["R"], ej["H"])[0]
        if not ej.get("at_bound"):
            worst["wn+fgn H"] = max(worst["wn+fgn H"], abs(j["H"] - ej["H"]))
            worst["wn+fgn R"] = max(worst["wn+fgn R"], abs(j["R"] - ej["R"]))
            worst["wn+fgn -2logL"] = max(worst["wn+fgn -2logL"], abs(dl))
        print(
            f"{s['file']}  {f['H']:.5f} / {ef['H']:.5f}    ({j['R']:.4f}, {j['H']:.4f}) / "
            f"({ej['R']:.4f}, {ej['H']:.4f})  d(-2logL) {dl:+.2e}"
            + ("  at a bound" if ej.get("at_bound") else "")
        )
    print("largest differences (wn+fgn only where the file's estimate is not at a bound):")
    for k, v in worst.items():
        print(f"  {k}: {v:.2e}")


if __name__ == "__main__":
    main()
