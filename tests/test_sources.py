"""The source model (tlsnoise.noise.sources): the noise of range, phi and lam from the misclosures.

References: the exact Gaussian likelihood of the same model (dense per segment); seeded simulations
with known truth, distinct per source, and tolerances of the estimator's standard error; the
Cramer-Rao bound of ``plan`` against the fit's SE; the same data with priors off by 0.3x and 3x.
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
# the SH case: distinct truth per source, H 0.95 (the simulator's defaults), 10 m
SH_TRUTH = {"r": (0.3e-3, 0.5, 0.95), "phi": (A, 0.6, 0.95), "lam": (A, 0.55, 0.95)}
SH_TARGETS = [
    dict(distance=10.0, width=0.5, height=0.5),
    dict(distance=10.0, width=1.0, height=1.0, yaw=70 * DEG),
    dict(distance=10.0, width=1.0, height=1.0, pitch=60 * DEG),
]


def _noise(truth=TRUTH):
    return {c: ChannelNoise(*v) for c, v in truth.items()}


def _panels(cases, preset: str, truth, seed: int, **kw) -> S.SourceData:
    """Simulated panels fitted as analyze does (LMedS, Gauss-Helmert with the prior)."""
    parts = []
    for i, c in enumerate(cases):
        sim = simulate_panel(PanelScenario(preset=preset, noise=_noise(truth), seed=seed + i, **c, **kw))
        pa = fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(0.3e-3, 0.0, A, A))
        parts.append(S.plane_source_data(pa, name=str(i)))
    return S.combine(parts)


def _targets(seed: int, tilted: bool = True, size: float = 1.0, **kw) -> S.SourceData:
    """Facing (+ yawed 70 + pitched 60) EH panels at 20 m."""
    cases = [dict(width=0.5 * size, height=0.5 * size, distance=20.0)]
    if tilted:
        cases += [
            dict(width=0.6 * size, height=0.6 * size, yaw=70 * DEG, distance=20.0),
            dict(width=0.6 * size, height=0.6 * size, pitch=60 * DEG, distance=20.0),
        ]
    return _panels(cases, "EH", TRUTH, seed, **kw)


def _within(fit: S.SourceFit, source: str, truth=TRUTH, k: float = 3.0) -> None:
    sigma, R, H = truth[source]
    p = fit.params[source]
    assert abs(p["sigma"] - sigma) <= k * p["se"]["sigma"], (source, p)
    assert abs(p["R"] - R) <= k * p["se"]["R"], (source, p)
    assert abs(p["H"] - H) <= k * p["se"]["H"], (source, p)


@pytest.fixture(scope="module")
def three():
    # the constant range model (auto would also try the incidence term: the incidence tests below)
    return S.fit_sources(_targets(10), prior={"r": 0.3e-3, "phi": A, "lam": A}, range_models="constant")


def test_three_targets_identify_and_recover_every_source(three):
    for s in S.SOURCES:
        assert all(three.params[s]["identified"].values()), three.params[s]
        _within(three, s)
    assert three.n_targets == 3 and three.converged
    assert three.likelihood == "within-line spectra and line means"
    # relative SE of the angle sigmas of a few per cent (docs/method.md, step 9)
    for s in ("phi", "lam"):
        assert three.params[s]["se"]["sigma"] / three.params[s]["sigma"] < 0.06


@pytest.fixture(scope="module")
def sh10():
    return _panels(SH_TARGETS, "SH", SH_TRUTH, 300)


def test_sh_targets_at_10_m_identify_the_angles_whatever_the_prior(sh10):
    """The issue's case: three SH targets at 10 m (facing 0.5 m, yaw 70 and pitch 60 on 1 m panels),
    every source H 0.95, R 0.5-0.6.  The staged fit of before gave the range 0.51 mm +- 0.005 for
    0.3 and both angles 'not identified' on most seeds.  Now: sigma_r within 2 SE, both angles
    identified within 15 %, and the same data with the prior scaled by 0.3 and 3 (or no prior at all)
    give estimates within 0.2 SE of each other (the prior is one start of several)."""
    fits = {
        scale: S.fit_sources(sh10, prior={"r": 0.3e-3 * scale, "phi": A * scale, "lam": A * scale})
        for scale in (0.3, 1.0, 3.0)
    }
    fits[None] = S.fit_sources(sh10)
    ref = fits[1.0]
    p = ref.params["r"]
    assert abs(p["sigma"] - 0.3e-3) <= 2 * p["se"]["sigma"], p
    for s in ("phi", "lam"):
        q = ref.params[s]
        assert q["identified"]["sigma"] and q["identified"]["R"], q
        assert q["sigma"] == pytest.approx(A, rel=0.15), q
    for fit in fits.values():
        for s in S.SOURCES:
            for name in ("sigma", "R", "H"):
                a, b, se = fit.params[s][name], ref.params[s][name], ref.params[s]["se"][name]
                assert abs(a - b) <= 0.2 * se, (s, name, a, b, se)


def test_facing_panel_does_not_identify_the_angles():
    fit = S.fit_sources(_targets(20, tilted=False), prior={"r": 0.3e-3, "phi": A, "lam": A})
    for s in ("phi", "lam"):
        p = fit.params[s]
        assert p["identified"] == {"sigma": False, "R": False, "H": False}
        assert p["origin"]["sigma"] == "prior" and p["sigma"] == A
        assert p["note"].startswith("not identified") and "would identify it" in p["note"]
    assert all(fit.params["r"]["identified"].values())
    _within(fit, "r")
    assert any(n.startswith("the phi noise is not identified") for n in fit.notes)


def _incidence_panels(seed: int, cases, growth) -> S.SourceData:
    """EH panels whose range noise grows with incidence as ``growth(cos alpha)`` (a form outside the
    model's ``(cos alpha)^-kappa``)."""
    from tlsnoise.geometry.polar import polar_to_cartesian
    from tlsnoise.scan import Scan

    parts = []
    for i, c in enumerate(cases):
        sim = simulate_panel(PanelScenario(preset="EH", noise=_noise(), seed=seed + i, **c))
        n = np.array(sim.truth["plane"]["normal"])
        pt = sim.polar_true
        cos = np.clip(np.abs(polar_to_cartesian(1.0, pt["phi"], pt["lam"]) @ n), 1e-3, 1)
        r = pt["r"] + sim.noise["r"] * growth(cos)
        xyz = polar_to_cartesian(r, sim.polar_noisy["phi"], sim.polar_noisy["lam"])
        xyz[~sim.scan.valid] = 0
        scan = Scan(xyz, sim.scan.valid, sim.scan.intensity, None, sim.scan.meta)
        pa = fit_points(Points.from_mask(scan, scan.valid), PolarPrior(0.3e-3, 0.0, A, A))
        parts.append(S.plane_source_data(pa, name=str(i)))
    return S.combine(parts)


def test_incidence_dependent_range_noise_at_one_distance_confounds_the_angles():
    """The issue's item 2: EH at 20 m (facing, yaw 70, pitch 60), range noise growing as
    ``1 + 0.5 (1/cos - 1)``.  Before, both angles were 'identified' 32-40 % high.  At one distance
    that range noise adds to a tilted target's misclosures what angle noise adds: with the incidence
    term free the angles' SE grows 10-25 times (measured), so they are called confounded, not
    identified, and the note says what would separate them."""
    cases = [
        dict(distance=20.0, width=0.5, height=0.5),
        dict(distance=20.0, width=0.6, height=0.6, yaw=70 * DEG),
        dict(distance=20.0, width=0.6, height=0.6, pitch=60 * DEG),
    ]
    data = _incidence_panels(40, cases, lambda c: 1 + 0.5 * (1 / c - 1))
    fit = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A})
    for s in ("phi", "lam"):
        p = fit.params[s]
        assert not p["identified"]["sigma"] and p["confounded"], p
        assert "another distance" in p["note"]
    assert abs(fit.params["r"]["sigma"] - 0.3e-3) <= 3 * fit.params["r"]["se"]["sigma"]


