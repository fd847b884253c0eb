"""Change detection (tlsnoise.change): the cylinder mean's variance against the dense double sum and
against simulated noise, the cylinders against py4dgeo's, the many-tests rules, the free-form
simulator and the command end to end."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from conftest import run_cli
from tlsnoise.change import ChangeOptions, detect_change, epoch_points, fdr_reject, given_model, two_sided_p
from tlsnoise.change.cylinders import Cylinders, cylinder_members
from tlsnoise.change.lod import (
    cylinder_weights,
    independent_mean_variance,
    mean_variance,
    mean_variance_dense,
)
from tlsnoise.geometry.polar import polar_jacobian, polar_to_cartesian
from tlsnoise.model.cartesian import lag_covariance
from tlsnoise.model.stochastic import StochasticModel, TimeModel
from tlsnoise.noise.generators import fgn
from tlsnoise.simulation import PanelScenario, simulate_panel
from tlsnoise.simulation.freeform import FreeForm

ARCSEC = math.pi / 180 / 3600


def _model(continuous: bool, P: float = 19531.0, rho: float = 0.0) -> StochasticModel:
    m = StochasticModel.from_dict(
        {
            "schema": "tlsnoise.model/2",
            "sources": {
                "r": {"sigma": 3e-4, "R": 0.6, "H": 0.95},
                "phi": {"sigma": 1e-5, "R": 0.6, "H": 0.9},
                "lam": {"sigma": 1.5e-5, "R": 0.5, "H": 0.9},
            },
        }
    )
    return replace(m, rho=rho, time=TimeModel("continuous", P) if continuous else TimeModel())


def _patch(seed: int = 0, L: int = 50, R: int = 50, drop: float = 0.1):
    """A curved patch at 10 m on a grid of L lines x R rows with missing cells."""
    step = 3.2e-4
    lam = (np.arange(L) - L / 2) * step
    phi = np.pi / 2 + (np.arange(R) - R / 2) * step
    LL, PP = np.meshgrid(lam, phi, indexing="ij")
    line, row = np.meshgrid(np.arange(L) + 7, np.arange(R) + 100, indexing="ij")
    r = 10 / np.cos(LL) / np.sin(PP) * (1 + 0.002 * np.sin(LL * 300) * np.cos(PP * 200))
    keep = np.random.default_rng(seed).random(r.shape) > drop
    return r[keep], PP[keep], LL[keep], line[keep], row[keep]


@pytest.mark.parametrize("continuous", [False, True])
def test_the_variance_by_windows_equals_the_dense_double_sum(continuous):
    r, phi, lam, line, row = _patch()
    xyz = polar_to_cartesian(r, phi, lam)
    core = xyz[::53]
    normals = np.tile([-1.0, 0.0, 0.0], (core.shape[0], 1))
    normals[::2] = [-0.99, 0.1, np.sqrt(1 - 0.99**2 - 0.01)]  # tilted axes too
    m = _model(continuous, rho=0.4)
    cyl = cylinder_members(xyz, core, normals, 0.02, 0.05)
    g = cylinder_weights(cyl, (r, phi, lam), normals, kappa=0.7)
    v = mean_variance(m, cyl, g, line, row)
    dense = np.array([mean_variance_dense(m, cyl, g, line, row, k) for k in range(cyl.counts.size)])
    assert cyl.counts.min() > 10 and np.ptp(cyl.counts) > 20  # windows of several sizes, partly empty cells
    np.testing.assert_allclose(v, dense, rtol=1e-10)
    # the independent-points variance holds each point's whole variance (white and flicker) but no
    # correlation between points: with positive correlations the variance is larger
    ind = independent_mean_variance(m, cyl, g)
    assert np.all(v > ind)


def test_the_variance_of_an_empty_cylinder_is_nan():
    cyl = Cylinders(np.array([0, 0, 2]), np.array([0, 1]), np.zeros(2))
    g = np.full((2, 3), 0.5)
    v = mean_variance(_model(False), cyl, g, np.array([0, 0]), np.array([0, 1]))
    assert math.isnan(v[0]) and v[1] > 0


@pytest.mark.parametrize("continuous", [False, True])
def test_the_variance_matches_the_scatter_of_simulated_means(continuous):
    """Noise drawn by Davies-Harte (the simulator's generator), in time order over the lines: the
    scatter of a weighted mean over 3000 draws against the analytic variance (its SE sqrt(2 / 3000) =
    2.6 % of it; the tolerance 4 SE)."""
    L, R, P, draws = 10, 24, 40.0, 3000
    H, sig, share = 0.9, 1.0, 0.7
    m = StochasticModel.from_dict(
        {
            "schema": "tlsnoise.model/2",
            "sources": {c: {"sigma": sig, "R": share, "H": H} for c in ("r", "phi", "lam")},
        }
    )
    m = replace(m, time=TimeModel("continuous", P) if continuous else TimeModel())
    rng = np.random.default_rng(5)
    line, row = (a.ravel() for a in np.meshgrid(np.arange(L), np.arange(R), indexing="ij"))
    inside = (line - 4.5) ** 2 / 20 + (row - 11.5) ** 2 / 100 < 1
    line, row = line[inside], row[inside]
    g = rng.normal(size=(line.size, 3)) * [1.0, 0.5, 0.3] + [1.0, 0.2, 0.0]
    cyl = Cylinders(np.array([0, line.size]), np.arange(line.size), np.zeros(line.size))
    v = mean_variance(m, cyl, g, line, row)[0]
    t = line * int(P) + row
    n_time = L * int(P)
    means = np.empty(draws)
    for k in range(draws):
        e = np.empty((line.size, 3))
        for c in range(3):
            if continuous:
                fn = fgn(H, n_time, 1, rng)[0][t]
            else:
                fn = fgn(H, R, L, rng)[line, row]
            e[:, c] = sig * (math.sqrt(share) * fn + math.sqrt(1 - share) * rng.standard_normal(line.size))
        means[k] = np.sum(g * e)
    emp = float(np.var(means))
    assert abs(emp / v - 1) < 4 * math.sqrt(2 / draws), (emp, v)


def test_a_normal_is_defined_where_py4dgeos_rule_of_positive_planarity_finds_one():
    """py4dgeo's multi-scale normal keeps a radius only where the planarity (l1 - l0) / l2 of its
    points is above 0, and leaves the normal uninitialised otherwise (once a stale unit vector, which
    no test of the values can catch): exact cases of that rule, and py4dgeo's normal where it holds."""
    from tlsnoise.change.m3c2 import m3c2_distances, normal_defined

    pts = np.array(
        [[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0],  # four points on a line (x axis)
         [1, 0, 0], [1.01, 0, 0],  # two points
         [2, 0, 0], [2.01, 0, 0], [2, 0.01, 0],  # three points of the plane z = 0
         [3, 0, 0]],  # one point
        dtype=float,
    )  # fmt: skip
    core = np.array([[0.015, 0, 0], [1.005, 0, 0], [2.003, 0.003, 0], [3, 0, 0], [5, 0, 0]])
    assert normal_defined(pts, core, (0.05,)).tolist() == [False, False, True, False, False]
    # a larger second radius reaches the plane's three points from the two-point core
    core2 = np.array([[1.5, 0.0, 0.0]])
    assert normal_defined(pts, core2, (0.05,)).tolist() == [False]
    assert normal_defined(pts, core2, (0.05, 0.7)).tolist() == [True]
    m = m3c2_distances(pts, pts, core, 0.05, (0.05,), 0.05, np.array([2.0, 0.0, 5.0]))
    assert m.has_normal.tolist() == [False, False, True, False, False]
    np.testing.assert_allclose(m.normals[2], [0.0, 0.0, 1.0], atol=1e-12)  # turned to the scanner
    assert np.isnan(m.normals[[0, 1, 3, 4]]).all() and np.isnan(m.distance[[0, 1, 3, 4]]).all()


def test_the_cylinders_are_py4dgeos_and_the_distance_is_the_difference_of_their_means():
    from tlsnoise.change.m3c2 import m3c2_distances

    sc = PanelScenario(width=0.3, height=0.3, distance=5.0, seed=1, surface_sigma=0.002, surface_length=0.1)
    e1 = epoch_points(simulate_panel(sc).scan)
    e2 = epoch_points(simulate_panel(replace(sc, seed=2)).scan)
    from tlsnoise.change import grid_corepoints

    core = grid_corepoints(e1.xyz, 0.03)
    for radius, half in ((0.02, 0.05), (0.02, 0.01), (0.01, 0.035)):  # two slabs, a short one, four
        m = m3c2_distances(e1.xyz, e2.xyz, core, radius, (0.04,), half, e1.origin)
        c1 = cylinder_members(e1.xyz, core, m.normals, radius, half)
        c2 = cylinder_members(e2.xyz, core, m.normals, radius, half)
        assert np.array_equal(c1.counts, m.n1) and np.array_equal(c2.counts, m.n2)
        np.testing.assert_allclose(c2.means() - c1.means(), m.distance, atol=1e-12)
    assert np.all(np.einsum("ij,ij->i", m.normals, -core) > 0)  # the normals face the scanner


def test_the_cylinder_excludes_points_on_a_slab_boundary_as_py4dgeo_does():
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.001, 0.0002], [0.0, 0.0, 0.03]])
    core = np.zeros((1, 3))
    n = np.array([[0.0, 0.0, 1.0]])
    # half-length 0.04 and radius 0.02: two slabs meeting at the core point itself
    assert cylinder_members(pts, core, n, 0.02, 0.04).counts.tolist() == [2]
    # half-length 0.06: three slabs, the core point in the middle one
    assert cylinder_members(pts, core, n, 0.02, 0.06).counts.tolist() == [3]
    # a half-length below the radius is the radius (py4dgeo): the point 3 cm up is outside
    assert cylinder_members(pts, core, n, 0.02, 0.001).counts.tolist() == [2 + 0]


