"""``tlsnoise demo``: the whole pipeline on a bundled, seeded simulated scan.

The default scenario: SH preset (273,438 Hz), a 0.5 x 0.5 m panel facing the scanner at 5 m, an
overexposed disc of 5 cm radius in the middle, range noise 0.3 mm (50 % flicker), angle noise 2"
(60 % / 55 % flicker, H = 0.95), phi/lam flicker parts correlated by 0.4, seed 2021.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from ..io import read_scan
from ..report.outputs import ANALYZE_OUTPUTS, output_folder, write_output_files
from ..report.residuals import residual_channels_view
from ..simulation import PanelScenario, simulate_panel, write_simulation
from ..units import ARCSEC
from .analysis import analyze_scan


def demo_scenario() -> PanelScenario:
    """The bundled default scenario."""
    return PanelScenario(preset="SH", outlier_radius=0.05, rho_phi_lam=0.4, seed=2021)


def _pct(v: Any) -> str:
    return "-" if v is None else f"{v:5.1f} %"


def _source_lines(src: dict, sc: PanelScenario) -> list[str]:
    """The noise of the observations against the simulated truth: the verdict first."""
    if "sources" not in src:
        return [f"  noise of the observations: no source fit ({src.get('error')})"]
    out = ["  noise of the observations (source model), against the simulated truth:"]
    for c, unit, scale in (("r", "mm", 1e3), ("phi", "arcsec", 1 / ARCSEC), ("lam", "arcsec", 1 / ARCSEC)):
        p = src["sources"][c]
        nz = sc.noise[c]
        truth = f"(true {nz.sigma * scale:.3g} {unit}, R {100 * nz.R:.0f} %, H {nz.H:.2f})"
        if not p["identified"]["sigma"]:
            out.append(f"  {c:<5}  not identified by this geometry (a facing panel) {truth}")
            continue
        if "flicker" in p:
            R = "no flicker detected"
        elif p["identified"]["R"]:
            R = f"R {100 * p['R']:.1f} +- {100 * p['se']['R']:.1f} %"
        else:
            R = "R not identified"
        H = f"H {p['H']:.3f} +- {p['se']['H']:.3f}" if p["identified"]["H"] else "H not identified"
        if p.get("origin", {}).get("H") == "bound":
            H = f"H held at the upper bound {p['H']:.2f} (sigma and R conditional on it)"
        sig = f"sigma {p['sigma'] * scale:.4g} +- {p['se']['sigma'] * scale:.2g} {unit}"
        out.append(f"  {c:<5}  {sig}, {R}, {H} {truth}")
    return out


def run_demo(
    out: str | Path, command: list[str] | None = None, force: bool = False, svg: bool = False
) -> dict[str, Any]:
    """Simulate the default scenario into ``out/scan`` and run ``analyze`` on it into ``out``.

    The folder is written as a whole (:func:`tlsnoise.report.outputs.output_folder`); an existing file there
    that tlsnoise did not write is replaced only with ``force``."""
    t0 = time.perf_counter()
    out = Path(out)
    folder = output_folder(out, force, namespace=(*ANALYZE_OUTPUTS, "scan"))
    with folder:
        stage = folder.path
        sc = demo_scenario()
        sim = simulate_panel(sc)
        paths = write_simulation(sim, stage / "scan" / "demo_scan")
        scan = read_scan(paths["ptx"])
        scan.meta.source = str(out / "scan" / "demo_scan.ptx")  # where it lives once committed
        res = analyze_scan(scan, f_laser=sim.truth["f_laser_hz"], seed=sc.seed)
        outs = write_output_files(
            res,
            stage,
            str(out / "scan" / "demo_scan.ptx"),
            command or ["tlsnoise", "demo", "--out", str(out)],
            svg=svg,
            extra={"truth": sim.truth},
        )
        result = json.loads(outs["result"].read_text())
    paths = {k: folder.final(v) for k, v in paths.items()}
    outs = {k: folder.final(v) for k, v in outs.items()}
    s = result["summary"]
    p = result["plane"]
    t = sim.truth
    lines = [
        f"tlsnoise demo: simulated {t['grid']['n_cols']} scanning lines, {t['n_valid']} points "
        f"({t['n_outliers']} in the overexposed disc), preset SH (f_laser {t['f_laser_hz']:.0f} Hz)",
        f"  plane: {p['n_points']} inliers, {p['n_outliers']} outliers (LMedS, then re-admitted within "
        f"4 robust scales), sigma0 = {p['sigma0']:.3f}",
        f"  residual series: {result['series']['n_segments']} lines, median length "
        f"{result['series']['length_median']:.0f}"
        + (
            f", {result['series']['n_missing']} missing samples kept as gaps inside "
            f"{result['series']['n_segments_with_gaps']} of them"
            if result["series"].get("n_missing")
            else ""
        ),
        "",
        *_source_lines(result.get("sources") or {}, sc),
        "",
        "  statistics of the residual series (the paper's Table 2; they describe the misclosure;",
        "  R and H of one white + fGn fit pooled over the lines, the lines' H beside it):",
        f"  {'':5}  {'true R':>6}  {'paper R_FN/tot':>14}  {'R (pooled)':<22} {'H (pooled)':<32} "
        f"{'fc [kHz]':>8}  H of the lines",
    ]
    view = residual_channels_view(result)
    for v in view:
        c = v["channel"]
        fc = s[c]["fc_hz"]["mean"]
        lines.append(
            f"  {c:<5}  {100 * sc.noise[c].R:5.1f} %  {v['R_paper']:>12} %  {v['R']:<22} {v['H']:<32} "
            f"{'-' if fc is None else f'{fc / 1e3:.1f}':>8}  {v['H_lines']}"
        )
    lines.append("  R of the lines: " + "; ".join(f"{v['channel']} {v['R_lines']}" for v in view))
    for v in view:
        if v["verdict"] != "adequate":
            lines.append(
                f"  {v['channel']}: the white + fGn model is {v['verdict']}: " + "; ".join(v["problems"])
            )
    if "r_c" in s:
        lines.append(
            f"  r_c (phi, lam): {s['r_c']['mean']:.3f}   lag-0 correlation {s['corr0_phi_lam']['mean']:.3f}"
        )
    for w in result["identifiability"]["warnings"]:
        lines.append(f"  warning: {w}")
    lines += [
        "",
        "  R (pooled): the flicker share of the model variance, comparable with the simulated R; H at",
        "  the bound 0.99 is given as its one-sided 95 % profile bound.  The paper's R_FN/tot is biased",
        "  up (docs/method.md).  Facing the scanner, the angle residuals carry the range noise (see the",
        f'  warnings); simulated angle noise {sc.noise["phi"].sigma / ARCSEC:.1f}".',
        f"  scan: {paths['ptx']} (truth: {paths['truth']})",
        f"  report: {outs.get('report')}  (open it in a browser)",
        f"  result: {outs['result']}, model: {outs['model']}, lines: {outs['lines']}",
    ]
    summary = {
        "result": str(outs["result"]),
        "report": str(outs.get("report")),
        "files": {k: str(v) for k, v in {**paths, **outs}.items()},
    }
    summary["runtime_s"] = time.perf_counter() - t0
    summary["text"] = "\n".join([*lines, f"  runtime: {summary['runtime_s']:.1f} s"])
    summary["summary"] = s
    return summary
