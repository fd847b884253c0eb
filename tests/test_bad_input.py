"""The catalogue of bad inputs through the CLI: exit code 2, one clear line, no traceback, nothing written."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli, shared_file
from tlsnoise.io import write_ptx
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

HEADER = ["2", "2", "0 0 0", "1 0 0", "0 1 0", "0 0 1", "1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
POINTS = ["5 0.1 0.2 0.5", "5 0.1 0.3 0.5", "5 0.2 0.2 0.5", "5 0.2 0.3 0.5"]


def expect_error(res, *needles: str) -> str:
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("tlsnoise: error: ")
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def ptx(tmp_path: Path, lines: list[str], name: str = "bad.ptx") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def analyze(tmp_path: Path, scan: Path, *extra: str):
    out = tmp_path / "out"
    res = run_cli("analyze", str(scan), "--out", str(out), "--quiet", *extra)
    return res, out


@pytest.mark.parametrize(
    ("lines", "needles"),
    [
        ([], ("empty file",)),
        (HEADER[:5], ("line 6", "ends inside a PTX header")),
        ([*HEADER, POINTS[0], "5 0.1", *POINTS[2:]], ("line 12", "expected 4 or 7 values")),
        ([*HEADER, *POINTS[:3]], ("line 14", "file ends after 3 of 4 point lines")),
        ([*HEADER, *POINTS, POINTS[0]], ("line 15", "number of columns")),
        ([*HEADER, *POINTS[:2], "5 abc 0.2 0.5", POINTS[3]], ("line 13", "not a number")),
        ([*HEADER, *POINTS[:2], "5 nan 0.2 0.5", POINTS[3]], ("line 13", "not finite")),
        ([*HEADER, *POINTS[:2], "5 inf 0.2 0.5", POINTS[3]], ("line 13", "not finite")),
        (["x", *HEADER[1:], *POINTS], ("line 1", "number of columns")),
    ],
)
def test_malformed_ptx(tmp_path, lines, needles):
    p = tmp_path / "bad.ptx"
    p.write_text("\n".join(lines) + ("\n" if lines else ""))
    res, out = analyze(tmp_path, p)
    expect_error(res, str(p), *needles)
    assert not out.exists()


def test_all_zero_scan(tmp_path):
    p = ptx(tmp_path, [*HEADER, *(["0 0 0 0.5"] * 4)])
    res, out = analyze(tmp_path, p)
    expect_error(res, "no valid point")
    assert not out.exists()


def test_e57_without_grid(tmp_path):
    res, out = analyze(tmp_path, shared_file("tiny_spherical.e57"))
    expect_error(res, "no scan-line structure", "rowIndex")
    assert not out.exists()


def test_las_without_gps_time(tmp_path):
    laspy = pytest.importorskip("laspy")
    hdr = laspy.LasHeader(point_format=0, version="1.2")
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = np.ones(5), np.arange(5.0), np.zeros(5)
    p = tmp_path / "a.las"
    las.write(str(p))
    res, out = analyze(tmp_path, p)
    expect_error(res, "gps_time")
    assert not out.exists()


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("panel")
    sim = simulate_panel(PanelScenario(preset="SH", width=0.15, height=0.3, seed=1))
    return write_simulation(sim, tmp / "p")["ptx"], sim


def test_empty_region(tmp_path, panel):
    res, out = analyze(tmp_path, panel[0], "--box=10:11,0:1,0:1")
    expect_error(res, "region of interest holds no valid point")
    assert not out.exists()


def test_not_a_plane(tmp_path, panel):
    _, sim = panel
    s = sim.scan.subset()  # a copy: the fixture is shared
    rng = np.random.default_rng(0)
    s.xyz[s.valid] = rng.uniform(-1, 1, (s.n_valid, 3)) * [0.5, 0.3, 0.3] + [5.5, 0, 0]
    p = tmp_path / "clutter.ptx"
    write_ptx(p, s)
    res, out = analyze(tmp_path, p)
    expect_error(res, "LMedS breaks down", "tighter region")
    assert not out.exists()


def test_lines_too_short(tmp_path):
    sim = simulate_panel(PanelScenario(preset="H", width=0.3, height=0.05, seed=2))
    p = write_simulation(sim, tmp_path / "short")["ptx"]
    res, out = analyze(tmp_path, p)
    expect_error(res, "no residual series of at least 128 samples", "--min-length")
    assert not out.exists()


def test_constant_and_nan_series(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("r,phi\n" + "".join(f"{math.sin(i)},1.0\n" for i in range(50)))
    expect_error(run_cli("series", str(p)), "'phi'", "constant")
    p.write_text(
        "r,phi\n" + "".join(f"{math.sin(i)},{math.cos(i) if i != 7 else 'nan'}\n" for i in range(50))
    )
    expect_error(run_cli("series", str(p)), "line 9", "'phi'", "non-finite")


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, panel):
    tmp = tmp_path_factory.mktemp("model")
    res = run_cli("analyze", str(panel[0]), "--out", str(tmp / "a"), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    return tmp / "a" / "model.json"


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (lambda d: d.update(schema="tlsnoise.model/9"), ("schema", "tlsnoise.model/1")),
        (lambda d: d["channels"]["r"].update(sigma=-1e-4), ("channels.r.sigma", "must lie in")),
        (lambda d: d["channels"]["phi"].update(R=1.5), ("channels.phi.R", "<= 1.0")),
        (lambda d: d["channels"]["lam"].pop("H"), ("channels.lam.H",)),
    ],
)
def test_bad_model_file(tmp_path, model_file, edit, needles):
    d = json.loads(model_file.read_text())
    edit(d)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "v.npz"
    expect_error(run_cli("vcm", str(p), "--n", "10", "--out", str(out)), str(p), *needles)
    assert not out.exists()


def test_model_file_not_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"schema": "tlsnoise.model/1",\n "channels": {')
    expect_error(
        run_cli("vcm", str(p), "--n", "10", "--out", str(tmp_path / "v.npz")), "not valid JSON", "line 2"
    )


def test_vcm_not_positive_definite(tmp_path, model_file):
    d = json.loads(model_file.read_text())
    s_phi, s_lam = d["channels"]["phi"]["sigma"], d["channels"]["lam"]["sigma"]
    d["cross"] = {"sigma2_phi_lam": 3 * s_phi * s_lam, "r_c": 0.9}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "v.npz"
    expect_error(
        run_cli("vcm", str(p), "--n", "20", "--out", str(out)), "not positive definite", "--shrink-cross"
    )
    assert not out.exists()
    ok = run_cli("vcm", str(p), "--n", "20", "--out", str(out), "--shrink-cross", "0.01")
    assert ok.returncode == 0, ok.stderr


def test_epochs_with_different_regions(tmp_path, panel, model_file):
    _, sim = panel
    part = sim.scan.subset(cols=slice(0, sim.scan.n_cols // 3))
    p2 = tmp_path / "part.ptx"
    write_ptx(p2, part)
    res = run_cli("deform", str(panel[0]), str(p2), "--model", str(model_file))
    expect_error(res, "do not cover the same region")


def test_unknown_option_values(tmp_path, panel):
    expect_error(run_cli("analyze", str(panel[0]), "--out", str(tmp_path / "o"), "--cols", "5"), "LOW:HIGH")
    expect_error(
        run_cli("analyze", str(panel[0]), "--out", str(tmp_path / "o"), "--preset", "ZZ"), "unknown preset"
    )
    assert not (tmp_path / "o").exists()


def test_noise_values_are_finite_in_simulator_options(tmp_path):
    res = run_cli("simulate", "--out", str(tmp_path / "s"), "--R-range", "1.5")
    expect_error(res, "R must lie in [0, 1]")
    assert not (tmp_path / "s.ptx").exists()