def test_the_many_tests_rules_on_worked_examples():
    p = np.array([0.01, 0.04, 0.03, 0.005, np.nan])
    # BH: sorted 0.005 0.01 0.03 0.04 against 0.0125 0.025 0.0375 0.05: all four
    assert fdr_reject(p, 0.05, "bh").tolist() == [True, True, True, True, False]
    # BY: thresholds divided by 1 + 1/2 + 1/3 + 1/4 = 2.083: 0.006, 0.012, 0.018, 0.024
    assert fdr_reject(p, 0.05, "by").tolist() == [True, False, False, True, False]
    assert fdr_reject(p, 0.05, "none").tolist() == [True, True, True, True, False]
    assert fdr_reject(np.array([0.2, 0.9]), 0.05, "bh").tolist() == [False, False]
    np.testing.assert_allclose(
        two_sided_p(np.array([1.959963984540054, -1.0]), np.ones(2)), [0.05, 0.3173105]
    )


def test_lag_covariance_of_the_two_time_models():
    m = _model(True, P=100.0, rho=0.5)
    same = lag_covariance(m, 0, np.arange(4))
    np.testing.assert_allclose(same[:, 0, 0], m.blocks(4)[0, 0])
    np.testing.assert_allclose(same[:, 1, 2], m.blocks(4)[1, 2])
    across = lag_covariance(m, 2, -3)  # 2 lines later, 3 rows earlier: lag 197 samples
    np.testing.assert_allclose(across, m.flicker_across(np.array([197.0]))[..., 0])
    assert across[0, 0] > 0 and across[0, 1] == 0.0
    assert np.all(lag_covariance(_model(False), 1, 0) == 0.0)


