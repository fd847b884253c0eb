"""Whittle estimators against independent references and seeded simulations with known truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import reference_dir
from tlsnoise.noise.crb import cramer_rao_wn_fgn, whittle_crb
from tlsnoise.noise.estimators import (
    Flag,
    compare_models,
    fit_white,
    fit_whittle_fgn,
    fit_whittle_powerlaw,
    fit_wn_fgn,
    fit_wn_powerlaw,
)
from tlsnoise.noise.estimators.inference import profile_objective
from tlsnoise.noise.estimators.shapes import fgn_shape
from tlsnoise.noise.spectra import periodogram
from tlsnoise.simulation import fgn, powerlaw_noise


def load_reference():
    ref = reference_dir()
    doc = json.loads((ref / "reference.json").read_text())
    return [(s, np.loadtxt(ref / s["file"])) for s in doc["series"]]


# ------------------------------------------------------------------ independent implementations
def test_longmemo_objective_matches_whittleest():
    """R 4.2.2, longmemo 1.1-4, WhittleEst(x, model = "fGn") (tests/data/reference/README.md)."""
    checked = 0
    for s, x in load_reference():
        ref = s["longmemo_WhittleEst"]["H"]
        if min(abs(ref - 0.1), abs(ref - 0.99)) < 1e-3:
            continue  # WhittleEst at its search bound
        got = fit_whittle_fgn(x, objective="longmemo")["H"][0]
        assert abs(got - ref) <= 0.001, (s["file"], got, ref)
        checked += 1
    assert checked >= 15


def test_profile_whittle_close_to_whittleest():
    for s, x in load_reference():
        got = fit_whittle_fgn(x)
        assert abs(got["H"][0] - s["longmemo_WhittleEst"]["H"]) <= 0.012, s["file"]
        # standard errors agree with WhittleEst's asymptotic ones to a few per cent
        assert got.se["H"][0] == pytest.approx(s["longmemo_WhittleEst"]["se"], rel=0.06)


def test_joint_within_two_se_of_exact_likelihood():
    """Exact Gaussian ML of s2 [(1-R) I + R Gamma_H] (tests/data/reference) vs the joint Whittle fit."""
    compared = 0
    for s, x in load_reference():
        e = s["exact_mle_wn_fgn"]
        fit = fit_wn_fgn(x, bounds=(0.01, 0.99))  # like the reference: H in [0.01, ...]
        R, R_se = fit["R_model"][0], fit.se["R_model"][0]
        assert abs(R - e["R"]) <= 2 * R_se, (s["file"], R, e["R"], R_se)
        if e["R"] > 0.2:  # where white noise alone fits as well, H is degenerate
            H, H_se = fit["H"][0], fit.se["H"][0]
            assert abs(H - e["H"]) <= 2 * H_se, (s["file"], H, e["H"], H_se)
            compared += 1
    assert compared >= 15


# --------------------------------------------------------------------------- simulations
@pytest.mark.parametrize("H", [0.3, 0.7, 0.9])
def test_fgn_whittle_bias_and_spread(H):
    x = fgn(H, 1000, 400, np.random.default_rng(int(H * 100)))
    fit = fit_whittle_fgn(x)
    est = fit["H"]
    asym = float(np.median(fit.se["H"]))
    assert 0.015 < asym < 0.025  # the asymptotic sd at n = 1000 (about 0.020)
    assert abs(est.mean() - H) <= 0.01
    assert abs(est.std(ddof=1) / asym - 1) <= 0.2
    assert not np.any(fit.flags & Flag.NOT_CONVERGED)


def test_debiased_fgn_recovers_H():
    x = fgn(0.9, 1000, 200, np.random.default_rng(21))
    fit = fit_whittle_fgn(x, debiased=True)
    assert abs(fit["H"].mean() - 0.9) <= 0.01


def test_powerlaw_whittle_recovers_d():
    x = powerlaw_noise(0.3, 1000, 300, np.random.default_rng(22))
    fit = fit_whittle_powerlaw(x)
    se = float(np.median(fit.se["d"]))
    assert abs(fit["d"].mean() - 0.3) <= 4 * se / math.sqrt(300) + 0.005
    np.testing.assert_allclose(fit["alpha"], 2 * fit["d"])


def mixture(R, H, n, B, seed):
    rng = np.random.default_rng(seed)
    return np.sqrt(R) * fgn(H, n, B, rng) + np.sqrt(1 - R) * rng.standard_normal((B, n))


def test_joint_wn_fgn_efficient_at_n4000():
    """R = 0.8, H = 0.9: bias and spread of R against the Cramér-Rao bound.

    At n = 1000 the estimate is biased up by about 0.05 with a spread of 1.5x the bound; exact Gaussian
    maximum likelihood behaves alike there (docs/validation.md).  At n = 4000 the asymptotics hold.
    """
    n, B = 4000, 300
    fit = fit_wn_fgn(mixture(0.8, 0.9, n, B, 31))
    crb = whittle_crb(n, 0.8, 0.9)
    R = fit["R_model"]
    assert abs(R.mean() - 0.8) <= 0.02
    assert R.std(ddof=1) <= 1.25 * crb["R"]
    assert abs(fit["H"].mean() - 0.9) <= 0.01


def test_joint_grid_share_at_n1000():
    """The FN share of the observed spectrum (the joint estimators' R, docs/method.md) at n = 1000:
    spread within 1.25x its bound."""
    n, B = 1000, 400
    fit = fit_wn_fgn(mixture(0.8, 0.9, n, B, 32))
    from tlsnoise.noise.spectra import fgn_sd, fourier_frequencies

    w = fourier_frequencies(n)
    g = fgn_sd(w, 0.9)
    s = 0.2 / (2 * np.pi) + 0.8 * g
    true_grid_R = 0.8 * g.sum() / s.sum()
    med_se = float(np.median(fit.se["R"]))
    assert fit["R"].std(ddof=1) <= 1.25 * med_se
    assert abs(fit["R"].mean() - true_grid_R) <= 0.03


def test_joint_finds_global_optimum_against_fine_grid():
    n = 600
    x = mixture(0.6, 0.85, n, 12, 41)
    fit = fit_wn_fgn(x)
    _, I = periodogram(x)
    shape = fgn_shape((0.5, 0.99))  # the default box of fit_wn_fgn
    rhos = np.linspace(0, 1, 101)
    Hs = np.linspace(0.5, 0.99, 99)
    best = np.full(x.shape[0], np.inf)
    for r in rhos:
        for h in Hs:
            best = np.minimum(best, profile_objective(I, n, shape, r, h))
    ours = profile_objective(I, n, shape, fit["rho"], fit["H"])
    np.testing.assert_allclose(ours, fit.neg_loglik, rtol=1e-12)
    assert np.all(ours <= best + 1e-9)


def test_joint_on_white_noise_has_no_flicker():
    x = np.random.default_rng(5).standard_normal((200, 1000))
    fit = fit_wn_fgn(x)
    assert np.median(fit["R"]) < 0.05
    assert np.all(fit["H"] <= 0.99) and np.all(fit["H"] >= 0.01)
    at_zero = (fit.flags & Flag.R_AT_ZERO) != 0
    assert at_zero.mean() > 0.2  # many fits sit on the boundary, and say so
    assert np.all(np.isnan(fit.se["H"][(fit.flags & Flag.SINGULAR) != 0]))
    comp = compare_models(x[:100])
    assert (comp.best_bic == "wn").mean() >= 0.8


def test_joint_powerlaw_flicker():
    rng = np.random.default_rng(7)
    B, n = 200, 1000
    x = np.sqrt(0.6) * powerlaw_noise(0.5, n, B, rng) + np.sqrt(0.4) * rng.standard_normal((B, n))
    fit = fit_wn_powerlaw(x)
    assert abs(np.median(fit["d"]) - 0.5) <= 0.05
    assert 0 < np.median(fit["R"]) < 1


def test_batched_equals_single_and_unequal_lengths():
    x = mixture(0.5, 0.8, 300, 4, 9)
    full = fit_wn_fgn(x)
    for i in range(4):
        one = fit_wn_fgn(x[i])
        assert one["H"][0] == pytest.approx(full["H"][i], abs=1e-7)
    series = [x[0], x[1, :200], x[2], x[3, :100]]
    mixed = fit_wn_fgn(series)
    np.testing.assert_array_equal(mixed.n, [300, 200, 300, 100])
    assert mixed["H"][1] == pytest.approx(fit_wn_fgn(x[1, :200])["H"][0], abs=1e-7)
    assert mixed["H"][2] == pytest.approx(full["H"][2], abs=1e-7)
    assert mixed.flags[3] & Flag.SHORT


def test_ragged_batches_are_bit_identical_to_single_fits():
    """Series of many lengths share zero-padded batches (bucket widths set by each series' own length):
    every estimate equals the fit of that series alone, bit for bit, and the padding is invisible."""
    from tlsnoise.noise.estimators.batching import bucket_width

    assert [bucket_width(m) for m in (10, 16, 17, 63, 64, 65, 499, 1584)] == [
        10,
        16,
        24,
        64,
        64,
        72,
        512,
        1664,
    ]
    rng = np.random.default_rng(5)
    lengths = rng.integers(128, 900, 24)
    series = [mixture(0.5, 0.85, int(n), 1, int(k))[0] for k, n in enumerate(lengths)]
    comp = compare_models(series)
    half = compare_models(series[::2])
    for name in ("fgn", "powerlaw", "wn+fgn", "wn+powerlaw"):
        for i in (0, 1, 7):
            one = compare_models([series[i]]).fits[name]
            for k, v in one.estimates.items():
                assert v[0] == comp.fits[name].estimates[k][i], (name, k, i)
                assert one.se[k][0] == comp.fits[name].se[k][i] or np.isnan(one.se[k][0])
        for k, v in half.fits[name].estimates.items():
            np.testing.assert_array_equal(v, comp.fits[name].estimates[k][::2])


def test_constant_and_bad_series():
    from tlsnoise.errors import TlsnoiseError

    fit = fit_whittle_fgn(np.ones((2, 300)))
    assert np.all(fit.flags & Flag.CONSTANT) and np.all(np.isnan(fit["H"]))
    assert np.all(fit_white(np.zeros(300)).flags & Flag.CONSTANT)
    x = np.random.default_rng(0).standard_normal(300)
    x[10] = np.inf
    with pytest.raises(TlsnoiseError, match="infinite value at sample 10"):
        fit_wn_fgn(x)
    # NaN marks a missing sample (tlsnoise.noise.missing); a series needs 8 observed ones
    y = np.full(300, np.nan)
    y[:7] = 1.0
    with pytest.raises(TlsnoiseError, match="series 1 has 7 observed samples"):
        fit_wn_fgn([np.ones(300), y])


def test_aic_bic_definitions():
    x = mixture(0.7, 0.9, 800, 3, 2)
    comp = compare_models(x)
    for name, f in comp.fits.items():
        np.testing.assert_allclose(f.aic, 2 * f.k_params + 2 * f.neg_loglik)
        np.testing.assert_allclose(f.bic, f.k_params * np.log(f.n_freq) + 2 * f.neg_loglik)
        assert f.k_params == {"wn": 1, "fgn": 2, "powerlaw": 2, "wn+fgn": 3, "wn+powerlaw": 3}[name]
    # nested models: the joint fit is at least as likely as either component alone
    assert np.all(comp.fits["wn+fgn"].neg_loglik <= comp.fits["fgn"].neg_loglik + 1e-9)
    assert np.all(comp.fits["wn+fgn"].neg_loglik <= comp.fits["wn"].neg_loglik + 1e-9)


# ----------------------------------------------------------------------------- Cramér-Rao
def test_cramer_rao_values():
    crb = cramer_rao_wn_fgn(1000, 0.8, 0.9)
    assert crb["R"] == pytest.approx(0.047, abs=0.001)
    # near H = 1 the FN share is weakly identifiable on short, mean-removed series
    # (docs/method.md, Known limits)
    assert cramer_rao_wn_fgn(1000, 0.5, 0.99)["R"] > 1.0
    w = whittle_crb(1000, 0.8, 0.9)
    assert w["R"] == pytest.approx(crb["R"], rel=0.02)
    assert w["H"] == pytest.approx(crb["H"], rel=0.05)
