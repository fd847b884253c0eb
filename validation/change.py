"""Change detection on a free-form surface: false alarms on unmoved pairs and the detection of bumps,
tlsnoise's level of detection against py4dgeo's and that of independent points.

    python validation/change.py [--seeds 6] [--bump-seeds 3] [--m3c2ep] [--out docs/validation_change.md]

Each epoch: a wavy surface 1 m x 1 m facing the scanner at 10 m (SH preset, 317 lines x 316 rows,
96,651 points), its unevenness a Gaussian process of sd 4 mm and correlation length 0.15 m (the same
surface in both epochs), noise range 0.3 mm, both angles 2.06" (``tlsnoise simulate``), either
white or with flicker (R 0.6, H 0.95 in every channel) that starts afresh at each line or runs on in
time over the scan (lines one mirror revolution apart).  ``tlsnoise change``'s defaults: core points
on a 2 cm grid (2,507), cylinders of radius 2.5 cm and half-length 5 cm, normals from a 5 cm
radius, alpha 0.05 for each core point.  The model of the LoD is the truth (given sigmas), or the
truth with the other time model.  Unmoved pairs: the share of core points flagged (the tests of
neighbouring core points are correlated, so a pair's share scatters about alpha more than a binomial
share would: the mean and the range over the pairs are shown).  Bumps: a Gaussian bump (sd 80 mm)
towards the scanner at the centre of the second epoch: the share flagged within 5 cm of the centre
and beyond 30 cm, the distance at the centre.  ``--m3c2ep`` adds py4dgeo's M3C2EP (its LoD from the
per-point covariances of the scanner's sigmas) on the first unmoved pair of each truth.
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
from tlsnoise.change import ChangeOptions, detect_change, epoch_points, fdr_reject, given_model
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.simulation.freeform import FreeForm
from tlsnoise.units import ARCSEC

SIG_R, SIG_A, H = 0.3e-3, 2.06 * ARCSEC, 0.95
P_SH = 19531.0  # samples of one line period at SH (273,438 Hz / 14 rev/s)
TRUTHS = {
    "white": (0.0, "lines_independent"),
    "flicker, lines independent": (0.6, "lines_independent"),
    "flicker, continuous in time": (0.6, "continuous"),
}


def scenario(
    R: float, time_model: str, seed: int, bump: float = 0.0, cylinder: float = 0.0, step: float = 0.0
) -> PanelScenario:
    noise = {c: ChannelNoise(SIG_R if c == "r" else SIG_A, R, H) for c in ("r", "phi", "lam")}
    return PanelScenario(
        preset="SH",
        width=1.0,
        height=1.0,
        distance=10.0,
        noise=noise,
        seed=seed,
        time_model=time_model,
        surface_sigma=4e-3,
        surface_length=0.15,
        surface_seed=7,
        freeform=FreeForm(cylinder_radius=cylinder, bump_height=bump, bump_radius=0.08, step_height=step)
        if (bump or cylinder or step)
        else None,
    )


def model(R: float, time_model: str):
    return given_model(SIG_R, SIG_A, SIG_A, R, H, time_model, P_SH)


def m3c2ep_share(e1, e2, res) -> tuple[float, float]:
    """py4dgeo's M3C2EP with the scanner's sigmas (no registration error; ``tlsnoise change
    --m3c2ep``): the share of the tested core points beyond its LoD and its median LoD."""
    from tlsnoise.change.m3c2 import m3c2ep_lod

    t = res.tested
    lod = m3c2ep_lod(
        e1.xyz,
        e2.xyz,
        res.core[t],
        res.normals[t],
        0.025,
        0.05,
        ((SIG_R, SIG_A, SIG_A),) * 2,
        (e1.origin, e2.origin),
    )
    return float(np.mean(np.abs(res.distance[t]) > lod)), float(np.median(lod))


def unmoved(seeds: int, with_ep: bool) -> list[str]:
    rows = [
        "| truth | LoD model | pairs | flagged (mean) | flagged (range) | median LoD [mm] | SD of d / sd (FDR: pairs flagging any) |",
        "|---|---|---|---|---|---|---|",
    ]
    ep_rows = []
    for name, (R, tm) in TRUTHS.items():
        stats: dict[str, list] = {}
        for s in range(1, seeds + 1):
            e1 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 100)).scan)
            e2 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 101)).scan)
            other = "continuous" if tm == "lines_independent" else "lines_independent"
            cases = {f"truth ({tm})": model(R, tm)}
            if R > 0:
                cases[f"other time model ({other})"] = model(R, other)
            for label, mm in cases.items():
                res = detect_change(e1, e2, (mm, mm), ChangeOptions(fdr="none"))
                t = res.tested
                z = res.distance[t] / res.sd[t]
                stats.setdefault(label, []).append(
                    (np.mean(res.significant[t]), np.median(res.lod[t]), float(np.std(z)))
                )
                if label.startswith("truth"):
                    for lab, rule in (("BH", "bh"), ("BY", "by")):
                        any_flag = bool(fdr_reject(res.p, 0.05, rule).any())
                        stats.setdefault(f"truth, false-discovery rate 5 % ({lab})", []).append(
                            (
                                float(np.mean(fdr_reject(res.p, 0.05, rule)[t])),
                                np.median(res.lod[t]),
                                float(any_flag),
                            )
                        )
                    for lab, lod in (
                        ("independent points (same variances)", res.lod_independent),
                        ("py4dgeo (roughness and counts)", res.lod_m3c2),
                    ):
                        stats.setdefault(lab, []).append(
                            (np.mean(np.abs(res.distance[t]) > lod[t]), np.median(lod[t]), math.nan)
                        )
                    if with_ep and s == 1:
                        share, med = m3c2ep_share(e1, e2, res)
                        ep_rows.append(f"| {name} | {100 * share:.1f} % | {1e3 * med:.3f} |")
        for label, v in stats.items():
            a = np.array(v)
            sdz = f"{np.mean(a[:, 2]):.2f}" if np.isfinite(a[:, 2]).all() else "–"
            if "false-discovery" in label:  # the last column: pairs with any core point flagged
                sdz = f"{int(a[:, 2].sum())} of {len(a)} pairs flag any"
            rows.append(
                f"| {name} | {label} | {len(a)} | {100 * a[:, 0].mean():.1f} % | "
                f"{100 * a[:, 0].min():.1f}-{100 * a[:, 0].max():.1f} % | {1e3 * np.median(a[:, 1]):.3f} | {sdz} |"
            )
            print(rows[-1], flush=True)
    if ep_rows:
        rows += [
            "",
            "py4dgeo's M3C2EP on the first unmoved pair of each truth (scanner sigmas, no registration error):",
            "",
            "| truth | beyond its LoD | median LoD [mm] |",
            "|---|---|---|",
            *ep_rows,
        ]
    return rows


def bumps(seeds: int) -> list[str]:
    rows = [
        "| truth | bump [mm] | LoD | pairs | flagged within 5 cm | flagged beyond 30 cm | distance at the centre [mm] |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in ("flicker, lines independent", "flicker, continuous in time"):
        R, tm = TRUTHS[name]
        mm = model(R, tm)
        for h in (0.3e-3, 0.5e-3, 1e-3, 2e-3):
            acc: dict[str, list] = {}
            for s in range(1, seeds + 1):
                e1 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 300)).scan)
                e2 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 301, bump=h)).scan)
                res = detect_change(e1, e2, (mm, mm), ChangeOptions(fdr="none"))
                t = res.tested
                rad = np.hypot(res.core[:, 1], res.core[:, 2])  # the bump sits on the scanner's x axis
                near, far = t & (rad < 0.05), t & (rad > 0.30)
                centre = int(np.argmin(np.where(t, rad, np.inf)))
                for lab, flag in (
                    ("tlsnoise (truth)", res.significant),
                    ("tlsnoise (truth), FDR 5 % (BH)", fdr_reject(res.p, 0.05, "bh")),
                    ("independent points", np.abs(res.distance) > res.lod_independent),
                    ("py4dgeo", np.abs(res.distance) > res.lod_m3c2),
                ):
                    acc.setdefault(lab, []).append(
                        (np.mean(flag[near]), np.mean(flag[far]), res.distance[centre])
                    )
            for lab, v in acc.items():
                a = np.array(v)
                rows.append(
                    f"| {name} | {1e3 * h:.1f} | {lab} | {len(a)} | {100 * a[:, 0].mean():.0f} % | "
                    f"{100 * a[:, 1].mean():.1f} % | {1e3 * a[:, 2].mean():.3f} (sd {1e3 * a[:, 2].std():.3f}) |"
                )
                print(rows[-1], flush=True)
    return rows


def shapes(seeds: int) -> list[str]:
    """A section of a vertical cylinder of radius 3 m (a tunnel wall seen from inside: concave; a dam
    face or pillar: convex), flicker lines independent: unmoved, and with a 1 mm step (the half
    beyond the centre line moved towards the scanner)."""
    rows = [
        "| shape | second epoch | pairs | flagged, moved side (> 5 cm from the edge) | flagged, unmoved side (> 5 cm) |"
        " distance, moved side [mm] |",
        "|---|---|---|---|---|---|",
    ]
    R, tm = TRUTHS["flicker, lines independent"]
    mm = model(R, tm)
    for name, cyl in (("tunnel wall (concave, radius 3 m)", 3.0), ("dam face (convex, radius 3 m)", -3.0)):
        for step in (0.0, 1e-3):
            acc = []
            for s in range(1, seeds + 1):
                e1 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 500, cylinder=cyl)).scan)
                e2 = epoch_points(simulate_panel(scenario(R, tm, 2 * s + 501, cylinder=cyl, step=step)).scan)
                res = detect_change(e1, e2, (mm, mm), ChangeOptions(fdr="none"))
                t = res.tested
                # the step's edge is the target's vertical centre line (a = 0, y = 0); a > 0 is y > 0
                moved, still = t & (res.core[:, 1] > 0.05), t & (res.core[:, 1] < -0.05)
                acc.append(
                    (
                        np.mean(res.significant[moved]),
                        np.mean(res.significant[still]),
                        np.median(res.distance[moved]),
                    )
                )
            a = np.array(acc)
            second = "1 mm step" if step else "unmoved"
            rows.append(
                f"| {name} | {second} | {len(a)} | {100 * a[:, 0].mean():.1f} % | {100 * a[:, 1].mean():.1f} % | "
                f"{1e3 * a[:, 2].mean():.3f} |"
            )
            print(rows[-1], flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--bump-seeds", type=int, default=3)
    ap.add_argument("--m3c2ep", action="store_true")
    ap.add_argument("--shape-seeds", type=int, default=2)
    ap.add_argument("--out")
    a = ap.parse_args()
    t0 = time.perf_counter()
    u = unmoved(a.seeds, a.m3c2ep)
    b = bumps(a.bump_seeds)
    sh = shapes(a.shape_seeds)
    cmd = (
        f"python validation/change.py --seeds {a.seeds} --bump-seeds {a.bump_seeds} --shape-seeds {a.shape_seeds}"
        + (" --m3c2ep" if a.m3c2ep else "")
    )
    text = "\n".join(
        [
            f"Produced by `{cmd}` (tlsnoise {__version__}, Python {platform.python_version()}, "
            f"{platform.machine()}, {time.perf_counter() - t0:.0f} s); seeded.",
            "",
            "A wavy surface (sd 4 mm, correlation length 0.15 m) 1 m wide at 10 m, SH; range 0.3 mm and",
            'angles 2.06", white or flicker R 0.6, H 0.95 (lines independent or continuous in time); core',
            'points on a 2 cm grid, cylinders 2.5 cm, alpha 0.05 per core point. "SD of d / sd": the',
            "spread of the distances in units of the model's standard deviation (1 when the LoD is right).",
            "",
            "### Unmoved pairs",
            "",
            *u,
            "",
            "### Bumps",
            "",
            *b,
            "",
            "### Free-form shapes",
            "",
            *sh,
            "",
        ]
    )
    if a.out:
        write_section(
            a.out, "# Validation: change detection on a free-form surface", "## Free-form surface", text
        )
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