def _two_distance_targets(seed: int, **kw) -> S.SourceData:
    """Facing at 20 m; yawed 70 and pitched 60 degrees at 10 m (0.3 m panels) and at 20 m (0.6 m):
    the ``incidence`` case of ``validation/sources.py``."""
    cases = [
        dict(width=0.5, height=0.5, distance=20.0),
        dict(width=0.3, height=0.3, distance=10.0, yaw=70 * DEG),
        dict(width=0.6, height=0.6, distance=20.0, yaw=70 * DEG),
        dict(width=0.3, height=0.3, distance=10.0, pitch=60 * DEG),
        dict(width=0.6, height=0.6, distance=20.0, pitch=60 * DEG),
    ]
    return _panels(cases, "EH", TRUTH, seed, **kw)


def test_incidence_dependent_range_noise_is_not_taken_for_angle_noise():
    """Range noise growing as 1/cos(incidence) (kappa = 1; Soudarissanane et al. 2011) on targets at
    two distances: the incidence model is chosen by BIC, kappa is found, and an angle sigma is either
    reported at the truth (within 3 SE) or said to be unidentified; a constant range model would hand
    the grazing targets' range noise to the angles (about 1.8 times the truth here)."""
    data = _two_distance_targets(30, range_incidence_kappa=1.0)
    fit = S.fit_sources(data, prior={"r": 0.3e-3, "phi": A, "lam": A})
    assert fit.range_model["kind"] in ("incidence", "incidence+intensity")
    assert abs(fit.range_model["kappa"] - 1.0) <= 3 * fit.range_model["se"]["kappa"], fit.range_model
    assert abs(fit.params["r"]["sigma"] - 0.3e-3) <= 3 * fit.params["r"]["se"]["sigma"]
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


