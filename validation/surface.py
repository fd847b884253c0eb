"""The surface term from repeated scans against simulated truth, and the noise estimate beside it.

    python validation/surface.py [--seeds 12] [--out docs/validation_surface.md]

A 0.4 x 0.4 m panel facing the scanner at 5 m (H preset, about 100 lines x 100 rows), noise as
``tlsnoise simulate`` draws it (range 0.3 mm R 0.5, angles 2" R 0.6/0.55, H 0.95, lines
independent), and a Gaussian-process surface along the normal (sd 0.2 mm, correlation length 30 mm,
or none).  Each seed: ``K`` repeats of one surface (its own surface seed) with independent noise.
Reported: the surface's sd against the realised one (the simulated surface on the shared cells, its
best plane removed: the truth of that realisation), coverage of the estimate +- 2 SE, the detection
rate; the range noise estimated from the repeats' contrasts and from one scan alone.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

from tlsnoise import __version__
from tlsnoise.extraction.target import PolarPrior, extract_plane
from tlsnoise.geometry.polar import polar_to_cartesian
from tlsnoise.noise.sources import combine, fit_sources, plane_source_data
from tlsnoise.noise.sources.data import source_data
from tlsnoise.noise.surface import common_cells, fit_surface, helmert
from tlsnoise.simulation import PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

PRIOR = PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC)
P_H = 9766.0


def realised_sd(sim, rep) -> float:
    pt = sim.polar_true
    c, r = rep.cols, rep.rows
    P = polar_to_cartesian(pt["r"][c, r], pt["phi"][c, r], pt["lam"][c, r])
    h = P @ np.asarray(sim.truth["plane"]["normal"]) - sim.truth["plane"]["d"]
    X = np.stack([np.ones(c.size), c, r], 1).astype(float)
    e = h - X @ np.linalg.lstsq(X, h, rcond=None)[0]
    return math.sqrt(float(e @ e / e.size))


def one(sd: float, K: int, seed: int) -> dict:
    sims, planes = [], []
    for k in range(K):
        sc = PanelScenario(
            preset="H",
            width=0.4,
            height=0.4,
            seed=1000 * seed + k,
            surface_sigma=sd,
            surface_length=0.03,
            surface_seed=seed,
        )
        sim = simulate_panel(sc)
        sims.append(sim)
        planes.append(extract_plane(sim.scan, None, PRIOR))
    rep = common_cells([p.misclosures for p in planes])
    st = fit_surface(rep)
    Z = helmert(rep.W)
    data = combine(
        [
            source_data(rep.cols, rep.rows, Z[k], rep.B, rep.intensity, scan_key=f"c{k}")
            for k in range(Z.shape[0])
        ]
    )
    fit_c = fit_sources(data, samples_per_line=P_H)
    fit_1 = fit_sources(plane_source_data(planes[0]), samples_per_line=P_H)
    truth = realised_sd(sims[0], rep) if sd > 0 else 0.0
    return {
        "sd": st.sigma,
        "se": st.se_sigma,
        "length": st.length,
        "detected": st.detected,
        "truth": truth,
        "r_contrasts": (fit_c.params["r"]["sigma"], fit_c.params["r"]["se"]["sigma"]),
        "r_one": (fit_1.params["r"]["sigma"], fit_1.params["r"]["se"]["sigma"]),
        "time_one": fit_1.across.time["model"] if fit_1.across.time else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--out")
    a = ap.parse_args()
    t0 = time.perf_counter()
    rows = [
        "| surface sd | repeats | detected | mean estimate [mm] | mean realised [mm] | within 2 SE | "
        "length [mm] (median) | range from the contrasts [mm] | range from one scan [mm] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for sd in (0.2e-3, 0.0):
        for K in (2, 3):
            res = [one(sd, K, s) for s in range(1, a.seeds + 1)]
            det = sum(r["detected"] for r in res)
            cover = sum(abs(r["sd"] - r["truth"]) <= 2 * r["se"] for r in res)
            rc = np.array([r["r_contrasts"][0] for r in res])
            r1 = np.array([r["r_one"][0] for r in res])
            ln = np.median([r["length"] for r in res if r["detected"]]) if det else math.nan
            rows.append(
                f"| {1e3 * sd:.1f} mm | {K} | {det}/{len(res)} | "
                f"{1e3 * np.mean([r['sd'] for r in res]):.3f} | "
                f"{1e3 * np.mean([r['truth'] for r in res]):.3f} | {cover}/{len(res)} | "
                f"{1e3 * ln:.1f} | {1e3 * rc.mean():.4f} (sd {1e3 * rc.std():.4f}) | "
                f"{1e3 * r1.mean():.4f} (sd {1e3 * r1.std():.4f}) |"
            )
            print(rows[-1], flush=True)
    text = "\n".join(
        [
            f"Produced by `python validation/surface.py --seeds {a.seeds}` (tlsnoise {__version__}, Python "
            f"{platform.python_version()}, {platform.machine()}, {time.perf_counter() - t0:.0f} s); seeded.",
            "",
            "A 0.4 x 0.4 m panel at 5 m, H preset; noise as `tlsnoise simulate` draws it (range 0.3 mm);",
            "a Gaussian-process surface of sd 0.2 mm and correlation length 30 mm, or none. Each seed is",
            'one surface seen by K repeated scans with independent noise. "Within 2 SE": the estimate',
            "against the realised surface's sd on the shared cells (its best plane removed). The range",
            "noise from the repeats' Helmert contrasts and from one scan alone (true 0.3 mm).",
            "",
            *rows,
            "",
        ]
    )
    if a.out:
        write_section(
            a.out, "# Validation: the surface term from repeated scans", "## Surface and noise", text
        )
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
