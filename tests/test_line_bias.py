"""The bias correction of the per-line R (tlsnoise.noise.bias) on seeded simulations with known truth."""

from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.residuals import detrend
from tlsnoise.noise.bias import line_bias
from tlsnoise.noise.estimators import fit_pooled, fit_wn_fgn
from tlsnoise.simulation import mixed_noise


def test_corrected_line_mean_recovers_R_at_n_211():
    """R = 0.5, H = 0.95, 4 x 284 lines of 211 samples: the per-line mean is 0.70 (bias 0.2); the
    corrected mean lies within 3 SE of the truth.  The SE (0.03 per replication) is the spread of
    the corrected mean over 16 replications (validation/line_bias.py: 0.519 +- 0.016)."""
    rng = np.random.default_rng(2024)
    raw, cor = [], []
    n, L = 211, 284
    for rep in range(4):
        x = detrend(mixed_noise(1.0, 0.5, n, L, rng, H=0.95))
        f = fit_wn_fgn(x)
        p = fit_pooled(list(x), "wn+fgn", debiased=True)
        b = line_bias(p["sigma2_wn"][0], p["sigma2_fn"][0], p["H"][0], np.full(L, n), seed=rep)
        raw.append(np.nanmean(f["R_model"]))
        cor.append(np.nanmean(b.correct(np.full(L, n), f["R_model"])))
    se = 0.064 / np.sqrt(4)
    assert np.mean(raw) > 0.5 + 5 * se  # the bias the correction is for
    assert abs(np.mean(cor) - 0.5) < 3 * se


def test_bias_classes_and_report():
    lengths = np.array([130, 140, 200, 262, 300, 300, 600])
    b = line_bias(0.5, 0.5, 0.95, lengths, n_sim=200, seed=1)
    # classes by factors of sqrt(2) from the shortest line: [130, 184), [184, 260), [260, 368), ...
    np.testing.assert_array_equal(b.classes(lengths), [0, 0, 1, 2, 2, 2, 4])
    assert b.n[0] == 135 and b.n[1] == 200 and b.n[2] == 300 and b.n[4] == 600
    d = b.to_dict()
    assert d["classes"][0]["n_min"] == 130 and d["classes"][-1]["n_max"] is None
    # R is biased up on short lines, less on long ones (Monte Carlo SE about 0.015 here)
    assert b.R[0] > 0.1 and b.R[0] > b.R[4]
    assert np.all(b.R_se < 0.03)
    # corrected values stay in [0, 1]
    assert np.all((b.correct(lengths, np.zeros(7)) >= 0) & (b.correct(lengths, np.ones(7)) <= 1))


def _series(x: dict[str, np.ndarray]):
    from tlsnoise.extraction.residuals import line_series_points

    L, n = next(iter(x.values())).shape
    cols, rows = np.repeat(np.arange(L), n), np.tile(np.arange(n), L)
    return line_series_points(cols, rows, {c: v.ravel() for c, v in x.items()}, L)


def test_analysis_corrects_where_flicker_is_detected():
    """pooled_fits: the bias at the pooled model for flicker lines; none for white noise, whose
    per-line R is not identified (any R fits at H = 0.5)."""
    from tlsnoise.pipeline.analysis import pooled_fits

    rng = np.random.default_rng(8)
    flick = mixed_noise(1.0, 0.5, 200, 150, rng, H=0.95)
    white = rng.standard_normal((150, 200))
    out = pooled_fits(_series({"r": flick, "phi": white, "lam": flick}))
    lb = out["r"].options["line_bias"]
    assert lb is not None and lb.R[0] > 5 * lb.R_se[0]  # biased up, beyond its Monte Carlo error
    assert lb.pooled["R"] == pytest.approx(float(out["r"]["R_model"][0]))
    assert out["phi"].options["line_bias"] is None


def test_bad_input():
    with pytest.raises(TlsnoiseError, match="at least 8"):
        line_bias(1.0, 1.0, 0.9, [4, 100])
    with pytest.raises(TlsnoiseError, match="positive"):
        line_bias(0.0, 0.0, 0.9, [100])