@pytest.mark.slow
def test_whittle_estimate_is_near_the_exact_likelihood_maximum():
    """The exact Gaussian likelihood (dense per segment), maximised from the Whittle estimate: the
    estimate lies inside the exact likelihood's 95 % confidence region and each source's sigma
    within one standard error of the exact maximum's."""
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
        range_model="constant",  # as the fit it is compared with
    )
    for s in S.SOURCES:
        q = plan["sources"][s]
        assert all(q["identified"].values())
        # the fit's SE (at the estimate, robust) and the bound at the truth agree within a factor
        ratio = three.params[s]["se"]["sigma"] / q["se"]["sigma"]
        assert 0.67 < ratio < 1.5, (s, ratio)
    # the same targets without asserting the range model: at one distance the angles are confounded
    # with incidence-dependent range noise, as the fit says (test above); two distances separate them
    auto = plan_targets(
        [PlannedTarget(20.0, 0.5, 0.5), PlannedTarget(20.0, 0.6, 0.6, yaw=70 * DEG)], _noise(), preset="EH"
    )
    assert auto["sources"]["lam"]["confounded"] and not auto["sources"]["lam"]["identified"]["sigma"]
    two = plan_targets(
        [
            PlannedTarget(20.0, 0.5, 0.5),
            PlannedTarget(10.0, 0.3, 0.3, yaw=70 * DEG),
            PlannedTarget(20.0, 0.6, 0.6, yaw=70 * DEG),
        ],
        _noise(),
        preset="EH",
    )
    assert two["sources"]["lam"]["identified"]["sigma"] and not two["sources"]["lam"]["confounded"]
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
    assert g.col.tolist() == [0, 1] and g.line_id.tolist() == [0, 1]
    # a segment without missing samples has the same periodogram either way
    from tlsnoise.noise.sources.spectral import SpectralModel

    sp_g = SpectralModel.build(g)
    one = S.source_data(cols[:10], rows[:10], np.arange(10.0), np.ones((10, 3)), min_length=8)
    sp_c = SpectralModel.build(one)
    np.testing.assert_array_equal(sp_g.I[sp_g.design.row_seg == 0], sp_c.I)


def test_targets_of_one_scan_share_its_lines():
    def part(rows, name, key=None):
        return S.source_data(np.zeros(10), rows, np.zeros(10), np.ones((10, 3)), None, 8, name, scan_key=key)

    a, b, c = part(np.arange(10), "a", "s"), part(np.arange(20, 30), "b", "s"), part(np.arange(10), "c")
    d = S.combine([a, b, c])
    assert d.line_id.tolist() == [0, 0, 1] and d.scan_keys == ("s", "c")


def test_small_panel_short_lines_recover_the_range_flicker():
    """A facing 15 x 25 cm SH panel at 5 m (range R 0.6, H 0.95; 93 lines of 156 samples): within
    the lines, flicker with H near 1 is hardly separable from a level (before, H was held at the
    bound here); the line means, independent across lines, separate it: sigma, R and H within 3 SE."""
    from tlsnoise.model.schema import model_sources
    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.units import ARCSEC

    truth = {"r": (0.3e-3, 0.6, 0.95), "phi": (2 * ARCSEC, 0.0, 0.5), "lam": (2 * ARCSEC, 0.0, 0.5)}
    sc = PanelScenario(
        preset="SH", width=0.15, height=0.25, noise=_noise(truth), distance=5.0, seed=1_000_050
    )
    res = analyze_scan(simulate_panel(sc).scan)
    assert res.sources.across.independent
    assert all(res.sources.params["r"]["identified"].values())
    _within(res.sources, "r", truth)
    ent = model_sources(res.sources, res.plane.prior)
    assert ent["estimation"]["names"] == ["r.sigma", "r.R", "r.H"]
    assert ent["sources"]["r"]["origin"] == {"sigma": "estimate", "R": "estimate", "H": "estimate"}


