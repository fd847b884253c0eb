"""``tlsnoise demo``: the whole pipeline on bundled, seeded simulated scans that show the product.

The default scenario: three panels scanned at the SH preset (273,438 Hz) from 10 m, as a user would
set up a calibration: a 0.5 x 0.5 m panel facing the scanner (with an overexposed disc of 5 cm radius
in the middle, the paper's outliers), a 1 x 1 m panel yawed by 70 degrees and one pitched by 60
degrees.  The yawed panel lets the horizontal-angle (lam) noise into the misclosures, the pitched one
the vertical-angle (phi) noise: all three sources are identified (``tlsnoise plan`` says so before
scanning).  Noise: range 0.3 mm (50 % flicker), phi and lam 2" (60 % and 55 % flicker), H = 0.95,
seeds 2021-2023.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from ..report.outputs import ANALYZE_OUTPUTS, output_folder, write_output_files
from ..report.residuals import residual_channels_view
from ..simulation import PanelScenario, simulate_panel, write_simulation
from ..units import ARCSEC
from .multi import analyze_targets
from .options import AnalysisOptions
from .spec import TargetSpec

DEG = math.pi / 180


def demo_targets() -> list[tuple[str, PanelScenario]]:
    """The bundled scenario: ``(name, scenario)`` of each panel (module docstring)."""
    return [
        ("facing", PanelScenario(preset="SH", distance=10.0, outlier_radius=0.05, seed=2021)),
        ("yawed", PanelScenario(preset="SH", distance=10.0, width=1.0, height=1.0, yaw=70 * DEG, seed=2022)),
        (
            "pitched",
            PanelScenario(preset="SH", distance=10.0, width=1.0, height=1.0, pitch=60 * DEG, seed=2023),
        ),
    ]


def _source_lines(src: dict, sc: PanelScenario) -> tuple[list[str], int, int]:
    """The noise of the observations against the simulated truth, and how many estimates lie
    within 2 SE of it (of how many identified)."""
    from ..noise.sources.results import SourceEstimate

    if "sources" not in src:
        return [f"  noise of the observations: no source fit ({src.get('error')})"], 0, 0
    out = ["  noise of the observations (the source model), against the simulated truth:"]
    hits = total = 0
    for c, label, unit, scale in (
        ("r", "range", " mm", 1e3),
        ("phi", "phi", '"', 1 / ARCSEC),
        ("lam", "lam", '"', 1 / ARCSEC),
    ):
        est = SourceEstimate.from_params(c, src["sources"][c])
        nz = sc.noise[c]
        truth = f"(true {nz.sigma * scale:.3g}{unit}, R {100 * nz.R:.0f} %, H {nz.H:.2f})"
        if not est.identified["sigma"]:
            out.append(f"    {label:<6} {est.note or 'not identified'} {truth}")
            continue
        for name, true in (("sigma", nz.sigma), ("R", nz.R), ("H", nz.H)):
            if est.identified[name] and est.se.get(name):
                total += 1
                hits += abs(getattr(est, name) - true) <= 2 * est.se[name]
        cl = est.cells()
        out.append(f"    {label:<6} {cl['sigma']:<18} R {cl['R']:<16} H {cl['H']:<16} {truth}")
    return out, hits, total


def run_demo(
    out: str | Path, command: list[str] | None = None, force: bool = False, svg: bool = False
) -> dict[str, Any]:
    """Simulate the default scenario into ``out/scan`` and run ``analyze`` of its three targets into
    ``out``.

    The folder is written as a whole (:func:`tlsnoise.report.outputs.output_folder`); an existing file there
    that tlsnoise did not write is replaced only with ``force``."""
    t0 = time.perf_counter()
    out = Path(out)
    folder = output_folder(out, force, namespace=(*ANALYZE_OUTPUTS, "scan"))
    targets = demo_targets()
    with folder:
        stage = folder.path
        sims, specs, paths = [], [], {}
        for name, sc in targets:
            sim = simulate_panel(sc)
            p = write_simulation(sim, stage / "scan" / name)
            sims.append(sim)
            paths.update({f"{name}_{k}": v for k, v in p.items()})
            specs.append(TargetSpec(str(p["ptx"]), name=name))
        f_laser = sims[0].truth["f_laser_hz"]
        opts = AnalysisOptions(f_laser=f_laser, seed=targets[0][1].seed)
        res = analyze_targets(specs, **opts.pipeline_kwargs())
        # the scans' paths once the folder is committed (they were read from the staging folder)
        final = {str(p): str(out / "scan" / Path(p).name) for p in (s.path for s in specs)}
        res = replace(
            res,
            scan_info=dict(
                res.scan_info, source=final.get(str(res.scan_info.get("source")), res.scan_info.get("source"))
            ),
            targets=tuple(dict(t, file=final.get(str(t.get("file")), t.get("file"))) for t in res.targets),
            options=dict(
                res.options,
                targets=[
                    dict(t, file=final.get(str(t["file"]), t["file"])) for t in res.options.get("targets", [])
                ],
            ),
        )
        outs = write_output_files(
            res,
            stage,
            ", ".join(str(out / "scan" / f"{n}.ptx") for n, _ in targets),
            command or ["tlsnoise", "demo", "--out", str(out)],
            svg=svg,
            extra={"truth": {"targets": {n: s.truth for (n, _), s in zip(targets, sims, strict=True)}}},
        )
        result = json.loads(outs["result"].read_text())
    paths = {k: folder.final(v) for k, v in paths.items()}
    outs = {k: folder.final(v) for k, v in outs.items()}
    s = result["summary"]
    src = result.get("sources") or {}
    sc0 = targets[0][1]
    n_pts = sum(t.truth["n_valid"] for t in sims)
    source_lines, hits, total = _source_lines(src, sc0)
    al = result.get("across_lines") or {}
    lines = [
        f"tlsnoise demo: three simulated SH panels at 10 m, {n_pts} points (f_laser {f_laser:.0f} Hz): "
        "facing with an overexposed disc, yawed 70 deg, pitched 60 deg",
        f"  across lines: {al.get('verdict', 'not tested')}",
        *source_lines,
        f"  {hits} of the {total} identified estimates lie within 2 SE of the truth",
        "",
        "  residual series of the facing panel (the paper's Table 2 view; they describe the misclosure):",
        f"    {'':5} {'paper R_FN/tot':>14}  {'R (pooled)':<18} {'H (pooled)':<32} {'fc [kHz]':>8}  verdict",
    ]
    for v in residual_channels_view(result):
        c = v["channel"]
        fc = s[c]["fc_hz"]["mean"]
        verdict = {"adequate": "adequate", "not adequate": "NOT adequate"}.get(
            v["verdict"], "adequate per line, not pooled"
        )
        lines.append(
            f"    {c:<5} {v['R_paper']:>12} %  {v['R']:<18} {v['H']:<32} "
            f"{'-' if fc is None else f'{fc / 1e3:.1f}':>8}  {verdict}"
        )
    lines += [
        "  (R_FN/tot of the paper's method is biased up, docs/method.md; facing the scanner the angle",
        "  residuals carry the range noise rescaled by geometry: the source model above separates them)",
        f"  scans: {out / 'scan'} (facing, yawed, pitched .ptx with their truth)",
        f"  report: {outs.get('report')}  (open it in a browser)",
        f"  result: {outs['result']}, model: {outs['model']}",
    ]
    summary = {
        "result": str(outs["result"]),
        "report": str(outs.get("report")),
        "files": {k: str(v) for k, v in {**paths, **outs}.items()},
        "within_2se": [hits, total],
    }
    summary["runtime_s"] = time.perf_counter() - t0
    summary["text"] = "\n".join([*lines, f"  runtime: {summary['runtime_s']:.1f} s"])
    summary["summary"] = s
    return summary
