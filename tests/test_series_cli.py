from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from tlsnoise.errors import TlsnoiseError
from tlsnoise.io.series import read_series
from tlsnoise.simulation import fgn


@pytest.fixture
def series_file(tmp_path):
    rng = np.random.default_rng(1)
    n = 1000
    fn = fgn(0.9, n, 3, rng)
    r = 3e-4 * (np.sqrt(0.6) * fn[0] + np.sqrt(0.4) * rng.standard_normal(n))
    phi = 1e-5 * (np.sqrt(0.6) * fn[1] + np.sqrt(0.4) * rng.standard_normal(n))
    lam = 0.5 * phi + 1e-5 * rng.standard_normal(n)
    p = tmp_path / "res.csv"
    np.savetxt(p, np.c_[r, phi, lam], delimiter=",", header="r,phi,lam", comments="")
    return p


KEYS = {
    "paper": {
        "R_fn_tot",
        "fc_cycles_per_sample",
        "fc_rad_per_sample",
        "fc_hz",
        "alpha_raw",
        "flags",
    },
    "joint_wn_fgn": {"H", "H_se", "R_fn_tot", "R_se", "sigma2_wn", "sigma2_fn", "aic", "bic"},
    "joint_wn_powerlaw": {"d", "d_se", "R_fn_tot", "R_se"},
    "whittle_fgn": {"H", "H_se"},
    "whittle_powerlaw": {"d", "alpha", "d_se"},
}


def test_series_json(series_file):
    res = run_cli("series", str(series_file), "--preset", "SH", "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out["channels"]) == {"r", "phi", "lam"}
    for ch in out["channels"].values():
        assert ch["n"] == 1000
        for block, keys in KEYS.items():
            assert keys <= set(ch[block]), (block, set(ch[block]))
        assert ch["best_model"] in {"wn", "fgn", "powerlaw", "wn+fgn", "wn+powerlaw"}
        assert ch["paper"]["fc_hz"] == pytest.approx(ch["paper"]["fc_cycles_per_sample"] * 273438)
        assert 0 <= ch["paper"]["R_fn_tot"] <= 100
    cross = out["cross"]
    assert {"r_c", "sigma2", "corr0"} <= set(cross) and out["r_c"] == cross["r_c"]
    assert out["n"] == 1000
    assert cross["corr0"] == pytest.approx(0.5 / np.sqrt(0.25 + 1.0), abs=0.1)


def test_series_human_and_npy(tmp_path, series_file):
    res = run_cli("series", str(series_file))
    assert res.returncode == 0
    assert "[phi]" in res.stdout and "R_FN/tot" in res.stdout and "r_c" in res.stdout
    data = np.loadtxt(series_file, delimiter=",", skiprows=1)
    p = tmp_path / "s.npy"
    np.save(p, data)
    a = json.loads(run_cli("series", str(p), "--json").stdout)
    b = json.loads(run_cli("series", str(series_file), "--json").stdout)
    assert a["channels"]["r"]["joint_wn_fgn"]["H"] == pytest.approx(
        b["channels"]["r"]["joint_wn_fgn"]["H"], rel=1e-12
    )
    assert a["channels"]["r"]["paper"]["fc_hz"] is None


def test_read_series_headerless_and_errors(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("1 2\n3 4\n5 6\n")
    cols = read_series(p)
    assert list(cols) == ["c1", "c2"] and cols["c2"].tolist() == [2, 4, 6]
    p.write_text("a;b\n1;2\n3;inf\n")
    with pytest.raises(TlsnoiseError, match="infinite value") as ei:
        read_series(p)
    assert ei.value.line == 3 and ei.value.field == "b"
    p.write_text("a;b\n1;2\n3;nan\n")  # nan: a missing sample
    assert np.isnan(read_series(p)["b"][1])
    p.write_text("a,b\n1,2\n3\n")
    with pytest.raises(TlsnoiseError, match="expected 2 values") as ei:
        read_series(p)
    assert ei.value.line == 3
    p.write_text("a,b\n1,x\n")
    with pytest.raises(TlsnoiseError, match="not a number"):
        read_series(p)


def test_series_cli_errors(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("r,phi\n1,2\n3,inf\n")
    res = run_cli("series", str(p))
    assert res.returncode == 2 and "line 3" in res.stderr and "'phi'" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    res = run_cli("series", str(p), "--preset", "QQ")
    assert res.returncode == 2


def test_series_json_has_the_layout_of_a_line_of_result_json(series_file, tmp_path):
    """The same keys, at every level, as one entry of result.json's "lines" (less the position keys;
    plus the file, f_laser, and the series' adequacy verdict and profile bounds)."""
    from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

    ptx = write_simulation(simulate_panel(PanelScenario(width=0.2, height=0.2, seed=1)), tmp_path / "p")[
        "ptx"
    ]
    res = run_cli(
        "analyze", str(ptx), "--out", str(tmp_path / "o"), "--quiet", "--no-report", "--min-length", "64"
    )
    assert res.returncode == 0, res.stderr
    line = json.loads((tmp_path / "o" / "result.json").read_text())["lines"][0]
    out = json.loads(run_cli("series", str(series_file), "--json").stdout)

    def keys(d, prefix=""):
        ks = set()
        for k, v in d.items():
            ks.add(prefix + k)
            if isinstance(v, dict):
                ks |= keys(v, prefix + k + ".")
        return ks

    position = {"column", "segment", "row_start", "row_stop", "n_missing"}
    assert keys({k: v for k, v in line.items() if k not in position}) == keys(
        # beyond a line: the file, f_laser, and the per-series verdict and bounds
        # beyond a line: also the missing samples per channel (a line counts them once)
        {k: v for k, v in out.items() if k not in ("file", "f_laser_hz", "adequacy", "bounds", "n_missing")}
    )
