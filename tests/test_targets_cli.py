"""Several targets in one analysis: analyze SCAN SCAN ..., --targets FILE, plan, and calibrate's
source lines."""

from __future__ import annotations

import json
import math

import pytest

from conftest import expect_error, run_cli
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation

A = 1e-5
DEG = math.pi / 180


def _sim(tmp, name, preset="SH", **kw):
    noise = {c: ChannelNoise(s, 0.5, 0.85) for c, s in (("r", 0.3e-3), ("phi", A), ("lam", A))}
    sim = simulate_panel(PanelScenario(preset=preset, distance=10.0, noise=noise, **kw))
    return write_simulation(sim, tmp / name)["ptx"]


@pytest.fixture(scope="module")
def three(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("three")
    return [
        _sim(tmp, "f", width=0.5, height=0.5, seed=1),
        _sim(tmp, "y", width=0.5, height=0.5, yaw=70 * DEG, seed=2),
        _sim(tmp, "p", width=0.5, height=0.5, pitch=60 * DEG, seed=3),
    ]


def test_three_scans_one_source_model(three, tmp_path):
    out = tmp_path / "D"
    res = run_cli(
        "analyze", *map(str, three), "--out", str(out), "--preset", "SH", "--quiet", "--min-length", "64"
    )
    assert res.returncode == 0, res.stderr
    assert "noise of the observations (source model" in res.stdout
    assert res.stdout.index("noise of the observations") < res.stdout.index("residual series of")
    doc = json.loads((out / "result.json").read_text())
    assert [t["file"] for t in doc["targets"]] == [str(p) for p in three]
    assert doc["sources"]["n_targets"] == 3
    for t in doc["targets"]:
        assert set(t["residual_statistics"]) == {"r", "phi", "lam"}
    model = json.loads((out / "model.json").read_text())
    assert model["schema"] == "tlsnoise.model/3" and len(model["targets"]) == 3
    r = model["sources"]["r"]
    assert r["identified"]["sigma"] and abs(r["sigma"] - 0.3e-3) <= 3 * r["se"]["sigma"]
    for c in ("phi", "lam"):  # either estimated (and then near the truth) or held at the prior
        q = model["sources"][c]
        if q["identified"]["sigma"]:
            assert abs(q["sigma"] - A) <= 3 * q["se"]["sigma"], q
        else:
            assert q["origin"]["sigma"] == "prior"
    html = (out / "report.html").read_text()
    assert "Noise of the observations (source model)" in html
    v = run_cli("vcm", str(out / "model.json"), "--n", "50", "--out", str(tmp_path / "v.npz"))
    assert v.returncode == 0, v.stderr


def test_targets_file_two_planes_in_one_scan(three, tmp_path):
    toml = tmp_path / "t.toml"
    toml.write_text(
        f'[[target]]\nscan = "{three[1]}"\nname = "left"\ncols = "0:20"\n'
        f'[[target]]\nscan = "{three[1]}"\nname = "right"\ncols = "20:60"\n'
    )
    out = tmp_path / "D"
    res = run_cli(
        "analyze",
        "--targets",
        str(toml),
        "--out",
        str(out),
        "--preset",
        "SH",
        "--quiet",
        "--no-report",
        "--min-length",
        "64",
    )
    assert res.returncode == 0, res.stderr
    doc = json.loads((out / "result.json").read_text())
    assert [t["name"] for t in doc["targets"]] == ["left", "right"]
    assert [t["region"]["cols"] for t in doc["targets"]] == [[0, 20], [20, 60]]


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ('[[target]]\nscan = "nowhere.ptx"\n', ("target[1].scan", "no such scan file")),
        ('[[target]]\nscan = "{p}"\ncolz = "1:2"\n', ("target[1]", "unknown key", "colz")),
        ('[[target]]\nscan = "{p}"\ncols = "5"\n', ("target[1].cols", "LOW:HIGH")),
        ('[[target]\nscan = "{p}"\n', ("not valid TOML",)),
        ("title = 1\n", ("[[target]]",)),
    ],
)
def test_bad_targets_file(three, tmp_path, text, needles):
    toml = tmp_path / "t.toml"
    toml.write_text(text.replace("{p}", str(three[0])))
    out = tmp_path / "D"
    expect_error(run_cli("analyze", "--targets", str(toml), "--out", str(out)), str(toml), *needles)
    assert not out.exists()


