"""The source model (tlsnoise.noise.sources): the noise of range, phi and lam from the misclosures.

References: the exact Gaussian likelihood of the same model (dense per segment) for the Whittle
approximation; seeded simulations with known truth and tolerances of 3 standard errors of the
estimator (its Fisher-information SE); the Cramer-Rao bound of ``plan`` against the fit's SE.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from _source_cases import _small_data, _whittle_within_exact_region
from tlsnoise.extraction.target import Points, PolarPrior, fit_points
from tlsnoise.noise import sources as S
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.simulation.plan import PlannedTarget, plan_targets

A = 1e-5  # angle noise [rad]
TRUTH = {"r": (0.3e-3, 0.6, 0.9), "phi": (A, 0.6, 0.9), "lam": (A, 0.6, 0.9)}
DEG = math.pi / 180


def _noise(truth=TRUTH):
    return {c: ChannelNoise(*v) for c, v in truth.items()}


def _targets(seed: int, tilted: bool = True, size: float = 1.0, **kw) -> S.SourceData:
    """Facing (+ yawed 70 + pitched 60) EH panels at 20 m, fitted as analyze does."""
    cases = [dict(width=0.5 * size, height=0.5 * size)]
    if tilted:
        cases += [
            dict(width=0.6 * size, height=0.6 * size, yaw=70 * DEG),
            dict(width=0.6 * size, height=0.6 * size, pitch=60 * DEG),
        ]
    parts = []
    for i, c in enumerate(cases):
        sim = simulate_panel(
            PanelScenario(preset="EH", distance=20.0, noise=_noise(), seed=seed + i, **c, **kw)
        )
        pa = fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(0.3e-3, 0.0, A, A))
        parts.append(S.plane_source_data(pa, name=str(i)))
    return S.combine(parts)


def _within(fit: S.SourceFit, source: str, k: float = 3.0) -> None:
    sigma, R, H = TRUTH[source]
    p = fit.params[source]
    assert abs(p["sigma"] - sigma) <= k * p["se"]["sigma"], (source, p)
    assert abs(p["R"] - R) <= k * p["se"]["R"], (source, p)
    assert abs(p["H"] - H) <= k * p["se"]["H"], (source, p)


@pytest.fixture(scope="module")
def three():
    # the constant range model (auto would also try the incidence term: the incidence test below)
    return S.fit_sources(_targets(10), prior={"r": 0.3e-3, "phi": A, "lam": A}, range_models="constant")


def test_three_targets_identify_and_recover_every_source(three):
    for s in S.SOURCES:
        assert all(three.params[s]["identified"].values()), three.params[s]
        _within(three, s)
    assert three.n_targets == 3 and three.converged
    # relative SE of the angle sigmas of a few per cent (docs/method.md, step 9)
    for s in ("phi", "lam"):
        assert three.params[s]["se"]["sigma"] / three.params[s]["sigma"] < 0.06


def test_facing_panel_does_not_identify_the_angles():
    fit = S.fit_sources(_targets(20, tilted=False), prior={"r": 0.3e-3, "phi": A, "lam": A})
    for s in ("phi", "lam"):
        p = fit.params[s]
        assert p["identified"] == {"sigma": False, "R": False, "H": False}
        assert p["origin"]["sigma"] == "prior" and p["sigma"] == A
        assert "not identified by this geometry" in p["note"]
    assert all(fit.params["r"]["identified"].values())
    _within(fit, "r")
    assert any("phi noise is not identified" in n for n in fit.notes)


def _two_distance_targets(seed: int, **kw) -> S.SourceData:
    """Facing at 20 m; yawed 70 and pitched 60 degrees at 10 m (0.3 m panels) and at 20 m (0.6 m):
    the ``incidence`` case of ``validation/sources.py`` (coverage of the angle sigmas 86-100 % over
    20 runs there)."""
    cases = [
        dict(width=0.5, height=0.5, distance=20.0),
        dict(width=0.3, height=0.3, distance=10.0, yaw=70 * DEG),
        dict(width=0.6, height=0.6, distance=20.0, yaw=70 * DEG),
        dict(width=0.3, height=0.3, distance=10.0, pitch=60 * DEG),
        dict(width=0.6, height=0.6, distance=20.0, pitch=60 * DEG),
    ]
    parts = []
    for i, c in enumerate(cases):
        sim = simulate_panel(PanelScenario(preset="EH", noise=_noise(), seed=seed + i, **c, **kw))
        pa = fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(0.3e-3, 0.0, A, A))
        parts.append(S.plane_source_data(pa, name=str(i)))
    return S.combine(parts)


def test_incidence_dependent_range_noise_is_not_taken_for_angle_noise():
    """Range noise growing as 1/cos(incidence) (kappa = 1; Soudarissanane et al. 2011).

    Its share of the misclosure, ``cos^2 alpha sigma_r^2 / cos^2 alpha``, does not fall with the tilt,
    exactly as angle noise of ``sigma_r / r`` would add: on targets at one distance the two are the
    same model.  Tilted targets at two distances separate them.  The incidence model is chosen by
    BIC, kappa is found, and an angle sigma is either reported at the truth (within 3 SE) or said
    to be unidentified; a constant range model would hand the grazing targets' range noise to the
    angles (about 1.8 times the truth here)."""
    data = _two_distance_targets(30, range_incidence_kappa=1.0)
    fit = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A})
    assert fit.range_model["kind"] in ("incidence", "incidence+intensity")
    assert abs(fit.range_model["kappa"] - 1.0) < 0.1, fit.range_model
    # an angle held at its white prior leaves its flicker to the range: sigma_r within 10 % only
    assert fit.params["r"]["sigma"] == pytest.approx(0.3e-3, rel=0.1)
    n_identified = 0
    for s in ("phi", "lam"):
        p = fit.params[s]
        if p["identified"]["sigma"]:
            n_identified += 1
            assert abs(p["sigma"] - A) <= 3 * p["se"]["sigma"], p
        else:
            assert p["origin"]["sigma"] == "prior" and "not identified" in p["note"]
    assert n_identified >= 1
    const = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A}, range_models="constant")
    for s in ("phi", "lam"):
        assert const.params[s]["sigma"] > 1.5 * A  # what a constant sigma_r would report


def test_whittle_estimate_is_near_the_exact_likelihood_maximum():
    """The exact Gaussian likelihood (dense per segment), maximised from the Whittle estimate:
    the Whittle estimate lies inside the exact likelihood's 95 % confidence region (its -2 log L
    within the chi-square(9) quantile of the maximum) and each source's sigma within one standard
    error of the exact maximum's: the locally stationary approximation costs less than the
    precision the data give."""
    _whittle_within_exact_region(_small_data(5, k=45))


def test_exact_likelihood_of_white_noise_is_the_closed_form():
    """Independent case: white sources and constant Jacobians give sum over points of
    log(2 pi v) + w^2 / v with v = sum_s B_s^2 sigma_s^2."""
    rng = np.random.default_rng(1)
    n = 40
    B = np.tile([1.0, 5.0, 3.0], (n, 1))
    w = rng.standard_normal(n) * 1e-3
    data = S.source_data(np.zeros(n), np.arange(n), w, B, min_length=8)
    vals = {"r": {"sigma": 1e-3, "R": 0.0, "H": 0.5}, "phi": {"sigma": 1e-4, "R": 0.0, "H": 0.5}}
    vals["lam"] = {"sigma": 2e-4, "R": 0.0, "H": 0.5}
    v = 1e-6 + 25e-8 + 9 * 4e-8
    expect = float(np.sum(np.log(2 * np.pi * v) + w * w / v))
    assert S.exact_neg2loglik(vals, data) == pytest.approx(expect, rel=1e-12)


def test_plan_bound_matches_the_fit_and_flags_facing_panels(three):
    plan = plan_targets(
        [
            PlannedTarget(20.0, 0.5, 0.5),
            PlannedTarget(20.0, 0.6, 0.6, yaw=70 * DEG),
            PlannedTarget(20.0, 0.6, 0.6, pitch=60 * DEG),
        ],
        _noise(),
        preset="EH",
    )
    for s in S.SOURCES:
        q = plan["sources"][s]
        assert all(q["identified"].values())
        # the fit's SE (information at the estimate) and the bound at the truth agree within a factor
        ratio = three.params[s]["se"]["sigma"] / q["se"]["sigma"]
        assert 0.67 < ratio < 1.5, (s, ratio)
    facing = plan_targets([PlannedTarget(20.0, 0.5, 0.5)], _noise(), preset="EH")
    assert facing["sources"]["r"]["identified"]["sigma"]
    assert not facing["sources"]["phi"]["identified"]["sigma"]
    assert not facing["sources"]["lam"]["identified"]["sigma"]


def test_source_data_cuts_segments_at_gaps_and_lines():
    cols = np.array([0] * 10 + [1] * 10)
    rows = np.r_[np.arange(10), np.arange(4), np.arange(5, 11)]
    d = S.source_data(cols, rows, np.zeros(20), np.ones((20, 3)), min_length=8)
    assert d.lengths.tolist() == [10]  # the second line's runs of 4 and 6 are too short
    with pytest.raises(S.TlsnoiseError, match="no run of at least 11"):
        S.source_data(cols, rows, np.zeros(20), np.ones((20, 3)), min_length=11)
    # with max_gap the missing row 4 of the second line stays a gap inside one segment
    g = S.source_data(cols, rows, np.arange(20.0), np.ones((20, 3)), min_length=8, max_gap=1)
    assert g.lengths.tolist() == [10, 10] and g.span.tolist() == [10, 11]
    assert g.pos[10:].tolist() == [0, 1, 2, 3, 5, 6, 7, 8, 9, 10]
    # a segment without missing samples has the same spectrum either way
    from tlsnoise.noise.sources.spectral import Spectral

    sp_g = Spectral.build(g, debiased=True)
    one = S.source_data(cols[:10], rows[:10], np.arange(10.0), np.ones((10, 3)), min_length=8)
    sp_c = Spectral.build(one)
    np.testing.assert_array_equal(sp_g.I[sp_g.fseg == 0], sp_c.I)


def test_range_flicker_near_one_is_held_at_the_bound_not_dropped():
    """A facing 15 x 25 cm panel (range R 0.6, H 0.95) whose free fit puts H at 0.974 with the range
    sigma not identified (relative SE 0.35): H is held at the upper bound and sigma, R fitted, instead
    of the white prior (with which a deformation test rejected 95 % of pairs without movement)."""
    from tlsnoise.model.schema import model_sources
    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
    from tlsnoise.units import ARCSEC

    noise = {
        "r": ChannelNoise(0.3e-3, 0.6, 0.95),
        "phi": ChannelNoise(2 * ARCSEC),
        "lam": ChannelNoise(2 * ARCSEC),
    }
    sc = PanelScenario(preset="SH", width=0.15, height=0.25, noise=noise, distance=5.0, seed=1_000_050)
    res = analyze_scan(simulate_panel(sc).scan)
    p = res.sources.params["r"]
    assert p["identified"]["sigma"] and p["identified"]["R"] and not p["identified"]["H"]
    assert p["origin"]["H"] == "bound" and p["H"] == S.H_HI
    assert any("H is held at the upper bound" in n for n in res.sources.notes)
    ent = model_sources(res.sources, res.plane.prior)
    assert ent["sources"]["r"]["H"] == S.H_HI and ent["sources"]["r"]["origin"]["H"] == "bound"
    assert ent["estimation"]["names"] == ["r.sigma", "r.R"]