def test_the_freeform_target_lies_on_its_heights():
    ff = FreeForm(cylinder_radius=3.0, bump_height=0.002, bump_radius=0.05, bump_a=0.05, step_height=0.001)
    sc = PanelScenario(width=0.4, height=0.3, distance=6.0, yaw=0.3, freeform=ff, seed=3)
    sim = simulate_panel(sc)
    t = sim.truth
    v = sim.scan.valid
    p = polar_to_cartesian(*(sim.polar_true[c][v] for c in ("r", "phi", "lam")))
    n, u, w_ = (
        np.array(t["plane"]["normal"]),
        np.array(t["panel_axes"]["u"]),
        np.array(t["panel_axes"]["v"]),
    )
    rel = p - np.array(t["panel_axes"]["centre"])
    a, b, w = rel @ u, rel @ w_, rel @ n
    np.testing.assert_allclose(-w, ff.towards(a, b), atol=1e-9)  # heights towards the scanner
    assert t["freeform"]["bump_height"] == 0.002


def _pair(tmp_path, bump: str | None, seed2: int = 12):
    common = ["--width", "0.3", "--height", "0.3", "--distance", "5", "--surface", "3,100"]
    common += ["--fn-share", "0.6", "--hurst", "0.95"]
    r1 = run_cli("simulate", "--out", str(tmp_path / "e1"), "--seed", "11", *common)
    extra = ["--bump", bump] if bump else []
    r2 = run_cli("simulate", "--out", str(tmp_path / "e2"), "--seed", str(seed2), *common, *extra)
    assert r1.returncode == 0 and r2.returncode == 0, r1.stderr + r2.stderr
    return tmp_path / "e1.ptx", tmp_path / "e2.ptx"


GIVEN = [
    "--sigma-range",
    "0.3",
    "--sigma-angle",
    "2",
    "--fn-share",
    "0.6",
    "--hurst",
    "0.95",
    "--preset",
    "SH",
]


