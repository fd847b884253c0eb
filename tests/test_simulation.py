from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import expect_error, run_cli
from tlsnoise.errors import TlsnoiseError
from tlsnoise.io import read_scans
from tlsnoise.noise.acvf import fgn_acvf, hosking_acvf
from tlsnoise.presets import get_preset
from tlsnoise.simulation import (
    ChannelNoise,
    PanelScenario,
    fgn,
    powerlaw_noise,
    simulate_panel,
    write_simulation,
)

ARCSEC = math.pi / 180 / 3600


def noiseless(**kw) -> PanelScenario:
    z = {c: ChannelNoise(0.0) for c in ("r", "phi", "lam")}
    return PanelScenario(noise=z, **kw)


@pytest.mark.parametrize(("yaw", "pitch"), [(0.0, 0.0), (30.0, 0.0), (10.0, -20.0)])
def test_noiseless_points_on_true_panel(yaw, pitch):
    sim = simulate_panel(noiseless(yaw=math.radians(yaw), pitch=math.radians(pitch)))
    n = np.array(sim.truth["plane"]["normal"])
    d = sim.truth["plane"]["d"]
    p = sim.scan.points()
    assert np.abs(p @ n - d).max() < 1e-12
    c = np.array(sim.truth["panel_axes"]["centre"])
    u, v = (np.array(sim.truth["panel_axes"][k]) for k in "uv")
    assert np.abs((p - c) @ u).max() <= 0.25 + 1e-12
    assert np.abs((p - c) @ v).max() <= 0.25 + 1e-12
    assert np.linalg.norm(n) == pytest.approx(1.0)


@pytest.mark.parametrize("preset", ["EH", "SH", "H"])
def test_grid_follows_angular_step(preset):
    sim = simulate_panel(noiseless(preset=preset, width=0.4, height=0.3))
    step = 2 * math.pi * 14 / get_preset(preset).f_laser_hz
    assert sim.truth["grid"]["step_rad"] == pytest.approx(step)
    # lines over the panel: its angular width / step (facing the scanner at 5 m)
    lines_on_panel = sim.scan.valid.any(axis=1).sum()
    expect_cols = 2 * math.atan(0.2 / 5.0) / step
    assert abs(lines_on_panel - expect_cols) <= 1.5
    rows_on_panel = sim.scan.valid.sum(axis=1).max()
    expect_rows = 2 * math.atan(0.15 / 5.0) / step
    assert abs(rows_on_panel - expect_rows) <= 1.5
    v, h = sim.scan.angular_steps()
    assert v == pytest.approx(step, rel=1e-6) and h == pytest.approx(step, rel=1e-6)


def test_noisy_points_within_noise():
    sc = PanelScenario(preset="H", seed=4)
    sim = simulate_panel(sc)
    n = np.array(sim.truth["plane"]["normal"])
    e = sim.scan.points() @ n - sim.truth["plane"]["d"]
    # facing the scanner the orthogonal residual is essentially the range noise (0.3 mm)
    assert np.std(e) == pytest.approx(0.3e-3, rel=0.1)
    assert np.abs(e).max() < 6 * 0.3e-3


def test_noise_channels_have_requested_sd():
    sc = PanelScenario(preset="SH", seed=5)
    sim = simulate_panel(sc)
    for c, nz in sc.noise.items():
        assert np.std(sim.noise[c]) == pytest.approx(nz.sigma, rel=0.1)


def test_same_seed_same_bytes(tmp_path):
    sc = PanelScenario(preset="H", outlier_radius=0.05, seed=9, rho_phi_lam=0.5)
    a = write_simulation(simulate_panel(sc), tmp_path / "a")
    b = write_simulation(simulate_panel(sc), tmp_path / "b")
    assert a["ptx"].read_bytes() == b["ptx"].read_bytes()
    assert a["npz"].read_bytes() == b["npz"].read_bytes()
    ta = a["truth"].read_text().replace('"a.', '"x.')
    tb = b["truth"].read_text().replace('"b.', '"x.')
    assert ta == tb
    c = write_simulation(simulate_panel(PanelScenario(preset="H", seed=10)), tmp_path / "c")
    assert c["ptx"].read_bytes() != a["ptx"].read_bytes()


def test_written_scan_reads_back(tmp_path):
    sim = simulate_panel(PanelScenario(preset="H", outlier_radius=0.05, seed=1))
    paths = write_simulation(sim, tmp_path / "s")
    (scan,) = read_scans(paths["ptx"])
    assert scan.shape == sim.scan.shape
    np.testing.assert_array_equal(scan.valid, sim.scan.valid)
    assert np.abs(scan.xyz - sim.scan.xyz).max() <= 5e-7 + 1e-12
    z = np.load(paths["npz"])
    np.testing.assert_array_equal(z["outlier"], sim.outlier)
    assert sim.truth["n_outliers"] == int(z["outlier"].sum()) > 0


