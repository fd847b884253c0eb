"""Missing samples kept as gaps inside a series (tlsnoise.noise.missing and the estimators that use it).

Exact cases: the masked periodogram's expectation against the dense quadratic form ``a^H Gamma a``;
the mask autocorrelation against counted pairs.  Seeded simulations: the pooled and per-line fits on
series with 2 % of their samples missing against the truth and against the same series complete,
with tolerances from the fits' standard errors.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import toeplitz

from _source_cases import _small_data, _whittle_within_exact_region
from tlsnoise.extraction.residuals import detrend, line_series_points
from tlsnoise.noise.acvf import fgn_acvf
from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.crosscorr import cross_correlation
from tlsnoise.noise.estimators import fit_pooled, fit_wn_fgn, fit_wn_powerlaw
from tlsnoise.noise.generators import fgn
from tlsnoise.noise.missing import (
    fill_missing,
    mask_autocorrelation,
    mask_group,
    masked_expected_periodogram,
    masked_periodogram,
)
from tlsnoise.noise.spectra import expected_periodogram, periodogram


def _mixture(R, H, n, B, rng):
    return np.sqrt(R) * fgn(H, n, B, rng) + np.sqrt(1 - R) * rng.standard_normal((B, n))


def _quadratic_form(g, c, centred):
    """``E I_g(w_k)`` as the dense quadratic form of the (centred) masked Fourier vector."""
    n = g.size
    G = toeplitz(c)
    t = np.arange(n)
    out = []
    for k in range(1, (n - 1) // 2 + 1):
        e = np.exp(-2j * np.pi * k * t / n)
        a = g * e
        if centred:
            a = g * (e - a.sum() / g.sum())
        out.append((a.conj() @ G @ a).real / (2 * np.pi * g.sum()))
    return np.array(out)


def test_masked_periodogram_of_complete_series_is_the_periodogram_bit_for_bit():
    x = np.random.default_rng(0).standard_normal((4, 97))
    _, I, n_obs = masked_periodogram(x)
    assert np.array_equal(I, periodogram(x)[1]) and np.all(n_obs == 97)
    x[2, [5, 50]] = np.nan
    _, I2, n_obs = masked_periodogram(x)
    assert np.array_equal(I2[[0, 1, 3]], I[[0, 1, 3]]) and n_obs.tolist() == [97, 97, 95, 97]
    # the gapped row: centred on its observed mean, zeros at the gaps, normalised by 95
    y = fill_missing(x[2])
    assert y[5] == 0 and abs(y[~np.isnan(x[2])].mean()) < 1e-15
    f = np.fft.rfft(y)[1:49]
    np.testing.assert_allclose(I2[2], np.abs(f) ** 2 / (2 * np.pi * 95), rtol=1e-13)


def test_mask_autocorrelation_counts_pairs():
    rng = np.random.default_rng(1)
    g = rng.random(60) > 0.2
    c = mask_autocorrelation(g)
    want = [np.sum(g[: 60 - k] & g[k:]) / g.sum() for k in range(60)]
    np.testing.assert_array_equal(c, want)
    np.testing.assert_allclose(mask_autocorrelation(np.ones(10)), 1 - np.arange(10) / 10, rtol=1e-15)


@pytest.mark.parametrize("H", [0.5, 0.8, 0.95])
@pytest.mark.parametrize("missing", [[3], [3, 17, 18, 30], [10, 11, 12, 13, 14, 15, 41]])
def test_masked_expected_periodogram_is_the_quadratic_form(H, missing):
    n = 47
    g = np.ones(n)
    g[missing] = 0
    c = np.ravel(fgn_acvf(H, np.arange(n))) + np.r_[0.7, np.zeros(n - 1)]  # fGn + white noise
    exact = _quadratic_form(g, c, centred=True)
    got = masked_expected_periodogram(mask_group(g[None]), c[None])[0]
    np.testing.assert_allclose(got, exact, rtol=1e-11)
    # without the centring the mask autocorrelation alone gives it (Sykulski et al. 2019, Sec. 5)
    uncentred = expected_periodogram(c, taper=mask_autocorrelation(g))
    np.testing.assert_allclose(uncentred, _quadratic_form(g, c, centred=False), rtol=1e-11)
    # the centring matters for long memory: it is not a rounding-level term
    if H > 0.9:
        assert np.max(np.abs(uncentred / exact - 1)) > 0.01


def test_masked_expected_periodogram_matches_the_mean_of_simulated_periodograms():
    """4,000 fGn series (H = 0.9, n = 64) with one fixed mask: the mean masked periodogram lies within
    4 Monte Carlo standard errors of the expectation at every frequency."""
    rng = np.random.default_rng(7)
    n, B = 64, 4000
    g = np.ones(n, bool)
    g[[2, 20, 21, 40]] = False
    x = fgn(0.9, n, B, rng)
    x[:, ~g] = np.nan
    _, I, _ = masked_periodogram(x)
    want = masked_expected_periodogram(mask_group(g[None]), np.ravel(fgn_acvf(0.9, np.arange(n)))[None])[0]
    se = I.std(axis=0, ddof=1) / np.sqrt(B)
    assert np.all(np.abs(I.mean(axis=0) - want) < 4 * se)


def test_batch_neighbours_do_not_change_a_complete_series_numbers():
    rng = np.random.default_rng(2)
    x = _mixture(0.5, 0.9, 300, 6, rng)
    alone = fit_wn_fgn(x[:3])
    xg = x.copy()
    xg[4, [10, 100, 101]] = np.nan
    both = fit_wn_fgn(xg)
    for k in ("R_model", "H", "sigma2"):
        assert np.array_equal(alone[k], both[k][:3])
    assert np.isfinite(both["R_model"][4])


def test_pooled_fit_with_gaps_recovers_the_truth_where_splitting_is_biased():
    """R = 0.5, H = 0.95, 300 lines of 311 samples, 2 % missing at random: the debiased pooled fit
    of the gapped lines is within 3 SE of the truth and within 1 SE of the fit of the same lines
    complete; split at every gap (lines of 128 samples or more) it is 0.565 +- 0.038 in 8
    replications (python validation/gaps.py), here it only has to be farther from the complete fit."""
    rng = np.random.default_rng(104)
    n, B = 311, 300
    x = _mixture(0.5, 0.95, n, B, rng)
    miss = rng.random((B, n)) < 0.02
    xm = np.where(miss, np.nan, x)
    full = fit_pooled(list(x), debiased=True)
    gapped = fit_pooled(list(xm), debiased=True)
    se_R, se_H = float(gapped.se["R_model"][0]), float(gapped.se["H"][0])
    assert abs(gapped["R_model"][0] - 0.5) < 3 * se_R
    assert abs(gapped["H"][0] - 0.95) < 3 * se_H
    assert abs(gapped["R_model"][0] - full["R_model"][0]) < se_R
    assert abs(gapped["H"][0] - full["H"][0]) < se_H
    # ignoring the gaps' effect on the periodogram (zeros in place of the gaps, the complete-series
    # expected periodogram) is the approximation the exact expectation replaces: it is farther off
    zero = [np.where(m, 0.0, a - a[~m].mean()) for a, m in zip(x, miss, strict=True)]
    approx = fit_pooled(zero, debiased=True)
    assert abs(approx["H"][0] - full["H"][0]) >= abs(gapped["H"][0] - full["H"][0]) or (
        abs(approx["R_model"][0] - full["R_model"][0]) >= abs(gapped["R_model"][0] - full["R_model"][0])
    )


def test_per_line_fits_of_gapped_lines():
    """400 lines (R 0.5, H 0.95, n = 311) with 2 % of their samples missing.

    The debiased per-line fit takes a gapped line's exact expected periodogram: on average it agrees
    with the debiased fits of the same lines complete (paired difference within 3 of its SE).  The
    standard per-line fit takes its first-order form (``leak``): at this length it differs from the
    exact form by less than a tenth of a line's own standard error (rms over the lines; measured
    0.038 against a median SE of 1.25 for R, 0.008 against 0.19 for H; docs/validation_gaps.md)."""
    from tlsnoise.noise.estimators._common import run_spectra
    from tlsnoise.noise.estimators.optimiser import fit_coloured
    from tlsnoise.noise.estimators.shapes import fgn_shape

    rng = np.random.default_rng(5)
    n, B = 311, 400
    x = _mixture(0.5, 0.95, n, B, rng)
    xm = np.where(rng.random((B, n)) < 0.02, np.nan, x)
    d = fit_wn_fgn(xm, debiased=True)["R_model"] - fit_wn_fgn(x, debiased=True)["R_model"]
    assert abs(np.nanmean(d)) < 3 * np.nanstd(d) / np.sqrt(np.isfinite(d).sum())
    leak = fit_wn_fgn(xm)
    exact_shape = fgn_shape((0.5, 0.99), gaps="acf")
    exact = run_spectra(xm, lambda S: fit_coloured(S, exact_shape, mixture=True))
    for k in ("R_model", "H"):
        rms = np.sqrt(np.nanmean((leak[k] - exact[k]) ** 2))
        assert rms < 0.1 * np.nanmedian(exact.se[k]), k


def test_every_line_estimator_accepts_gaps():
    rng = np.random.default_rng(3)
    x = _mixture(0.6, 0.9, 256, 5, rng)
    x[:, [30, 31, 200]] = np.nan
    assert np.all(np.isfinite(fit_wn_powerlaw(x)["d"]))
    p = paper_separation(list(x), 1e5)
    assert np.all(np.isfinite(p.R_fn_tot)) and np.all(p.n == 256)
    cc = cross_correlation(list(x), list(x))
    np.testing.assert_allclose(cc.corr0, 1.0, rtol=1e-12)
    # the masked cross-covariance against the complete-case one on the same data: a few gaps
    # change r_c by little
    y = _mixture(0.6, 0.9, 256, 5, np.random.default_rng(3))
    full = cross_correlation(list(y), list(y))
    assert np.all(np.abs(cc.r_c - full.r_c) < 0.05)


def test_keep_policy_leaves_isolated_gaps_inside_one_series():
    n = 300
    rows = np.setdiff1d(np.arange(n), [50, 120, 121, 122])
    cols = np.zeros(rows.size, np.int64)
    v = np.random.default_rng(0).standard_normal(rows.size) + 5.0
    s = line_series_points(cols, rows, {"r": v}, 1, "keep", 128)
    assert len(s.segments) == 1
    seg = s.segments[0]
    assert (seg.row_start, seg.row_stop, seg.n, seg.length, seg.n_missing) == (0, 300, 296, 300, 4)
    assert np.isnan(seg.values["r"][[50, 120, 121, 122]]).all()
    assert abs(np.nanmean(seg.values["r"])) < 1e-12
    assert s.summary()["n_missing"] == 4 and s.lengths.tolist() == [300]
    # a run of max_gap + 1 missing samples ends the series; split cuts at every gap
    assert len(line_series_points(cols, rows, {"r": v}, 1, "keep", 128, max_gap=2).segments) == 1
    assert [g.n for g in line_series_points(cols, rows, {"r": v}, 1, "split", 128).segments] == [177]
    rows2 = np.setdiff1d(np.arange(n), np.arange(140, 144))
    k = line_series_points(np.zeros(rows2.size, np.int64), rows2, {"r": rows2 * 1.0}, 1, "keep", 128)
    assert [g.n for g in k.segments] == [140, 156]


def test_detrend_over_observed_samples():
    t = np.arange(50.0)
    x = 2.0 + 0.3 * t
    x[[4, 30]] = np.nan
    y = detrend(x, "linear")
    assert np.isnan(y[[4, 30]]).all() and np.nanmax(np.abs(y)) < 1e-12


def test_with_gaps_the_whittle_estimate_is_near_the_exact_likelihood_maximum():
    """The same with 3 % of the samples missing, kept as gaps inside the segments: the exact
    likelihood leaves the missing samples out of each segment's covariance, the Whittle fit uses the
    masked periodogram's exact expectation (tlsnoise.noise.missing)."""
    data = _small_data(6, k=45, missing=0.03)
    assert data.pos is not None and int((data.span - data.lengths).sum()) > 100
    assert data.span.tolist() == [128] * 45
    _whittle_within_exact_region(data)


