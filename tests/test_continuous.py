"""The continuous time model: the plane's covariance across lines against a dense reference, the
likelihood of the line sums (its derivatives, its covariance against the dense double sum), the
time model chosen on seeded scans with known truth, and schema 3 of the model file."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from tlsnoise.adjustment.weighted import fit_with_model, inlier_observations
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.target import PolarPrior, extract_plane
from tlsnoise.geometry.ghm import condition_rows
from tlsnoise.model.observation import LineBlockCovariance
from tlsnoise.model.propagation import FitSensitivity, parameter_distribution
from tlsnoise.model.schema import validate_model
from tlsnoise.model.stochastic import ChannelModel, StochasticModel, TimeModel
from tlsnoise.noise.acvf import fgn_acvf
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
from tlsnoise.units import ARCSEC

P_SH = 19531  # samples from one line to the next at the SH preset


def _model(P: float, rho: float = 0.2, est: bool = False) -> StochasticModel:
    m = StochasticModel(
        {
            "r": ChannelModel(0.3e-3, 0.6, 0.95),
            "phi": ChannelModel(2 * ARCSEC, 0.4, 0.9),
            "lam": ChannelModel(2 * ARCSEC, 0.3, 0.8),
        },
        rho=rho,
        time=TimeModel("continuous", P),
    )
    if est:
        names = ["r.sigma", "r.R", "r.H", "phi.R", "phi.H"]
        cov = np.diag([1e-10, 0.01, 1e-4, 0.01, 9e-4]).tolist()
        m = replace(m, meta={"estimation": {"names": names, "cov": cov}})
    return m


@pytest.fixture(scope="module")
def small():
    """A 3 x 5 cm panel at 5 m, SH (17 lines of at most 32 rows), yawed 30 degrees."""
    scan = simulate_panel(
        PanelScenario(preset="SH", width=0.03, height=0.05, yaw=math.radians(30), seed=4)
    ).scan
    plane = extract_plane(scan, None, PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC))
    cols, rows, obs = inlier_observations(plane, scan)
    return plane, scan, cols, rows, obs


def _dense_truth(model: StochasticModel, cols, rows, B) -> np.ndarray:
    """The misclosures' covariance ``B Sigma_ll B^T`` under the continuous model, point by point."""
    t = cols * float(model.time.samples_per_line) + rows
    lag = np.abs(t[:, None] - t[None, :])
    M = np.zeros((t.size, t.size))
    for k, c in enumerate(("r", "phi", "lam")):
        ch = model.channels[c]
        C = ch.sigma**2 * (ch.R * fgn_acvf(ch.H, lag) + (1 - ch.R) * (lag == 0))
        M += B[:, k, None] * C * B[None, :, k]
    p, q = model.channels["phi"], model.channels["lam"]
    X = model.rho * p.sigma * q.sigma * math.sqrt(p.R * q.R) * fgn_acvf(0.5 * (p.H + q.H), lag)
    M += B[:, 1, None] * X * B[None, :, 2] + B[:, 2, None] * X * B[None, :, 1]
    return M


@pytest.mark.parametrize("P", [40.0, 1000.0, P_SH])
def test_continuous_covariance_is_the_dense_sandwich(small, P):
    """``N + N X N`` equals ``N A^T M^-1 M_true M^-1 A N`` with the dense m x m truth; lines of at most
    32 rows are binned one row per bin, so the two agree to rounding."""
    plane, scan, cols, rows, obs = small
    m = _model(P)
    full, _ = fit_with_model(plane, scan, m)
    assert full.cov_lines is not None
    Pm, B = condition_rows("polar", obs + full.residuals, full.normal)
    A = np.hstack([Pm, -np.ones((Pm.shape[0], 1))])
    G = LineBlockCovariance(m, cols, rows).solve_M(B, A)
    N = full.cov_lines
    ref = N @ G.T @ _dense_truth(m, cols, rows, B) @ G @ N
    assert np.abs(full.cov_apriori - ref).max() <= 1e-8 * np.abs(ref).max()
    # the across-line part is not negligible here: the offset's variance grows
    g = np.r_[-scan.xyz[plane.inliers].mean(axis=0), 1.0]
    assert g @ ref @ g > 1.2 * (g @ N @ g)


def test_lines_independent_keeps_the_per_line_covariance(small):
    plane, scan, *_ = small
    m = replace(_model(P_SH), time=TimeModel())
    full, _ = fit_with_model(plane, scan, m)
    assert full.cov_lines is None and full.N_lines is full.cov_apriori


