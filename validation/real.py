"""Real-scan conditions against simulated truth: exports without a grid, rounding, black/white
targets, uneven surfaces, repeats that must agree; and the real pump floor.

    python validation/real.py [--seeds 12] [--out docs/validation_real.md]

Every case runs the whole ``tlsnoise.analyze`` on files, as a user would (PTX as the simulator
writes it, or the same scan as a Z+F-like ASCII export without indices, ``io.ascii.write_ascii``).
Noise as ``tlsnoise simulate`` draws it (range 0.3 mm R 0.5 H 0.95, angles 2" R 0.6/0.55, lines
independent), SH preset. "Covers": the truth within the printed estimate +- 1.96 SE.
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _sections import write_section

import tlsnoise
from tlsnoise import __version__
from tlsnoise.io.ascii import write_ascii
from tlsnoise.pipeline.repeats import consistency
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

TITLE = "# Validation: real-scan conditions (exports, rounding, black/white targets, surfaces, repeats)"
TRUE_R = 0.3e-3


def _wilson(k: int, n: int) -> str:
    if n == 0:
        return "-"
    z = 1.96
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return f"{100 * (c - h):.0f}-{100 * (c + h):.0f} %"


def _r(res) -> tuple[float, float, bool]:
    e = res.sources["r"]
    return e.sigma, (e.se["sigma"] or math.nan), bool(e.identified["sigma"])


def exports(seeds: int, tmp: Path) -> str:
    rows = [
        "| target | file | identified | mean sigma_r [mm] | SD [mm] | mean SE [mm] | covers 0.3 mm | "
        "mean abs(file - PTX) / SE |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, kw in (
        ("0.3 m at 19.6 m (about 47 lines of 47)", dict(width=0.3, height=0.3, distance=19.6)),
        ("0.5 m at 10 m (155 lines of 155)", dict(width=0.5, height=0.5, distance=10.0)),
    ):
        out: dict[str, list] = {"PTX": [], "ASCII 0.1 mm": [], "ASCII 0.25 mm": []}
        for s in range(1, seeds + 1):
            sim = simulate_panel(PanelScenario(seed=s, **kw))
            ptx = write_simulation(sim, tmp / f"e{s}", force=True)["ptx"]
            out["PTX"].append(_r(tlsnoise.analyze(ptx, preset="SH")))
            for q, name in ((1e-4, "ASCII 0.1 mm"), (2.5e-4, "ASCII 0.25 mm")):
                p = tmp / f"e{s}_{q:g}.txt"
                write_ascii(p, sim.scan, q)
                out[name].append(_r(tlsnoise.analyze(p, preset="SH")))
        base = np.array([v[0] for v in out["PTX"]])
        for name, vals in out.items():
            v = np.array([x[0] for x in vals])
            se = np.array([x[1] for x in vals])
            ident = sum(x[2] for x in vals)
            cover = int(np.sum(np.abs(v - TRUE_R) <= 1.96 * se))
            diff = "-" if name == "PTX" else f"{np.mean(np.abs(v - base) / se):.2f}"
            rows.append(
                f"| {label} | {name} | {ident}/{len(vals)} | {1e3 * v.mean():.4f} | {1e3 * v.std(ddof=1):.4f} | "
                f"{1e3 * np.nanmean(se):.4f} | {cover}/{len(vals)} ({_wilson(cover, len(vals))}) | {diff} |"
            )
            print(rows[-1], flush=True)
    return "\n".join(
        [
            "The same simulated scan analysed from its PTX and from ASCII exports without indices (the grid",
            "rebuilt from the point order), the coordinates rounded to 0.1 and 0.25 mm (Z+F exports). The",
            "rounding adds q^2/12 to each coordinate's variance: (0.029 mm)^2 and (0.072 mm)^2, that is",
            "+0.46 % and +2.9 % of a 0.3 mm sigma_r.",
            "",
            *rows,
        ]
    )


def checker(seeds: int) -> str:
    v, se, sr, sr_se, ratio = [], [], [], [], []
    tmp = Path(tempfile.mkdtemp())
    for s in range(1, seeds + 1):
        sc = PanelScenario(
            width=0.5,
            height=0.5,
            distance=10.0,
            seed=s,
            checker=0.1,
            dark_range_offset=5e-4,
            dark_noise_factor=2.5,
        )
        sim = simulate_panel(sc)
        p = tmp / f"c{s}.txt"
        write_ascii(p, sim.scan, 1e-4)
        res = tlsnoise.analyze(p, preset="SH")
        off = res.plane.systematics["intensity_offset"]
        v.append(off["value"])
        se.append(off["se"])
        ratio.append(off["noise_ratio"])
        a, b, _ = _r(res)
        sr.append(a)
        sr_se.append(b)
    v, se, sr, sr_se = map(np.array, (v, se, sr, sr_se))
    c1 = int(np.sum(np.abs(v - 5e-4) <= 1.96 * se))
    c2 = int(np.sum(np.abs(sr - TRUE_R) <= 1.96 * sr_se))
    n = len(v)
    return "\n".join(
        [
            "A 0.5 m checkerboard at 10 m (0.1 m fields; the dark fields reflect 15 % of the bright ones'",
            "intensity, lie 0.5 mm farther and have 2.5 times the range noise), written as a Z+F ASCII",
            "export (0.1 mm). The offset is fitted with the plane and taken out before the noise fit; the",
            "range model (by intensity) takes the dark fields' noise. sigma_r is the bright fields' (the",
            "range model's reference intensity).",
            "",
            "| quantity | truth | mean | SD over seeds | mean SE | covers |",
            "|---|---|---|---|---|---|",
            f"| dark-minus-bright offset [mm] | 0.5 | {1e3 * v.mean():.4f} | {1e3 * v.std(ddof=1):.4f} | "
            f"{1e3 * se.mean():.4f} | {c1}/{n} ({_wilson(c1, n)}) |",
            f"| dark/bright range noise (residuals) | 2.5 (less the angles' share) | {np.mean(ratio):.3f} | "
            f"{np.std(ratio, ddof=1):.3f} | - | - |",
            f"| sigma_r [mm] | 0.3 | {1e3 * sr.mean():.4f} | {1e3 * sr.std(ddof=1):.4f} | {1e3 * sr_se.mean():.4f} | "
            f"{c2}/{n} ({_wilson(c2, n)}) |",
        ]
    )


def uneven(seeds: int, tmp: Path) -> str:
    rows = [
        "| surface (sd / length) | mean sigma_r [mm] | mean SE [mm] | covers 0.3 mm | range H at the bound |",
        "|---|---|---|---|---|",
    ]
    for sd, length in ((0.2e-3, 0.03), (0.1e-3, 0.1), (0.0, 0.05)):
        vals = []
        for s in range(1, seeds + 1):
            sc = PanelScenario(
                width=0.5,
                height=0.5,
                distance=5.0,
                seed=s,
                surface_sigma=sd,
                surface_length=length,
                surface_seed=s,
            )
            ptx = write_simulation(simulate_panel(sc), tmp / f"u{s}", force=True)["ptx"]
            res = tlsnoise.analyze(ptx, preset="SH")
            e = res.sources["r"]
            vals.append((e.sigma, e.se["sigma"] or math.nan, e.origin["H"].value == "bound"))
        v = np.array([x[0] for x in vals])
        se = np.array([x[1] for x in vals])
        cover = int(np.sum(np.abs(v - TRUE_R) <= 1.96 * se))
        rows.append(
            f"| {1e3 * sd:.1f} mm / {1e3 * length:.0f} mm | {1e3 * v.mean():.4f} | {1e3 * np.nanmean(se):.4f} | "
            f"{cover}/{len(v)} | {sum(x[2] for x in vals)}/{len(v)} |"
        )
        print(rows[-1], flush=True)
    return "\n".join(
        [
            "One scan of a 0.5 m panel at 5 m on an uneven surface (a Gaussian process along the normal),",
            "lines independent. **Not met:** the one-scan model has no surface term yet, so the surface",
            "enters the range noise (repeated scans with `--repeat` separate it: docs/validation_surface.md).",
            "",
            *rows,
        ]
    )


def repeats(seeds: int, tmp: Path) -> str:
    ps, zs = [], []
    for s in range(1, seeds + 1):
        fits = []
        for k in range(3):
            sim = simulate_panel(PanelScenario(width=0.5, height=0.5, distance=10.0, seed=100 * s + k))
            ptx = write_simulation(sim, tmp / f"r{k}", force=True)["ptx"]
            fits.append(_r(tlsnoise.analyze(ptx, preset="SH")))
        t = consistency([f[0] for f in fits], [f[1] for f in fits])
        ps.append(t["p"])
        zs.extend((f[0] - TRUE_R) / f[1] for f in fits)
    ps, zs = np.array(ps), np.array(zs)
    k = int(np.sum(ps < 0.05))
    return "\n".join(
        [
            "Three repeated scans of one unmoved 0.5 m panel at 10 m (independent noise, no surface), each",
            "analysed alone; the consistency test of their sigma_r (chi-square, 2 dof) at 5 %. With right",
            "standard errors it rejects 5 % of the triples and the z of each scan has SD 1.",
            "",
            "| triples | rejected at 5 % | z = (sigma_r - 0.3 mm) / SE: mean | SD | within 1.96 |",
            "|---|---|---|---|---|",
            f"| {len(ps)} | {k} ({_wilson(k, len(ps))}) | {zs.mean():+.2f} | {zs.std(ddof=1):.2f} | "
            f"{int(np.sum(np.abs(zs) <= 1.96))}/{zs.size} |",
            "",
            "Where the test rejects more often than 5 %, the single-scan standard errors are too small for",
            "the scatter the repeats show (the issue of intervals under model choice); `analyze --repeat`",
            "then inflates the pooled SE by the Birge ratio and says so.",
        ]
    )


def floor() -> str:
    pump = Path(__file__).resolve().parents[1] / "tests" / "data" / "e57" / "pumpAVisualReferenceImage.e57"
    from tlsnoise.extraction.roi import Region
    from tlsnoise.extraction.target import PolarPrior

    res = tlsnoise.analyze(
        pump, region=Region(cols=(0, 128), box=((-10, 10), (-10, 10), (-1.95, -1.75))), prior=PolarPrior(1e-3)
    )
    e = res.sources["r"]
    w = res.plane.misclosures.w
    rms = float(np.sqrt(np.mean((w - w.mean()) ** 2)))
    sysm = res.plane.systematics
    return "\n".join(
        [
            "The real floor of `tests/data/e57/pumpAVisualReferenceImage.e57` (the guide's region:",
            "`--cols 0:128 --box=-10:10,-10:10,-1.95:-1.75 --sigma-range 1`):",
            "",
            f"- sigma_r {1e3 * e.sigma:.3f} +- {1e3 * (e.se['sigma'] or math.nan):.3f} mm, R {100 * e.R:.1f} %, "
            f"H {e.H:.3f} ({e.origin['H'].value}); the misclosures' rms about the plane {1e3 * rms:.3f} mm",
            f"- intensity classes: {'none (one class)' if sysm is None else sysm}",
            "- The floor is uneven (its across-line verdict: the line means correlated), and the one-scan",
            "  model has no surface term yet: the unevenness enters the range noise as flicker with H at",
            "  its bound, which is said (not a result).",
        ]
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=12)
    ap.add_argument("--out")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    head = (
        f"Produced by `python validation/real.py --seeds {a.seeds}` (tlsnoise {__version__}, Python "
        f"{platform.python_version()}, {platform.machine()}); seeded."
    )
    for heading, fn in (
        ("## ASCII exports and rounding", lambda: exports(a.seeds, tmp)),
        ("## Black and white targets", lambda: checker(a.seeds)),
        ("## Repeats that must agree", lambda: repeats(a.seeds, tmp)),
        ("## Uneven surfaces, one scan", lambda: uneven(max(4, a.seeds // 2), tmp)),
        ("## The real pump floor", floor),
    ):
        t0 = time.perf_counter()
        text = fn()
        body = f"{head} {time.perf_counter() - t0:.0f} s.\n\n{text}"
        print(heading, flush=True)
        if a.out:
            write_section(a.out, TITLE, heading, body)
        else:
            sys.stdout.write(body + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
