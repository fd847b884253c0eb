"""Epochs whose models differ (the conservative test of deform) and standard errors from few lines."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import t as student_t

from conftest import run_cli
from tlsnoise.adjustment.agreement import choose_conservative, model_differences
from tlsnoise.adjustment.deformation import compare_epochs, congruence_test, normal_offset
from tlsnoise.adjustment.weighted import weighted_plane_fit
from tlsnoise.model.propagation import ParameterDistribution
from tlsnoise.model.stochastic import ChannelModel, StochasticModel, TimeModel
from tlsnoise.noise.sources.params import IDX, NAMES, Theta
from tlsnoise.noise.sources.results import FEW_CLUSTERS, covariance_at
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation
from tlsnoise.simulation.panel import samples_per_line
from tlsnoise.units import ARCSEC

NOISE = {
    "r": ChannelNoise(0.3e-3, 0.6, 0.95),
    "phi": ChannelNoise(2 * ARCSEC),
    "lam": ChannelNoise(2 * ARCSEC),
}
CHANNELS = {
    "r": ChannelModel(0.3e-3, 0.6, 0.95),
    "phi": ChannelModel(2 * ARCSEC, 0.0, 0.5),
    "lam": ChannelModel(2 * ARCSEC, 0.0, 0.5),
}
SE = {"r": {"sigma": 0.01e-3}, "phi": {"sigma": 0.1 * ARCSEC}, "lam": {"sigma": 0.1 * ARCSEC}}
INDEPENDENT = StochasticModel(dict(CHANNELS), meta={"se": SE})
CONTINUOUS = replace(INDEPENDENT, time=TimeModel("continuous", samples_per_line(273438.0, 14.0)))
OLD_KEYS = [
    "notes",
    "model_uncertainty",
    "full",
    "diagonal",
    "delta",
    "normal_offset",
    "normal_offset_diagonal",
    "models",
    "fits",
]


def with_sigma(m: StochasticModel, c: str, sigma: float) -> StochasticModel:
    return replace(m, channels={**m.channels, c: replace(m.channels[c], sigma=sigma)})


@pytest.fixture(scope="module")
def pair():
    return [
        simulate_panel(PanelScenario(preset="SH", width=0.05, height=0.25, noise=NOISE, seed=s)).scan
        for s in (501, 502)
    ]


def test_model_differences_exact():
    assert model_differences(INDEPENDENT, replace(INDEPENDENT, meta={"se": SE})) == []
    assert model_differences(INDEPENDENT, CONTINUOUS) == [
        "time model: epoch 1 lines independent, epoch 2 flicker continuous in time"
    ]
    # 0.05 mm apart, joint SE 0.01 sqrt(2) = 0.01414 mm: 3.54 joint SE, beyond 3
    assert model_differences(INDEPENDENT, with_sigma(INDEPENDENT, "r", 0.35e-3)) == [
        "r sigma 0.3000 mm vs 0.3500 mm (3.5 joint SE)"
    ]
    # 0.04 mm apart: 2.83 joint SE, within 3
    assert model_differences(INDEPENDENT, with_sigma(INDEPENDENT, "r", 0.34e-3)) == []
    # a sigma without SE on either side (two priors) is not judged
    bare = StochasticModel(dict(CHANNELS))
    assert model_differences(bare, with_sigma(bare, "r", 0.6e-3)) == []
    rm = [
        replace(INDEPENDENT, meta={"se": SE, "range_model": {"kind": k}}) for k in ("constant", "incidence")
    ]
    assert model_differences(*rm) == ["range model: epoch 1 constant, epoch 2 incidence"]


def test_choose_conservative_larger_p_then_larger_variance():
    a = {"p": 0.01, "offset_sd": 2.0}
    b = {"p": 0.20, "offset_sd": 1.0}
    assert choose_conservative([a, b]) == 1 and choose_conservative([b, a]) == 0
    tie = {"p": 0.01, "offset_sd": 3.0}
    assert choose_conservative([a, tie]) == 1 and choose_conservative([tie, a]) == 0


def test_models_that_differ_in_time_say_so_in_one_line_and_the_larger_variance_decides(pair):
    r = compare_epochs(*pair, [INDEPENDENT, CONTINUOUS], model_uncertainty=False)
    d = r.models_differ
    assert d is not None and d.reasons == [
        "time model: epoch 1 lines independent, epoch 2 flicker continuous in time"
    ]
    said = [n for n in r.notes if "models differ" in n]
    assert len(said) == 1 and "\n" not in said[0]
    assert said[0].startswith(
        "the epochs' models differ (time model: epoch 1 lines independent, epoch 2 flicker continuous "
        "in time): conservative test, epoch 2's model for both epochs"
    )
    assert not any(n.startswith("time model:") for n in r.notes)  # the one line says it
    # the flicker running on across lines: the continuous model's offset variance is the larger
    sd1, sd2 = (c["offset_sd"] for c in d.candidates)
    assert sd2 > 2 * sd1
    assert d.used == 2 and r.normal_offset["sd"] == d.candidates[1]["offset_sd"]
    assert r.full["p"] == max(c["p"] for c in d.candidates)
    out = r.to_dict()
    assert list(out) == [*OLD_KEYS, "models_differ"]
    assert out["models_differ"]["used_model_of_epoch"] == 2
    # the test as before (each epoch its own model) stays in the record
    assert d.own_models["offset_sd"] < d.candidates[1]["offset_sd"]


def test_conservative_choice_is_the_scaled_up_model_exactly(pair):
    """Epoch 2's model: every sigma doubled.  The weighted estimates do not change with the scale of
    the covariance, Sigma_D is 4 times larger: the offset sd doubles, T falls to a quarter, and the
    test uses the doubled model."""
    big = StochasticModel({c: replace(m, sigma=2 * m.sigma) for c, m in CHANNELS.items()}, meta={"se": SE})
    r = compare_epochs(*pair, [INDEPENDENT, big], model_uncertainty=False)
    a, b = r.models_differ.candidates
    assert [x.split(" sigma")[0] for x in r.models_differ.reasons] == ["r", "phi", "lam"]
    assert b["offset_sd"] == pytest.approx(2 * a["offset_sd"], rel=1e-6)
    assert b["T"] == pytest.approx(a["T"] / 4, rel=1e-5)
    assert r.models_differ.used == 2 and r.full["T"] == b["T"]


def test_agreeing_models_give_the_test_as_before(pair):
    """Models that agree: the result is the test of each epoch with its own model, exactly as the
    known-model congruence test of the two weighted fits gives it, with no new key."""
    twin = replace(INDEPENDENT, meta={"se": SE})  # equal, not the same object
    r = compare_epochs(*pair, [INDEPENDENT, twin], model_uncertainty=False)
    assert r.models_differ is None
    out = r.to_dict()
    assert list(out) == OLD_KEYS and out["notes"] == []
    f = [
        weighted_plane_fit(s, m, None, seed=0, surface=False).full
        for s, m in zip(pair, (INDEPENDENT, twin), strict=True)
    ]
    assert out["full"] == congruence_test(f[0].params, f[0].cov_apriori, f[1].params, f[1].cov_apriori)
    c = pair[0].xyz[weighted_plane_fit(pair[0], INDEPENDENT, None, seed=0, surface=False).plane.inliers]
    assert out["normal_offset"] == normal_offset(
        f[0], f[0].cov_apriori, f[1], f[1].cov_apriori, c.mean(axis=0)
    )
    # the shared model's result (one model, no comparison): the same keys and numbers (to 1e-9: the
    # two paths may round the last bits differently on another NumPy's BLAS)
    shared = compare_epochs(*pair, INDEPENDENT, model_uncertainty=False).to_dict()
    assert set(shared["full"]) == set(out["full"])
    for k, v in shared["full"].items():
        assert (
            v == pytest.approx(out["full"][k], rel=1e-9, abs=1e-300)
            if isinstance(v, float)
            else v == out["full"][k]
        ), k


class _Stub:
    """A source model of two free parameters (a_r, c_r) with given information and line scores."""

    def __init__(self, G: int):
        rng = np.random.default_rng(G)
        self.n_clusters = G
        self.g = rng.standard_normal((G, 2))
        self.plausible = np.full(len(NAMES), 1e3)
        self.F = np.array([[4.0, 1.0], [1.0, 3.0]])

    def information(self, E, Da):
        return self.F

    def cluster_scores(self, E, Da):
        return self.g


def test_few_lines_covariance_is_corrected_and_uses_t():
    theta = Theta.from_sources(
        {"r": (3e-4, 0.5, 0.8), "phi": (1e-5, 0.5, 0.8), "lam": (1e-5, 0.5, 0.8)}
    ).values
    free = np.zeros(len(NAMES), bool)
    free[[IDX["a_r"], IDX["c_r"]]] = True
    for G, factor in ((4, 4 / 3), (FEW_CLUSTERS, 1.0)):
        st = _Stub(G)
        cov = covariance_at(st, theta, None, np.zeros((1, len(NAMES))), free)
        prec = np.diag(12.0 / st.plausible[[0, 1]] ** 2)
        Finv = np.linalg.inv(st.F + prec)
        want = Finv @ (factor * st.g.T @ st.g + prec) @ Finv
        np.testing.assert_allclose(cov.robust[:2, :2], want, rtol=1e-10)
        assert cov.n_clusters == G
    few = covariance_at(_Stub(4), theta, None, np.zeros((1, len(NAMES))), free)
    assert few.few_clusters and few.quantile == pytest.approx(student_t.ppf(0.975, 3), rel=1e-12)
    assert few.small_sample()["n_clusters"] == 4
    many = covariance_at(_Stub(FEW_CLUSTERS), theta, None, np.zeros((1, len(NAMES))), free)
    assert not many.few_clusters and many.quantile == 1.96 and many.small_sample() is None


def test_multivariate_t_draws_for_few_lines():
    """df = 3: 5 % of the draws beyond t_3's 97.5 % quantile (3.182 SE), within 4 binomial SE of
    200,000 draws; the normal draws (no df) put 5 % beyond 1.96 SE instead."""
    d = ParameterDistribution(("r.H",), np.array([0.5]), np.array([[1e-4]]), "test", df=3)
    x = (d.sample(200_000, np.random.default_rng(1))[:, 0] - 0.5) / 1e-2
    share = float(np.mean(np.abs(x) > student_t.ppf(0.975, 3)))
    assert share == pytest.approx(0.05, abs=4 * math.sqrt(0.05 * 0.95 / 200_000))
    normal = ParameterDistribution(("r.H",), np.array([0.5]), np.array([[1e-4]]), "test")
    y = (normal.sample(200_000, np.random.default_rng(1))[:, 0] - 0.5) / 1e-2
    assert float(np.mean(np.abs(y) > 1.959964)) == pytest.approx(
        0.05, abs=4 * math.sqrt(0.05 * 0.95 / 200_000)
    )


def test_analyze_four_lines_cautions_and_uses_t(tmp_path):
    sim = simulate_panel(PanelScenario(preset="SH", width=0.15, height=0.25, noise=NOISE, seed=3))
    ptx = write_simulation(sim, tmp_path / "p")["ptx"]
    res = run_cli("analyze", str(ptx), "--out", str(tmp_path / "a"), "--cols", "10:14", "--preset", "SH",
                  "--quiet", "--no-report")  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "caution: standard errors from only 4 lines (cluster-robust" in res.stdout
    src = json.loads((tmp_path / "a" / "result.json").read_text())["sources"]
    few = src["few_lines"]
    assert few["n_clusters"] == 4 and "3.182" in few["quantile"] and "1.333" in few["correction"]
    r = src["sources"]["r"]
    q = student_t.ppf(0.975, 3)
    wald = r["ci95_wald"]  # the delta method's (ci95: the profile likelihood's, at the same quantile)
    assert wald["R"] == pytest.approx([r["R"] - q * r["se"]["R"], r["R"] + q * r["se"]["R"]], rel=1e-12)
    f = math.exp(q * r["se"]["sigma"] / r["sigma"])
    assert wald["sigma"] == pytest.approx([r["sigma"] / f, r["sigma"] * f], rel=1e-12)
    lo, hi = r["ci95"]["sigma"]
    assert "profile likelihood" in r["ci95_method"] and lo < r["sigma"] < hi
    model = json.loads((tmp_path / "a" / "model.json").read_text())
    assert model["estimation"]["small_sample"]["n_clusters"] == 4