def sample_acvf(x: np.ndarray, maxlag: int) -> np.ndarray:
    """Per-series acvf about the known zero mean, lags 0..maxlag, shape (n_series, maxlag+1)."""
    n = x.shape[-1]
    return np.stack([np.sum(x[:, : n - k] * x[:, k:], axis=1) / (n - k) for k in range(maxlag + 1)], axis=1)


@pytest.mark.parametrize("H", [0.3, 0.7, 0.95])
def test_fgn_autocovariance(H):
    x = fgn(H, 256, 4000, np.random.default_rng(7))
    est = sample_acvf(x, 5)
    mean = est.mean(axis=0)
    se = est.std(axis=0, ddof=1) / math.sqrt(est.shape[0])
    theory = fgn_acvf(H, np.arange(6))
    assert np.all(np.abs(mean - theory) < 4 * se), (mean, theory, se)


def test_powerlaw_autocovariance():
    d = 0.3
    x = powerlaw_noise(d, 256, 4000, np.random.default_rng(8))
    est = sample_acvf(x, 5)
    mean = est.mean(axis=0)
    se = est.std(axis=0, ddof=1) / math.sqrt(est.shape[0])
    g = hosking_acvf(d, 6)
    assert np.all(np.abs(mean - g / g[0]) < 4 * se)


def test_flicker_filter_variance():
    x = powerlaw_noise(0.5, 200, 4000, np.random.default_rng(9))
    # scaled so that the mean variance over the series is one
    assert np.mean(x * x) == pytest.approx(1.0, abs=0.05)
    assert x[:, 0].var() < x[:, -1].var()  # non-stationary: variance grows


def test_correlated_fn_parts():
    nz = {
        "r": ChannelNoise(0.0),
        "phi": ChannelNoise(1e-5, 1.0, 0.8),
        "lam": ChannelNoise(1e-5, 1.0, 0.8),
    }
    sim = simulate_panel(PanelScenario(preset="SH", noise=nz, rho_phi_lam=0.7, seed=3))
    a, b = sim.noise["phi"].ravel(), sim.noise["lam"].ravel()
    assert np.corrcoef(a, b)[0, 1] == pytest.approx(0.7, abs=0.03)


def test_invalid_scenarios():
    with pytest.raises(TlsnoiseError, match="distance"):
        simulate_panel(PanelScenario(distance=-1))
    with pytest.raises(TlsnoiseError, match="same FN model"):
        nz = {
            "r": ChannelNoise(0.0),
            "phi": ChannelNoise(1e-5, 0.5, 0.8),
            "lam": ChannelNoise(1e-5, 0.5, 0.9),
        }
        simulate_panel(PanelScenario(noise=nz, rho_phi_lam=0.5))
    with pytest.raises(TlsnoiseError, match="unknown preset"):
        simulate_panel(PanelScenario(preset="XX"))


def test_continuous_flicker_is_one_process_in_time():
    """Cell (j, i) is sample j * P + i of one fGn: the correlation of the same row in neighbouring
    lines is the fGn's at lag P, within a line at lag 1 (averaged over seeded repetitions; the
    tolerance is 4 standard errors of that mean)."""
    from tlsnoise.noise.acvf import fgn_acvf
    from tlsnoise.simulation.panel import continuous_flicker

    H, P, n_cols, n_rows = 0.9, 40, 60, 16
    across, within = [], []
    for seed in range(60):
        x = continuous_flicker(H, None, n_cols, n_rows, P, np.random.default_rng(seed))
        assert x.shape == (n_cols, n_rows)
        across.append(np.mean(x[1:] * x[:-1]))
        within.append(np.mean(x[:, 1:] * x[:, :-1]))
    for vals, lag in ((across, P), (within, 1)):
        m, se = np.mean(vals), np.std(vals, ddof=1) / np.sqrt(len(vals))
        assert abs(m - fgn_acvf(H, lag)) < 4 * se + 0.01, (lag, m, fgn_acvf(H, lag), se)
    # the simulator records its time model
    sc = PanelScenario(preset="H", width=0.3, height=0.3, seed=3)
    ind = simulate_panel(sc)
    assert ind.truth["time"]["model"] == "lines_independent"
    con = simulate_panel(PanelScenario(preset="H", width=0.3, height=0.3, seed=3, time_model="continuous"))
    t = con.truth["time"]
    assert t["model"] == "continuous" and t["T_line_s"] == pytest.approx(1 / 14)
    assert t["samples_per_line"] == round(136719 / 14)


def test_simulate_cli_time_option(tmp_path):
    res = run_cli(
        "simulate",
        "--out",
        str(tmp_path / "c"),
        "--preset",
        "H",
        "--width",
        "0.2",
        "--height",
        "0.2",
        "--time",
        "continuous",
    )
    assert res.returncode == 0, res.stderr
    truth = json.loads((tmp_path / "c.truth.json").read_text())
    assert truth["scenario"]["time_model"] == "continuous" and truth["time"]["model"] == "continuous"
    expect_error(run_cli("simulate", "--out", str(tmp_path / "d"), "--time", "sometimes"), "--time")