def test_sensitivity_under_the_continuous_model(small):
    """The predictive draws carry the across-line term: at the estimate they give the fit's own
    covariance, elsewhere the dense sandwich of that model."""
    plane, scan, cols, rows, obs = small
    m = _model(P_SH, est=True)
    full, _ = fit_with_model(plane, scan, m)
    fs = FitSensitivity(full, obs, cols, rows, m, parameter_distribution(m))
    mean = parameter_distribution(m).mean
    np.testing.assert_allclose(fs.covariance(mean), full.cov_apriori, rtol=1e-7, atol=1e-20)
    theta = np.array([0.36e-3, 0.3, 0.9237, 0.55, 0.83])
    truth = replace(
        m,
        channels={
            **m.channels,
            "r": ChannelModel(*theta[:3]),
            "phi": ChannelModel(2 * ARCSEC, theta[3], theta[4]),
        },
    )
    Pm, B = condition_rows("polar", obs + full.residuals, full.normal)
    A = np.hstack([Pm, -np.ones((Pm.shape[0], 1))])
    G = LineBlockCovariance(m, cols, rows).solve_M(B, A)
    N = full.cov_lines
    # the cross term at the estimate's values (FitSensitivity holds it fixed)
    held = _dense_truth(replace(truth, rho=0.0), cols, rows, B) + (
        _dense_truth(m, cols, rows, B) - _dense_truth(replace(m, rho=0.0), cols, rows, B)
    )
    ref = N @ G.T @ held @ G @ N
    got = fs.covariance(theta)
    assert np.abs(got - ref).max() <= 1e-7 * np.abs(ref).max()


# ---------------------------------------------------------------------- the line sums' likelihood


@pytest.fixture(scope="module")
def line_sums_model():
    from tlsnoise.noise.sources import plane_source_data
    from tlsnoise.noise.sources.continuous import MeansTerm
    from tlsnoise.noise.sources.spectral import SpectralModel

    noise = {
        "r": ChannelNoise(0.3e-3, 0.6, 0.95),
        "phi": ChannelNoise(2 * ARCSEC, 0.5, 0.9),
        "lam": ChannelNoise(2 * ARCSEC, 0.5, 0.85),
    }
    sc = PanelScenario(
        preset="SH",
        width=0.05,
        height=0.1,
        yaw=math.radians(40),
        noise=noise,
        seed=11,
        time_model="continuous",
    )
    scan = simulate_panel(sc).scan
    plane = extract_plane(scan, None, PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC))
    data = plane_source_data(plane)
    within = SpectralModel.build(data, with_means=False)
    term = MeansTerm.build(within, P_SH, True)
    return within, term, data


def _theta():
    from tlsnoise.noise.sources.params import Theta

    th = Theta.from_sources(
        {"r": (0.3e-3, 0.6, 0.95), "phi": (2 * ARCSEC, 0.5, 0.9), "lam": (2 * ARCSEC, 0.5, 0.85)}
    ).values.copy()
    return th


def test_line_sums_score_and_information_match_finite_differences(line_sums_model):
    within, term, _ = line_sums_model
    from tlsnoise.noise.sources.params import IDX

    th = _theta()
    th[IDX["c_x"]] = 0.1 * math.sqrt(th[IDX["c_phi"]] * th[IDX["c_lam"]])
    E, D = within.evaluate(th)
    _, score, info = term.evaluate(th, E, D)
    for name in ("a_r", "c_r", "H_r", "c_phi", "H_phi", "H_lam", "c_x"):
        i = IDX[name]
        h = 1e-5 * max(abs(th[i]), 1e-12) if not name.startswith("H") else 1e-6
        up, dn = th.copy(), th.copy()
        up[i] += h
        dn[i] -= h
        fd = -(
            term.evaluate(up, within.evaluate(up, deriv=False)[0])[0]
            - term.evaluate(dn, within.evaluate(dn, deriv=False)[0])[0]
        ) / (4 * h)
        assert score[i] == pytest.approx(fd, rel=2e-4, abs=1e-6 * abs(score[i]) + 1e-12 / h), name
    # the information is the expected outer product of the score: positive semi-definite, and its
    # diagonal in c_r the Gaussian value 1/2 tr((S^-1 dS)^2) (checked through its symmetry and sign)
    assert np.allclose(info, info.T)
    k = [IDX[n] for n in ("c_r", "H_r", "c_phi", "H_phi")]
    sub = info[np.ix_(k, k)]
    d = np.sqrt(np.diag(sub))
    assert np.all(d > 0) and np.linalg.eigvalsh(sub / np.outer(d, d))[0] > -1e-9


