"""Validation of calibration from the scene (``tlsnoise analyze SCAN --scene``).

    python validation/scene.py [--seeds 8] [--scenes hall,hall_prior3,room,facade]
                               [--out docs/validation_scene.md]

(one section per scene, rewritten by each run that names it)

Seeded simulated scenes with known, distinct truth per source (``tlsnoise simulate --scene``: range
0.3 mm R 0.5 H 0.9, phi 3.09 arcsec R 0.7 H 0.95, lam 1.65 arcsec R 0.4 H 0.85), each run as a user
runs it: ``tlsnoise simulate --scene NAME --seed S`` then ``tlsnoise analyze SCAN.ptx --scene`` (a
fresh process each, timed as a whole).  Per source: mean and bias of sigma, the spread of the
estimates against the mean reported SE, the coverage of the reported 95 % intervals over the runs
that call it identified, the share of runs that call it identified and the share within 20 % of
the truth; and what ``--scene`` chose (patches found and used).  ``hall_prior3`` is the hall with a
prior three times the truth (the same data must give the same answer whatever the prior).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _sections import write_section

from tlsnoise import __version__

ARCSEC = math.pi / 180 / 3600
TRUTH = {"r": (0.3e-3, 0.5, 0.9), "phi": (3.094 * ARCSEC, 0.7, 0.95), "lam": (1.650 * ARCSEC, 0.4, 0.85)}
NOISE = [
    "--sigma-range", "0.3", "--fn-share-range", "0.5", "--hurst-range", "0.9",
    "--sigma-phi", "3.094", "--fn-share-phi", "0.7", "--hurst-phi", "0.95",
    "--sigma-lam", "1.650", "--fn-share-lam", "0.4", "--hurst-lam", "0.85",
]  # fmt: skip
# name: (scene, preset, analyze options, description)
SCENES = {
    "hall": (
        "hall",
        "H",
        [],
        "the hall of the issue: 18 x 12 x 9.5 m, a 12 x 55 degree window (front wall at 15.8-18 m, a "
        "side wall at 12-18 m and 60-71 degrees incidence, the floor at 75-85, the ceiling at 50-64), H",
    ),
    "hall_prior3": (
        "hall",
        "H",
        ["--sigma-range", "0.9", "--sigma-phi", "9.28", "--sigma-lam", "4.95"],
        "the same hall, the prior three times the truth",
    ),
    "room": ("room", "H", [], "a room of 8 x 6 x 3 m with a pillar, -20:20 x 70:125 degrees, H"),
    "facade": (
        "facade",
        "SH",
        [],
        "a facade 25 m away with three rows of recessed windows and the ground before it, -10:10 x "
        "70:95 degrees, SH",
    ),
}
TITLE = "# Validation of calibration from the scene"
INTRO = (
    "`tlsnoise analyze SCAN --scene` finds the planar patches of an ordinary scan, chooses them by the "
    "information they add and fits one source model to them. Each section is written by `python "
    "validation/scene.py --scenes NAME` (its command, the versions and the run time are at its end): "
    "seeded simulated scenes with distinct truths per source (range 0.3 mm R 0.5 H 0.9, phi 3.09 "
    "arcsec R 0.7 H 0.95, lam 1.65 arcsec R 0.4 H 0.85), each run as a user runs it (simulate, then "
    "analyze --scene in a fresh process, timed as a whole). Coverage: share of the reported 95 % "
    "intervals that hold the truth over the runs that call the sigma identified, with its binomial SE."
)


def _cli(args: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    cmd = [sys.executable, "-c", "from tlsnoise.cli.main import main; raise SystemExit(main())", *args]
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{p.stderr[-2000:]}")
    return time.perf_counter() - t


def one(name: str, seed: int) -> dict:
    scene, preset, opts, _ = SCENES[name]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        _cli(["simulate", "--scene", scene, "--preset", preset, *NOISE, "--seed", str(seed), "--out", "s"], d)
        wall = _cli(["analyze", "s.ptx", "--scene", "--out", "out", *opts], d)
        doc = json.loads((d / "out" / "result.json").read_text())
    src = doc["sources"]["sources"]
    pats = [p for p in doc["scene"]["patches"] if "patch" in p]
    tm = ((doc["sources"].get("across_lines") or {}).get("time_model") or {}).get("model", "not judged")
    return {
        "seed": seed,
        "wall_s": wall,
        "time_model": tm,
        "range_model": (doc["sources"].get("range_model") or {}).get("kind", "?"),
        "n_points": doc["sources"]["n_points"],
        "found": len(pats),
        "chosen": sum(bool(p["chosen"]) for p in pats),
        "sources": {
            s: {
                "sigma": src[s]["sigma"],
                "se": (src[s].get("se") or {}).get("sigma"),
                "ci95": (src[s].get("ci95") or {}).get("sigma"),
                "identified": bool(src[s]["identified"]["sigma"]),
            }
            for s in TRUTH
        },
    }


def section(name: str, runs: list[dict], argv: list[str], elapsed: float) -> str:
    _, _, _, desc = SCENES[name]
    unit = {"r": (1e-3, "mm"), "phi": (ARCSEC, "arcsec"), "lam": (ARCSEC, "arcsec")}
    walls = [r["wall_s"] for r in runs]
    head = ["source", "truth", "mean estimate", "bias", "SD of estimates", "mean SE", "95 % coverage"]
    head += ["identified", "within 20 %"]
    lines = [
        f"{desc}. {len(runs)} seeds; {int(np.median([r['n_points'] for r in runs]))} points in the source "
        f"fit (median); patches found {sorted({r['found'] for r in runs})}, used "
        f"{sorted({r['chosen'] for r in runs})}; whole `analyze --scene` {np.median(walls):.1f} s "
        f"(median, max {max(walls):.1f} s).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for s, (sig, _, _) in TRUTH.items():
        f, u = unit[s]
        ident = [r for r in runs if r["sources"][s]["identified"]]
        within = np.mean([abs(r["sources"][s]["sigma"] / sig - 1) <= 0.2 for r in runs])
        if ident:
            est = np.array([r["sources"][s]["sigma"] for r in ident])
            se = np.array([r["sources"][s]["se"] for r in ident], float)
            cov = np.mean([r["sources"][s]["ci95"][0] <= sig <= r["sources"][s]["ci95"][1] for r in ident])
            cse = math.sqrt(max(cov * (1 - cov), 1e-12) / len(ident))
            row = [
                f"{est.mean() / f:.4g} {u}",
                f"{100 * (est.mean() / sig - 1):+.1f} %",
                f"{est.std(ddof=1) / f:.3g}" if len(ident) > 1 else "-",
                f"{se.mean() / f:.3g}",
                f"{100 * cov:.0f} % ± {100 * cse:.0f}",
            ]
        else:
            row = ["-"] * 5
        lines.append(
            f"| {s} | {sig / f:.4g} {u} | " + " | ".join(row) + f" | {100 * len(ident) / len(runs):.0f} % | "
            f"{100 * within:.0f} % |"
        )
    lines += ["", "Per seed (sigma +- SE; the time and range models chosen):", ""]
    lines += ["| seed | range [mm] | phi [arcsec] | lam [arcsec] | time model | range model | s |"]
    lines += ["|---|---|---|---|---|---|---|"]
    for r in runs:
        cells = []
        for s in TRUTH:
            f = unit[s][0]
            e = r["sources"][s]
            se = "-" if e["se"] is None else f"{e['se'] / f:.3g}"
            cells.append(f"{e['sigma'] / f:.4g} ± {se}" + ("" if e["identified"] else " (not identified)"))
        lines.append(
            f"| {r['seed']} | " + " | ".join(cells) + f" | {r['time_model']} | {r['range_model']} | "
            f"{r['wall_s']:.1f} |"
        )
    lines += [
        "",
        f"Command: `python validation/scene.py {' '.join(argv)}`; tlsnoise {__version__}, numpy "
        f"{np.__version__}, Python {platform.python_version()}; {elapsed / 60:.1f} min on "
        f"{platform.machine()} with {__import__('os').cpu_count()} CPUs.",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--out", default="docs/validation_scene.md")
    a = ap.parse_args()
    out = Path(a.out)
    if not out.exists():
        out.write_text(f"{TITLE}\n\n{INTRO}\n\n")
    for name in a.scenes.split(","):
        if name not in SCENES:
            raise SystemExit(f"unknown scene {name!r}: one of {', '.join(SCENES)}")
        t0 = time.perf_counter()
        runs = []
        for seed in range(1, a.seeds + 1):
            runs.append(one(name, seed))
            print(f"{name} seed {seed}: {runs[-1]['wall_s']:.1f} s", flush=True)
        body = section(name, runs, sys.argv[1:], time.perf_counter() - t0)
        write_section(out, TITLE, f"## `{name}`", body)
        print(body, flush=True)


if __name__ == "__main__":
    main()
