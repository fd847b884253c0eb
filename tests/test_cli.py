from __future__ import annotations

import json

import pytest

from conftest import run_cli, shared_file


def test_info_json_on_real_e57():
    p = shared_file("pumpAVisualReferenceImage.e57")
    res = run_cli("info", str(p), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)["scans"][0]
    assert (info["n_cols"], info["n_rows"], info["n_valid"]) == (345, 1074, 155_201)


def test_simulate_then_info(tmp_path):
    res = run_cli(
        "simulate",
        "--out",
        str(tmp_path / "s"),
        "--preset",
        "H",
        "--seed",
        "3",
        "--outlier-radius",
        "0.05",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    truth = json.loads(res.stdout)
    assert (tmp_path / "s.ptx").is_file() and (tmp_path / "s.truth.json").is_file()
    assert truth["n_outliers"] > 0
    res = run_cli("info", str(tmp_path / "s.ptx"), "--json")
    info = json.loads(res.stdout)["scans"][0]
    assert info["likely_preset"] == "H"
    assert info["n_valid"] == truth["n_valid"]
    human = run_cli("info", str(tmp_path / "s.ptx"))
    assert "likely preset: H" in human.stdout


def test_demo(tmp_path):
    res = run_cli("demo", "--out", str(tmp_path / "demo"))
    assert res.returncode == 0, res.stderr
    assert "tlsnoise demo" in res.stdout
    result = json.loads((tmp_path / "demo" / "result.json").read_text())
    assert result["scan"]["likely_preset"] == "SH"
    assert result["plane"]["n_outliers"] >= result["truth"]["n_outliers"] * 0.95
    assert len(result["lines"]) == result["series"]["n_segments"] > 100
    for c in ("r", "phi", "lam"):
        assert 0 < result["summary"][c]["R_fn_tot"]["mean"] < 100
    assert "paper R_FN/tot" in res.stdout


@pytest.mark.parametrize(
    ("content", "name", "needle"),
    [
        ("", "empty.ptx", "empty file"),
        ("3\n4\n0 0 0\n", "trunc.ptx", "line 4"),
        ("x y z\n", "bad.foo", "unknown file extension"),
        ("not an e57", "bad.e57", "not a readable E57"),
        ("not a las", "bad.las", "not a readable LAS"),
    ],
)
def test_error_cases(tmp_path, content, name, needle):
    p = tmp_path / name
    p.write_text(content)
    res = run_cli("info", str(p))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("tlsnoise: error: ") and str(p) in lines[0] and needle in lines[0]
    assert "Traceback" not in res.stderr
    debug = run_cli("--debug", "info", str(p))
    assert debug.returncode == 2 and "Traceback" in debug.stderr


def test_missing_file_and_bad_option(tmp_path):
    res = run_cli("info", str(tmp_path / "nope.ptx"))
    assert res.returncode == 2 and "no such file" in res.stderr
    res = run_cli("simulate", "--out", str(tmp_path / "x"), "--distance", "-3")
    assert res.returncode == 2 and "distance" in res.stderr
    assert not (tmp_path / "x.ptx").exists()
    res = run_cli("simulate")
    assert res.returncode == 2 and "--out" in res.stderr