def test_line_sums_covariance_is_the_dense_double_sum(line_sums_model):
    """The sums' covariance between lines, binned, against the point-by-point double sum; the bins
    change gamma by (2 - 2H) width / P at most."""
    within, term, data = line_sums_model
    from tlsnoise.noise.sources.params import IDX

    th = _theta()
    E, _ = within.evaluate(th, deriv=False)
    t = term.targets[0]
    Sig, _ = term._sigma(t, th, E / term.lever, None, term._modulations(th), False)
    pos = data.pos if data.pos is not None else np.arange(data.m) - np.repeat(data.starts, data.lengths)
    rows_all = data.row0[data.seg] + pos
    cols_all = data.lines[data.seg]
    ref = np.zeros_like(Sig)
    lines = [int(data.lines[s]) for s in t.seg]
    idx = [np.flatnonzero(data.seg == s) for s in t.seg]
    for a in range(len(lines)):
        for b in range(len(lines)):
            if a == b:
                continue
            ia, ib = idx[a], idx[b]
            lag = (
                (cols_all[ib][None, :] - cols_all[ia][:, None]) * P_SH
                + rows_all[ib][None, :]
                - rows_all[ia][:, None]
            )
            v = 0.0
            for k, s in enumerate(("r", "phi", "lam")):
                c, H = th[IDX[f"c_{s}"]], th[IDX[f"H_{s}"]]
                v += c * data.B[ia, k] @ fgn_acvf(H, lag) @ data.B[ib, k]
            ref[a, b] = v
    off = ~np.eye(len(lines), dtype=bool)
    assert np.allclose(Sig[off], ref[off], rtol=1e-3, atol=1e-3 * np.abs(ref[off]).max())


# ---------------------------------------------------------------------- the time model on seeded scans


@pytest.mark.parametrize(("time_model", "seed"), [("continuous", 80_000), ("lines_independent", 70_000)])
def test_the_time_model_the_data_choose(time_model, seed):
    """A 0.5 m panel at 5 m (H preset, 161 lines): the likelihood chooses the truth's time model, and
    the range noise comes out within 3 standard errors of 0.3 mm (the per-line model gave 0.467 mm
    on a continuous scan)."""
    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.pipeline.options import AnalysisOptions

    noise = {
        "r": ChannelNoise(0.3e-3, 0.6, 0.95),
        "phi": ChannelNoise(2 * ARCSEC, 0.6, 0.95),
        "lam": ChannelNoise(2 * ARCSEC, 0.55, 0.95),
    }
    sc = PanelScenario(
        preset="H", width=0.5, height=0.5, noise=noise, distance=5.0, seed=seed, time_model=time_model
    )
    res = analyze_scan(simulate_panel(sc).scan, **AnalysisOptions(preset="H").pipeline_kwargs())
    tm = res.sources.across.time
    assert tm["model"] == time_model
    r = res.sources.params["r"]
    assert abs(r["sigma"] - 0.3e-3) < 3 * r["se"]["sigma"]
    from tlsnoise.model.schema import build_model

    doc = build_model(res)
    assert doc["schema"] == "tlsnoise.model/3" and doc["time"]["model"] == time_model
    m = StochasticModel.from_dict(validate_model(json.loads(json.dumps(doc))))
    assert m.time.kind == time_model
    assert m.time.samples_per_line == pytest.approx(9765.6, abs=1)


# ---------------------------------------------------------------------- schema 3


def _doc(time):
    return {
        "schema": "tlsnoise.model/3",
        "sources": {"r": {"sigma": 3e-4, "R": 0.5, "H": 0.9}},
        "time": time,
    }


def test_schema_3_time_entry_is_checked():
    ok = validate_model(_doc({"model": "continuous", "samples_per_line": 9765.6}))
    assert StochasticModel.from_dict(ok).time.continuous
    for bad, field in (
        (None, "time"),
        ({"model": "sometimes"}, "time.model"),
        ({"model": "continuous"}, "time.samples_per_line"),
        ({"model": "continuous", "samples_per_line": 0.5}, "time.samples_per_line"),
    ):
        with pytest.raises(TlsnoiseError) as e:
            validate_model(_doc(bad), "m.json")
        assert e.value.field == field and "m.json" in str(e.value)


def test_schema_2_reads_as_lines_independent():
    doc = {"schema": "tlsnoise.model/2", "sources": {"r": {"sigma": 3e-4, "R": 0.5, "H": 0.9}}}
    m = StochasticModel.from_dict(validate_model(doc))
    assert m.time.kind == "lines_independent" and not m.time.continuous


# ---------------------------------------------------------------------- vcm across lines


