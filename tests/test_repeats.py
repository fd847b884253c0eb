"""Repeats as the referee (pipeline/repeats.py): the consistency test and pooled value of repeated
estimates, exact cases, and ``analyze --repeat`` printing each repeat's own estimate."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.stats import norm

from tlsnoise.pipeline.repeats import consistency


def test_identical_repeats_agree_and_pool_to_the_inverse_variance_mean():
    t = consistency([1.0, 1.0, 1.0], [0.1, 0.1, 0.1])
    assert t["chi2"] == 0.0 and t["dof"] == 2 and t["p"] == 1.0 and t["agree"]
    assert t["pooled"] == 1.0 and t["pooled_se"] == pytest.approx(0.1 / math.sqrt(3), rel=1e-12)
    t = consistency([1.0, 2.0], [1.0, 2.0])  # weights 1 and 1/4
    assert t["pooled"] == pytest.approx((1 + 2 / 4) / 1.25, rel=1e-12)


def test_two_repeats_three_standard_errors_apart_disagree_and_inflate_by_the_birge_ratio():
    """x = 0 and 3, SE 1 each: the pooled 1.5, chi2 = 2 x 1.5^2 = 4.5 on 1 dof, p = 2 (1 - Phi(sqrt
    4.5)) = 0.0339; the Birge ratio sqrt(4.5) inflates the pooled SE 1/sqrt(2) to 1.5."""
    t = consistency([0.0, 3.0], [1.0, 1.0])
    assert t["pooled"] == 1.5 and t["chi2"] == pytest.approx(4.5, rel=1e-12) and t["dof"] == 1
    assert t["p"] == pytest.approx(2 * norm.sf(math.sqrt(4.5)), rel=1e-10) and not t["agree"]
    assert t["birge"] == pytest.approx(math.sqrt(4.5)) and t["pooled_se"] == pytest.approx(1.5, rel=1e-12)


def test_the_real_repeats_of_the_issue_disagree_by_a_chi_square_of_about_2000():
    """Three repeats of one real target printed sigma_r 1.353 +- 0.0015, 1.399 +- 0.0014 and
    1.302 +- 0.0015 mm: chi-square about 2000 on 2 dof (2235 from these rounded values)."""
    t = consistency([1.353, 1.399, 1.302], [0.0015, 0.0014, 0.0015])
    assert 2230 < t["chi2"] < 2240 and t["p"] < 1e-100 and not t["agree"]
    assert t["birge"] == pytest.approx(math.sqrt(t["chi2"] / 2))


def test_consistency_refuses_what_it_cannot_test():
    for v, s in (([1.0], [0.1]), ([1.0, 2.0], [0.1, 0.0]), ([1.0, float("nan")], [0.1, 0.1])):
        with pytest.raises(ValueError):
            consistency(v, s)


def test_analyze_repeat_prints_each_repeats_estimate_and_their_consistency(tmp_path):
    """Three simulated repeats: each repeat's own fit is recorded, and the recorded test is the
    formula on the recorded values (chi-square, pooled value) and printed in one line."""
    from conftest import run_cli

    for k in (1, 2, 3):
        r = run_cli(
            "simulate", "--out", f"s{k}", "--seed", str(k), "--width", "0.4", "--height", "0.4", cwd=tmp_path
        )
        assert r.returncode == 0, r.stderr
    r = run_cli(
        "analyze", "s1.ptx", "s2.ptx", "s3.ptx", "--repeat", "--out", "o", "--no-report", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "o" / "result.json").read_text())["sources"]["surface"]["repeats"]
    assert [p["name"] for p in doc["repeats"]] == ["s1.ptx#0", "s2.ptx#1", "s3.ptx#2"]
    t = doc["tests"]["r"]["sigma"]
    x = np.array([p["sources"]["r"]["value"]["sigma"] for p in doc["repeats"]])
    se = np.array([p["sources"]["r"]["se"]["sigma"] for p in doc["repeats"]])
    w = 1 / se**2
    assert t["pooled"] == pytest.approx(np.sum(w * x) / np.sum(w), rel=1e-12)
    assert t["chi2"] == pytest.approx(np.sum(w * (x - t["pooled"]) ** 2), rel=1e-12)
    assert "sigma per repeat" in r.stdout and f"chi-square {t['chi2']:.3g}" in r.stdout
    assert doc["verdict"] in r.stdout
