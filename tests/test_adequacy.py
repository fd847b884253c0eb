"""Model adequacy (tlsnoise.noise.adequacy) and one-sided profile bounds (tlsnoise.noise.intervals):
null distributions against simulation, size and power on seeded series, the verdicts in the CLI and
the report, and the real floor of the E57 file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import run_cli, shared_file
from tlsnoise.noise.adequacy import channel_adequacy, greenwood_sf, low_band_p
from tlsnoise.noise.estimators import compare_models
from tlsnoise.noise.intervals import LR_ONE_SIDED_95, profile_bound, whittle_objective
from tlsnoise.noise.spectra import fgn_basis, fourier_frequencies, periodogram
from tlsnoise.simulation import mixed_noise


def _sd(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize("m", [8, 64, 500])
def test_greenwood_tail_matches_simulation(m):
    """Milhoj's statistic on i.i.d. exponentials (the null): the Pearson III tail rejects at the
    nominal rate.  Tolerance: 3 binomial SE plus 0.7 % for the approximation (4.4-5.0 % measured)."""
    rng = np.random.default_rng(m)
    N = 20_000
    x = rng.exponential(size=(N, m))
    T = m * (x * x).sum(1) / x.sum(1) ** 2
    p = greenwood_sf(T, m)
    for a, extra in ((0.05, 0.007), (0.01, 0.003)):
        rate = float(np.mean(p < a))
        assert abs(rate - a) < 3 * _sd(a, N) + extra, (m, a, rate)


def test_low_band_is_exact_beta():
    rng = np.random.default_rng(2)
    N, m = 20_000, 100
    x = rng.exponential(size=(N, m))
    b, p = low_band_p(x, np.full(N, m))
    assert np.allclose(b, x[:, :5].sum(1) / x.sum(1))  # 5 % of 100 frequencies
    for a in (0.05, 0.01):
        assert abs(np.mean(p < a) - a) < 3 * _sd(a, N)


def _fits(x):
    mc = compare_models(x)
    return mc.fits["wn+fgn"], mc.fits["wn"]


def test_size_under_the_model_and_verdict_adequate():
    """600 lines of white + fGn (R 0.5, H 0.85, n = 256): Milhoj's test rejects at about its level,
    the channel is adequate, flicker is detected."""
    rng = np.random.default_rng(11)
    N = 600
    f, w = _fits(mixed_noise(1.0, 0.5, 256, N, rng, H=0.85))
    rate = float(np.mean(f["gof_p"] < 0.05))
    assert 0.05 - 3 * _sd(0.05, N) < rate < 0.05 + 3 * _sd(0.05, N), rate
    assert float(np.mean(f["gof_low_p"] < 0.05)) < 0.05 + 3 * _sd(0.05, N)
    ad = channel_adequacy(f, w)
    assert ad["verdict"] == "adequate" and ad["problems"] == [] and ad["flicker_detected"]


def test_verdict_refers_to_the_tests_real_size():
    """Each line's own fit follows its lowest frequencies, so the low-band test rejects far fewer
    model-true lines than its nominal 5 % (none of the 1,000 simulated at the pooled model here).  A
    ramp along every line (random slope, the lines otherwise white + fGn, R 0.5, H 0.85) makes 17 of
    300 lines reject: against the nominal 5 % that stays 'adequate' (binomial p 0.33), against the
    simulated null rate (at least 3 / 1,000) it is 'not adequate'.  On the same lines without the
    ramp, both say 'adequate'."""
    from tlsnoise.noise.bias import line_bias

    rng = np.random.default_rng(5)
    N, n = 300, 256
    x = mixed_noise(1.0, 0.5, n, N, rng, H=0.85)
    t = np.arange(n) / n - 0.5
    null = line_bias(0.5, 0.5, 0.85, np.full(N, n)).null_rates
    assert null["low_band"] < 0.005 and 0.02 < null["milhoj"] < 0.08
    ramp = x + 2.0 * t * rng.standard_normal((N, 1))
    for data, calibrated in ((x, "adequate"), (ramp, "not adequate")):
        f, w = _fits(data - data.mean(axis=1, keepdims=True))
        assert channel_adequacy(f, w)["verdict"] == "adequate"
        ad = channel_adequacy(f, w, null_rates=null)
        assert ad["verdict"] == calibrated, ad
    assert ad["low_band"]["lines_rejecting"] >= 10


def test_the_pooled_fit_disagreeing_is_said():
    """Lines that pass their own tests while the pooled fit's p is below 0.001: the verdict says the
    pooled fit disagrees and which of its tests, instead of a bare 'adequate'."""
    rng = np.random.default_rng(11)
    f, w = _fits(mixed_noise(1.0, 0.5, 256, 200, rng, H=0.85))
    ad = channel_adequacy(f, w, pooled_gof={"milhoj_p": 1e-6, "low_band_p": 0.4})
    assert ad["verdict"] == "adequate line by line; the pooled fit disagrees"
    assert any("Milhoj p = 1e-06" in n for n in ad["problems"])
    assert channel_adequacy(f, w, pooled_gof={"milhoj_p": 0.2, "low_band_p": 0.4})["verdict"] == "adequate"


def test_white_noise_no_flicker_detected():
    """On white noise the likelihood-ratio test (chi^2(2) at 95 %) is conservative: at most its level."""
    rng = np.random.default_rng(12)
    N = 600
    f, w = _fits(rng.standard_normal((N, 256)))
    lr = 2 * (w.neg_loglik - f.neg_loglik)
    assert float(np.mean(lr > 5.991)) < 0.05 + 3 * _sd(0.05, N)
    ad = channel_adequacy(f, w)
    assert ad["verdict"] == "adequate" and not ad["flicker_detected"]
    assert any("no flicker noise detected" in n for n in ad["notes"])


def test_a_curved_target_is_not_adequate():
    """A parabola along the line (a curved target) on top of white + fGn noise: the verdict says so
    and points at --detrend."""
    rng = np.random.default_rng(13)
    x = mixed_noise(1.0, 0.5, 256, 300, rng, H=0.85) + 3 * np.linspace(-1, 1, 256) ** 2
    f, w = _fits(x - x.mean(axis=1, keepdims=True))
    ad = channel_adequacy(f, w)
    assert ad["verdict"] == "not adequate"
    assert ad["milhoj"]["p_binomial"] < 1e-6
    assert any("--detrend linear" in a for a in ad["advice"])


def _dense_bound(x, which):
    """The same one-sided bound from a dense grid of the objective (an independent search)."""
    _, I = periodogram(x - x.mean())
    I = np.ravel(I)
    w = fourier_frequencies(x.size)
    basis = fgn_basis(w)
    rhos = np.linspace(0, 1, 201)
    Hs = np.linspace(0.5, 0.99, 99)
    L = np.array([[whittle_objective(I, w, r, h, basis) for h in Hs] for r in rhos])
    lmin = L.min()
    if which == "R_upper":
        prof = L[:, Hs >= 0.75 - 1e-12].min(axis=1)
        ok = 2 * (prof - lmin) <= LR_ONE_SIDED_95
        return rhos[ok].max()
    prof = L.min(axis=0)
    ok = 2 * (prof - lmin) <= LR_ONE_SIDED_95
    return Hs[ok].min()


def test_profile_bounds_equal_a_dense_grid():
    rng = np.random.default_rng(21)
    white = rng.standard_normal(512)
    f, _ = _fits(white[None, :])
    got = profile_bound(white, "R_upper", {"rho": float(f["rho"][0]), "H": float(f["H"][0])})["bound"]
    assert got == pytest.approx(_dense_bound(white, "R_upper"), abs=0.01)
    fl = mixed_noise(1.0, 0.7, 512, 1, rng, H=0.97)[0]
    f, _ = _fits(fl[None, :])
    got = profile_bound(fl, "H_lower", {"rho": float(f["rho"][0]), "H": float(f["H"][0])})["bound"]
    assert got == pytest.approx(_dense_bound(fl, "H_lower"), abs=0.006)


def test_h_lower_bound_covers_the_truth():
    """Series of white + fGn with H = 0.95 whose estimate runs to the bound 0.99: the one-sided
    95 % bound H >= b lies above the truth in at most 5 % (+ 3 SE) of them."""
    from tlsnoise.noise.estimators.results import Flag

    rng = np.random.default_rng(31)
    x = mixed_noise(1.0, 0.5, 256, 240, rng, H=0.95)
    f, _ = _fits(x)
    at = np.flatnonzero((f.flags & int(Flag.AT_UPPER)) != 0)
    assert at.size >= 40
    bounds = [profile_bound(x[i], "H_lower", {"rho": f["rho"][i], "H": f["H"][i]})["bound"] for i in at]
    b = np.array([0.5 if v is None else v for v in bounds])  # not bounded: H >= 0.5
    miss = float(np.mean(b > 0.95))
    assert miss < 0.05 + 3 * _sd(0.05, at.size), (miss, at.size)


def test_series_cli_on_white_noise(tmp_path):
    rng = np.random.default_rng(41)
    p = tmp_path / "white.csv"
    np.savetxt(p, rng.standard_normal((1000, 3)), delimiter=",", header="r,phi,lam", comments="")
    res = run_cli("series", str(p))
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("no flicker detected") == 3
    assert res.stdout.count("% (95 %, profile likelihood)") == 3
    assert "H = " not in res.stdout.split("joint WN + fGn")[1].split("\n")[0]
    doc = json.loads(run_cli("series", str(p), "--json").stdout)
    for c in ("r", "phi", "lam"):
        ub = doc["bounds"][c]["R_upper"]["bound"]
        assert 0 < ub < 0.4
        assert doc["adequacy"][c]["flicker_detected"] is False


@pytest.mark.slow
def test_real_floor_says_the_model_does_not_fit(tmp_path):
    """The guide's real-floor example: the CLI and the report say that white + fGn does not fit, with
    the test's p-value, and print no H at the bound as a result."""
    e57 = shared_file("pumpAVisualReferenceImage.e57")
    out = tmp_path / "floor"
    res = run_cli(
        "analyze", str(e57), "--out", str(out), "--quiet", "--cols", "0:128",
        "--box=-10:10,-10:10,-1.95:-1.75", "--sigma-range", "1", "--verbose",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    txt = res.stdout
    table = txt.split("residual series of")[1].split("white + fGn model of the residual series")[0]
    for c in ("r", "phi", "lam"):
        assert f"{c:5} not adequate:" in txt  # the details (--verbose)
        row = next(ln for ln in table.splitlines() if ln.strip().startswith(c + " "))
        assert row.rstrip().endswith("NOT adequate")
    assert "binomial p = " in txt and "H >= " in txt
    assert "0.990 ±" not in table and "0.99 ±" not in table  # no H at the bound as a result
    page = (out / "report.html").read_text()
    assert page.index("the white + fGn model is not adequate") < page.index("<h2>Scan</h2>")
    model = json.loads((out / "model.json").read_text())
    for c in ("r", "phi", "lam"):
        ch = model["residual_channels"][c]
        assert ch["adequacy"]["verdict"] == "not adequate"
        assert ch["bounds"]["H_lower"]["kind"] == "H >="
    # the range flicker sits at the H bound: H held there, said as such (not printed as an estimate)
    assert model["sources"]["r"]["origin"]["H"] == "bound"
    assert "at the bound 0.99 (sigma, R conditional on it)" in txt
    # the model of the real floor passes vcm (issue 17, done-when)
    v = run_cli("vcm", str(out / "model.json"), "--n", "300", "--out", str(tmp_path / "v.npz"))
    assert v.returncode == 0, v.stderr
