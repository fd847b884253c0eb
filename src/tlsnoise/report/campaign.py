"""The campaign page (``campaign.html``): every setting side by side (the paper's Table 2), the
calibration lines against the laser measuring frequency (Fig. 5) and links to each analysis."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write
from ..units import ARCSEC
from .html import STYLE, fnum, htable

__all__ = ["render_campaign", "write_campaign_report"]

SOURCE_UNIT = {"r": ("mm", 1e3), "phi": ("arcsec", 1 / ARCSEC), "lam": ("arcsec", 1 / ARCSEC)}


def _source_cells(p: dict[str, Any] | None, c: str) -> list[str]:
    """sigma, R and H of one source: the estimate with its SE where identified, else the verdict."""
    if not p:
        return ["–", "–", "–"]
    idf = p.get("identified") or {}
    se = p.get("se") or {}
    scale = SOURCE_UNIT[c][1]
    if not idf.get("sigma"):
        return ["not identified", "–", "–"]
    sig = f"{p['sigma'] * scale:.4g} &plusmn; {fnum(se.get('sigma'), '.2g', scale)}"
    if "flicker" in p:
        R = "0 (no flicker detected)"
    elif idf.get("R"):
        R = f"{100 * p['R']:.1f} &plusmn; {fnum(se.get('R'), '.1f', 100)}"
    else:
        R = "not identified"
    H = f"{p['H']:.3f} &plusmn; {fnum(se.get('H'), '.3f')}" if idf.get("H") and "flicker" not in p else "–"
    return [sig, R, H]


def _residual_cells(q: dict[str, Any]) -> list[str]:
    """Verdict, R_FN/tot, fc and the pooled R and H (or their one-sided bounds) of one channel."""
    b = q.get("bounds") or {}
    ad = q.get("adequacy") or "–"
    cells = [ad if ad != "not adequate" else "<b>not adequate</b>"]
    cells += [fnum(q["R_fn_tot"], ".1f"), fnum(q["fc_hz"], ".2f", 1e-3)]
    if "R_upper" in b:
        ub = b["R_upper"].get("bound")
        return [*cells, "&le; " + fnum(ub, ".1f", 100) if ub is not None else "no flicker", "–"]
    R = f"{fnum(q.get('R_pooled'), '.1f')} &plusmn; {fnum(q.get('R_pooled_se'), '.1f')}"
    if "H_lower" in b:
        lb = b["H_lower"].get("bound")
        H = "&ge; " + fnum(lb, ".3f") if lb is not None else "at the bound"
    else:
        H = f"{fnum(q.get('H_pooled'), '.3f')} &plusmn; {fnum(q.get('H_pooled_se'), '.3f')}"
    return [*cells, R, H]


def _line_row(label: str, ln: dict[str, Any], unit: str, scale: float) -> list[str]:
    """One calibration line: intercept [unit] and slope [unit per kHz of f_laser], SEs, R^2."""
    per_khz = scale * 1e3
    return [
        html.escape(label),
        f"{fnum(ln.get('intercept'), '.4g', scale)} &plusmn; "
        f"{fnum(ln.get('intercept_se'), '.2g', scale)} {unit}",
        f"{fnum(ln.get('slope'), '.4g', per_khz)} &plusmn; {fnum(ln.get('slope_se'), '.2g', per_khz)} "
        f"{unit}/kHz",
        fnum(ln.get("r2"), ".3f"),
        str(ln.get("n", "–")),
    ]


def render_campaign(doc: dict[str, Any], figure_png: bytes | None = None) -> str:
    """The page for a ``campaign.json`` document (and the calibration figure's PNG bytes)."""
    st = doc["settings"]
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>tlsnoise campaign: {html.escape(doc['title'])}</title><style>{STYLE}</style></head><body>",
        f"<h1>tlsnoise campaign: {html.escape(doc['title'])}</h1>",
        f"<p id='provenance'>tlsnoise {html.escape(str(doc['tlsnoise_version']))} &middot; campaign file "
        f"<code>{html.escape(doc['file'])}</code> &middot; {len(st)} settings</p>",
    ]
    for n in doc.get("notes", []):
        parts.append(f"<div class='warn'>{html.escape(n)}</div>")
    rows = []
    for s in st:
        link = f"<a href='{html.escape(s['report'])}'>report</a>" if s.get("report") else "–"
        rows.append(
            [
                html.escape(s["name"]),
                html.escape(str(s["preset"] or "–")),
                fnum(s["f_laser_hz"], ".1f", 1e-3),
                html.escape(", ".join(str(t) for t in s["targets"])),
                "reused (unchanged)" if s["reused"] else "analysed",
                link,
            ]
        )
    parts.append("<h2>Settings</h2>")
    parts.append(
        htable(["setting", "preset", "f_laser [kHz]", "targets", "this run", "analysis"], rows, "settings")
    )
    parts.append("<h2>Noise of the observations (source model)</h2>")
    parts.append(
        "<p>Per setting, the estimate &plusmn; its standard error where the geometry of the setting's "
        "targets identifies it; otherwise the verdict (the analysis used the prior).</p>"
    )
    head = ["setting", "f_laser [kHz]"]
    for c, label in (("r", "range"), ("phi", "phi"), ("lam", "lam")):
        unit = SOURCE_UNIT[c][0]
        head += [f"{label} sigma [{unit}]", f"{label} R [%]", f"{label} H"]
    rows = []
    for s in st:
        row = [html.escape(s["name"]), fnum(s["f_laser_hz"], ".1f", 1e-3)]
        if s.get("source_error"):
            row += [f"no source fit: {html.escape(s['source_error'])}"] + ["–"] * 8
        else:
            for c in ("r", "phi", "lam"):
                row += _source_cells(s["sources"].get(c), c)
        rows.append(row)
    parts.append(htable(head, rows, "sources"))
    parts.append("<h2>Statistics of the residual series (the paper's Table 2)</h2>")
    parts.append(
        "<p>Per setting's first target: the verdict on the white + fGn model, the paper's R_FN/tot and "
        "cut-off (means over the lines), and R and H of the white + fGn fit pooled over the lines "
        "(&le; / &ge;: one-sided 95 % profile bounds where the estimate sits at a bound). They describe "
        "the misclosure seen through each residual channel, not the noise of the observation itself.</p>"
    )
    head = ["setting", "f_laser [kHz]"]
    for c in ("r", "phi", "lam"):
        head += [f"{c} model", f"{c} R_FN/tot [%]", f"{c} fc [kHz]", f"{c} R [%] (pooled)", f"{c} H (pooled)"]
    head.append("r_c")
    rows = []
    for s in st:
        row = [html.escape(s["name"]), fnum(s["f_laser_hz"], ".1f", 1e-3)]
        for c in ("r", "phi", "lam"):
            row += _residual_cells(s["residual"][c])
        row.append(fnum(s["r_c"], ".3f"))
        rows.append(row)
    parts.append(htable(head, rows, "table2"))
    cal = doc.get("calibration")
    if cal is not None:
        parts.append("<h2>Against the laser measuring frequency (the paper's Fig. 5)</h2>")
        if figure_png is not None:
            b64 = base64.b64encode(figure_png).decode("ascii")
            parts.append(
                "<figure id='fig-calibration'><img alt='calibration lines' "
                f"src='data:image/png;base64,{b64}'>"
                "<figcaption>Cut-off frequency fc of the phi and lam residuals (left axis) and r_c (right "
                "axis) per setting, with the least-squares lines and their 95 % confidence bands "
                "(Student t).</figcaption></figure>"
            )
        rows = []
        for c in ("phi", "lam", "r"):
            rows.append(_line_row(f"{c} fc", cal["channels"][c]["fc_hz"], "kHz", 1e-3))
        for c in ("r", "phi", "lam"):
            rows.append(_line_row(f"{c} R_FN/tot", cal["channels"][c]["R_fn_tot"], "%", 1.0))
        rows.append(_line_row("r_c", cal["r_c"], "", 1.0))
        for c in ("r", "phi", "lam"):
            unit, scale = SOURCE_UNIT[c]
            for q, u, sc in (("sigma", unit, scale), ("R", "%", 100.0), ("H", "", 1.0)):
                ln = (cal.get("sources") or {}).get(c, {}).get(q)
                if ln and ln.get("slope") is not None:
                    rows.append(_line_row(f"source {c} {q}", ln, u, sc))
        parts.append(
            "<p>Straight lines a + b f_laser over the settings: ordinary least squares for the "
            "per-line statistics; for the source parameters (over the settings that identify them) "
            "weighted least squares with each setting's SE, the SEs of a and b propagated from "
            "them and widened where the scatter exceeds them. <code>n</code> settings per "
            "line; <code>tlsnoise calibrate --predict</code> evaluates them at another setting.</p>"
        )
        lines = [cal["r_c"], *(ln for qs in cal["channels"].values() for ln in qs.values())]
        lines += [ln for qs in (cal.get("sources") or {}).values() for ln in qs.values()]
        for w in dict.fromkeys(ln["warning"] for ln in lines if ln and ln.get("warning")):
            parts.append(f"<div class='warn'>{html.escape(w)}.</div>")
        parts.append(htable(["quantity", "intercept a", "slope b", "R^2", "n"], rows, "calibration"))
    parts.append("</body></html>")
    return "\n".join(parts)


def write_campaign_report(doc: dict[str, Any], path: str | Path, figure_path: str | Path | None) -> None:
    """``campaign.html`` at ``path``; the calibration figure (when the document has a calibration)
    as PNG at ``figure_path`` and embedded in the page."""
    from .figures import calibration_figure, save_figure

    png = None
    if doc.get("calibration") is not None and figure_path is not None:
        save_figure(calibration_figure(doc["calibration"]), figure_path, "png")
        png = Path(figure_path).read_bytes()
    with atomic_write(path, "w", encoding="utf-8") as fh:
        fh.write(render_campaign(doc, png))
