"""Self-contained HTML report (figures embedded as base64 PNG), readable without a server."""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write
from .figures import FIGURES, make_figures

__all__ = ["render_html", "write_report"]

ARCSEC = math.pi / 180 / 3600


def _f(v: Any, spec: str = ".1f", scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v * scale, spec)


def _table(head: list[str], rows: list[list[str]], cls: str = "") -> str:
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{x}</td>" for x in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def render_html(doc: dict[str, Any], figures: dict[str, dict[str, str]], model: dict | None = None) -> str:
    """The report page for a ``result.json`` document and its figure files."""
    s = doc["summary"]
    sc = doc["scan"]
    pl = doc["plane"]
    opts = doc.get("options", {})
    cmd = " ".join(html.escape(a) for a in opts.get("command", [])) or "(library call)"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        "<title>tlsnoise report</title><style>",
        "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}",
        "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #bbb;padding:3px 8px;"
        "text-align:right}th{background:#eee}td:first-child{text-align:left}",
        ".warn{background:#fff3cd;border:1px solid #e0c060;padding:0.6em 1em;margin:1em 0}",
        "img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}code{background:#f4f4f4}",
        "</style></head><body>",
        "<h1>tlsnoise report</h1>",
        f"<p id='provenance'>tlsnoise {html.escape(str(doc.get('tlsnoise_version')))} &middot; "
        f"command: <code>{cmd}</code></p>",
        "<h2>Scan</h2>",
        _table(
            ["source", "format", "lines x rows", "valid points", "likely preset", "f_laser [Hz]"],
            [
                [
                    html.escape(str(sc.get("source"))),
                    html.escape(str(sc.get("format"))),
                    f"{sc.get('n_cols')} x {sc.get('n_rows')}",
                    str(sc.get("n_valid")),
                    html.escape(str(sc.get("likely_preset"))),
                    _f(sc.get("f_laser_hz"), ".0f"),
                ]
            ],
            "scan",
        ),
        "<h2>Plane (Gauss-Helmert fit)</h2>",
        _table(
            ["normal", "d [m]", "sigma0", "points", "outliers (LMedS)", "iterations"],
            [
                [
                    ", ".join(_f(v, ".6f") for v in pl["normal"]),
                    _f(pl["d"], ".5f"),
                    _f(pl["sigma0"], ".3f"),
                    str(pl["n_points"]),
                    str(pl["n_outliers"]),
                    str(pl["iterations"]),
                ]
            ],
            "plane",
        ),
        f"<p>Residual series: {doc['series']['n_segments']} lines/segments "
        f"(gap policy {html.escape(doc['series']['policy'])}, minimum length {doc['series']['min_length']}, "
        f"median length {_f(doc['series']['length_median'], '.0f')}).</p>",
        "<h2>Results per channel (the paper's Table 2 layout)</h2>",
    ]
    rows = []
    for c in ("phi", "lam", "r"):
        cs = s[c]
        rows.append(
            [
                c,
                _f(cs["R_fn_tot"]["mean"]),
                _f(cs["fc_hz"]["mean"], ".4g"),
                _f(cs["fc_cycles_per_sample"]["mean"], ".4f"),
                _f(cs["R_joint"]["mean"]),
                _f(cs["R_model_joint"]["mean"]),
                _f(cs["H"]["mean"], ".3f"),
                str(cs["R_fn_tot"]["n"]),
            ]
        )
    parts.append(
        _table(
            [
                "channel",
                "R_FN/tot [%] (paper)",
                "cut-off [Hz]",
                "cut-off [cycles/sample]",
                "joint R [%] (observed spectrum)",
                "joint R_model [%]",
                "H (joint)",
                "lines",
            ],
            rows,
            "results",
        )
    )
    if "r_c" in s:
        parts.append(
            _table(
                ["", "r_c", "sigma_phi_lam^2 [arcsec^2]", "lag-0 correlation"],
                [
                    [
                        "phi, lam",
                        _f(s["r_c"]["mean"], ".3f"),
                        _f(s["sigma2_phi_lam"]["mean"], ".4g", 1 / ARCSEC**2),
                        _f(s["corr0_phi_lam"]["mean"], ".3f"),
                    ]
                ],
                "cross",
            )
        )
    parts.append(
        "<p>Means over the lines (the paper's figure); medians, standard deviations, length-weighted "
        "means and 95 % intervals are in <code>result.json</code>.</p>"
    )
    flag_rows = []
    for c in ("phi", "lam", "r"):
        for est, counts in s[c].get("flag_counts", {}).items():
            for k, v in sorted(counts.items()):
                flag_rows.append([c, html.escape(est), html.escape(k), str(v)])
    if flag_rows:
        parts.append(
            "<h3>Flags</h3><p>Estimates that sit at a bound, did not converge or come from too few "
            "samples are flagged per line; how many lines carry each flag:</p>"
        )
        parts.append(_table(["channel", "estimator", "flag", "lines"], flag_rows, "flags"))
    idf = doc["identifiability"]
    parts.append("<h2>Identifiability</h2>")
    parts.append(
        _table(
            ["residual channel", "share from range", "share from phi", "share from lam"],
            [[c, *(_f(idf[c][src], ".3g") for src in ("r", "phi", "lam"))] for c in ("r", "phi", "lam")],
            "ident",
        )
    )
    for w in idf.get("warnings", []):
        parts.append(f"<div class='warn'>Warning: {html.escape(w)}</div>")
    if model:
        parts.append("<h2>Stochastic model (model.json)</h2>")
        parts.append(
            _table(
                ["channel", "sigma", "R (share of variance)", "H", "fc [Hz]"],
                [
                    [c, _f(m["sigma"], ".4g"), _f(m["R"], ".3f"), _f(m["H"], ".3f"), _f(m["fc_hz"], ".4g")]
                    for c in ("r", "phi", "lam")
                    if (m := model["channels"].get(c)) is not None
                ],
                "model",
            )
        )
    parts.append("<h2>Figures</h2>")
    for name, title in FIGURES.items():
        png = Path(figures[name]["png"]).read_bytes()
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(
            f"<figure id='fig-{name}'><img alt='{html.escape(title)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(title)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(
    doc: dict[str, Any],
    out: str | Path,
    model: dict | None = None,
    svg: bool = False,
    figures: dict[str, dict[str, str]] | None = None,
) -> Path:
    """Figures into ``out/figures`` (PNG; SVG too with ``svg``) and ``out/report.html``; ``figures``:
    paths of figures already drawn there (:func:`~tlsnoise.report.figures.start_figures`)."""
    out = Path(out)
    figs = figures if figures is not None else make_figures(doc, out / "figures", svg)
    page = render_html(doc, figs, model)
    p = out / "report.html"
    with atomic_write(p, "w", encoding="utf-8") as fh:
        fh.write(page)
    return p