def test_dense_lines_is_the_point_by_point_covariance():
    m = _model(50.0)
    n, L = 6, 3
    S = m.dense_lines(n, L, ordering="point")
    cols = np.repeat(np.arange(L), n)
    rows = np.tile(np.arange(n), L)
    # one observation per channel at every point: B = identity per channel
    ref = np.zeros((3 * n * L, 3 * n * L))
    t = cols * 50.0 + rows
    lag = np.abs(t[:, None] - t[None, :])
    for k, c in enumerate(("r", "phi", "lam")):
        ch = m.channels[c]
        ref[k::3, k::3] = ch.sigma**2 * (ch.R * fgn_acvf(ch.H, lag) + (1 - ch.R) * (lag == 0))
    p, q = m.channels["phi"], m.channels["lam"]
    X = m.rho * p.sigma * q.sigma * math.sqrt(p.R * q.R) * fgn_acvf(0.5 * (p.H + q.H), lag)
    ref[1::3, 2::3] = X
    ref[2::3, 1::3] = X
    assert np.allclose(S, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # lines independent: the blocks across lines are zero
    Si = replace(m, time=TimeModel()).dense_lines(n, L)
    assert np.all(Si[: 3 * n, 3 * n :] == 0.0)


def test_vcm_writes_the_blocks_across_lines(tmp_path):
    from tlsnoise.cli.main import main

    doc = {
        "schema": "tlsnoise.model/3",
        "sources": {
            "r": {"sigma": 3e-4, "R": 0.6, "H": 0.95},
            "phi": {"sigma": 1e-5, "R": 0.0, "H": 0.5},
            "lam": {"sigma": 1e-5, "R": 0.0, "H": 0.5},
        },
        "time": {"model": "continuous", "samples_per_line": 19531.0},
    }
    mp = tmp_path / "model.json"
    mp.write_text(json.dumps(doc))
    assert main(["vcm", str(mp), "--n", "4", "--lines", "3", "--out", str(tmp_path / "d.npz")]) == 0
    d = np.load(tmp_path / "d.npz")
    assert d["covariance"].shape == (36, 36) and str(d["time_model"]) == "continuous"
    m = StochasticModel.from_dict(validate_model(doc))
    np.testing.assert_allclose(d["covariance"], m.dense_lines(4, 3))
    # the range of line 0, row 0 with the range of line 1, row 0: sigma^2 R gamma_H(P)
    assert d["covariance"][0, 12] == pytest.approx(9e-8 * 0.6 * float(fgn_acvf(0.95, 19531.0)), rel=1e-12)
    out = tmp_path / "s.npz"
    assert main(["vcm", str(mp), "--n", "4", "--lines", "3", "--structured", "--out", str(out)]) == 0
    s = np.load(out)
    assert s["across_lines"].shape == (2, 3, 3, 7)
    np.testing.assert_allclose(s["across_lines"][1], m.across_blocks(4, 2))


def test_the_restricted_form_is_the_likelihood_of_the_projected_sums(line_sums_model):
    """``-2 log L`` of ``z = Q^T S`` computed directly (``Q^T Sigma Q``) equals the restricted form
    the fit evaluates (log det Sigma + log det(U^T Sigma^-1 U) + S^T P S)."""
    within, term, _ = line_sums_model
    th = _theta()
    E, _ = within.evaluate(th, deriv=False)
    t = term.targets[0]
    Sig, _ = term._sigma(t, th, E / term.lever, None, term._modulations(th), False)
    Sq = t.Q.T @ Sig @ t.Q
    direct = float(np.linalg.slogdet(Sq)[1] + t.z @ np.linalg.solve(Sq, t.z))
    assert term.evaluate(th, E)[0] == pytest.approx(direct, rel=1e-9, abs=1e-7)


def test_the_continuous_fit_does_not_depend_on_the_prior():
    """The same data under the continuous time model (a 0.5 m panel at 5 m, H preset, flicker
    continuous in time), the prior scaled by 0.3 and 3: the estimates agree within 0.2 SE (the prior
    is one start of several, not an anchor)."""
    from tlsnoise.noise.sources import SOURCES, fit_sources, plane_source_data

    scen = PanelScenario(preset="H", width=0.5, height=0.5, seed=80_001, time_model="continuous")
    data = plane_source_data(
        extract_plane(simulate_panel(scen).scan, None, PolarPrior(0.3e-3, 0.0, 2 * ARCSEC, 2 * ARCSEC))
    )
    A = 2 * ARCSEC
    fits = {
        sc: fit_sources(
            data,
            prior={"r": 0.3e-3 * sc, "phi": A * sc, "lam": A * sc},
            samples_per_line=9765.6,
            time_model="continuous",
        )
        for sc in (0.3, 1.0, 3.0)
    }
    ref = fits[1.0]
    assert ref.likelihood.endswith("flicker continuous in time")
    assert ref.params["r"]["identified"]["sigma"] and ref.params["r"]["identified"]["H"]
    for fit in fits.values():
        for s in SOURCES:
            if not ref.params[s]["identified"]["sigma"]:
                continue
            for name in ("sigma", "R", "H"):
                se = ref.params[s]["se"][name]
                if se is None:
                    continue
                a, b = fit.params[s][name], ref.params[s][name]
                assert abs(a - b) <= 0.2 * se, (s, name, a, b, se)