def test_weights_and_fft_paths_agree_and_the_budget_bounds_the_weights():
    """A gapped series is evaluated through its stored periodogram weights while the budget lasts
    and by FFT beyond it: both give the same fits to rounding."""
    from tlsnoise.noise.estimators.batching import GapBudget

    rng = np.random.default_rng(8)
    x = _mixture(0.5, 0.9, 300, 12, rng)
    x[:, [7, 150, 151]] = np.nan
    a = fit_wn_fgn(x, debiased=True)  # the exact form by weights
    b = fit_wn_fgn(x, debiased=True, gap_weights=False)  # by FFT
    # the two evaluate one objective to rounding; the optimiser's stopping rule then decides how
    # close its minima lie: the objectives agree far below a likelihood unit, the estimates within
    # a hundredth of their standard error (measured here up to 1.2e-6 in R, SE about 0.2)
    np.testing.assert_allclose(a.neg_loglik, b.neg_loglik, rtol=0, atol=1e-6)
    for k in ("R_model", "H", "sigma2"):
        assert np.all(np.abs(a[k] - b[k]) <= 0.01 * a.se[k]), k
    budget = GapBudget(left=3 * 149 * 300)
    assert budget.take(2, 300) and budget.take(1, 300) and not budget.take(1, 300)


def test_a_scan_with_dropouts_keeps_its_lines_and_recovers_the_noise():
    """A simulated facing panel (range noise 0.3 mm, R 0.5, H 0.95) with 2 % of its points lost at
    random: with --gaps keep every line stays one series and the source model of the range agrees
    with the truth (3 SE) and with the same scan before the drop-outs (1 SE); split at every gap, 44
    of the 249 series of 128 samples are left for the residual statistics."""
    import dataclasses

    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel
    from tlsnoise.units import ARCSEC

    angle = ChannelNoise(2 * ARCSEC)
    noise = {"r": ChannelNoise(0.3e-3, 0.5, 0.95), "phi": angle, "lam": angle}
    scan = simulate_panel(PanelScenario(preset="SH", width=0.4, height=0.3, noise=noise, seed=21)).scan
    drop = np.random.default_rng(4).random(scan.valid.shape) < 0.02
    gapped = dataclasses.replace(scan, valid=scan.valid & ~drop)
    full, keep = analyze_scan(scan), analyze_scan(gapped)
    split = analyze_scan(gapped, gaps="split", sources=False, min_length=128)
    ks = keep.series.summary()
    assert ks["n_segments"] == full.series.summary()["n_segments"] and ks["n_segments_with_gaps"] > 200
    assert len(split.series.segments) < ks["n_segments"] / 4
    p, q = keep.sources.params["r"], full.sources.params["r"]
    for k, true in (("sigma", 0.3e-3), ("R", 0.5), ("H", 0.95)):
        assert abs(p[k] - true) < 3 * p["se"][k], k
        assert abs(p[k] - q[k]) < q["se"][k], k
    pf = keep.pooled["r"]
    assert abs(pf["R_model"][0] - 0.5) < 3 * pf.se["R_model"][0]


def test_profile_bounds_of_gapped_series_use_their_exact_expectation():
    """When every series has gaps, the standard and the debiased profile objectives are the same
    (both take the gapped series' exact expected periodogram), so are their bounds."""
    from tlsnoise.noise.intervals import profile_bound

    rng = np.random.default_rng(1)
    x = 0.3 * fgn(0.95, 300, 50, rng) + rng.standard_normal((50, 300))
    x[:, [5, 100]] = np.nan
    est = {"rho": 0.3, "H": 0.99}
    a = profile_bound(list(x), "H_lower", est)
    b = profile_bound(list(x), "H_lower", est, debiased=True)
    assert a["bound"] is not None and a["bound"] == pytest.approx(b["bound"], rel=1e-9)
