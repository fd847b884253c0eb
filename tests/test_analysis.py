from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from tlsnoise.extraction.target import PolarPrior
from tlsnoise.io.atomic import dumps
from tlsnoise.pipeline.analysis import aggregate, analyze_scan
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC


def test_aggregate():
    a = aggregate(np.array([1.0, 2.0, 3.0, np.nan]), np.array([1, 1, 2, 5]))
    assert a["n"] == 3 and a["n_undefined"] == 1
    assert a["mean"] == 2.0 and a["median"] == 2.0 and a["std"] == 1.0
    assert a["weighted_mean"] == pytest.approx(9 / 4)
    half = 4.302652729911275 / math.sqrt(3)  # t_{0.975, 2}
    assert a["ci95"] == pytest.approx([2 - half, 2 + half])
    assert aggregate(np.array([np.nan]))["mean"] is None


def test_analyze_simulated_scan_end_to_end():
    nz = {
        "r": ChannelNoise(0.3e-3, 0.6, 0.95),
        "phi": ChannelNoise(2 * ARCSEC),
        "lam": ChannelNoise(2 * ARCSEC),
    }
    sc = PanelScenario(preset="H", width=0.6, height=0.6, noise=nz, outlier_radius=0.05, seed=12)
    sim = simulate_panel(sc)
    res = analyze_scan(sim.scan, prior=PolarPrior(0.3e-3), seed=1)
    d = json.loads(dumps(res.to_dict()))
    assert {"scan", "plane", "identifiability", "lines", "summary"} <= set(d)
    assert d["plane"]["n_outliers"] >= 0.95 * sim.truth["n_outliers"]
    n_true = np.array(sim.truth["plane"]["normal"])
    assert abs(np.dot(d["plane"]["normal"], n_true)) > 1 - 1e-6
    assert d["identifiability"]["r"]["r"] > 0.99
    line = d["lines"][0]
    assert set(line["channels"]) == {"r", "phi", "lam"} and "r_c" in line
    assert d["summary"]["r"]["R_fn_tot"]["n"] == len(d["lines"])
    assert res.f_laser == pytest.approx(136719)
    assert d["summary"]["r"]["fc_hz"]["mean"] == pytest.approx(
        d["summary"]["r"]["fc_cycles_per_sample"]["mean"] * 136719, rel=1e-9
    )


def test_large_result_json_is_written_on_one_line_with_the_same_content(tmp_path, monkeypatch):
    from tlsnoise.report import outputs

    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=4))
    res = analyze_scan(sim.scan, seed=1)
    outputs.write_outputs(res, tmp_path / "a", "s", ["x"], figures=False)
    monkeypatch.setattr(outputs, "INDENT_MAX_LINES", 0)
    outputs.write_outputs(res, tmp_path / "b", "s", ["x"], figures=False)
    a = (tmp_path / "a" / "result.json").read_text()
    b = (tmp_path / "b" / "result.json").read_text()
    assert a.count("\n") > 100 and b.count("\n") == 1
    assert json.loads(a) == json.loads(b)


def test_many_lines_keep_result_json_compact(tmp_path, monkeypatch):
    """Above LINES_IN_RESULT_MAX series the per-line records live in lines.csv only; lines.csv is the
    same whichever way it is built, and the report still draws from the thinned plot data."""
    from tlsnoise.pipeline import result as result_module
    from tlsnoise.report import outputs

    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=4))
    res = analyze_scan(sim.scan, seed=1)
    m = len(res.series.segments)
    small = outputs.write_outputs(res, tmp_path / "a", "s", ["x"], figures=False)
    monkeypatch.setattr(outputs, "LINES_IN_RESULT_MAX", m - 1)
    monkeypatch.setattr(result_module, "ALONG_MAX", 10)
    # the analysis computed its plot data with the default ALONG_MAX: drawn again with 10
    big = outputs.write_outputs(replace(res, plots=None), tmp_path / "b", "s", ["x"], figures=True)
    a = json.loads(small["result"].read_text())
    b = json.loads(big["result"].read_text())
    assert len(a["lines"]) == m and b["lines"] == [] and b["lines_file"] == "lines.csv"
    assert len(b["plots"]["along_scan"]["column"]) == 10 and len(a["plots"]["along_scan"]["column"]) == m
    assert a["summary"] == b["summary"] and a["model"] == b["model"]
    assert small["lines"].read_bytes() == big["lines"].read_bytes()
    rows = small["lines"].read_text().splitlines()
    assert len(rows) == 1 + 3 * m
    # the column-wise writer gives the per-line records of result.json, row for row
    first = dict(zip(rows[0].split(","), rows[1].split(","), strict=True))
    ln = a["lines"][0]
    assert [int(first["column"]), int(first["n"]), first["channel"]] == [ln["column"], ln["n"], "r"]
    assert float(first["R_fn_tot"]) == ln["channels"]["r"]["paper"]["R_fn_tot"]
    assert float(first["H"]) == ln["channels"]["r"]["joint_wn_fgn"]["H"]
    jf = ln["channels"]["r"]["joint_wn_fgn"]
    assert float(first["R_model_corrected"]) == pytest.approx(jf["R_model_corrected"], rel=1e-12)
    # the correction subtracts the bias of the line's length class (clipped to 0..100 %)
    lb = res.line_bias("r")
    k = int(lb.classes([ln["n"]])[0])
    assert jf["R_model_corrected"] == pytest.approx(min(100.0, max(0.0, jf["R_model"] - 100 * lb.R[k])))
    assert big["report"].is_file()
    # blocks of the csv writer do not change it
    import io

    buf = io.StringIO()
    outputs.write_lines_csv(res, buf, block=7)
    assert buf.getvalue() == small["lines"].read_text()


def test_a_target_characterised_for_its_summary_only_reports_the_same_means():
    """The targets after the first (analyze_targets) are characterised on at most max_series
    series, evenly spread, with only the fits their summary reports: the same means as the full
    characterisation of those series, and the sample recorded."""
    from tlsnoise.extraction.target import Points
    from tlsnoise.pipeline.analysis import analyze_points
    from tlsnoise.scan import summarize

    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=5))
    pts = Points.from_mask(sim.scan, sim.scan.valid)
    info = summarize(sim.scan)
    full = analyze_points(pts, info, sim.scan.meta, seed=1, sources=False, pooled=False)
    n = len(full.series.segments)
    k = n // 3
    light = analyze_points(
        pts, info, sim.scan.meta, seed=1, sources=False, pooled=False, max_series=k, summary_only=True
    )
    assert light.options["series_sample"] == {"n_series": n, "n_characterised": k, "method": "systematic"}
    assert light.plots is None and set(light.noise.channels["r"].models.fits) == {"wn+fgn"}
    pick = np.unique(np.linspace(0, n - 1, k).round().astype(int))
    sampled = analyze_points(pts, info, sim.scan.meta, seed=1, sources=False, pooled=False, max_series=k)
    assert [s.column for s in sampled.series.segments] == [full.series.segments[i].column for i in pick]
    a, b = light.target_summary("t"), sampled.target_summary("t")
    assert a["n_series"] == n and a["n_series_characterised"] == k
    assert a["residual_statistics"] == b["residual_statistics"] and a["residual_r_c"] == b["residual_r_c"]
    # the means the summary reports are those of residual_summary() (the same aggregates)
    s = sampled.residual_summary()
    for c in ("r", "phi", "lam"):
        for q in ("R_fn_tot", "fc_hz", "H", "R_joint", "sigma"):
            assert b["residual_statistics"][c][q] == s[c][q]["mean"]