def test_correlated_line_offsets_are_found_and_the_means_left_out():
    """An uneven target (a random walk of offsets along the panel, steps of 0.1 mm from line to line,
    every line shifted by its value): the line means are correlated (lag 1 0.5 here), the test
    rejects independent lines, the fit uses the within-line spectra only and says so; on the same
    panel without the offsets the test does not reject."""
    from tlsnoise.units import ARCSEC

    truth = {"r": (0.3e-3, 0.6, 0.9), "phi": (2 * ARCSEC, 0.0, 0.5), "lam": (2 * ARCSEC, 0.0, 0.5)}
    sc = PanelScenario(preset="SH", width=0.15, height=0.25, noise=_noise(truth), distance=5.0, seed=7)
    sim = simulate_panel(sc)
    pa = fit_points(Points.from_mask(sim.scan, sim.scan.valid), PolarPrior(0.3e-3, 0.0, A, A))
    clean = S.fit_sources(S.plane_source_data(pa))
    assert clean.across.independent and clean.across.p_independent > 0.01
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.standard_normal(sim.scan.xyz.shape[0])) * 1e-4
    xyz = sim.scan.xyz.copy()
    xyz[..., 0] += np.where(sim.scan.valid, walk[:, None], 0.0)  # the panel faces x: offsets in range
    from tlsnoise.scan import Scan

    uneven = Scan(xyz, sim.scan.valid, sim.scan.intensity, None, sim.scan.meta)
    pb = fit_points(Points.from_mask(uneven, uneven.valid), PolarPrior(0.3e-3, 0.0, A, A))
    fit = S.fit_sources(S.plane_source_data(pb))
    assert fit.across.independent is False and fit.across.p_independent < 1e-4
    assert fit.across.line_mean_acf[0] > 0.3
    assert fit.likelihood == "within-line spectra"
    assert any("lines not independent" in n for n in fit.notes)
    assert "lines not independent" in fit.to_dict()["across_lines"]["verdict"]


def test_robust_standard_errors_carry_a_scale_that_varies_between_lines():
    """One scale for all lines is the model; here every segment's misclosures are scaled by a
    factor drawn per segment (log-normal, SD 0.4 of the log).  Over 30 seeded data sets the
    estimates of sigma_r scatter by more than the model-based SE says; the reported (robust) SE
    covers that scatter (ratio within 0.7-1.4) while the model-based one falls short of it."""
    est, se, se_m = [], [], []
    for seed in range(30):
        d = _small_data(100 + seed, k=45)
        rng = np.random.default_rng(seed)
        f = np.exp(0.4 * rng.standard_normal(d.lengths.size))
        from dataclasses import replace

        d = replace(d, w=d.w * np.repeat(f, d.lengths))
        fit = S.fit_sources(d, prior={"r": 0.3e-3, "phi": A, "lam": A}, range_models="constant", cross=False)
        p = fit.params["r"]
        est.append(p["sigma"])
        se.append(p["se"]["sigma"])
        se_m.append(p["se_model"]["sigma"])
    sd = float(np.std(est, ddof=1))
    assert 0.7 < float(np.mean(se)) / sd < 1.4, (np.mean(se), sd)
    assert float(np.mean(se_m)) < 0.8 * sd, (np.mean(se_m), sd)


def test_holding_h_at_the_bound_returns_the_refit():
    """A scan whose range flicker runs towards H = 1 (here continuous in time over the scan, so the
    lines are not independent): the refit with H held at its bound used to fail on unpacking its
    result (ValueError) and the run lost its source model; now the refit is kept and says so."""
    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.pipeline.options import AnalysisOptions

    sc = PanelScenario(preset="H", width=0.5, height=0.5, distance=5.0, seed=1002, time_model="continuous")
    # lines taken as independent (the model this scan is not): the per-line likelihood runs to H = 1
    opts = AnalysisOptions(preset="H", time_model="lines_independent")
    d = analyze_scan(simulate_panel(sc).scan, **opts.pipeline_kwargs()).to_dict()
    src = d["sources"]
    assert "error" not in src or src["error"] is None
    assert any("runs towards H = 1" in n for n in src["notes"])
    assert any(s["origin"]["H"] == "bound" for s in src["sources"].values())


