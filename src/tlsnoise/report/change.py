"""The report of ``tlsnoise change``: the distances and their verdicts on the scan grid and in 3-D,
and the summary (a self-contained HTML page, the figure embedded)."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

import numpy as np

from ..io.atomic import atomic_write
from .figures import _figure, save_figure
from .html import STYLE, fnum, htable

__all__ = ["change_figure", "write_change_report"]


def change_figure(res: Any, path: str | Path) -> None:
    """Three panels: the distance [mm] of every tested core point on the first epoch's scan grid
    (line across, row up), which of them are significant, and the core points in 3-D coloured by
    distance."""
    fig = _figure(figsize=(16, 5.2), layout="constrained")
    t = res.tested
    d = res.distance * 1e3
    lim = float(np.nanpercentile(np.abs(d[t]), 99)) if t.any() else 1.0
    lim = lim if lim > 0 else 1.0
    a1 = fig.add_subplot(1, 3, 1)
    sc = a1.scatter(res.line[t], res.row[t], c=d[t], cmap="RdBu_r", vmin=-lim, vmax=lim, s=6, marker="s")
    fig.colorbar(sc, ax=a1, label="M3C2 distance [mm] (+: towards the scanner)")
    a1.set_xlabel("scanning line (column)")
    a1.set_ylabel("row (time within the line)")
    a1.set_title("distance on the scan grid")
    a2 = fig.add_subplot(1, 3, 2, sharex=a1, sharey=a1)
    sig = res.significant
    a2.scatter(res.line[t & ~sig], res.row[t & ~sig], c="0.8", s=6, marker="s", label="no change")
    a2.scatter(res.line[sig], res.row[sig], c="crimson", s=6, marker="s", label="significant")
    a2.scatter(res.line[~t], res.row[~t], c="k", s=2, marker="x", label="not tested")
    a2.legend(loc="upper right", fontsize=8, markerscale=2)
    a2.set_xlabel("scanning line (column)")
    rule = {"none": "each core point", "bh": "FDR, Benjamini-Hochberg", "by": "FDR, Benjamini-Yekutieli"}
    a2.set_title(f"significant at alpha {res.summary['alpha']:g} ({rule.get(res.summary['fdr'], '')})")
    a3 = fig.add_subplot(1, 3, 3, projection="3d")
    p = res.core[t]
    a3.scatter(p[:, 0], p[:, 1], p[:, 2], c=d[t], cmap="RdBu_r", vmin=-lim, vmax=lim, s=3)
    if p.shape[0] > 1:  # true proportions, seen from the scanner's side
        a3.set_box_aspect(np.maximum(np.ptp(p, axis=0), 1e-3 * np.ptp(p, axis=0).max()))
        c = p.mean(axis=0)
        a3.view_init(elev=20, azim=float(np.degrees(np.arctan2(-c[1], -c[0]))) + 30)
    from matplotlib.ticker import MaxNLocator

    for ax in (a3.xaxis, a3.yaxis, a3.zaxis):
        ax.set_major_locator(MaxNLocator(3))
        ax.get_major_formatter().set_useOffset(False)
    a3.set_xlabel("x [m]")
    a3.set_ylabel("y [m]")
    a3.set_zlabel("z [m]")
    a3.set_title("core points in 3-D")
    save_figure(fig, path, "png", tight=False)


def _mm(v: float | None) -> str:
    return fnum(v, ".3f", 1e3)


def write_change_report(doc: dict[str, Any], figure: str | Path, path: str | Path) -> Path:
    """``report.html`` from the ``change.json`` document and the figure of :func:`change_figure`."""
    s = doc["summary"]
    b64 = base64.b64encode(Path(figure).read_bytes()).decode("ascii")
    n = s["n_tested"]
    share = f"{100 * s['n_significant'] / n:.1f} %" if n else "–"
    rows = [
        ["core points", str(s["n_core"])],
        ["tested (enough points in both cylinders)", str(n)],
        [f"significant ({html.escape(s['fdr'])}, alpha {s['alpha']:g})", f"{s['n_significant']} ({share})"],
        [
            "beyond the LoD of each core point, expected if nothing moved (in clusters with "
            "correlated noise)",
            fnum(s["expected_false_alarms"], ".1f"),
        ],
        ["median LoD, fully populated model [mm]", _mm(s["median_lod_m"])],
        ["median LoD, every point independent [mm]", _mm(s["median_lod_independent_m"])],
        ["median LoD, py4dgeo's (roughness and counts) [mm]", _mm(s["median_lod_m3c2_m"])],
        [
            "core points beyond each LoD: full / independent / py4dgeo",
            f"{s['n_exceeding_lod']} / {s['n_exceeding_lod_independent']} / {s['n_exceeding_lod_m3c2']}",
        ],
        ["largest significant |distance| [mm]", _mm(s["max_abs_distance_significant_m"])],
        [
            "significant distances: median, min, max [mm] (+: towards the scanner)",
            ", ".join(_mm(v) for v in (s["significant_distance_m"] or {}).values()) or "–",
        ],
    ]
    model = doc.get("model", {})
    mrows = [
        [
            html.escape(c),
            html.escape(str(v.get("sigma_text"))),
            fnum(v.get("R"), ".2f"),
            fnum(v.get("H"), ".3f"),
        ]
        for c, v in model.get("sources", {}).items()
    ]
    page = "\n".join(
        [
            "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
            f"<title>tlsnoise change</title><style>{STYLE}</style></head><body>",
            "<h1>tlsnoise change</h1>",
            f"<p id='provenance'>tlsnoise {html.escape(str(doc.get('tlsnoise_version')))} &middot; "
            f"command: <code>{html.escape(' '.join(doc.get('command', [])))}</code></p>",
            f"<p>{html.escape(doc['epochs'][0])} &rarr; {html.escape(doc['epochs'][1])}: "
            f"{html.escape(doc['verdict'])}</p>",
            "<h2 id='answer'>Change</h2>",
            htable(["", ""], rows),
            f"<figure id='fig-change'><img alt='distance and significance' src='data:image/png;base64,{b64}'>"
            "<figcaption>M3C2 distance on the scan grid, significance, core points in 3-D</figcaption>"
            "</figure>",
            "<h2>Stochastic model</h2>",
            f"<p>{html.escape(model.get('description', ''))}</p>",
            htable(["source", "sigma", "R", "H"], mrows),
            "</body></html>",
        ]
    )
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(page)
    return Path(path)