def test_change_finds_a_bump_and_writes_its_outputs(tmp_path):
    e1, e2 = _pair(tmp_path, "1.5,40")
    out = tmp_path / "c"
    r = run_cli(
        "change", str(e1), str(e2), *GIVEN, "--time-model", "lines_independent", "--out", "c", cwd=tmp_path
    )
    assert r.returncode == 1, r.stderr  # changed
    assert not (tmp_path / "py4dgeo.log").exists()  # py4dgeo's own log file is not written
    assert "changed significantly" in r.stdout and "expected if nothing moved" in r.stdout
    for f in ("change.csv", "change.npz", "change.las", "change.json", "report.html", "figures/change.png"):
        assert (out / f).is_file(), f
    z = np.load(out / "change.npz")
    doc = json.loads((out / "change.json").read_text())
    assert doc["summary"]["n_significant"] == int(z["significant"].sum()) > 0
    d = np.hypot(z["y"], z["z"])  # the bump sits on the scanner's x axis
    centre = int(np.argmin(d))
    assert z["significant"][centre] == 1 and abs(z["distance_m"][centre] - 1.5e-3) < 0.3e-3
    assert z["significant"][d < 0.03].mean() > 0.8
    np.testing.assert_allclose(z["lod_m"], 1.959963984540054 * z["sd_m"], rtol=1e-12)
    import laspy

    las = laspy.read(out / "change.las")
    np.testing.assert_allclose(np.asarray(las["distance_m"]), z["distance_m"], equal_nan=True)
    header = (out / "change.csv").read_text().splitlines()[0].split(",")
    assert header[:12] == [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "distance_m",
        "sd_m",
        "lod_m",
        "p",
        "significant",
        "lod_m3c2_m",
    ]


def test_change_of_an_unmoved_surface_with_flicker(tmp_path):
    """Unmoved, flicker R 0.6: the model's LoD flags few core points (the tests are correlated, so one
    pair's share scatters about alpha), the LoD of independent points many."""
    e1, e2 = _pair(tmp_path, None)
    out = tmp_path / "c"
    r = run_cli(
        "change", str(e1), str(e2), *GIVEN, "--time-model", "lines_independent", "--out", str(out), "--json"
    )
    assert r.returncode in (0, 1), r.stderr
    s = json.loads(r.stdout)["summary"]
    assert s["fdr"] == "bh" and s["n_significant"] <= 0.01 * s["n_tested"]  # the default: BH
    assert s["n_exceeding_lod"] <= 0.15 * s["n_tested"]  # each core point at alpha
    assert s["n_exceeding_lod_independent"] > 0.25 * s["n_tested"]
    assert s["median_lod_m"] > 2 * s["median_lod_independent_m"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "give the stochastic model"),
        (["--sigma-range", "0.3", "--model", "m.json"], "not both"),
        (["--sigma-range", "0.3"], "--sigma-angle"),
        (["--model", "m.json", "--fn-share", "0.5"], "with --model the model file sets it"),
        (["--model", "m.json"], "m.json"),
        (["--sigma-range", "0.3", "--sigma-angle", "2", "--corepoints", "missing.txt"], "missing.txt"),
        (["--sigma-range", "0.3", "--sigma-angle", "2", "--normal-radius", "0.05,x"], "--normal-radius"),
        (["--sigma-range", "0.3", "--sigma-angle", "2", "--fn-share", "1.5"], "--fn-share"),
    ],
)
def test_change_refuses_bad_input_in_one_line(tmp_path, args, message):
    sc = PanelScenario(width=0.1, height=0.1, distance=3.0)
    from tlsnoise.simulation import write_simulation

    write_simulation(simulate_panel(sc), tmp_path / "e")
    r = run_cli("change", "e.ptx", "e.ptx", *args, "--out", "c", cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "c").exists()


def test_detect_change_with_given_core_points_and_a_continuous_model():
    sc = PanelScenario(width=0.2, height=0.2, distance=4.0, seed=4)
    e1 = epoch_points(simulate_panel(sc).scan)
    e2 = epoch_points(simulate_panel(replace(sc, seed=5)).scan)
    core = np.array([[4.0, 0.0, 0.0], [4.0, 0.05, 0.02], [4.0, 2.0, 0.0]])  # the last one off the target
    ind = given_model(3e-4, 2 * ARCSEC, 2 * ARCSEC, 0.6, 0.95, "lines_independent")
    cont = given_model(3e-4, 2 * ARCSEC, 2 * ARCSEC, 0.6, 0.95, "continuous", 19531.0)
    a = detect_change(e1, e2, (ind, ind), ChangeOptions(radius=0.02), core)
    b = detect_change(e1, e2, (cont, cont), ChangeOptions(radius=0.02), core)
    assert a.tested.tolist() == [True, True, False] and math.isnan(a.distance[2])
    # flicker that runs on across the lines does not average out over them: a larger LoD
    assert np.all(b.lod[:2] > 1.5 * a.lod[:2])
    np.testing.assert_array_equal(a.distance[:2], b.distance[:2])
    import re

    assert re.fullmatch(
        r"ChangeResult\(2 core points tested, [0-2] significant \(alpha 0.05, fdr 'bh'\)\)", repr(a)
    )