def test_the_coarse_multistart_reaches_the_optimum_of_the_full_one(monkeypatch):
    """The starts fitted on a thinned likelihood and only its best optima refined on all the data
    (fit.coarse_model) end where the multistart on all the data ends: -2 log L within 0.01 (the
    scoring's tolerance is 2e-3 a step) and every identified estimate within 0.1 of its standard
    error."""
    from tlsnoise.noise.sources import fit as F

    data = _small_data(11, k=150)
    full = S.fit_sources(data, range_models="constant")
    monkeypatch.setattr(F, "COARSE_POINTS", data.m // 5)
    built = []
    make = F.coarse_model
    monkeypatch.setattr(F, "coarse_model", lambda m: built.append(make(m)) or built[-1])
    coarse = S.fit_sources(data, range_models="constant")
    assert built and all(c is not None and c.data.m <= data.m // 5 for c in built)  # the coarse path ran
    assert abs(coarse.neg2loglik - full.neg2loglik) < 0.01
    checked = 0
    for s in S.SOURCES:
        a, b = full[s], coarse[s]
        for name in ("sigma", "R", "H"):
            if a.identified[name]:
                assert abs(getattr(a, name) - getattr(b, name)) < 0.1 * a.se[name], (s, name)
                checked += 1
    assert checked >= 6


# distinct truths per source (the hall of the issue "Calibration from the scene")
DISTINCT = {"r": (0.3e-3, 0.5, 0.9), "phi": (1.5e-5, 0.7, 0.95), "lam": (8e-6, 0.4, 0.85)}
TWO_DISTANCES = [
    dict(distance=20.0, width=0.5, height=0.5),
    dict(distance=10.0, width=0.3, height=0.3, yaw=70 * DEG),
    dict(distance=20.0, width=0.6, height=0.6, yaw=70 * DEG),
    dict(distance=10.0, width=0.3, height=0.3, pitch=60 * DEG),
    dict(distance=20.0, width=0.6, height=0.6, pitch=60 * DEG),
]


def test_the_time_model_choice_does_not_depend_on_the_start():
    """The likelihoods that choose the time model from two starts: the within-line optimum on the
    coarse likelihood and refined on all the data (five EH panels at 10 and 20 m, distinct truths,
    lines independent: run 4 of ``validation/sources.py --cases distinct_two_distances``).  Each
    model's optimum is the same within 0.05 units of -2 log L; stopped at 0.02 per step (before),
    the continuous model's ended 1.1 units apart, more than half the 2-unit margin the choice
    decides by."""
    from tlsnoise.noise.sources import fit as F
    from tlsnoise.noise.sources.spectral import SpectralModel
    from tlsnoise.presets import get_preset
    from tlsnoise.simulation.panel import samples_per_line

    prior = {s: DISTINCT[s][0] * 3.0 for s in S.SOURCES}
    parts = []
    for i, t in enumerate(TWO_DISTANCES):
        sc = PanelScenario(preset="EH", noise=_noise(DISTINCT), seed=4700 + i, **t)
        sim = simulate_panel(sc)
        pa = fit_points(
            Points.from_mask(sim.scan, sim.scan.valid),
            PolarPrior(prior["r"], 0.0, prior["phi"], prior["lam"]),
            seed=4,
        )
        parts.append(S.plane_source_data(pa, name=str(i)))
    data = S.thin(S.combine(parts), F.MAX_POINTS)
    within = SpectralModel.build(data, with_means=False)
    small = F.coarse_model(within)
    assert small is not None
    begin = F.starts(small, dict(F.DEFAULT_PRIOR, **prior), "constant")
    coarse = F.multistart(small, "constant", begin[:1]).best.theta
    refined = F.multistart(within, "constant", begin[:1], coarse=small).best.theta
    P = samples_per_line(get_preset("EH").f_laser_hz, 14.0)
    n2 = [F.choose_time_model(within, at, P, "auto")[0].neg2loglik for at in (coarse, refined)]
    for k in ("continuous", "lines_independent"):
        assert abs(n2[0][k] - n2[1][k]) <= 0.05, (k, n2)
