"""Results with a face (issue #39, item 1): the newcomer's script on a small simulated panel.

``res = tlsnoise.analyze(...)``: ``repr(res)`` is one line, ``print(res.summary())`` the answer table;
``res.sources`` answers like a statsmodels result (``params``, ``bse``, ``cov_params()``,
``conf_int()``) with the numbers the fit already held (``params``, ``estimation``), named."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import pickle
import subprocess
import sys

import numpy as np
import pytest

import tlsnoise
from tlsnoise.noise.sources import NAMES
from tlsnoise.noise.sources.view import LabelledMatrix, Named, Parameter, wald
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


@pytest.fixture(scope="module")
def res(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("face")
    ptx = write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.3, height=0.3, seed=4)), tmp / "p"
    )["ptx"]
    return tlsnoise.analyze(ptx, preset="SH", min_length=64)


def test_the_newcomer_script_prints_the_answer(res, capsys):
    p, se = res.sources.params, res.sources.bse
    # simulated: 0.3 mm range noise; one panel facing the scanner identifies the range alone
    assert abs(p.r.sigma - 0.3e-3) < 4 * se.r.sigma and 0 < se.r.sigma < 0.1 * p.r.sigma
    assert 0.3 < p.r.R < 0.7 and 0.5 < p.r.H < 0.99
    assert res.sources.cov_params().shape == (3, 3)
    print(res.summary())
    out = capsys.readouterr().out
    lines = out.splitlines()
    row = next(ln for ln in lines if ln.startswith("r "))
    assert f"{p.r.sigma * 1e3:.4g} ± {se.r.sigma * 1e3:.2g} mm" in row and row.endswith("identified")
    assert f"{100 * p.r.R:.1f} ± {100 * se.r.R:.1f} %" in row and f"{p.r.H:.3f} ± {se.r.H:.3f}" in row
    phi = next(ln for ln in lines if ln.startswith("phi "))
    assert phi.endswith("not identified") and '(prior 2")' in phi
    assert any(ln.startswith("phi.sigma: not identified by this geometry") for ln in lines)
    assert f"1 target(s), {res.sources.n_points} points in {res.sources.n_segments} segments" in out
    target = next(ln for ln in lines if ln.startswith("p.ptx "))
    assert target.split()[1:3] == [str(res.plane.n_points), str(res.plane.n_outliers)]


def test_repr_is_one_line(res):
    r = repr(res)
    assert "\n" not in r and len(r) < 200, r
    assert r.startswith(f"<AnalysisResult: 1 target, {res.plane.n_points} points; sigma_r ")
    assert f"sigma_r {res.sources.params.r.sigma * 1e3:.4g}±" in r and "sigma_phi not identified" in r
    assert str(res) == r  # print(res) too
    assert "\n" not in repr(res.sources) and repr(res.sources).startswith("<SourceFit: sigma_r ")


def test_cov_params_is_the_estimation_covariance_labelled(res):
    fit = res.sources
    cov = fit.cov_params()
    assert isinstance(cov, LabelledMatrix)
    assert cov.names == tuple(fit.estimation["names"]) == ("r.sigma", "r.R", "r.H")
    est = np.array(fit.estimation["cov"])
    assert np.array_equal(np.asarray(cov), est)
    assert cov["r.sigma", "r.R"] == est[0, 1] and cov["r.H", "r.H"] == est[2, 2]
    with pytest.raises(KeyError, match=r"phi\.sigma"):
        cov["phi.sigma", "r.R"]
    assert fit.cov_params() is cov  # built once
    c = cov.corr()
    assert np.allclose(np.diag(np.asarray(c)), 1.0) and abs(c["r.R", "r.H"]) < 1
    assert cov.to_dict() == {"names": list(cov.names), "cov": est.tolist()}
    # the internal covariance of theta stays reachable, labelled
    assert fit.theta_cov.names == NAMES and np.array_equal(np.asarray(fit.theta_cov), fit.cov)


def test_bse_is_the_root_of_the_diagonal_and_the_fits_se(res):
    fit = res.sources
    cov = fit.cov_params()
    for i, name in enumerate(cov.names):
        s, k = name.split(".")
        assert fit.bse[s][k] == pytest.approx(math.sqrt(np.asarray(cov)[i, i]), rel=1e-12)
        assert fit.bse[name] == fit.bse[s][k] == pytest.approx(fit.params[s]["se"][k], rel=1e-12)
    # not identified: no standard error, and not in the covariance
    assert all(math.isnan(fit.bse[s][k]) for s in ("phi", "lam") for k in ("sigma", "R", "H"))


def test_conf_int_is_wald_and_nan_where_not_identified(res):
    fit = res.sources
    ci = fit.conf_int()
    v, se = fit.params.r.sigma, fit.bse.r.sigma
    assert ci.r.sigma == pytest.approx((v - Z95 * se, v + Z95 * se), rel=1e-12)
    lo90, hi90 = fit.conf_int(alpha=0.1).r.sigma
    assert ci.r.sigma[0] < lo90 < v < hi90 < ci.r.sigma[1]
    for s in ("phi", "lam"):
        assert all(math.isnan(x) for k in ("sigma", "R", "H") for x in ci[s][k])
        p = fit.parameters[s]["sigma"]
        assert isinstance(p, Parameter) and not p.identified and "not identified" in p.reason
        assert p.origin == "prior" and p.value == fit.params[s]["sigma"]
    assert fit.parameters.r.sigma.ci95 == ci.r.sigma and fit.parameters.r.sigma.reason is None
    with pytest.raises(ValueError, match="alpha"):
        fit.conf_int(alpha=1.5)


def test_few_lines_give_t_intervals(res):
    """Fewer than 10 lines: the fit's rule (t with G - 1 degrees of freedom) holds for conf_int too."""
    from scipy.special import stdtrit

    fit = res.sources
    few = dataclasses.replace(
        fit, params={**fit.params, "r": {**fit.params["r"], "small_sample": {"n_clusters": 8}}}
    )
    v, se = few.params.r.sigma, few.bse.r.sigma
    q = float(stdtrit(7, 0.975))
    assert q > Z95 + 0.4
    assert few.conf_int().r.sigma == pytest.approx((v - q * se, v + q * se), rel=1e-12)
    assert few.parameters.r.sigma.ci95 == few.conf_int().r.sigma
    assert "t, 7 degrees of freedom" in str(few.summary())
    assert fit.conf_int().r.sigma == pytest.approx((v - Z95 * se, v + Z95 * se), rel=1e-12)


