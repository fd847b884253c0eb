"""Self-contained HTML report (figures embedded as base64 PNG), readable without a server."""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path
from typing import Any

from ..io.atomic import atomic_write
from .figures import FIGURES, make_figures
from .residuals import residual_channels_view

__all__ = ["render_html", "write_report"]

ARCSEC = math.pi / 180 / 3600
STYLE = (
    "body{font-family:sans-serif;max-width:1300px;margin:1em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:0.5em 0 1.5em;max-width:100%;display:block;overflow-x:auto}"
    "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right;overflow-wrap:anywhere}"
    "th{background:#eee}td:first-child{text-align:left}td.nowrap{white-space:nowrap}"
    "#answer table td{white-space:nowrap}#answer td.why{white-space:normal;text-align:left}"
    ".line{margin:0.2em 0}"
    ".warn{background:#fff3cd;border:1px solid #e0c060;padding:0.6em 1em;margin:1em 0}"
    "img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}code{background:#f4f4f4}"
)


def fnum(v: Any, spec: str = ".1f", scale: float = 1.0) -> str:
    """``v * scale`` formatted with ``spec``, or an en dash for a missing or non-finite value."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v * scale, spec)


def htable(head: list[str], rows: list[list[str]], cls: str = "") -> str:
    """An HTML table with the header ``head`` and the (already escaped) cells ``rows``."""
    h = "".join(f"<th>{html.escape(x)}</th>" for x in head)
    body = "".join("<tr>" + "".join(f"<td>{x}</td>" for x in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>'


def _value(src: str, v: float | None, se: float | None) -> str:
    """A source's sigma in the user's units: mm for the range, arcseconds (and rad) for the angles."""
    if v is None:
        return "–"
    if src == "r":
        return f"{v * 1e3:.4g} &plusmn; {fnum(se, '.2g', 1e3)} mm"
    return f"{v / ARCSEC:.4g} &plusmn; {fnum(se, '.2g', 1 / ARCSEC)} arcsec ({v:.3g} rad)"


def sources_section(doc: dict[str, Any]) -> list[str]:
    """The noise of the observations (``result.json`` ``sources``): the verdict per parameter first,
    numbers only where the geometry identifies them."""
    src = doc.get("sources") or {}
    out = ["<h2>Noise of the observations (source model): how it was estimated</h2>"]
    if "error" in src:
        out.append(
            f"<div class='warn'>No source model: {html.escape(str(src['error']))}. Every source holds "
            "the prior.</div>"
        )
        return out
    tg = doc.get("targets") or []
    out.append(
        f"<p>Estimated from the misclosures of {src.get('n_points')} points in {src.get('n_segments')} "
        f"line segments of {len(tg)} target(s) ({html.escape(', '.join(str(t.get('name')) for t in tg))}); "
        "maximum likelihood (Whittle form, each segment's exact expected periodogram), white + flicker "
        "(fGn) noise per source, cluster-robust standard errors. A parameter is printed only when the "
        "geometry identifies it "
        f"({html.escape(src.get('rule', {}).get('sigma', ''))}; "
        f"{html.escape(src.get('rule', {}).get('R, H, rho', ''))}).</p>"
    )
    out.append("<p>The values are in the answer at the top.</p>")
    cr = src.get("cross")
    if cr and cr["identified"]["rho"]:
        out.append(
            f"<p>Correlation of the phi and lam flicker parts: rho = {cr['rho']:.3f} &plusmn; "
            f"{fnum(cr['se']['rho'], '.3f')}.</p>"
        )
    rm = src.get("range_model") or {}
    if rm.get("kind") and rm["kind"] != "constant":
        out.append(
            f"<p>Range noise model: {html.escape(rm['kind'])} (kappa = {fnum(rm.get('kappa'), '.3f')}, "
            f"b = {fnum(rm.get('b'), '.3f')}): sigma_r is the range noise at normal incidence and median "
            "intensity.</p>"
        )
    for n in (n for n in src.get("notes", []) if not n.startswith("across lines:")):
        out.append(f"<div class='warn'>{html.escape(n)}</div>")
    return out


def answer_section(doc: dict[str, Any]) -> list[str]:
    """The first screen: the noise of each observation (sigma, R, H with their SEs, or why not
    identified), the across-line verdict and one line per residual channel's verdict."""
    from ..noise.sources.results import SourceEstimate

    out = ["<section id='answer'><h2>Answer: the noise of the observations</h2>"]
    src = doc.get("sources") or {}
    if "sources" not in src:
        out.append(f"<div class='warn'>No source model: {html.escape(str(src.get('error')))}.</div>")
    else:
        names = {"r": "range", "phi": "vertical angle phi", "lam": "horizontal angle lam"}
        rows = []
        for s_ in ("r", "phi", "lam"):
            est = SourceEstimate.from_params(s_, src["sources"][s_])
            if not est.identified["sigma"]:
                rows.append(
                    [
                        names[s_],
                        "<b>not identified</b>",
                        "–",
                        "–",
                        "<td class='why'>" + html.escape((est.note or "") + "; the VCM uses the prior"),
                    ]
                )
                continue
            c = est.cells()
            rows.append([names[s_], html.escape(c["sigma"]), html.escape(c["R"]), html.escape(c["H"]), ""])
        body = "".join(
            "<tr>" + "".join(x if x.startswith("<td") else f"<td>{x}</td>" for x in r) + "</tr>" for r in rows
        )
        head = "".join(f"<th>{h}</th>" for h in ("source", "sigma", "flicker share R", "Hurst H", ""))
        out.append(f"<table class='sources'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
    al = doc.get("across_lines") or src.get("across_lines")
    if al:
        tm = al.get("time_model") or {}
        described = tm.get("model") == "continuous" and ((tm.get("adequacy") or {}).get("p") or 0.0) >= 0.01
        cls = (
            "line verdict ok"
            if (al.get("independent") and tm.get("model") != "continuous") or described
            else "line warn verdict"
        )
        out.append(f"<p class='{cls}'>Across lines: {html.escape(str(al.get('verdict')))}.</p>")
    sf = src.get("surface")
    if sf:
        out.append(f"<p class='line'>Repeated scans: {html.escape(str(sf.get('note')))}.</p>")
        att = (sf.get("attribution") or {}).get("verdict")
        if att:
            out.append(f"<p class='line'>{html.escape(str(att))}.</p>")
    for v in residual_channels_view(doc):
        why = "" if v["verdict"] == "adequate" else " (" + html.escape("; ".join(v["problems"][:1])) + ")"
        out.append(
            f"<p class='line'>Residual series, {html.escape(v['channel'])}: white + fGn model "
            f"<b>{html.escape(v['verdict'])}</b>{why}.</p>"
        )
    out.append("</section>")
    return out


def verdict_section(doc: dict[str, Any]) -> list[str]:
    """What to know before reading a number: the prior's scale, the adequacy of the white + fGn
    model per residual channel, and the identifiability warnings."""
    out = ["<h2>Verdict on the residual series and the prior</h2>"]
    pc = (doc.get("plane") or {}).get("prior_check") or {}
    rs = (doc.get("options") or {}).get("prior_rescale")
    if rs:
        g, u = rs["prior_given"], rs["prior_used"]
        out.append(
            f"<p class='note'>The prior was rescaled (<code>--rescale-prior</code>): every prior standard "
            f"deviation times sigma0 = {rs['factor']:.3f} of a first fit (range {1e3 * g['range_a_m']:.3g} "
            f"&rarr; {1e3 * u['range_a_m']:.3g} mm, angles {g['phi_rad'] / ARCSEC:.3g} &rarr; "
            f"{u['phi_rad'] / ARCSEC:.3g} arcsec); sigma0 is now {rs['sigma0_after']:.3f}.</p>"
        )
    if pc.get("rescale"):
        lo, hi = pc["ci95"]
        side = "too small" if pc["sigma0"] > hi else "too large"
        out.append(
            f"<div class='warn'>sigma0 = {pc['sigma0']:.3f} lies outside its 95 % interval [{lo:.3f}, "
            f"{hi:.3f}] for a right prior: the prior standard deviations are {side}. With the angles' "
            f"prior right, the data imply a range noise of about {1e3 * pc['implied_range_a_m']:.3g} mm "
            f"(<code>--sigma-range {1e3 * pc['implied_range_a_m']:.3g}</code>).</div>"
        )
    for v in residual_channels_view(doc):
        c = html.escape(v["channel"])
        if v["verdict"] == "adequate":
            out.append(
                f"<p class='verdict ok'>{c} residuals: white + fGn model adequate "
                f"({html.escape(v['evidence'])}; {html.escape(v['pooled_evidence'])}).</p>"
            )
        else:
            items = "".join(f"<li>{html.escape(p)}</li>" for p in v["problems"])
            tries = "".join(f"<li>try: {html.escape(a)}</li>" for a in v["advice"])
            out.append(
                f"<div class='warn verdict'><b>{c} residuals: the white + fGn model is "
                f"{html.escape(v['verdict'])}</b> ({html.escape(v['pooled_evidence'])}); its R and H "
                f"below are not a description of the data.<ul>{items}{tries}</ul></div>"
            )
        for n in v["notes"]:
            out.append(f"<p class='note'>{c}: {html.escape(n)}</p>")
    return out


def targets_section(doc: dict[str, Any]) -> list[str]:
    """Every target: its file, plane and residual statistics (the means over its lines)."""
    tg = doc.get("targets") or []
    if len(tg) <= 1:
        return []
    rows = []
    for t in tg:
        pl = t.get("plane") or {}
        rs = t.get("residual_statistics")
        cells = [
            html.escape(str(t.get("name"))),
            html.escape(str(t.get("file"))),
            fnum(pl.get("sigma0"), ".3f"),
            str(pl.get("n_points")),
            str(pl.get("n_outliers")),
            str(t.get("n_series")),
        ]
        for c in ("r", "phi", "lam"):
            cells.append(fnum((rs or {}).get(c, {}).get("R_fn_tot"), ".1f") if rs else "–")
        rows.append(cells)
    head = ["target", "file", "sigma0", "points", "outliers", "residual series"]
    head += [f"R_FN/tot {c} [%]" for c in ("r", "phi", "lam")]
    return [
        "<h2>Targets</h2>",
        "<p>One plane per target, one source model for all of them. The residual statistics below "
        "are the first target's; every target's are in <code>result.json</code> (<code>targets</code>).</p>",
        htable(head, rows, "targets"),
    ]


def render_html(doc: dict[str, Any], figures: dict[str, dict[str, str]], model: dict | None = None) -> str:
    """The report page for a ``result.json`` document and its figure files."""
    s = doc["summary"]
    sc = doc["scan"]
    pl = doc["plane"]
    opts = doc.get("options", {})
    cmd = " ".join(html.escape(a) for a in opts.get("command", [])) or "(library call)"
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>",
        f"<title>tlsnoise report</title><style>{STYLE}</style></head><body>",
        "<h1>tlsnoise report</h1>",
        f"<p id='provenance'>tlsnoise {html.escape(str(doc.get('tlsnoise_version')))} &middot; "
        f"command: <code>{cmd}</code></p>",
        *answer_section(doc),
        *targets_section(doc),
        *sources_section(doc),
        *verdict_section(doc),
        "<h2>Scan</h2>",
        htable(
            ["source", "format", "lines x rows", "valid points", "likely preset", "f_laser [Hz]"],
            [
                [
                    html.escape(str(sc.get("source"))),
                    html.escape(str(sc.get("format"))),
                    f"{sc.get('n_cols')} x {sc.get('n_rows')}",
                    str(sc.get("n_valid")),
                    html.escape(str(sc.get("likely_preset") or "–")),
                    fnum(sc.get("f_laser_hz"), ".0f"),
                ]
            ],
            "scan",
        ),
        "<h2>Plane (Gauss-Helmert fit)</h2>",
        htable(
            ["normal", "d [m]", "sigma0", "points", "outliers (LMedS, then 4 robust scales)", "iterations"],
            [
                [
                    ", ".join(fnum(v, ".6f") for v in pl["normal"]),
                    fnum(pl["d"], ".5f"),
                    fnum(pl["sigma0"], ".3f"),
                    str(pl["n_points"]),
                    str(pl["n_outliers"]),
                    str(pl["iterations"]),
                ]
            ],
            "plane",
        ),
        f"<p>Residual series: {doc['series']['n_segments']} lines/segments "
        f"(gap policy {html.escape(doc['series']['policy'])}, minimum length {doc['series']['min_length']}, "
        f"median length {fnum(doc['series']['length_median'], '.0f')}"
        + (
            f"; {doc['series']['n_missing']} missing samples kept as gaps in time inside "
            f"{doc['series']['n_segments_with_gaps']} of them, handled by the estimators"
            if doc["series"].get("n_missing")
            else ""
        )
        + ").</p>",
        "<h2>Statistics of the residual series per channel (the paper's Table 2 layout)</h2>",
        "<p>These describe the misclosure as each residual channel shows it (with one condition per "
        "point the three residuals of a point are multiples of one misclosure), not the noise of the "
        "observation; that is the section above.</p>",
    ]
    rows = []
    for v in residual_channels_view(doc):
        cs = s[v["channel"]]
        rows.append(
            [
                v["channel"],
                "adequate" if v["verdict"] == "adequate" else f"<b>{html.escape(v['verdict'])}</b>",
                v["R_paper"],
                fnum(cs["fc_hz"]["mean"], ".1f", 1e-3),
                html.escape(v["R"]),
                html.escape(v["H"]),
                html.escape(v["H_lines"]),
                html.escape(v["R_lines"]),
                str(cs["R_fn_tot"]["n"]),
            ]
        )
    parts.append(
        htable(
            [
                "channel",
                "white + fGn model",
                "R_FN/tot [%] (paper, mean of lines)",
                "cut-off [kHz] (paper, mean)",
                "R [%] (pooled fit)",
                "H (pooled fit)",
                "H of the lines",
                "R of the lines (bias-corrected)",
                "lines",
            ],
            rows,
            "results",
        )
    )
    parts.append(
        "<p>R and H come from one joint white + fGn Whittle fit pooled over the lines (the per-line "
        "estimates of short lines are biased towards more flicker); at a bound the one-sided 95 % "
        "profile-likelihood bound replaces estimate &plusmn; SE. The lines' mean R is corrected by "
        "the bias of the per-line estimator at the pooled model (a parametric bootstrap per length "
        "class); the lines' H is not (near its bound a shift has no meaning). R_FN/tot and the "
        "cut-off are the paper's per-line method, averaged. Per-line statistics (medians, spreads, "
        "95 % intervals) are in <code>result.json</code>.</p>"
    )
    if "r_c" in s:
        parts.append(
            htable(
                ["", "r_c", "phi/lam cross-covariance at lag 0 [arcsec^2]", "lag-0 correlation"],
                [
                    [
                        "phi, lam",
                        fnum(s["r_c"]["mean"], ".3f"),
                        fnum(s["sigma2_phi_lam"]["mean"], ".4g", 1 / ARCSEC**2),
                        fnum(s["corr0_phi_lam"]["mean"], ".3f"),
                    ]
                ],
                "cross",
            )
        )
    idf = doc["identifiability"]
    parts.append("<h2>Identifiability</h2>")
    parts.append(
        htable(
            ["residual channel", "share from range [%]", "share from phi [%]", "share from lam [%]"],
            [
                [c, *(fnum(idf[c][src], ".3g", 100) for src in ("r", "phi", "lam"))]
                for c in ("r", "phi", "lam")
            ],
            "ident",
        )
    )
    for w in idf.get("warnings", []):
        parts.append(f"<div class='warn'>Warning: {html.escape(w)}</div>")
    parts.append("<h2>Figures</h2>")
    for name, title in FIGURES.items():
        if name not in figures:  # not drawn for this document (figure_names)
            continue
        png = Path(figures[name]["png"]).read_bytes()
        b64 = base64.b64encode(png).decode("ascii")
        parts.append(
            f"<figure id='fig-{name}'><img alt='{html.escape(title)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption>{html.escape(title)}</figcaption></figure>"
        )
    flag_rows = []
    n_lines = doc["series"]["n_segments"]
    for c in ("r", "phi", "lam"):
        for est, counts in s[c].get("flag_counts", {}).items():
            for k, v in sorted(counts.items()):
                flag_rows.append([c, html.escape(est), html.escape(k), f"{v} of {n_lines}"])
    if flag_rows:
        parts.append(
            "<details id='flags'><summary>Flags of the per-line estimates (estimates at a bound, not "
            f"converged or from too few samples): {len(flag_rows)} kinds</summary>"
        )
        parts.append(htable(["channel", "estimator", "flag", "lines"], flag_rows, "flags"))
        parts.append("</details>")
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
