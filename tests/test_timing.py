"""The time of every point: t = line * T_line + row / f_laser, T_line from the option, the file's time
stamps, the preset's mirror speed or the angular step; recorded in result.json."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import expect_error, run_cli
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.timing import line_period_from_stamps, line_timing, point_times
from tlsnoise.pipeline.analysis import analyze_scan
from tlsnoise.pipeline.options import AnalysisOptions
from tlsnoise.presets import angular_step, get_preset
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

F = 273438.0  # SH


def test_formula_and_the_order_of_the_sources():
    cols, rows = np.array([0, 0, 3]), np.array([0, 5, 7])
    assert point_times(cols, rows, 0.1, 1000.0) == pytest.approx([0.0, 0.005, 0.307], abs=1e-15)
    stamps = 100.0 + np.arange(4)[:, None] * 0.08 + np.arange(6)[None, :] / F  # 0.08 s per line
    step = angular_step(F, 14.0)
    # the option first, then the stamps, the preset, the angular step
    t = line_timing(F, line_period=0.05, preset="SH", vertical_step=step, stamps=stamps)
    assert (t.T_line_s, t.source) == (0.05, "option")
    assert any("differs from the file's time stamps" in n for n in t.notes)
    t = line_timing(F, preset="SH", vertical_step=step, stamps=stamps)
    assert t.source == "time_stamps" and t.T_line_s == pytest.approx(0.08, rel=1e-9)
    t = line_timing(F, preset="SH", vertical_step=step)
    assert (t.T_line_s, t.source, t.notes) == (1 / 14, "preset", ())
    t = line_timing(F, vertical_step=step)
    assert t.source == "angular_step" and t.T_line_s == pytest.approx(1 / 14, rel=1e-12)
    t = line_timing(None, vertical_step=step)
    assert t.source == "unknown" and t.T_line_s is None and not t.known and "--line-period" in t.notes[0]
    # the preset agreeing with the stamps within 5 %: no note
    stamps14 = np.arange(3)[:, None] / 14.0 + np.arange(4)[None, :] / F
    t = line_timing(F, line_period=1 / 14 * 1.04, stamps=stamps14)
    assert t.notes == ()
    # the points' times are the stamps where the file has them, from the scan's first stamp
    assert t.times(np.array([1]), np.array([2]), stamps14 + 7.0) == pytest.approx([1 / 14 + 2 / F])


def test_line_period_from_stamps_with_gaps():
    ts = np.arange(5)[:, None] * 0.25 + np.arange(8)[None, :] * 1e-3
    ts[1, :4] = np.nan  # a line half without returns
    ts[3] = np.nan  # a line without any
    assert line_period_from_stamps(ts) == pytest.approx(0.25)
    assert line_period_from_stamps(ts[:1]) is None
    assert line_period_from_stamps(np.full((3, 3), np.nan)) is None


@pytest.mark.parametrize("bad", [0.0, -1.0, math.inf, math.nan, 1e5, True])
def test_line_period_is_validated(bad):
    with pytest.raises(TlsnoiseError) as e:
        AnalysisOptions(line_period=bad)
    assert e.value.field == "line_period"


def test_time_stamps_of_the_file_are_used():
    """A scan with per-cell stamps (as E57 timeStamp, LAS gps_time) at 0.09 s per line: the result's
    time is the stamps', not the preset's 1/14 s, and the disagreement is noted."""
    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=4))
    scan = sim.scan
    n_cols, n_rows = scan.shape
    scan.meta.time_stamps = 5000.0 + np.arange(n_cols)[:, None] * 0.09 + np.arange(n_rows)[None, :] / F
    opts = AnalysisOptions(preset="SH")
    doc = analyze_scan(scan, **opts.pipeline_kwargs()).to_dict()["time"]
    assert doc["T_line_source"] == "time_stamps" and doc["time_stamps"] is True
    assert doc["T_line_s"] == pytest.approx(0.09, rel=1e-9)
    assert doc["formula"] == "file time stamps"
    # the region's points: its first and last cells, from the scan's first stamp
    a = analyze_scan(scan, **opts.pipeline_kwargs())
    c, r = a.plane.cols, a.plane.rows
    first = float(np.min(c * 0.09 + r / F))
    assert doc["first_s"] == pytest.approx(first, abs=1e-9)
    assert doc["span_s"] == pytest.approx(float(np.max(c * 0.09 + r / F)) - first, abs=1e-9)


def test_result_json_records_the_time(tmp_path):
    p = write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=5)), tmp_path / "s"
    )["ptx"]
    res = run_cli("analyze", str(p), "--out", str(tmp_path / "o"), "--preset", "SH", "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    d = json.loads((tmp_path / "o" / "result.json").read_text())
    t = d["time"]
    assert t["T_line_source"] == "preset" and t["T_line_s"] == pytest.approx(
        1 / get_preset("SH").mirror_rev_per_s
    )
    assert t["formula"] == "t = line * T_line + row / f_laser" and t["f_laser_hz"] == F
    assert t["span_s"] > 0 and d["options"]["line_period"] is None
    m = json.loads((tmp_path / "o" / "model.json").read_text())["across_lines"]
    assert m["time_model"] == "lines_independent" and m["T_line_s"] == t["T_line_s"]
    assert m["T_line_source"] == "preset"
    res = run_cli(
        "analyze",
        str(p),
        "--out",
        str(tmp_path / "o2"),
        "--f-laser",
        "273438",
        "--line-period",
        "0.1",
        "--quiet",
        "--no-report",
    )
    assert res.returncode == 0, res.stderr
    d2 = json.loads((tmp_path / "o2" / "result.json").read_text())
    assert (d2["time"]["T_line_s"], d2["time"]["T_line_source"], d2["options"]["line_period"]) == (
        0.1,
        "option",
        0.1,
    )
    # the span is (lines spanned) x T_line + (rows spanned) / f_laser: the line term dominates
    assert d2["time"]["span_s"] == pytest.approx(t["span_s"] * 0.1 * 14, rel=0.01)
    expect_error(
        run_cli("analyze", str(p), "--out", str(tmp_path / "o3"), "--line-period", "-1"), "line-period"
    )