def test_a_parameter_at_a_bound_gets_no_interval(res):
    """H at the upper bound of its box and R without flicker: flagged, no Wald interval, the table
    says so."""
    fit = res.sources
    r = dict(fit.params["r"])
    r["identified"] = {"sigma": True, "R": True, "H": False}
    r["origin"] = {**r["origin"], "H": "bound"}
    r["H"], r["H_note"] = 0.99, "at the upper bound 0.99: the data put H there"
    at_h = dataclasses.replace(fit, params={**fit.params, "r": r})
    assert fit.parameters.r.H.identified  # the original is untouched
    p = at_h.parameters.r.H
    assert not p.identified and math.isnan(p.se) and all(math.isnan(x) for x in p.ci95)
    assert p.reason.startswith("at the upper bound") and all(math.isnan(x) for x in at_h.conf_int().r.H)
    text = str(at_h.summary())
    assert "0.99 (bound)" in text and "r.H: at the upper bound" in text
    assert "H not identified" in next(ln for ln in text.splitlines() if ln.startswith("r "))
    r2 = {**r, "identified": {"sigma": True, "R": False, "H": False}, "flicker": "not detected"}
    no_fl = dataclasses.replace(fit, params={**fit.params, "r": r2})
    assert "no flicker" in no_fl.parameters.r.R.reason and math.isnan(no_fl.bse.r.R)
    assert "0 (no flicker)" in str(no_fl.summary())


