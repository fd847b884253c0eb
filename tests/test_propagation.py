"""The model's estimation uncertainty in the deformation test: the sandwich covariance against a dense
reference, the estimation covariance in model.json, and the calibration of the predictive test."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from tlsnoise.adjustment.deformation import congruence_test
from tlsnoise.adjustment.weighted import fit_with_model, inlier_observations
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.target import PolarPrior, extract_plane
from tlsnoise.geometry.ghm import condition_rows
from tlsnoise.model.observation import LineBlockCovariance
from tlsnoise.model.propagation import FitSensitivity, ParameterDistribution, parameter_distribution
from tlsnoise.model.schema import validate_model
from tlsnoise.model.stochastic import ChannelModel, StochasticModel
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

NOISE = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC),
    "lam": ChannelNoise(2 * ARCSEC),
}
EST = {"names": ["r.sigma", "r.R", "r.H", "phi.R", "phi.H"], "cov": np.diag([1e-10, 0.01, 1e-4, 0.01, 9e-4])}


def _model(r=(0.3e-3, 0.6, 0.95), phi=(0.3, 0.8), rho=0.2, est=True) -> StochasticModel:
    m = StochasticModel(
        {
            "r": ChannelModel(*r),
            "phi": ChannelModel(2 * ARCSEC, *phi),
            "lam": ChannelModel(2 * ARCSEC, 0.3, 0.7),
        },
        rho=rho,
    )
    return replace(m, meta={"estimation": {"names": EST["names"], "cov": EST["cov"].tolist()}}) if est else m


@pytest.fixture(scope="module")
def tilted():
    scan = simulate_panel(
        PanelScenario(preset="SH", width=0.05, height=0.1, yaw=math.radians(30), noise=NOISE, seed=3)
    ).scan
    m = _model()
    plane = extract_plane(scan, None, PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC))
    full, _ = fit_with_model(plane, scan, m)
    cols, rows, obs = inlier_observations(plane, scan)
    return m, full, cols, rows, obs


def _dense_sandwich(full, cols, rows, obs, weights: StochasticModel, truth: StochasticModel) -> np.ndarray:
    """``N A^T M_hat^-1 M(theta) M_hat^-1 A N`` with dense ``m x m`` matrices (the slow reference)."""
    P, B = condition_rows("polar", obs + full.residuals, full.normal)
    A = np.hstack([P, -np.ones((P.shape[0], 1))])

    def dense(model: StochasticModel) -> np.ndarray:
        c = LineBlockCovariance(model, cols, rows)
        M = np.zeros((rows.size, rows.size))
        for li, s in enumerate(c.slices):
            Bl = B[s]
            M[s, s] = sum(Bl[:, a, None] * T * Bl[None, :, b] for (a, b), T in c.T[li].items())
        return M

    G = np.linalg.solve(dense(weights), A)
    N = full.cov_apriori
    return N @ G.T @ dense(truth) @ G @ N


def test_sensitivity_at_the_estimate_is_the_fit_covariance(tilted):
    m, full, cols, rows, obs = tilted
    fs = FitSensitivity(full, obs, cols, rows, m, parameter_distribution(m))
    np.testing.assert_allclose(fs.covariance(fs_mean(m)), full.cov_apriori, rtol=1e-7, atol=1e-20)


def fs_mean(m: StochasticModel) -> np.ndarray:
    return parameter_distribution(m).mean


def test_sensitivity_matches_the_dense_sandwich(tilted):
    """Another sigma, R and H for the range and the phi encoder."""
    m, full, cols, rows, obs = tilted
    fs = FitSensitivity(full, obs, cols, rows, m, parameter_distribution(m))
    theta = np.array([0.36e-3, 0.3, 0.9237, 0.41, 0.7433])
    truth = _model(r=tuple(theta[:3]), phi=tuple(theta[3:]), est=False)
    # the phi/lam cross block is held at the estimate's (documented): make it the same in the truth
    truth = replace(truth, rho=m.rho * math.sqrt(m.channels["phi"].R / theta[3]))
    ref = _dense_sandwich(full, cols, rows, obs, m, truth)
    got = fs.covariance(theta)
    assert np.abs(got - ref).max() <= 1e-6 * np.abs(ref).max()  # exact for every H (lag sums)
    # and it differs from the fit's own covariance by far more than that
    assert np.abs(ref - full.cov_apriori).max() > 0.1 * np.abs(ref).max()
    # batched draws give the same matrices as one at a time
    np.testing.assert_allclose(fs.covariance(np.stack([theta, fs_mean(m)]))[0], got, rtol=1e-10)


def test_parameter_distribution_sources():
    m = _model()
    d = parameter_distribution(m)
    assert d.origin == "estimation covariance" and d.names == tuple(EST["names"])
    np.testing.assert_allclose(d.mean, [0.3e-3, 0.6, 0.95, 0.3, 0.8])
    assert d.se("r.H") == pytest.approx(0.01)
    # a schema-1 style model: its standard errors, independent
    m1 = replace(_model(est=False), meta={"se": {"r": {"sigma": 1e-5, "R": 0.05, "H": None}}})
    d1 = parameter_distribution(m1)
    assert d1.origin == "standard errors" and d1.names == ("r.sigma", "r.R")
    np.testing.assert_allclose(np.diag(d1.cov), [1e-10, 0.0025])
    # priors only: nothing to propagate
    assert parameter_distribution(_model(est=False)) is None


def test_draws_stay_admissible():
    d = ParameterDistribution(
        ("r.sigma", "r.R", "r.H"), np.array([1e-4, 0.95, 0.98]), np.diag([1e-8, 0.04, 0.01]), "x"
    )
    x = d.sample(5000, np.random.default_rng(1))
    assert x[:, 0].min() > 0 and 0 <= x[:, 1].min() and x[:, 1].max() <= 1 and x[:, 2].max() <= 0.99
    # away from the limits the draws have the given moments (5000 draws: SE of the mean 0.0014)
    d2 = ParameterDistribution(("r.R",), np.array([0.5]), np.array([[0.01]]), "x")
    y = d2.sample(5000, np.random.default_rng(2))[:, 0]
    assert abs(y.mean() - 0.5) < 4 * 0.1 / math.sqrt(5000) and abs(y.std() - 0.1) < 0.005


def test_predictive_test_without_uncertainty_is_the_chi_square_test():
    rng = np.random.default_rng(5)
    cov = np.diag([1.0, 2.0, 0.0, 4.0])
    x1 = np.array([0.0, 0.0, 1.0, 10.0])
    x2 = x1 + np.array([1.0, -1.0, 0.0, 2.0])
    draws = np.broadcast_to(2 * cov, (500, 4, 4))
    r = congruence_test(x1, cov, x2, cov, 0.05, draws, z_per_draw=100, seed=rng.integers(1000))
    # 50,000 values of T: the 95 % quantile of chi2(3) within its Monte Carlo error (about 0.06)
    assert r["k"] == pytest.approx(r["k_known_model"], abs=0.2)
    assert r["p"] == pytest.approx(r["p_known_model"], abs=0.01)


def test_predictive_test_keeps_its_level_when_the_model_is_estimated():
    """A scale estimated with 10 % relative SE: the chi-square test over-rejects, the predictive
    test keeps the level (4,000 seeded trials: binomial SE 0.0034 at 5 %)."""
    rng = np.random.default_rng(11)
    S0 = np.diag([1.0, 3.0, 0.0, 0.5])
    x1 = np.array([0.0, 0.0, 1.0, 10.0])
    n, rel = 4000, 0.25
    known = pred = 0
    for _ in range(n):
        scale_hat = 1.0 + rel * rng.standard_normal()
        scale_hat = max(scale_hat, 0.2)
        D = rng.multivariate_normal(np.zeros(4), 2 * S0)
        draws = (2 * S0)[None] * np.clip(scale_hat + rel * rng.standard_normal(64), 0.05, None)[:, None, None]
        r = congruence_test(
            x1,
            scale_hat * S0,
            x1 + D,
            scale_hat * S0,
            0.05,
            draws,
            z_per_draw=16,
            seed=int(rng.integers(1 << 30)),
        )
        known += r["reject_known_model"]
        pred += r["reject"]
    assert known / n > 0.065  # the known-model test sees movement that is not there
    assert abs(pred / n - 0.05) < 3 * math.sqrt(0.05 * 0.95 / n) + 0.005


def test_model_json_carries_the_estimation_covariance(tmp_path):
    from conftest import run_cli

    out = tmp_path / "demo"
    run_cli("demo", "--out", str(out), "--quiet")
    doc = json.loads((out / "model.json").read_text())
    est = doc["estimation"]
    # the demo's three panels identify all three sources
    names = [f"{s}.{p}" for s in ("r", "phi", "lam") for p in ("sigma", "R", "H")]
    assert est["names"] == names
    C = np.array(est["cov"])
    se = [doc["sources"][s]["se"][p] for s in ("r", "phi", "lam") for p in ("sigma", "R", "H")]
    np.testing.assert_allclose(np.sqrt(np.diag(C)), se, rtol=1e-9)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    validate_model(doc)
    m = StochasticModel.from_dict(doc)
    assert parameter_distribution(m).names == tuple(names)


@pytest.mark.parametrize(
    ("est", "field"),
    [
        ({"names": ["r.sigma"], "cov": [[1.0, 0.0]]}, "estimation.cov"),
        ({"names": ["x.sigma"], "cov": [[1.0]]}, "estimation.names"),
        ({"names": ["r.sigma", "r.R"], "cov": [[1.0, 0.5], [0.4, 1.0]]}, "estimation.cov"),
        ({"names": ["r.sigma"], "cov": [[-1.0]]}, "estimation.cov"),
        ({"cov": [[1.0]]}, "estimation"),
    ],
)
def test_bad_estimation_block_is_refused(est, field):
    doc = {
        "schema": "tlsnoise.model/2",
        "sources": {"r": {"sigma": 3e-4, "R": 0.5, "H": 0.9}},
        "estimation": est,
    }
    with pytest.raises(TlsnoiseError) as e:
        validate_model(doc, "m.json")
    assert e.value.field == field and "m.json" in str(e.value)
