"""A flicker at the upper bound of its H (noise/sources/bound.py): the within-line variance the
data identify, sigma at other bounds, and the terminal printing no result from a bound."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tlsnoise.noise.generators import fgn
from tlsnoise.noise.sources.bound import sigma_at_bound, within_line_variance


def test_white_noise_loses_one_sample_of_variance_to_the_mean():
    """H = 0.5 is white: v_n = (a + c)(1 - 1/n) exactly."""
    assert within_line_variance(0.3, 0.7, 0.5, 10) == pytest.approx(0.9, rel=1e-12)


def test_sigma_at_the_fitted_bound_is_the_fitted_sigma_and_grows_towards_one():
    a, c, n = 0.1e-6, 0.9e-6, 180.0
    v = within_line_variance(a, c, 0.99, n)
    assert sigma_at_bound(v, a, n, 0.99) == pytest.approx(math.sqrt(a + c), rel=1e-12)
    s = [sigma_at_bound(v, a, n, h) for h in (0.98, 0.99, 0.995)]
    assert s[0] < s[1] < s[2]
    assert math.isnan(sigma_at_bound(0.5 * a, a, n, 0.99))  # less than the white part: no flicker


def test_the_variance_about_the_mean_of_fgn_is_c_times_one_minus_n_to_the_2h_minus_2():
    """The formula against simulated fGn (tlsnoise's exact generator): 4000 series of 128 at H 0.95,
    the mean variance about each series' mean within 4 standard errors of c (1 - n^(2H-2))."""
    rng = np.random.default_rng(5)
    n, H = 128, 0.95
    x = fgn(H, n, 4000, rng)  # (4000, 128), unit variance
    v = np.var(x, axis=-1)  # about each series' mean: E = c - Var(mean) = c (1 - n^(2H-2))
    expect = within_line_variance(0.0, 1.0, H, n)
    se = v.std(ddof=1) / math.sqrt(v.size)
    assert abs(v.mean() - expect) < 4 * se, (v.mean(), expect, se)


def test_analyze_prints_no_result_from_a_bound(tmp_path):
    """An uneven panel (0.2 mm / 30 mm) drives the range's H to its bound: sigma and R are printed
    without a standard error, with what the data identify and sigma at other bounds; result.json
    carries the record, sigma at the fitted bound equal to the fitted sigma."""
    from conftest import run_cli

    r = run_cli(
        "simulate",
        "--out",
        "u",
        "--distance",
        "5",
        "--surface",
        "0.2,30",
        "--surface-seed",
        "1",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    r = run_cli("analyze", "u.ptx", "--out", "o", "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "o" / "result.json").read_text())
    p = doc["sources"]["sources"]["r"]
    assert p["origin"]["H"] == "bound"
    cb = p["conditional_on_bound"]
    assert cb["sigma_by_bound"][f"{p['H']:g}"] == pytest.approx(p["sigma"], rel=1e-9)
    line = next(ln for ln in r.stdout.splitlines() if ln.strip().startswith("range"))
    assert "±" not in line and "at the H bound" in line
    assert "not a result: the data identify the sd within the lines" in r.stdout
