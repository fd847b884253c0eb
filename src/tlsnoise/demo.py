"""``tlsnoise demo``: the whole pipeline on a bundled, seeded simulated scan.

The default scenario: SH preset (273,438 Hz), a 0.5 x 0.5 m panel facing the scanner at 5 m, an
overexposed disc of 5 cm radius in the middle, range noise 0.3 mm (50 % flicker), angle noise 2"
(60 % / 55 % flicker, H = 0.95), phi/lam flicker parts correlated by 0.4, seed 2021.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from .io import read_scan, write_json
from .scan import summarize
from .simulation import PanelScenario, simulate_panel, write_simulation


def demo_scenario() -> PanelScenario:
    """The bundled default scenario."""
    return PanelScenario(preset="SH", outlier_radius=0.05, rho_phi_lam=0.4, seed=2021)


def run_demo(out: str | Path) -> dict[str, Any]:
    """Simulate the default scenario into ``out`` and run the pipeline on it; returns a summary."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sim = simulate_panel(demo_scenario())
    paths = write_simulation(sim, out / "demo_scan")
    scan = read_scan(paths["ptx"])
    info = summarize(scan)
    summary: dict[str, Any] = {
        "scan": info,
        "truth": sim.truth,
        "files": {k: str(v) for k, v in paths.items()},
    }
    summary["runtime_s"] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)
    lines = [
        f"tlsnoise demo: simulated {info['n_cols']} scanning lines x {info['n_rows']} rows "
        f"({info['n_valid']} points, {sim.truth['n_outliers']} in the overexposed disc), "
        f"preset {info['likely_preset']}",
        f"  scan written to {paths['ptx']}",
        f"  summary written to {out / 'summary.json'}",
    ]
    summary["text"] = "\n".join(lines)
    return summary
