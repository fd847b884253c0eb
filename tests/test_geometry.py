"""Target extraction, LMedS, Gauss-Helmert plane fit, polar residuals, series, identifiability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import shared_file
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.lmeds import lmeds_plane, n_subsets
from tlsnoise.extraction.residuals import cartesian_to_polar_residuals, line_series
from tlsnoise.extraction.roi import Region, region_mask
from tlsnoise.extraction.target import PolarPrior, extract_plane
from tlsnoise.geometry.ghm import fit_plane_ghm, orthogonal_regression
from tlsnoise.geometry.polar import cartesian_to_polar, polar_jacobian, polar_to_cartesian
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

WHITE = {"r": ChannelNoise(0.3e-3), "phi": ChannelNoise(2 * ARCSEC), "lam": ChannelNoise(2 * ARCSEC)}
PRIOR = PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC)


def test_polar_round_trip_and_jacobian(rng):
    r, phi, lam = 5 + rng.random(20), 0.3 + 2 * rng.random(20), -3 + 6 * rng.random(20)
    back = cartesian_to_polar(polar_to_cartesian(r, phi, lam))
    np.testing.assert_allclose(back[0], r, rtol=1e-14)
    np.testing.assert_allclose(back[1], phi, rtol=1e-13)
    np.testing.assert_allclose(back[2], lam, atol=1e-13)
    J = polar_jacobian(r, phi, lam)
    h = 1e-6
    for k, (dr, dp, dl) in enumerate([(h, 0, 0), (0, h, 0), (0, 0, h)]):
        num = (
            polar_to_cartesian(r + dr, phi + dp, lam + dl) - polar_to_cartesian(r - dr, phi - dp, lam - dl)
        ) / (2 * h)
        np.testing.assert_allclose(J[..., k], num, rtol=1e-6, atol=1e-8)


def test_isotropic_cartesian_ghm_is_orthogonal_regression(rng):
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, yaw=0.4, pitch=-0.2, seed=3))
    pts = sim.scan.points()
    n0, d0 = orthogonal_regression(pts)
    fit = fit_plane_ghm(
        pts, [1e-6, 1e-6, 1e-6], kind="cartesian", x0=(n0 + np.array([1e-3, -2e-3, 1e-3]), d0 + 1e-3)
    )
    assert fit.converged
    np.testing.assert_allclose(fit.normal, n0, atol=1e-10)
    assert abs(fit.d - d0) < 1e-10
    # residuals are the orthogonal projections onto the plane
    np.testing.assert_allclose(fit.residuals, -np.outer(pts @ n0 - d0, n0), atol=1e-10)


@pytest.mark.parametrize(("yaw", "pitch", "seed"), [(0, 0, 1), (30, 0, 2), (20, -15, 3)])
def test_ghm_plane_within_apriori_sd_of_truth(yaw, pitch, seed):
    sim = simulate_panel(
        PanelScenario(preset="H", noise=WHITE, yaw=math.radians(yaw), pitch=math.radians(pitch), seed=seed)
    )
    a = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False)
    fit = a.fit
    truth = np.r_[sim.truth["plane"]["normal"], sim.truth["plane"]["d"]]
    z = (fit.params - truth) / np.sqrt(np.diag(fit.cov_apriori) + 1e-300)
    assert np.all(np.abs(z[np.diag(fit.cov_apriori) > 0]) < 4), z
    assert fit.sigma0_2 == pytest.approx(1.0, abs=5 * math.sqrt(2 / fit.redundancy))
    assert fit.converged and fit.redundancy == a.n_points - 3


def test_noise_free_residuals_vanish():
    zero = {c: ChannelNoise(0.0) for c in ("r", "phi", "lam")}
    sim = simulate_panel(PanelScenario(preset="H", noise=zero, yaw=0.3, seed=0))
    for obs in ("polar", "cartesian"):
        a = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False, observations=obs)
        for c in ("r", "phi", "lam"):
            assert np.nanmax(np.abs(a.residuals[c])) < 1e-9
        np.testing.assert_allclose(a.fit.normal, sim.truth["plane"]["normal"], atol=1e-9)


def test_cartesian_back_transform_matches_polar_to_first_order():
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, yaw=0.5, pitch=0.2, seed=8))
    pol = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False, observations="polar")
    car = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False, observations="cartesian")
    for c, scale in (("r", 0.3e-3), ("phi", 2 * ARCSEC), ("lam", 2 * ARCSEC)):
        a, b = pol.residuals[c], car.residuals[c]
        ok = np.isfinite(a)
        rms = np.sqrt(np.mean(a[ok] ** 2))
        # differences are second order: (residual / range)^2 relative, far below the residuals
        assert np.max(np.abs(a[ok] - b[ok])) < 1e-3 * max(rms, scale)
    v = np.array([[1e-4, -2e-4, 3e-4]])
    p = np.array([[3.0, 1.0, 0.5]])
    r, phi, lam = cartesian_to_polar(p)
    J = polar_jacobian(r, phi, lam)[0]
    np.testing.assert_allclose(cartesian_to_polar_residuals(p, v)[0], np.linalg.solve(J, v[0]), rtol=1e-3)


def test_lmeds_removes_outlier_disc_deterministically():
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, outlier_radius=0.08, seed=5))
    assert sim.truth["n_outliers"] > 500
    cols, rows = np.nonzero(sim.scan.valid)
    pts = sim.scan.xyz[cols, rows]
    is_out = sim.outlier[cols, rows]
    res = lmeds_plane(pts, seed=11)
    assert n_subsets(0.5, 0.999) == 52 == res.n_subsets
    recall = np.mean(~res.inliers[is_out])
    kept = np.mean(res.inliers[~is_out])
    assert recall >= 0.95 and kept >= 0.97, (recall, kept)
    again = lmeds_plane(pts, seed=11)
    np.testing.assert_array_equal(again.inliers, res.inliers)
    assert again.normal.tolist() == res.normal.tolist()


def test_lmeds_breakdown_is_an_error():
    """A panel holding only a third of the points, amid clutter: no plane holds half of them."""
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, seed=6))
    s = sim.scan
    clutter = np.random.default_rng(1).uniform(-1, 1, s.xyz.shape) * [0.5, 0.3, 0.3] + [5.5, 0, 0]
    bad = np.zeros(s.shape, bool)
    bad[: 2 * s.n_cols // 3] = True
    s.xyz[bad & s.valid] = clutter[bad & s.valid]
    with pytest.raises(TlsnoiseError, match=r"LMedS breaks down.*tighter region"):
        extract_plane(s, prior=PRIOR)
    fine = extract_plane(s, Region(cols=(2 * s.n_cols // 3, s.n_cols)), prior=PRIOR)
    assert fine.n_points > 0.97 * s.valid[2 * s.n_cols // 3 :].sum()


def test_regions():
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, seed=1))
    s = sim.scan
    m = region_mask(s, Region(cols=(10, 20), rows=(5, 40)))
    assert m[10:20, 5:40].sum() == m.sum() == s.valid[10:20, 5:40].sum()
    box = region_mask(s, Region(box=((-10, 10), (-0.1, 0.1), (-0.05, 0.05))))
    assert np.all(np.abs(s.xyz[box][:, 1]) <= 0.1) and box.sum() > 0
    ang = region_mask(s, Region(lam=(-0.01, 0.01), phi=(math.pi / 2 - 0.01, math.pi / 2 + 0.01)))
    assert np.all(np.abs(s.lam[ang]) <= 0.01)
    with pytest.raises(TlsnoiseError, match="holds no valid point"):
        region_mask(s, Region(box=((100, 101), (0, 1), (0, 1))))


def test_auto_plane_finds_panel_among_clutter(rng):
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, seed=2))
    s = sim.scan
    # replace a quarter of the columns by a background wall 1 m behind
    s.xyz[: s.n_cols // 4] *= 1.2
    m = region_mask(s, Region(auto_plane=True, auto_threshold=0.003))
    assert m[s.n_cols // 4 :].sum() >= 0.99 * s.valid[s.n_cols // 4 :].sum()
    assert m[: s.n_cols // 4].sum() == 0


def test_line_series_split_concat_and_time_order():
    g = np.arange(2 * 300, dtype=float).reshape(2, 300)
    inl = np.ones((2, 300), bool)
    inl[0, 100] = False  # gap in line 0: runs 0..99 (short) and 101..299
    inl[1, 150:] = False
    res = {"r": g, "phi": 2 * g, "lam": 3 * g}
    ls = line_series(res, inl, "split", min_length=128)
    assert [(s.column, s.row_start, s.row_stop) for s in ls.segments] == [(0, 101, 300), (1, 0, 150)]
    assert ls.skipped["short_runs"] == 1
    np.testing.assert_allclose(ls.segments[0].values["r"], g[0, 101:] - g[0, 101:].mean())
    cat = line_series(res, inl, "concat", min_length=128)
    assert cat.segments[0].n == 299 and np.all(np.diff(cat.segments[0].rows) > 0)
    lin = line_series(res, inl, "split", min_length=128, detrend_kind="linear")
    assert np.max(np.abs(lin.segments[0].values["phi"])) < 1e-9
    with pytest.raises(TlsnoiseError):
        line_series(res, inl, "weird")


def test_identifiability_facing_and_yawed():
    shares = {}
    for yaw in (0.0, 45.0):
        sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, yaw=math.radians(yaw), seed=4))
        a = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False)
        shares[yaw] = a.identifiability
    face = shares[0.0]
    angle_share = face.misclosure["phi"] + face.misclosure["lam"]
    assert angle_share < 0.01
    assert face.channels["phi"]["r"] > 0.99 and face.channels["r"]["r"] > 0.99
    assert len(face.warnings) == 2
    assert shares[45.0].misclosure["lam"] > 10 * face.misclosure["lam"]
    # per-line shares sum to one
    pl = face.per_line["lam"]
    np.testing.assert_allclose(pl["r"] + pl["phi"] + pl["lam"], 1.0, rtol=1e-12)


def test_identifiability_matches_residual_variances():
    """The shares predict how the residual variance of a channel splits between the sources."""
    rng = np.random.default_rng(0)
    n_sim = 2
    only = {}
    for src in ("r", "lam"):
        nz = {c: ChannelNoise(1e-12) for c in ("r", "phi", "lam")}
        nz[src] = WHITE[src]
        sims = [
            simulate_panel(PanelScenario(preset="H", noise=nz, yaw=0.8, seed=int(rng.integers(1e6))))
            for _ in range(n_sim)
        ]
        only[src] = np.mean(
            [
                np.nanvar(extract_plane(s.scan, prior=PRIOR, reject_outliers=False).residuals["lam"])
                for s in sims
            ]
        )
    both = simulate_panel(PanelScenario(preset="H", noise=WHITE, yaw=0.8, seed=99))
    share = extract_plane(both.scan, prior=PRIOR, reject_outliers=False).identifiability.channels["lam"]
    predicted = only["lam"] / (only["lam"] + only["r"])
    assert share["lam"] == pytest.approx(predicted, rel=0.1)


def test_real_floor_plane_of_the_pump_scan():
    from tlsnoise.io import read_scan

    path = shared_file("pumpAVisualReferenceImage.e57")
    scan = read_scan(path)
    region = Region(cols=(0, 128), box=((-10, 10), (-10, 10), (-1.95, -1.75)))
    a = extract_plane(scan, region, PolarPrior(range_a=1e-3))
    assert 20_000 < a.roi.sum() < 25_000
    assert a.fit.converged
    assert abs(a.fit.normal[2]) > 0.999  # a floor
    rms = np.sqrt(np.mean((scan.xyz[a.inliers] @ a.fit.normal - a.fit.d) ** 2))
    # the points within 4 robust scales of the rigorous fit (heavier-tailed than Gaussian here)
    assert 1e-3 < rms < 4e-3
    ls = a.series(policy="split", min_length=128)
    assert ls.summary()["n_lines_used"] >= 40
    for seg in ls.segments:
        assert np.all(np.diff(seg.rows) == 1)  # contiguous, in time order
        assert np.all(a.inliers[seg.column, seg.rows])
    cat = a.series(policy="concat", min_length=128)
    assert cat.summary()["n_lines_used"] >= ls.summary()["n_lines_used"]
    with pytest.raises(TlsnoiseError, match="LMedS breaks down"):
        extract_plane(scan, None, PolarPrior(range_a=1e-3))


def test_identifiability_warns_for_every_channel_and_names_the_dominant_source():
    """A panel yawed 75 degrees at 20 m (0.3 mm and 2" priors): the lam encoder dominates the range
    residuals too, and the warnings say so for r as for phi, naming the lam encoder."""
    sim = simulate_panel(
        PanelScenario(
            preset="H", noise=WHITE, distance=20.0, yaw=math.radians(75), width=0.6, height=0.6, seed=5
        )
    )
    idf = extract_plane(sim.scan, prior=PRIOR, reject_outliers=False).identifiability
    assert idf.channels["r"]["lam"] > 0.5 and idf.channels["phi"]["lam"] > 0.5
    by_channel = {w.split()[1]: w for w in idf.warnings}
    assert {"r", "phi"} <= set(by_channel)
    for c in ("r", "phi"):
        assert "describe the lam encoder noise" in by_channel[c], by_channel[c]
    assert "lam" not in by_channel  # its own source dominates it


def test_outlier_free_lines_are_not_cut():
    """White noise, no outlier: the LMedS cut alone removes about 1 % of the points and cuts the
    lines there; the re-admission by the rigorous fit keeps all but a handful, and the lines whole."""
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, width=0.5, height=0.5, seed=12))
    a = extract_plane(sim.scan, prior=PRIOR)
    n = int(sim.scan.valid.sum())
    assert a.lmeds.inliers.sum() < 0.995 * n  # what LMedS alone keeps
    assert a.n_outliers <= 0.001 * n  # after re-admission (Gaussian beyond 4 scales: 6e-5)
    ls = a.series(policy="split", min_length=16)
    full = np.array([seg.n for seg in ls.segments])
    assert np.median(full) == sim.scan.valid.sum(axis=1).max()


def test_outliers_stay_out_after_readmission():
    """A disc of points 5-30 mm off the plane: the re-admission keeps them out."""
    sim = simulate_panel(PanelScenario(preset="H", noise=WHITE, outlier_radius=0.05, seed=13))
    a = extract_plane(sim.scan, prior=PRIOR)
    assert a.n_outliers >= sim.truth["n_outliers"]
    assert a.n_outliers <= sim.truth["n_outliers"] + 0.001 * a.n_roi
