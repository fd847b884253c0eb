"""The repeatable surface term (tlsnoise.noise.surface): Helmert contrasts, the surface's variance
and correlation length against the simulated surface, and ``analyze --repeat`` end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.target import PolarPrior, extract_plane
from tlsnoise.geometry.polar import polar_to_cartesian
from tlsnoise.noise.surface import common_cells, fit_surface, helmert
from tlsnoise.simulation import PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

PRIOR = PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC)


def test_helmert_contrasts_are_orthonormal_and_cancel_a_common_part():
    K = 4
    H = helmert(np.eye(K))  # (K - 1, K): the contrast matrix itself
    np.testing.assert_allclose(H @ H.T, np.eye(K - 1), atol=1e-15)
    np.testing.assert_allclose(H @ np.ones(K), 0.0, atol=1e-15)
    rng = np.random.default_rng(0)
    W = rng.standard_normal((K, 5)) + np.arange(5)  # a common part in every row
    np.testing.assert_allclose(helmert(W), H @ (W - np.arange(5)), atol=1e-12)


def _repeats(surface_sigma: float, K: int, seed0: int, **kw):
    sims, mcs = [], []
    for k in range(K):
        sc = PanelScenario(
            preset="H",
            width=0.4,
            height=0.4,
            distance=5.0,
            seed=seed0 + k,
            surface_sigma=surface_sigma,
            surface_length=0.03,
            surface_seed=5,
            **kw,
        )
        sim = simulate_panel(sc)
        sims.append(sim)
        mcs.append(extract_plane(sim.scan, None, PRIOR).misclosures)
    return sims, common_cells(mcs)


def _realised_variance(sim, rep) -> float:
    """The variance of the simulated surface on the shared cells, its best plane removed: the truth
    the estimate is compared with (one realisation of the process)."""
    pt = sim.polar_true
    c, r = rep.cols, rep.rows
    P = polar_to_cartesian(pt["r"][c, r], pt["phi"][c, r], pt["lam"][c, r])
    n = np.asarray(sim.truth["plane"]["normal"])
    h = P @ n - sim.truth["plane"]["d"]
    X = np.stack([np.ones(c.size), c, r], 1).astype(float)
    e = h - X @ np.linalg.lstsq(X, h, rcond=None)[0]
    return float(e @ e / e.size)


def test_the_surface_variance_is_recovered_from_three_repeats():
    sims, rep = _repeats(0.2e-3, 3, 100)
    st = fit_surface(rep)
    truth = _realised_variance(sims[0], rep)
    assert st.detected
    # sigma^2 within 3 jackknife standard errors of the realised surface's variance
    se_s2 = 2 * st.sigma * st.se_sigma
    assert abs(st.sigma**2 - truth) < 3 * se_s2
    assert 0.015 < st.length < 0.06  # the simulated 30 mm, one realisation of the process


@pytest.mark.parametrize("seed0", [200, 300])
def test_no_surface_is_not_detected(seed0):
    _, rep = _repeats(0.0, 2, seed0)
    st = fit_surface(rep)
    assert not st.detected
    assert st.sigma < 4 * st.se_sigma + 1e-12


def test_repeats_from_another_position_are_refused():
    a = extract_plane(
        simulate_panel(PanelScenario(preset="H", width=0.4, height=0.4, seed=1)).scan, None, PRIOR
    )
    b = extract_plane(
        simulate_panel(PanelScenario(preset="H", width=0.4, height=0.4, distance=10.0, seed=2)).scan,
        None,
        PRIOR,
    )
    with pytest.raises(TlsnoiseError, match=r"shares .* of its .* cells") as e:
        common_cells([a.misclosures, b.misclosures], ("one.ptx", "two.ptx"))
    assert e.value.field == "repeat"


def test_analyze_repeat_end_to_end(tmp_path):
    """Two repeated scans with a surface: the noise from their contrast is the truth's, the surface
    is found and the across-line correlation attributed to it; a single scan cannot attribute."""
    from tlsnoise.cli.main import main

    for k in (1, 2):
        assert (
            main(
                [
                    "simulate",
                    "--out",
                    str(tmp_path / f"s{k}"),
                    "--preset",
                    "H",
                    "--width",
                    "0.4",
                    "--height",
                    "0.4",
                    "--surface",
                    "0.2,30",
                    "--surface-seed",
                    "5",
                    "--seed",
                    str(k),
                ]
            )
            == 0
        )
    out = tmp_path / "out"
    args = [
        "analyze",
        str(tmp_path / "s1.ptx"),
        str(tmp_path / "s2.ptx"),
        "--repeat",
        "--preset",
        "H",
        "--min-length",
        "64",
    ]
    assert main([*args, "--out", str(out), "--no-report", "--quiet"]) == 0
    d = json.loads((out / "result.json").read_text())
    surf = d["sources"]["surface"]
    assert surf["detected"] and surf["attribution"]["attributed_to"] == "surface"
    r = d["sources"]["sources"]["r"]
    assert abs(r["sigma"] - 0.3e-3) < 3 * r["se"]["sigma"]
    m = json.loads((out / "model.json").read_text())
    assert m["schema"] == "tlsnoise.model/3" and m["surface"]["n_repeats"] == 2
    # one scan alone: the surface enters the noise estimate, and nothing tells it from noise in time
    one = tmp_path / "one"
    assert (
        main(
            [
                "analyze",
                str(tmp_path / "s1.ptx"),
                "--preset",
                "H",
                "--min-length",
                "64",
                "--out",
                str(one),
                "--no-report",
                "--quiet",
            ]
        )
        == 0
    )
    d1 = json.loads((one / "result.json").read_text())
    assert d1["sources"]["surface"] is None
    assert main(["analyze", str(tmp_path / "s1.ptx"), "--repeat", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()  # refused before any work


def test_surface_covariance_of_a_fit_is_the_dense_product():
    """``N G^T C_h G N`` by the 2-D FFT against the dense m x m product; adjust carries it, deform not."""
    from dataclasses import replace

    from tlsnoise.adjustment.weighted import fit_with_model, inlier_observations
    from tlsnoise.extraction.target import grid_steps
    from tlsnoise.geometry.ghm import condition_rows
    from tlsnoise.model.observation import LineBlockCovariance
    from tlsnoise.model.propagation import surface_covariance
    from tlsnoise.model.stochastic import ChannelModel, StochasticModel, SurfaceModel

    scan = simulate_panel(PanelScenario(preset="SH", width=0.04, height=0.06, seed=3)).scan
    plane = extract_plane(scan, None, PRIOR)
    m = StochasticModel(
        {
            "r": ChannelModel(0.3e-3, 0.5, 0.9),
            "phi": ChannelModel(2 * ARCSEC),
            "lam": ChannelModel(2 * ARCSEC),
        },
        surface=SurfaceModel(0.2e-3, 0.01),
    )
    cols, rows, obs = inlier_observations(plane, scan)
    plain, _ = fit_with_model(plane, scan, replace(m, surface=None))
    steps = grid_steps(cols, rows, scan.xyz[cols, rows])
    got = surface_covariance(plain, obs, cols, rows, m, steps)
    P, B = condition_rows("polar", obs + plain.residuals, plain.normal)
    A = np.hstack([P, -np.ones((P.shape[0], 1))])
    G = LineBlockCovariance(m, cols, rows).solve_M(B, A)
    X = cols[:, None, None] - cols[None, :, None]
    D = X * steps[0] + (rows[:, None, None] - rows[None, :, None]) * steps[1]
    C = 0.2e-3**2 * np.exp(-0.5 * np.sum(D * D, -1) / 0.01**2)
    N = plain.cov_apriori
    ref = N @ G.T @ C @ G @ N
    assert np.abs(got - ref).max() <= 1e-9 * np.abs(ref).max()
    full, _ = fit_with_model(plane, scan, m)
    np.testing.assert_allclose(full.cov_apriori, plain.cov_apriori + got, rtol=1e-10)
    nos, _ = fit_with_model(plane, scan, m, surface=False)
    np.testing.assert_allclose(nos.cov_apriori, plain.cov_apriori, rtol=1e-12)
