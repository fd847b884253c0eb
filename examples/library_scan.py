"""tlsnoise as a library on one scan: simulate (or read) a scan, analyse it, write the outputs, and
build the fully populated covariance matrix of one scanning line from the model.

    python examples/library_scan.py [OUTPUT_FOLDER]

With a scan of your own, replace the simulation by ``path = "your_scan.ptx"`` (or .e57, .las) and
give its region (``Region(cols=(120, 480))``) and ``f_laser`` (or a preset).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tlsnoise import get_preset
from tlsnoise.model import StochasticModel
from tlsnoise.model.schema import load_model
from tlsnoise.pipeline.analysis import analyze_file
from tlsnoise.report.outputs import write_outputs
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation
from tlsnoise.units import ARCSEC, MM


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    # 1. a scan: a 0.3 x 0.3 m panel facing the scanner at 10 m, scanned at the EH setting; range
    #    noise 0.3 mm, angle noise 2", each half white, half flicker (fGn, H = 0.85).  Facing the
    #    scanner, the misclosures hold the range noise only: the angles are not identified (tilted
    #    targets are: `tlsnoise plan` says which)
    noise = {
        c: ChannelNoise(s, 0.5, 0.85) for c, s in (("r", 0.3 * MM), ("phi", 2 * ARCSEC), ("lam", 2 * ARCSEC))
    }
    scenario = PanelScenario(preset="EH", distance=10.0, width=0.3, height=0.3, noise=noise, seed=7)
    path = write_simulation(simulate_panel(scenario), out / "panel")["ptx"]
    f_laser = get_preset("EH").f_laser_hz

    # 2. the analysis: plane (LMedS + Gauss-Helmert), residual series per line, the paper's
    #    statistics per line, and the noise of range, phi and lam themselves (the source model)
    result = analyze_file(path, f_laser=f_laser)
    for source, unit, scale in (
        ("r", "mm", 1 / MM),
        ("phi", "arcsec", 1 / ARCSEC),
        ("lam", "arcsec", 1 / ARCSEC),
    ):
        p = result.sources.params[source]
        if not p["identified"]["sigma"]:
            print(f"{source:4} not identified by this geometry")
            continue
        print(
            f"{source:4} sigma = {p['sigma'] * scale:.3g} +- {p['se']['sigma'] * scale:.2g} {unit}"
            f" (simulated {scenario.noise[source].sigma * scale:.3g})"
        )

    # 3. every output file (result.json, model.json, lines.csv, figures, report.html), as a whole
    paths = write_outputs(result, out / "analysis", str(path), ["examples/library_scan.py"], figures=False)
    print(f"model file: {paths['model']}")

    # 4. the model file as a covariance: 3 channels x 300 points of one line, dense
    model = StochasticModel.from_dict(load_model(paths["model"]))
    model.check_spd(300)
    C = model.dense(300)
    smallest = np.linalg.eigvalsh(C)[0]
    print(f"covariance of one line: {C.shape[0]} x {C.shape[1]}, smallest eigenvalue {smallest:.3g}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("library-example"))
