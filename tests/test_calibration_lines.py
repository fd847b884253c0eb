"""Calibration lines of the source parameters: weighted least squares with the settings' own SEs
(``pipeline.calibration.weighted_line``), against NumPy's weighted ``polyfit`` and in seeded
simulations with known truth; two settings say they test nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tlsnoise.pipeline.calibration import calibrate, weighted_line

# four settings (the presets' laser frequencies) and the SEs of a lam sigma at each [rad]
F = np.array([136719.0, 273438.0, 546875.0, 1093750.0])
SE = np.array([0.8e-7, 1.2e-7, 2.0e-7, 3.5e-7])
TRUE_A, TRUE_B = 8.0e-6, 5.47e-12


def test_equals_numpy_weighted_polyfit():
    rng = np.random.default_rng(0)
    y = TRUE_A + TRUE_B * F + SE * rng.standard_normal(F.size)
    ln = weighted_line(F, y, SE)
    (b, a), C = np.polyfit(F, y, 1, w=1.0 / SE, cov="unscaled")
    assert ln["slope"] == pytest.approx(b, rel=1e-9) and ln["intercept"] == pytest.approx(a, rel=1e-9)
    assert ln["slope_se_from_settings"] == pytest.approx(math.sqrt(C[0, 0]), rel=1e-9)
    assert ln["intercept_se_from_settings"] == pytest.approx(math.sqrt(C[1, 1]), rel=1e-9)
    e = y - (a + b * F)
    chi2 = float(np.sum((e / SE) ** 2))
    assert ln["chi2"] == pytest.approx(chi2, rel=1e-9) and ln["dof"] == 2
    assert ln["slope_se"] == pytest.approx(math.sqrt(C[0, 0] * max(1.0, chi2 / 2)), rel=1e-9)


def test_coverage_with_the_settings_ses():
    """Drawn with the stated SEs: the propagated interval covers the true slope 95 % of the time, the
    widened one at least as often, and ``p_line`` is uniform (5 % below 0.05)."""
    rng = np.random.default_rng(1)
    n = 4000
    cov_prop = cov_used = low_p = 0
    for _ in range(n):
        ln = weighted_line(F, TRUE_A + TRUE_B * F + SE * rng.standard_normal(F.size), SE)
        cov_prop += abs(ln["slope"] - TRUE_B) < 1.959964 * ln["slope_se_from_settings"]
        cov_used += abs(ln["slope"] - TRUE_B) < 1.959964 * ln["slope_se"]
        low_p += ln["p_line"] < 0.05
    tol = 3 * math.sqrt(0.05 * 0.95 / n)
    assert abs(cov_prop / n - 0.95) < tol
    assert cov_used >= cov_prop and cov_used / n < 0.995
    assert abs(low_p / n - 0.05) < tol


def test_scatter_beyond_the_ses_widens_the_interval():
    """Settings scattered three times more than their SEs say: the Birge-widened interval still
    covers (about 95 %), the propagated one does not, and the straight-line test sees it."""
    rng = np.random.default_rng(2)
    n = 2000
    cov_prop = cov_used = low_p = 0
    for _ in range(n):
        ln = weighted_line(F, TRUE_A + TRUE_B * F + 3 * SE * rng.standard_normal(F.size), SE)
        cov_prop += abs(ln["slope"] - TRUE_B) < 1.959964 * ln["slope_se_from_settings"]
        cov_used += abs(ln["slope"] - TRUE_B) < 1.959964 * ln["slope_se"]
        low_p += ln["p_line"] < 0.05
    assert cov_prop / n < 0.6  # the settings' SEs alone: 1.96/3 SE, about 50 %
    assert cov_used / n > 0.8  # with 2 dof the widening is itself noisy: not the full 95 %
    assert low_p / n > 0.5


def test_two_settings_say_they_test_nothing():
    ln = weighted_line(F[:2], TRUE_A + TRUE_B * F[:2], SE[:2])
    assert ln["dof"] == 0 and ln["chi2"] is None and ln["p_line"] is None and ln["r2"] is None
    assert "two settings" in ln["warning"]
    # through two points the slope's SE is the propagation of theirs: sqrt(se1^2 + se2^2) / dx
    assert ln["slope_se"] == pytest.approx(math.hypot(*SE[:2]) / (F[1] - F[0]), rel=1e-9)


def _doc(f: float, lam: float | None, se: float | None) -> dict:
    q = {"mean": 1.0}
    chans = {c: {k: q for k in ("fc_hz", "R_fn_tot", "R_joint", "H")} for c in ("r", "phi", "lam")}
    src = {"lam": {"sigma": lam, "R": 0.5, "H": 0.9, "se": {"sigma": se, "R": 0.01, "H": 0.01}}}
    src["lam"]["identified"] = {"sigma": lam is not None, "R": True, "H": True}
    return {
        "scan": {"f_laser_hz": f},
        "summary": {**chans, "r_c": {"mean": 0.1}},
        "sources": {"sources": src},
    }


def test_calibrate_weights_the_source_lines_and_warns_at_two_settings():
    y = TRUE_A + TRUE_B * F
    docs = [_doc(f, v, s) for f, v, s in zip(F, y, SE, strict=True)]
    docs[1]["sources"]["sources"]["lam"]["identified"]["sigma"] = False  # left out, counted
    cal = calibrate(docs)
    ln = cal["sources"]["lam"]["sigma"]
    keep = [0, 2, 3]
    ref = weighted_line(F[keep], y[keep], SE[keep])
    assert ln["n"] == 3 and ln["slope"] == pytest.approx(ref["slope"], rel=1e-12)
    assert ln["slope_se"] == pytest.approx(ref["slope_se"], rel=1e-12)
    two = calibrate(docs[:2])
    assert "two settings" in two["r_c"]["warning"] and two["r_c"]["r2"] is None
    assert "two settings" in two["channels"]["phi"]["fc_hz"]["warning"]