def test_the_summary_reports_the_cross_term_and_the_range_model(res):
    fit = dataclasses.replace(
        res.sources,
        cross={"rho": 0.3, "se": {"rho": 0.05}, "identified": {"rho": True}},
        range_model={"kind": "incidence", "kappa": 1.0, "b": 0.0, "se": {"kappa": 0.1, "b": None}},
    )
    text = str(fit.summary())
    assert "rho: 0.300 ± 0.050" in text and "range model: incidence (kappa 1 ± 0.1)" in text
    assert "rho" not in str(res.summary()).split("-----")[0]  # no cross term fitted: no line for it


def test_the_existing_access_still_works_and_is_cached(res):
    fit = res.sources
    assert isinstance(fit.params, dict) and isinstance(fit.params["r"], dict)
    assert fit.params["r"]["sigma"] == fit.params.r.sigma == fit.params["r.sigma"] == fit.value("r", "sigma")
    assert fit["r"] is fit["r"] and fit["r"].sigma == fit.params.r.sigma
    assert fit.parameters is fit.parameters and fit.bse is fit.bse
    with pytest.raises(AttributeError, match="sigma"):
        _ = fit.params.r.sigmaa
    with pytest.raises(KeyError):
        fit["x"]
    doc = json.loads(json.dumps(fit.to_dict()))
    assert doc["sources"]["r"]["sigma"] == fit.params.r.sigma
    assert copy.deepcopy(fit).params.r.sigma == fit.params.r.sigma
    back = pickle.loads(pickle.dumps(fit))
    assert isinstance(back.params, Named) and back.params.r.sigma == fit.params.r.sigma
    assert back.bse.r.sigma == fit.bse.r.sigma


def test_summary_is_the_answer_and_the_residual_statistics_moved(res):
    s = res.summary()
    d = json.loads(json.dumps(s.to_dict()))
    assert d["sources"]["parameters"]["r"]["sigma"]["value"] == res.sources.params.r.sigma
    assert d["sources"]["parameters"]["phi"]["sigma"]["se"] is None
    assert d["targets"][0]["n_points"] == res.plane.n_points and d["f_laser"] == res.f_laser
    with pytest.raises(TypeError, match="residual_summary"):
        s["r"]
    rs = res.residual_summary()
    assert rs["r"]["sigma"]["n"] == len(res.series.segments) and rs["r"]["sigma"]["mean"] > 0
    assert res.to_dict(per_line=False)["summary"]["r"]["sigma"] == rs["r"]["sigma"]


def test_wald_and_named():
    assert wald(2.0, 0.5, 0.05) == pytest.approx((2.0 - Z95 * 0.5, 2.0 + Z95 * 0.5))
    assert all(math.isnan(x) for x in wald(2.0, math.inf))
    n = Named({"a": Named({"b": 1})})
    assert n.a.b == n["a.b"] == 1 and "b" in dir(n.a)
    with pytest.raises(KeyError):
        n["a.c"]


def test_the_package_exports_the_api_and_imports_cheaply():
    code = (
        "import sys, tlsnoise; assert 'numpy' not in sys.modules, 'numpy at import'; "
        "names = ['AnalysisOptions', 'AnalysisResult', 'TargetSpec', 'Region', 'read_scan', 'analyze']; "
        "assert set(names) <= set(tlsnoise.__all__); [getattr(tlsnoise, n) for n in tlsnoise.__all__]; "
        "from tlsnoise.pipeline.options import AnalysisOptions; "
        "from tlsnoise.extraction.roi import Region; from tlsnoise.io import read_scan; "
        "assert tlsnoise.AnalysisOptions is AnalysisOptions and tlsnoise.Region is Region; "
        "assert tlsnoise.read_scan is read_scan; print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
    doc = tlsnoise.analyze.__doc__
    for part in ("Parameters\n", "Returns\n", "Examples\n", "options : AnalysisOptions", "[Hz]", "[m, rad]"):
        assert part in doc, part