def _fd_jacobian(r, phi, lam, h=1e-6):
    """``dP / d(r, phi, lam)`` by central differences (steps relative to each observation's scale)."""
    obs = np.stack([r, phi, lam], axis=-1)
    J = np.empty((r.size, 3, 3))
    for k, scale in enumerate((1.0, 1e-3, 1e-3)):
        d = np.zeros(3)
        d[k] = h * scale
        J[:, :, k] = (polar_to_cartesian(*(obs + d).T) - polar_to_cartesian(*(obs - d).T)) / (2 * h * scale)
    return J


def test_vcm_frame_xyz_is_the_finite_difference_propagation_of_the_polar_covariance(tmp_path):
    """``vcm --frame xyz`` against an independent path: the dense polar covariance of whole lines
    (``StochasticModel.dense_lines``, flicker continuous in time) carried through the Jacobian by
    finite differences, block by block, for a 4 x 6 window of the grid."""
    from tlsnoise.io import read_scan
    from tlsnoise.simulation import write_simulation

    write_simulation(
        simulate_panel(PanelScenario(width=0.1, height=0.1, distance=4.0, yaw=0.4, seed=2)), tmp_path / "s"
    )
    doc = {
        "schema": "tlsnoise.model/3",
        "sources": {
            "r": {"sigma": 3e-4, "R": 0.6, "H": 0.95},
            "phi": {"sigma": 1e-5, "R": 0.6, "H": 0.9},
            "lam": {"sigma": 1.5e-5, "R": 0.5, "H": 0.9},
        },
        "cross": {"rho": 0.3, "H": 0.9},
        "time": {"model": "continuous", "samples_per_line": 50.0},
    }
    (tmp_path / "m.json").write_text(json.dumps(doc))
    r = run_cli(
        "vcm",
        "m.json",
        "--frame",
        "xyz",
        "--scan",
        "s.ptx",
        "--cols",
        "10:14",
        "--rows",
        "20:26",
        "--out",
        "x.npz",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    z = np.load(tmp_path / "x.npz")
    scan = read_scan(tmp_path / "s.ptx")
    sub = scan.subset(slice(10, 14), slice(20, 26))
    assert sub.valid.all()
    rr, pp, ll = (a.ravel() for a in (sub.r, sub.phi, sub.lam))  # line after line, row after row
    m = StochasticModel.from_dict(doc)
    polar = m.dense_lines(6, 4, ordering="point")  # (72, 72)
    J = _fd_jacobian(rr, pp, ll)
    Jb = np.zeros((72, 72))
    for i in range(24):
        Jb[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = J[i]
    ref = Jb @ polar @ Jb.T
    np.testing.assert_allclose(z["covariance"], ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
    np.testing.assert_allclose(z["point_covariance"][5], ref[15:18, 15:18], rtol=1e-6, atol=1e-16)
    assert np.abs(ref[0:3, 18:21]).max() > 0.1 * np.abs(ref[0:3, 0:3]).max()  # lines correlated
    np.testing.assert_allclose(z["points"], polar_to_cartesian(rr, pp, ll), atol=1e-12)


def test_xyz_covariance_carries_the_pose():
    from tlsnoise.model.cartesian import point_covariance, xyz_cross_covariance

    m = _model(True, P=30.0)
    c, s = math.cos(0.7), math.sin(0.7)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    obs = (np.array([5.0]), np.array([1.4]), np.array([0.2]))
    S0 = point_covariance(m, *obs)[0]
    np.testing.assert_allclose(point_covariance(m, *obs, rotation=R)[0], R @ S0 @ R.T, rtol=1e-12)
    a = (*obs, np.array([3]), np.array([10]))
    b = (np.array([5.01]), np.array([1.401]), np.array([0.2003]), np.array([4]), np.array([8]))
    X = xyz_cross_covariance(m, a, b)[0]
    Ja, Jb = polar_jacobian(*a[:3])[0], polar_jacobian(*b[:3])[0]
    np.testing.assert_allclose(X, Ja @ lag_covariance(m, 1, -2) @ Jb.T, rtol=1e-12)


@pytest.mark.slow  # py4dgeo's M3C2EP starts its worker processes with a polling loop of 1 s
def test_m3c2ep_lod_is_the_mean_point_covariance_as_documented():
    """py4dgeo's M3C2EP (1.2.0), as docs/method.md step 12 describes it: the LoD
    ``sqrt(chi2_3(0.95) / n^T (C1 + C2)^-1 n)`` with ``C`` the *mean* per-point covariance of a
    cylinder's points (no division by their number) and ``sigma_range^2 + sigma_range 1e-6 r^2``
    as the range variance; recomputed here from tlsnoise's per-point covariances."""
    from scipy.stats import chi2

    from tlsnoise.change.cylinders import cylinder_members
    from tlsnoise.model.cartesian import point_covariance

    sc = PanelScenario(width=0.1, height=0.1, distance=4.0, yaw=0.5, seed=4)
    e1 = epoch_points(simulate_panel(sc).scan)
    e2 = epoch_points(simulate_panel(replace(sc, seed=5)).scan)
    core = np.array([[3.98, 0.0, 0.0], [3.99, 0.02, 0.01]])
    mm = given_model(3e-4, 2 * ARCSEC, 3 * ARCSEC, 0.0, 0.95, "lines_independent")
    res = detect_change(e1, e2, (mm, mm), ChangeOptions(radius=0.02, m3c2ep=True), core)
    assert res.lod_m3c2ep is not None and "lod_m3c2ep_m" in res.columns()
    for k in range(2):
        n = res.normals[k : k + 1]
        C = []
        for e in (e1, e2):
            idx = cylinder_members(e.xyz, core[k : k + 1], n, 0.02, 0.05).index
            quirk = np.sqrt(3e-4**2 + 3e-4 * 1e-6 * e.r[idx] ** 2) / 3e-4
            C.append(point_covariance(mm, e.r[idx], e.phi[idx], e.lam[idx], range_scale=quirk).mean(axis=0))
        lod = math.sqrt(chi2.ppf(0.95, 3) / float(n[0] @ np.linalg.inv(C[0] + C[1]) @ n[0]))
        assert res.lod_m3c2ep[k] == pytest.approx(lod, rel=1e-6)
        assert res.lod_m3c2ep[k] > 5 * res.lod[k]  # no averaging over the cylinder's points


def test_the_readme_change_example_prints_what_the_readme_shows(tmp_path):
    """README's "Change on any surface" commands, run as written: the printed numbers as in the README
    (counts within 1 %, millimetres within 2 um: the last digits of another machine's BLAS and FFT)."""
    import re
    import shlex

    from conftest import ROOT

    text = (ROOT / "README.md").read_text()
    part = text[text.index("**Change on any surface**") :]
    blocks = re.findall(r"```(?:bash)?\n(.*?)```", part, re.S)[:2]
    commands = [ln for ln in blocks[0].splitlines() if ln.startswith("tlsnoise ")]
    shown = blocks[1].rstrip("\n").splitlines()
    assert len(commands) == 3 and commands[-1].startswith("tlsnoise change")
    for c in commands:
        r = run_cli(*shlex.split(c)[1:], cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    printed = r.stdout.rstrip("\n").splitlines()
    assert len(printed) == len(shown)
    number = re.compile(r"[-+]?\d+(?:\.\d+)?")
    for a, b in zip(printed, shown, strict=True):
        assert number.sub("#", a) == number.sub("#", b), (a, b)
        for x, y in zip(number.findall(a), number.findall(b), strict=True):
            fx, fy = float(x), float(y)
            assert abs(fx - fy) <= max(0.01 * abs(fy), 0.002), (a, b)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--bump", "1"], "HEIGHT_MM,RADIUS_MM"),
        (["--bump", "1,0"], "bump_radius"),
        (["--step", "x"], "HEIGHT_MM[,A_MM]"),
        (["--cylinder", "0.1"], "half the target's width"),
        (["--bump", "200,80"], "smaller than 0.1 m"),
    ],
)
def test_simulate_refuses_impossible_free_forms(tmp_path, args, message):
    r = run_cli("simulate", "--out", "s", *args, cwd=tmp_path)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not list(tmp_path.iterdir())


def test_an_internal_error_is_not_exit_code_1(monkeypatch, capsys):
    """A bug (an unexpected exception) exits with 3, never with 1, which ``change`` and ``deform``
    use for "changed" and "moved"."""
    from tlsnoise.cli import commands
    from tlsnoise.cli.main import EXIT_INTERNAL, main

    def broken(args):
        raise ValueError("something the code did not expect")

    monkeypatch.setitem(commands.COMMANDS, "change", (commands.COMMANDS["change"][0], broken))
    code = main(["change", "a.ptx", "b.ptx", "--sigma-range", "0.3", "--sigma-angle", "2"])
    err = capsys.readouterr().err
    assert code == EXIT_INTERNAL == 3
    assert "internal error in change: ValueError: something the code did not expect" in err
    assert "Traceback" not in err


def test_epoch_points_carry_the_scans_pose():
    from tlsnoise.change.epoch import EpochPoints

    sim = simulate_panel(PanelScenario(width=0.1, height=0.1, distance=3.0, seed=1))
    scan = sim.scan
    own = epoch_points(scan)
    c, s = math.cos(0.3), math.sin(0.3)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [100.0, 200.0, 5.0]
    scan.meta.transform = T
    posed = epoch_points(scan)
    assert isinstance(posed, EpochPoints) and posed.m == own.m == scan.n_valid
    np.testing.assert_allclose(posed.xyz, own.xyz @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    np.testing.assert_array_equal(posed.rotation, T[:3, :3])
    np.testing.assert_array_equal(posed.r, own.r)
    assert np.array_equal(own.line, np.nonzero(scan.valid)[0])


def test_the_weights_are_the_jacobian_carried_to_the_normal():
    """``cylinder_weights`` writes ``J^T (R^T n) / N`` out: against the Jacobian of Eq. 2 in the
    registered frame, ``(R J)^T n / N``, with a pose and the range model's incidence factor."""
    r, phi, lam, _, _ = _patch(drop=0.0)
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    xyz = polar_to_cartesian(r, phi, lam) @ R.T
    core = xyz[::97]
    normals = np.tile(R @ [-1.0, 0.0, 0.0], (core.shape[0], 1))
    cyl = cylinder_members(xyz, core, normals, 0.02, 0.05)
    g = cylinder_weights(cyl, (r, phi, lam), normals, R, kappa=0.8)
    RJ = R @ polar_jacobian(r, phi, lam)
    ref = np.einsum("eij,ei->ej", RJ[cyl.index], normals[cyl.owner])
    ref[:, 0] *= np.abs(ref[:, 0]) ** -0.8
    np.testing.assert_allclose(g, ref / cyl.counts[cyl.owner][:, None], rtol=1e-12, atol=1e-18)


def test_change_of_a_real_scan_with_itself_says_so_and_finds_nothing(tmp_path):
    """The real pump scan (E57, written by other software) read as two epochs: every distance 0, no
    change (exit 0), and a warning that the epochs are one file."""
    from conftest import shared_file

    p = shared_file("pumpAVisualReferenceImage.e57")
    r = run_cli(
        "change", str(p), str(p), "--sigma-range", "1", "--sigma-angle", "10", "--time-model",
        "lines_independent", "--spacing", "0.1", "--out", "c", "--json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "compared with itself" in r.stderr
    z = np.load(tmp_path / "c" / "change.npz")
    t = np.isfinite(z["distance_m"])
    assert t.sum() > 1000 and np.all(z["distance_m"][t] == 0.0) and not z["significant"].any()


@pytest.mark.parametrize(
    "name", ["tlsnoise.change.detect", "tlsnoise.change.multiple", "tlsnoise.model.cartesian"]
)
def test_the_change_modules_examples_run_as_doctests(name):
    import doctest
    import importlib

    mod = importlib.import_module(name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    tests = [t for t in doctest.DocTestFinder().find(mod, name) if t.examples]
    assert tests, f"{name} has no Examples"
    for t in tests:
        runner.run(t)
    res = runner.summarize(verbose=False)
    assert res.failed == 0 and res.attempted > 0


def test_core_points_off_the_surface_are_untested_and_none_tested_is_an_error():
    """py4dgeo leaves the normal of a core point without neighbours uninitialised (values like
    1e-310 or -1e228, which once overflowed the cylinder search): such core points are untested,
    with a note; when no core point can be tested the run is an error, not "no change"."""
    from tlsnoise.errors import TlsnoiseError

    sc = PanelScenario(width=0.2, height=0.2, distance=4.0, seed=4)
    e1 = epoch_points(simulate_panel(sc).scan)
    e2 = epoch_points(simulate_panel(replace(sc, seed=5)).scan)
    m = given_model(3e-4, 2 * ARCSEC, 2 * ARCSEC, 0.6, 0.95, "lines_independent")
    core = np.array([[4.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 0.05, 0.02], [40.0, 0.0, 0.0], [4.0, 2.0, 0.0]])
    res = detect_change(e1, e2, (m, m), ChangeOptions(radius=0.02, max_distance=0.01), core)
    assert res.tested.tolist() == [True, True, True, False, False]
    assert np.all(np.isnan(res.normals[3:])) and np.all(np.isfinite(res.normals[:3]))
    notes = " ".join(res.summary["notes"])
    assert "2 core point(s) have fewer than 3 points" in notes
    assert "1 core point(s) given more than once" in notes
    assert "half-length is the radius" in notes
    with pytest.raises(TlsnoiseError, match="no core point has a normal"):
        detect_change(e1, e2, (m, m), ChangeOptions(radius=0.02), core[3:])


def test_epochs_without_lines_or_with_a_short_line_period_are_refused():
    from tlsnoise.change.epoch import check_lines, line_samples
    from tlsnoise.errors import TlsnoiseError

    scan = simulate_panel(PanelScenario(width=0.1, height=0.1, distance=3.0, preset="H")).scan
    P, source = line_samples(scan)
    assert source == "angular_step" and P == pytest.approx(136719 / 14, rel=1e-3)  # 2 pi / step
    assert line_samples(scan, "H") == (pytest.approx(136719 / 14), "preset")
    check_lines(scan, P)
    with pytest.raises(TlsnoiseError, match="shorter than the scan's lines"):
        check_lines(scan, scan.n_rows - 1.0)
    scan.meta.line_structure = "lost"
    with pytest.raises(TlsnoiseError, match="no scanning lines"):
        check_lines(scan, None)


def test_change_keeps_the_files_coordinates_with_an_origin_per_epoch(tmp_path):
    """``--origin X,Y,Z;X,Y,Z``: each epoch's polar observations from its own scanner position, the
    points, core points and outputs in the files' coordinates."""
    from tlsnoise.simulation import write_simulation

    for k, seed in (("a", 1), ("b", 2)):
        write_simulation(
            simulate_panel(PanelScenario(width=0.2, height=0.2, distance=3.0, seed=seed)), tmp_path / k
        )
    r = run_cli(
        "change", "a.ptx", "b.ptx", "--sigma-range", "0.3", "--sigma-angle", "2", "--time-model",
        "lines_independent", "--origin", "0.5,0,0;0.5,0,0", "--spacing", "0.05", "--out", "c", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode in (0, 1), r.stderr
    z = np.load(tmp_path / "c" / "change.npz")
    assert np.all(np.abs(z["x"] - 3.0) < 0.01)  # the file's x, not x - 0.5
    r = run_cli(
        "change", "a.ptx", "b.ptx", "--sigma-range", "0.3", "--sigma-angle", "2", "--scan-index", "0,1",
        "--out", "d", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 2 and "b.ptx" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_model_of_another_setting_is_warned_about(tmp_path):
    from tlsnoise.simulation import write_simulation

    write_simulation(simulate_panel(PanelScenario(width=0.1, height=0.1, distance=3.0)), tmp_path / "s")
    doc = {
        "schema": "tlsnoise.model/3",
        "sources": {
            c: {"sigma": 3e-4 if c == "r" else 1e-5, "R": 0.5, "H": 0.9} for c in ("r", "phi", "lam")
        },
        "time": {"model": "continuous", "samples_per_line": 9766.0},
    }
    (tmp_path / "m.json").write_text(json.dumps(doc))
    r = run_cli(
        "change", "s.ptx", "s.ptx", "--model", "m.json", "--spacing", "0.05", "--out", "c", cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    assert "the model's line period of 9766 samples is not this scan's" in r.stderr


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("id x y z\n7 1 2 3\n8 4 5 6\n", [[1, 2, 3], [4, 5, 6]]),  # the columns by their names
        ("x;y;z\n1,5;2,5;3,5\n", [[1.5, 2.5, 3.5]]),  # semicolons: the comma is the decimal mark
        ("// X Y Z\n1,2,3\n4 5 6\n", [[1, 2, 3], [4, 5, 6]]),
    ],
)
def test_core_points_from_text_files(tmp_path, text, expected):
    from tlsnoise.change.epoch import read_corepoints

    p = tmp_path / "c.txt"
    p.write_text(text)
    np.testing.assert_array_equal(read_corepoints(str(p)), expected)


def test_a_core_point_file_with_a_count_line_names_its_line_once(tmp_path):
    from tlsnoise.change.epoch import read_corepoints
    from tlsnoise.errors import TlsnoiseError

    p = tmp_path / "c.xyz"
    p.write_text("2\n1 2 3\n4 5 6\n")
    with pytest.raises(TlsnoiseError) as e:
        read_corepoints(str(p))
    assert str(e.value).count("c.xyz") == 1 and "line 1: expected the columns x y z" in str(e.value)
