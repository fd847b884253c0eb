"""A campaign from Python: the same panel simulated at the four settings of the paper (EH, UH, SH,
H), analysed in parallel, then the Table 2 grid and the calibration lines (Fig. 5).

    python examples/campaign.py [OUTPUT_FOLDER] [--workers 2]

The same as writing ``campaign.toml`` and running ``tlsnoise campaign campaign.toml --out DIR``;
running it again reuses every unchanged setting.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tlsnoise.pipeline.campaign import read_campaign, run_campaign
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation
from tlsnoise.units import ARCSEC, MM

SETTINGS = {"EH": 0.12, "UH": 0.24, "SH": 0.48, "H": 0.96}  # panel size [m]: the same number of points


def main(out: Path, workers: int) -> None:
    scans = out / "scans"
    scans.mkdir(parents=True, exist_ok=True)
    toml = ['title = "one panel, four settings"', "[options]", "min_length = 48", "report = false"]
    # range noise 0.3 mm and angle noise 2", half white, half flicker (fGn, H = 0.85)
    noise = {
        c: ChannelNoise(s, 0.5, 0.85) for c, s in (("r", 0.3 * MM), ("phi", 2 * ARCSEC), ("lam", 2 * ARCSEC))
    }
    for i, (name, size) in enumerate(SETTINGS.items()):
        sc = PanelScenario(
            preset=name, distance=10.0, width=size, height=size, yaw=np.radians(60), noise=noise, seed=i
        )
        if not (scans / f"{name}.ptx").exists():
            write_simulation(simulate_panel(sc), scans / name)
        toml += ["[[setting]]", f'name = "{name}"', f'preset = "{name}"', f'scans = ["{name}.ptx"]']
    (scans / "campaign.toml").write_text("\n".join(toml) + "\n")

    doc = run_campaign(read_campaign(scans / "campaign.toml"), out / "campaign", workers=workers)
    head = f"{'setting':8} {'f_laser [kHz]':>13} {'sigma_r [mm]':>14} {'R_FN/tot phi [%]':>17}"
    print(head + f" {'fc phi [kHz]':>13}")
    for s in doc["settings"]:
        r = s["sources"]["r"]
        sig = f"{r['sigma'] / MM:.3f}" if r["identified"]["sigma"] else "n.i."
        phi = s["residual"]["phi"]
        row = f"{s['name']:8} {s['f_laser_hz'] / 1e3:13.1f} {sig:>14} {phi['R_fn_tot']:17.1f}"
        print(row + f" {phi['fc_hz'] / 1e3:13.2f}" + ("  (reused)" if s["reused"] else ""))
    line = doc["calibration"]["channels"]["phi"]["fc_hz"]
    print(f"fc(phi) = {line['intercept']:.4g} Hz + {line['slope']:.4g} * f_laser (R^2 {line['r2']:.3f})")
    print(f"page: {out / 'campaign' / 'campaign.html'}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("out", nargs="?", default="campaign-example", type=Path)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    main(a.out, a.workers)