def test_targets_at_different_laser_frequencies_are_refused(three, tmp_path):
    eh = _sim(tmp_path, "eh", preset="EH", width=0.2, height=0.2, seed=5)
    out = tmp_path / "D"
    res = run_cli("analyze", str(three[0]), str(eh), "--out", str(out), "--quiet")
    expect_error(
        res, "different settings", "f.ptx: likely SH", "eh.ptx: likely EH", "each setting on its own"
    )
    assert not out.exists()
    # a different angular step is a different setting: --preset (or --f-laser) does not make it one
    res = run_cli("analyze", str(three[0]), str(eh), "--out", str(out), "--quiet", "--preset", "SH")
    expect_error(res, "different settings", "eh.ptx: likely EH")
    assert not out.exists()


def test_no_scan_at_all(tmp_path):
    expect_error(run_cli("analyze", "--out", str(tmp_path / "D")), "give one or more scans or --targets")


def test_plan_cli(tmp_path):
    p = tmp_path / "plan.json"
    res = run_cli(
        "plan",
        "--preset",
        "EH",
        "--target",
        "20,0.5,0.5,0,0",
        "--target",
        "20,0.6,0.6,70,0",
        "--json-out",
        str(p),
    )
    assert res.returncode == 0, res.stderr
    plan = json.loads(p.read_text())
    # at one distance lam is confounded with range noise growing with incidence (as analyze judges)
    assert plan["sources"]["lam"]["identified"]["sigma"] is False and plan["sources"]["lam"]["confounded"]
    assert "another distance" in res.stdout
    # asserting a constant range noise, the yawed panel identifies lam; phi needs a pitched one
    res = run_cli(
        "plan",
        "--preset",
        "EH",
        "--target",
        "20,0.5,0.5,0,0",
        "--target",
        "20,0.6,0.6,70,0",
        "--range-model",
        "constant",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    plan = json.loads(res.stdout)  # --json prints the plan
    assert plan["sources"]["lam"]["identified"]["sigma"] is True
    assert plan["sources"]["phi"]["identified"]["sigma"] is False
    assert "pitched" in plan["sources"]["phi"]["note"]
    expect_error(run_cli("plan", "--target", "20,0.5,0.5,0"), "DISTANCE,WIDTH,HEIGHT,YAW,PITCH")


def test_calibrate_fits_source_lines(tmp_path):
    """Two settings (f_laser given), each with an identified range sigma: calibrate draws its line
    through them."""
    docs = []
    for i, (f_laser, s_r) in enumerate(((273438.0, 0.3e-3), (546876.0, 0.4e-3))):
        noise = {c: ChannelNoise(s, 0.0, 0.5) for c, s in (("r", s_r), ("phi", A), ("lam", A))}
        sim = simulate_panel(
            PanelScenario(preset="SH", distance=5.0, width=0.2, height=0.3, noise=noise, seed=i)
        )
        ptx = write_simulation(sim, tmp_path / f"s{i}")["ptx"]
        out = tmp_path / f"a{i}"
        res = run_cli(
            "analyze", str(ptx), "--out", str(out), "--f-laser", str(f_laser), "--quiet", "--no-report"
        )
        assert res.returncode == 0, res.stderr
        docs.append(out / "result.json")
    cal_path = tmp_path / "cal.json"
    res = run_cli("calibrate", *map(str, docs), "--out", str(cal_path))
    assert res.returncode == 0, res.stderr
    cal = json.loads(cal_path.read_text())
    ln = cal["sources"]["r"]["sigma"]
    assert ln["n"] == 2
    r0, r1 = (json.loads(d.read_text())["sources"]["sources"]["r"]["sigma"] for d in docs)
    assert abs(r0 - 0.3e-3) < 0.03e-3 and abs(r1 - 0.4e-3) < 0.04e-3
    # white range noise: the likelihood-ratio test keeps white noise, and says so instead of an R +- SE
    src = json.loads(docs[0].read_text())["sources"]["sources"]["r"]
    assert "not detected" in src["flicker"] and src["R"] == 0.0 and src["se"]["R"] is None
    assert ln["slope"] == pytest.approx((r1 - r0) / 273438.0, rel=1e-9)
    se0, se1 = (json.loads(d.read_text())["sources"]["sources"]["r"]["se"]["sigma"] for d in docs)
    assert ln["slope_se"] == pytest.approx(math.hypot(se0, se1) / 273438.0, rel=1e-9)
    assert "two settings" in ln["warning"] and "note: two settings" in res.stdout
    assert "source r: sigma [m]" in res.stdout
    assert cal["sources"]["phi"]["sigma"]["slope"] is None  # not identified at either setting


def test_a_target_with_short_lines_feeds_the_source_model_and_is_named(tmp_path):
    """The issue's UH case: facing, yawed 70 and pitched 60 panels at 15 m; the pitched panel's
    lines hold 125 samples, fewer than --min-length 128 (given: the default would choose 64 from
    the data).  The run does not stop: the
    pitched target's misclosures feed the source model (phi is identified through them), a warning
    names the target whose residual statistics are left out, and its entry in result.json says so.
    At one distance the angles are confounded with incidence-dependent range noise unless the range
    model is given as constant (what the test asserts, to see phi identified through the pitched
    target).  An error inside one target names that target."""
    noise = {c: ChannelNoise(s, 0.5, 0.9) for c, s in (("r", 0.3e-3), ("phi", 1.5 * A), ("lam", A))}
    paths = []
    for name, kw in (
        ("facing", dict(width=0.5, height=0.5)),
        ("yawed", dict(width=0.6, height=0.6, yaw=70 * DEG)),
        ("pitched", dict(width=0.6, height=0.6, pitch=60 * DEG)),
    ):
        sim = simulate_panel(PanelScenario(preset="UH", distance=15.0, noise=noise, seed=len(paths), **kw))
        paths.append(write_simulation(sim, tmp_path / name)["ptx"])
    out = tmp_path / "D"
    res = run_cli(
        "analyze",
        *map(str, paths),
        "--out",
        str(out),
        "--preset",
        "UH",
        "--quiet",
        "--no-report",
        "--range-model",
        "constant",
        "--min-length",
        "128",
    )
    assert res.returncode == 0, res.stderr
    assert "target 'pitched.ptx#2'" in res.stderr and "residual statistics are left out" in res.stderr
    doc = json.loads((out / "result.json").read_text())
    entry = next(t for t in doc["targets"] if t["name"] == "pitched.ptx#2")
    assert entry["n_series"] == 0 and entry["residual_statistics"] is None
    assert doc["sources"]["n_targets"] == 3
    phi = doc["sources"]["sources"]["phi"]
    assert phi["identified"]["sigma"]
    assert abs(phi["sigma"] - 1.5 * A) <= 3 * phi["se"]["sigma"]
    # an error of one target names it
    bad = run_cli("analyze", str(paths[0]), str(paths[1]), "--cols", "0:2", "--out", str(tmp_path / "E"))
    expect_error(bad, "target 'facing.ptx#0'")


def test_plan_keeps_a_file_it_did_not_write(tmp_path):
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": 1}')
    res = run_cli("plan", "--target", "20,0.5,0.5,0,0", "--json-out", str(notes))
    expect_error(res, "notes.json", "exists", "--force")
    assert notes.read_text() == '{"mine": 1}'
    res = run_cli("plan", "--target", "20,0.5,0.5,0,0", "--json-out", str(notes), "--force")
    assert res.returncode == 0 and "sources" in json.loads(notes.read_text())


def test_plan_and_simulate_share_noise_names_and_defaults(tmp_path):
    """What plan assumes when told nothing is what simulate draws when told nothing, and both read the
    same options the same way (--fn-share for all channels, --fn-share-* for one)."""
    plan = json.loads(run_cli("plan", "--target", "20,0.5,0.5,0,0", "--json").stdout)["assumed"]
    sim = run_cli("simulate", "--out", str(tmp_path / "s"), "--width", "0.1", "--height", "0.1", "--json")
    truth = json.loads(sim.stdout)["scenario"]["noise"]
    for ch in ("r", "phi", "lam"):
        for key in ("sigma", "R", "H"):
            assert plan[ch][key] == pytest.approx(truth[ch][key], rel=1e-12), (ch, key)
    opts = ("--fn-share", "0.7", "--fn-share-lam", "0.2", "--hurst", "0.8", "--sigma-phi", "3")
    plan = json.loads(run_cli("plan", "--target", "20,0.5,0.5,0,0", "--json", *opts).stdout)["assumed"]
    sim = run_cli(
        "simulate", "--out", str(tmp_path / "t"), "--width", "0.1", "--height", "0.1", "--json", *opts
    )
    truth = json.loads(sim.stdout)["scenario"]["noise"]
    assert [plan[c]["R"] for c in ("r", "phi", "lam")] == [0.7, 0.7, 0.2]
    for ch in ("r", "phi", "lam"):
        for key in ("sigma", "R", "H"):
            assert plan[ch][key] == pytest.approx(truth[ch][key], rel=1e-12), (ch, key)
    expect_error(run_cli("plan", "--target", "20,0.5,0.5,0,0", "--fn-share", "1.5"), "--fn-share", "[0, 1]")
    expect_error(run_cli("plan", "--target", "20,0.5,0.5,0,0", "--rho", "1.5"), "--rho", "[-1, 1]")
