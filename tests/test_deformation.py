"""Weighted adjustment and the deformation test on simulated epochs with known truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli
from tlsnoise.adjustment.deformation import compare_epochs, congruence_test
from tlsnoise.adjustment.weighted import weighted_plane_fit
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.roi import Region
from tlsnoise.model.stochastic import ChannelModel, StochasticModel
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation
from tlsnoise.units import ARCSEC

CORRELATED = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC),
    "lam": ChannelNoise(2 * ARCSEC),
}
WHITE = {"r": ChannelNoise(0.3e-3), "phi": ChannelNoise(2 * ARCSEC), "lam": ChannelNoise(2 * ARCSEC)}
MODEL = StochasticModel(
    {
        "r": ChannelModel(0.3e-3, 0.6, 0.95),
        "phi": ChannelModel(2 * ARCSEC, 0.0, 0.5),
        "lam": ChannelModel(2 * ARCSEC, 0.0, 0.5),
    }
)
SMALL = {"preset": "SH", "width": 0.05, "height": 0.25}


def epoch(seed: int, noise=CORRELATED, distance: float = 5.0):
    return simulate_panel(PanelScenario(noise=noise, distance=distance, seed=seed, **SMALL)).scan


def test_congruence_test_exact_case():
    cov = np.diag([1.0, 1.0, 0.0, 4.0])  # rank 3, null direction (0, 0, 1, 0) = the normal
    x1 = np.array([0.0, 0.0, 1.0, 5.0])
    x2 = np.array([0.3, -0.4, 1.0, 5.0 + 2.0])
    t = congruence_test(x1, cov, x2, cov, alpha=0.05)
    assert t["df"] == 3
    assert t["T"] == pytest.approx((0.3**2 + 0.4**2) / 2 + 2.0**2 / 8)
    assert t["k"] == pytest.approx(7.814727903251178)
    assert t["reject"] is False


@pytest.mark.slow
def test_false_alarms_full_versus_diagonal():
    """No movement, correlated range noise (R = 0.6, H = 0.95, 0.3 mm): the diagonal model rejects H0
    far more often than alpha, the full VCM at about alpha (docs/validation_deformation.md: larger run)."""
    n_pairs = 40
    full = diag = 0
    for i in range(n_pairs):
        r = compare_epochs(epoch(2 * i), epoch(2 * i + 1), MODEL)
        full += r.full["reject"]
        diag += r.diagonal["reject"]
    assert diag / n_pairs >= 0.5
    assert full / n_pairs <= 0.1


def test_movement_is_detected():
    """A movement of 5 standard deviations of the full-VCM offset is detected."""
    sd = compare_epochs(epoch(900), epoch(901), MODEL).normal_offset["sd"]
    hits = 0
    for i in range(10):
        r = compare_epochs(epoch(1000 + 2 * i), epoch(1001 + 2 * i, distance=5.0 + 5 * sd), MODEL)
        hits += r.full["reject"]
        assert r.normal_offset["value"] == pytest.approx(5 * sd, abs=4 * r.normal_offset["sd"])
    assert hits >= 8


def test_precision_ratio():
    corr = weighted_plane_fit(epoch(5), MODEL)
    assert corr.ratio["d"] > 2 and corr.ratio["tilt"] > 2
    white = StochasticModel({c: ChannelModel(m.sigma, 0.0, 0.5) for c, m in MODEL.channels.items()})
    w = weighted_plane_fit(epoch(6, WHITE), white)
    assert w.ratio["d"] == pytest.approx(1.0, abs=1e-6) and w.ratio["tilt"] == pytest.approx(1.0, abs=1e-6)
    # with the full model, sigma0 stays near 1 on correlated noise
    assert corr.full.sigma0 == pytest.approx(1.0, abs=0.15)


def test_different_regions_are_refused():
    """Epoch 2 covers only the left third of the target: not the same region, so no test."""
    a = simulate_panel(PanelScenario(noise=CORRELATED, seed=1, preset="SH", width=0.3, height=0.2)).scan
    b = simulate_panel(PanelScenario(noise=CORRELATED, seed=2, preset="SH", width=0.3, height=0.2)).scan
    b = b.subset(cols=slice(0, b.n_cols // 3))
    with pytest.raises(TlsnoiseError, match="do not cover the same region"):
        compare_epochs(a, b, MODEL)


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ep")
    out = []
    for i, dist in enumerate((5.0, 5.0)):
        sim = simulate_panel(
            PanelScenario(noise=CORRELATED, distance=dist, seed=70 + i, preset="SH", width=0.1, height=0.3)
        )
        out.append(write_simulation(sim, tmp / f"e{i}")["ptx"])
    res = run_cli(
        "analyze", str(out[0]), "--out", str(tmp / "a0"), "--preset", "SH", "--quiet", "--no-report"
    )
    assert res.returncode == 0, res.stderr
    return out, tmp / "a0" / "model.json", tmp


def test_deform_cli(epochs):
    (e0, e1), model, _ = epochs
    res = run_cli("deform", str(e0), str(e1), "--model", str(model), "--json")
    d = json.loads(res.stdout)
    assert res.returncode == (1 if d["full"]["reject"] else 0), res.stderr  # exit 1: it moved
    for k in ("full", "diagonal"):
        assert {"T", "k", "df", "p", "reject"} <= set(d[k]) and d[k]["df"] == 3
    assert len(d["delta"]) == 4 and {"value", "sd"} <= set(d["normal_offset"])
    human = run_cli("deform", str(e0), str(e1), "--preset", "SH")  # models estimated from each epoch
    full_line = next(ln for ln in human.stdout.splitlines() if "fully populated VCM" in ln)
    assert human.returncode == (1 if "MOVED" in full_line else 0), human.stderr
    assert "no significant movement" in full_line or "MOVED" in full_line
    # estimation options with --model would have no effect: refused
    r = run_cli("deform", str(e0), str(e1), "--model", str(model), "--preset", "SH")
    assert r.returncode == 2 and "--preset" in r.stderr and "--model" in r.stderr


def test_deform_cli_predictive_and_known_model(epochs, tmp_path):
    """The default critical value carries the model's estimation uncertainty (wider than chi2);
    --known-model gives the chi-square test; a model holding the prior for the range says so."""
    (e0, e1), model, _ = epochs
    doc = json.loads(model.read_text())
    assert doc["estimation"]["names"][:1] == ["r.sigma"], doc["sources"]["r"]
    pred = json.loads(run_cli("deform", str(e0), str(e1), "--model", str(model), "--json").stdout)
    known = json.loads(
        run_cli("deform", str(e0), str(e1), "--model", str(model), "--json", "--known-model").stdout
    )
    assert pred["full"]["T"] == pytest.approx(known["full"]["T"], rel=1e-12)
    assert known["full"]["k"] == pytest.approx(7.8147, abs=1e-4) and "k_known_model" not in known["full"]
    assert pred["full"]["k_known_model"] == pytest.approx(known["full"]["k"])
    assert pred["full"]["k"] > known["full"]["k"]  # the model's uncertainty widens the acceptance region
    assert pred["model_uncertainty"]["parameters"][0] == doc["estimation"]["names"]
    assert pred["notes"] == [] or all("range" not in n for n in pred["notes"])
    human = run_cli("deform", str(e0), str(e1), "--model", str(model))
    assert "predictive, with the model's estimation uncertainty; chi2 would give k = 7.815" in human.stdout
    # the same model with the range noise at the prior (as analyze writes it when not identified)
    doc["sources"]["r"]["origin"] = {"sigma": "prior", "R": "prior", "H": "prior"}
    doc["sources"]["r"].update(R=0.0, H=0.5)
    doc["estimation"] = {"names": [], "cov": []}
    prior = tmp_path / "prior.json"
    prior.write_text(json.dumps(doc))
    r = run_cli("deform", str(e0), str(e1), "--model", str(prior))
    warn = next(ln for ln in r.stdout.splitlines() if ln.startswith("warning:"))
    assert f"holds the prior for r (white, {1e3 * doc['sources']['r']['sigma']:.3f} mm)" in warn
    assert "--model" in warn
    assert r.stdout.index("warning:") < r.stdout.index("fully populated VCM")  # the warning first


def test_adjust_and_vcm_cli(epochs, tmp_path):
    (e0, _), model, _ = epochs
    res = run_cli("adjust", str(e0), "--model", str(model), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["precision_ratio"]["d"] > 1
    r = run_cli("vcm", str(model), "--n", "50", "--out", str(tmp_path / "v.npz"))
    assert r.returncode == 0, r.stderr
    z = np.load(tmp_path / "v.npz")
    S = z["covariance"]
    assert S.shape == (150, 150) and np.allclose(S, S.T) and np.linalg.eigvalsh(S)[0] > 0
    assert list(z["channel_units"]) == ["m", "rad", "rad"] and "SI" in str(z["units"])
    assert 1e-9 < S[0, 0] < 1e-5 and S[50, 50] < 1e-8  # range variance in m^2, angles' in rad^2
    r = run_cli("vcm", str(model), "--n", "50", "--out", str(tmp_path / "v.mat"), "--ordering", "point")
    from scipy.io import loadmat

    assert loadmat(tmp_path / "v.mat")["covariance"].shape == (150, 150)
    r = run_cli("vcm", str(model), "--n", "10000", "--out", str(tmp_path / "big.npz"))
    assert r.returncode == 0 and "structured" in r.stdout
    assert np.load(tmp_path / "big.npz")["first_columns"].shape == (3, 3, 10000)


def test_bad_model_files(tmp_path, epochs):
    (e0, e1), model, _ = epochs
    doc = json.loads(model.read_text())
    bad = tmp_path / "bad.json"
    doc2 = dict(doc, schema="tlsnoise.model/0")
    bad.write_text(json.dumps(doc2))
    r = run_cli("vcm", str(bad), "--n", "10", "--out", str(tmp_path / "x.npz"))
    assert r.returncode == 2 and "schema" in r.stderr and not (tmp_path / "x.npz").exists()
    doc3 = json.loads(model.read_text())
    doc3["sources"]["phi"]["sigma"] = -1.0
    bad.write_text(json.dumps(doc3))
    r = run_cli("deform", str(e0), str(e1), "--model", str(bad))
    assert r.returncode == 2 and "sources.phi.sigma" in r.stderr
    doc4 = json.loads(model.read_text())
    doc4 = {
        "schema": "tlsnoise.model/1",
        "channels": doc4["sources"],
        "cross": {"sigma2_phi_lam": 1.0, "r_c": 0.9},
    }
    bad.write_text(json.dumps(doc4))
    r = run_cli("vcm", str(bad), "--n", "20", "--out", str(tmp_path / "y.npz"))
    assert r.returncode == 2 and "not positive definite" in r.stderr and "--shrink-cross" in r.stderr


def test_region_box_keeps_epochs_comparable(epochs):
    (e0, e1), model, _ = epochs
    r = run_cli("deform", str(e0), str(e1), "--model", str(model), "--box=0:10,-0.04:0.04,-0.1:0.1", "--json")
    assert r.returncode == 0, r.stderr
    assert (
        json.loads(r.stdout)["fits"][0]["n_points"]
        < json.loads(run_cli("deform", str(e0), str(e1), "--model", str(model), "--json").stdout)["fits"][0][
            "n_points"
        ]
    )


def test_region_type():
    assert Region(cols=(0, 5)).to_dict()["cols"] == (0, 5)


def test_estimate_model_is_the_model_file_of_analyze(epochs):
    """The library call deform uses gives the model analyze writes to model.json."""
    from tlsnoise.io import read_scan
    from tlsnoise.model.schema import load_model
    from tlsnoise.pipeline.analysis import estimate_model

    (e0, _), model_file, _ = epochs
    got = estimate_model(read_scan(e0), str(e0), f_laser=273438.0)
    want = StochasticModel.from_dict(load_model(model_file))
    a, b = got.to_dict(), want.to_dict()
    assert set(a) == set(b)
    for c in ("r", "phi", "lam"):
        for k in ("sigma", "R", "H"):
            assert a["channels"][c][k] == pytest.approx(b["channels"][c][k], rel=1e-9), (c, k)
