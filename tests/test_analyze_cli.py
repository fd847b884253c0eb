"""tlsnoise analyze / report / calibrate end to end, and the HTML report in headless Chromium."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli, shared_file
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation
from tlsnoise.units import ARCSEC

RESULT_KEYS = {"scan", "plane", "identifiability", "lines", "summary", "model"}
PLANE_KEYS = {"normal", "d", "sigma0", "cov", "n_points", "n_outliers"}
SUMMARY_KEYS = {"R_fn_tot", "fc_hz", "fc_cycles_per_sample", "H", "R_joint"}
STAT_KEYS = {"mean", "median", "std", "ci95"}


def simulate(tmp: Path, name: str, **kw) -> tuple[Path, dict]:
    sim = simulate_panel(PanelScenario(**kw))
    paths = write_simulation(sim, tmp / name)
    return paths["ptx"], sim.truth


@pytest.fixture(scope="module")
def analyzed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("an")
    nz = {
        "r": ChannelNoise(0.3e-3, 0.8, 0.9),
        "phi": ChannelNoise(2 * ARCSEC, 0.5),
        "lam": ChannelNoise(2 * ARCSEC, 0.5),
    }
    ptx, truth = simulate(
        tmp,
        "strong",
        preset="SH",
        width=0.3,
        height=0.8,
        noise=nz,
        outlier_radius=0.04,
        rho_phi_lam=0.5,
        seed=3,
    )
    out = tmp / "out"
    res = run_cli("analyze", str(ptx), "--out", str(out), "--preset", "SH", "--seed", "2", "--quiet", "--svg")
    assert res.returncode == 0, res.stderr
    return out, truth, res


def test_result_has_every_field(analyzed):
    out, _, _ = analyzed
    d = json.loads((out / "result.json").read_text())
    assert RESULT_KEYS <= set(d)
    assert PLANE_KEYS <= set(d["plane"])
    assert np.array(d["plane"]["cov"]).shape == (4, 4)
    for c in ("r", "phi", "lam"):
        assert set(d["identifiability"][c]) >= {"r", "phi", "lam"}
        assert SUMMARY_KEYS <= set(d["summary"][c])
        assert STAT_KEYS <= set(d["summary"][c]["R_fn_tot"])
    assert "r_c" in d["summary"]
    line = d["lines"][0]
    assert {"column", "segment", "n", "channels", "r_c"} <= set(line)
    assert {
        "paper",
        "joint_wn_fgn",
        "joint_wn_powerlaw",
        "whittle_fgn",
        "whittle_powerlaw",
        "best_model",
    } <= set(line["channels"]["phi"])
    assert d["options"]["command"][:2] == ["tlsnoise", "analyze"]
    for f in ("model.json", "lines.csv", "report.html"):
        assert (out / f).is_file()
    from tlsnoise.report.figures import figure_names

    names = figure_names(d)
    assert names[:4] == ["psd", "series", "along_scan", "identifiability"]
    # the cross-covariance figure only where the source model identifies the phi/lam cross term
    assert ("crosscov" in names) == bool(
        ((d["sources"] or {}).get("cross") or {}).get("identified", {}).get("rho")
    )
    for f in names:
        assert (out / "figures" / f"{f}.png").stat().st_size > 1000
        assert (out / "figures" / f"{f}.svg").is_file()
    for f in set(("psd", "series", "along_scan", "identifiability", "crosscov")) - set(names):
        assert not (out / "figures" / f"{f}.png").exists()
    rows = (out / "lines.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * len(d["lines"])


def test_plane_and_identifiability_match_truth(analyzed):
    out, truth, _ = analyzed
    d = json.loads((out / "result.json").read_text())
    assert np.dot(d["plane"]["normal"], truth["plane"]["normal"]) > 1 - 1e-6
    assert abs(d["plane"]["d"] - truth["plane"]["d"]) < 1e-4
    assert d["plane"]["n_outliers"] >= 0.95 * truth["n_outliers"]
    assert d["identifiability"]["r"]["r"] > 0.99  # a panel facing the scanner


def test_strong_flicker_share_recovered_in_the_model(analyzed):
    out, _, _ = analyzed
    m = json.loads((out / "model.json").read_text())
    assert m["schema"] == "tlsnoise.model/3"
    r = m["sources"]["r"]  # the range noise itself, from the misclosures
    assert r["identified"] == {"sigma": True, "R": True, "H": True}
    assert abs(r["R"] - 0.8) <= 3 * r["se"]["R"], r
    assert abs(r["H"] - 0.9) <= 3 * r["se"]["H"], r
    assert abs(r["sigma"] - 0.3e-3) <= 3 * r["se"]["sigma"], r
    # a panel facing the scanner at 5 m does not let the angle noise into the misclosure
    for c in ("phi", "lam"):
        a = m["sources"][c]
        assert a["identified"]["sigma"] is False and a["origin"]["sigma"] == "prior", a
        assert a["sigma"] == pytest.approx(2 * ARCSEC) and "not identified" in a["note"]
    # the residual statistics stay, labelled as such
    rr = m["residual_channels"]["r"]
    assert abs(rr["R"] - 0.8) <= 3 * rr["se"]["R"], rr


def test_white_noise_only(tmp_path):
    nz = {c: ChannelNoise(s) for c, s in (("r", 0.3e-3), ("phi", 2 * ARCSEC), ("lam", 2 * ARCSEC))}
    ptx, _ = simulate(tmp_path, "white", preset="SH", width=0.2, height=0.6, noise=nz, seed=4)
    res = run_cli(
        "analyze",
        str(ptx),
        "--out",
        str(tmp_path / "o"),
        "--preset",
        "SH",
        "--json",
        "--quiet",
        "--no-report",
    )
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["summary"]["r"]["R_joint"]["median"] < 5.0
    flags = [f for ln in d["lines"] for f in ln["channels"]["r"]["joint_wn_fgn"]["flags"]]
    assert "R_at_zero" in flags  # white noise: the fits say the flicker share sits at 0
    paper = d["summary"]["r"]["R_fn_tot"]
    assert paper["mean"] is not None and paper["mean"] < 60  # reported, biased, with its spread
    assert not (tmp_path / "o" / "report.html").exists()


def test_report_regenerates_from_result(analyzed, tmp_path):
    out, _, _ = analyzed
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "report.html").unlink()
    shutil.rmtree(copy / "figures")
    res = run_cli("report", str(copy))
    assert res.returncode == 0, res.stderr
    assert (copy / "report.html").is_file() and (copy / "figures" / "psd.png").is_file()
    a = re.sub(r"base64,[^']+", "", (out / "report.html").read_text())
    b = re.sub(r"base64,[^']+", "", (copy / "report.html").read_text())
    assert a == b


def test_out_folder_protection(tmp_path, analyzed):
    out, _, _ = analyzed
    d = tmp_path / "mine"
    d.mkdir()
    (d / "thesis.docx").write_text("precious")
    ptx = next(out.parent.glob("strong.ptx"))
    # files tlsnoise would not replace are kept
    res = run_cli("analyze", str(ptx), "--out", str(d), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    assert (d / "thesis.docx").read_text() == "precious" and (d / "result.json").is_file()
    # the user's own files with the names of outputs are refused before any work, unless --force
    for name in ("report.html", "figures/psd.png", "result.json"):
        e = tmp_path / name.replace("/", "_")
        e.mkdir()
        (e / name).parent.mkdir(exist_ok=True)
        (e / name).write_text("mine")
        res = run_cli("analyze", str(ptx), "--out", str(e), "--quiet")
        assert res.returncode == 2 and "--force" in res.stderr and name in res.stderr, res.stderr
        assert (e / name).read_text() == "mine" and sorted(p.name for p in e.iterdir()) == [
            name.split("/")[0]
        ]
    # a tlsnoise output edited since is the user's too
    (d / "result.json").write_text("{}")
    res = run_cli("analyze", str(ptx), "--out", str(d), "--quiet", "--no-report")
    assert res.returncode == 2 and "result.json" in res.stderr
    res = run_cli("analyze", str(ptx), "--out", str(d), "--quiet", "--no-report", "--force")
    assert res.returncode == 0 and json.loads((d / "result.json").read_text())["schema"]
    assert (d / "thesis.docx").read_text() == "precious"


@pytest.mark.slow
def test_real_floor_plane_report(tmp_path):
    path = shared_file("pumpAVisualReferenceImage.e57")
    res = run_cli(
        "analyze",
        str(path),
        "--out",
        str(tmp_path / "floor"),
        "--cols",
        "0:128",
        "--box=-10:10,-10:10,-1.95:-1.75",
        "--sigma-range",
        "1",
        "--quiet",
    )
    assert res.returncode == 0, res.stderr
    d = json.loads((tmp_path / "floor" / "result.json").read_text())
    assert abs(d["plane"]["normal"][2]) > 0.999
    assert len(d["lines"]) >= 40
    # the floor's line means are correlated across lines (lag 1 about 0.9): the test says so, in
    # result.json, model.json and on the terminal before the source numbers
    al = d["across_lines"]
    assert al["p_independent"] < 0.01 and al["independent"] is False and al["line_mean_acf"][0] > 0.5
    assert al["verdict"].startswith("lines not independent")
    model = json.loads((tmp_path / "floor" / "model.json").read_text())
    assert model["across_lines"]["verdict"] == al["verdict"]
    assert list(model).index("across_lines") < list(model).index("sources")
    out = res.stdout
    assert out.index("across lines: lines not independent") < out.index("noise of the observations")
    html = (tmp_path / "floor" / "report.html").read_text()
    assert "Across lines: lines not independent" in html
    assert html.count("data:image/png;base64,") == 4  # no cross-covariance: rho is not identified


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    pytest.skip("headless Chromium is not installed (Debian package 'chromium'; .ci/run installs it)")


def run_chromium(*args: str) -> subprocess.CompletedProcess:
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--no-first-run",
        "--disable-component-update",
        "--disable-sync",
    ]
    return subprocess.run([chromium(), *flags, *args], capture_output=True, text=True, timeout=120)


def test_report_in_headless_chromium(analyzed, tmp_path):
    out, _, _ = analyzed
    d = json.loads((out / "result.json").read_text())
    page = (out / "report.html").read_text()
    probe = page.replace(
        "</body>",
        "<script>window.addEventListener('load', () => { const imgs = [...document.images];"
        "document.body.setAttribute('data-images', imgs.length);"
        "const bad = imgs.filter(i => !(i.complete && i.naturalWidth > 0));"
        "document.body.setAttribute('data-broken', bad.length);"
        "});</script></body>",
    )
    p = tmp_path / "probe.html"
    p.write_text(probe)
    res = run_chromium(
        f"--user-data-dir={tmp_path / 'prof'}", "--virtual-time-budget=10000", "--dump-dom", p.as_uri()
    )
    dom = res.stdout
    from tlsnoise.report.figures import figure_names

    n_fig = len(figure_names(d))
    assert n_fig in (4, 5)  # the cross-covariance only where the source model identifies rho
    assert f'data-images="{n_fig}"' in dom and 'data-broken="0"' in dom, res.stderr[-2000:]
    # the results table shows the numbers of result.json
    table = re.search(r'<table class="results">(.*?)</table>', dom, re.S).group(1)
    row = (
        r"<tr><td>(\w+)</td><td>(?:<b>)?([^<]*)(?:</b>)?</td><td>([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>"
    )
    cells = {m[0]: m for m in re.findall(row, table)}
    for c in ("phi", "lam", "r"):
        s = d["summary"][c]
        assert cells[c][1] == s["adequacy"]["verdict"]
        assert float(cells[c][2]) == pytest.approx(s["R_fn_tot"]["mean"], abs=0.051)
        assert float(cells[c][3]) * 1e3 == pytest.approx(s["fc_hz"]["mean"], rel=1e-3)  # kHz, 1 decimal
        pooled = d["model"]["residual_channels"][c]
        assert cells[c][4].startswith(f"{100 * pooled['R']:.1f} ")
    assert "tlsnoise analyze" in dom and d["tlsnoise_version"] in dom
    shot = tmp_path / "shot.png"
    res = run_chromium(
        f"--user-data-dir={tmp_path / 'prof2'}",
        "--window-size=1280,2000",
        f"--screenshot={shot}",
        (out / "report.html").as_uri(),
    )
    assert shot.stat().st_size > 50_000


def test_calibrate_recovers_linear_cutoff(tmp_path):
    """Same noise at every setting: fc in cycles/sample is constant, so fc [Hz] is linear in f_laser."""
    from tlsnoise.io import read_scan
    from tlsnoise.pipeline.analysis import analyze_scan
    from tlsnoise.presets import get_preset
    from tlsnoise.report.outputs import write_outputs

    nz = {
        "r": ChannelNoise(0.3e-3, 0.6, 0.95),
        "phi": ChannelNoise(2 * ARCSEC, 0.5),
        "lam": ChannelNoise(2 * ARCSEC, 0.5),
    }
    outs, fcs = [], []
    for i, preset in enumerate(("UH", "SH", "H")):
        ptx, _ = simulate(tmp_path, preset, preset=preset, width=0.06, height=0.6, noise=nz, seed=10 + i)
        res = analyze_scan(read_scan(ptx), f_laser=get_preset(preset).f_laser_hz, seed=1)
        o = tmp_path / f"out_{preset}"
        o.mkdir()
        write_outputs(res, o, str(ptx), ["test"], figures=False)
        outs.append(str(o))
        fcs.append(np.asarray(res.noise.channels["r"].paper.fc_cycles_per_sample))
    cal_path = tmp_path / "cal.json"
    r = run_cli("calibrate", *outs, "--out", str(cal_path))
    assert r.returncode == 0, r.stderr
    cal = json.loads(cal_path.read_text())
    line = cal["channels"]["r"]["fc_hz"]
    pooled = np.concatenate(fcs)
    # slope = the common cut-off in cycles/sample, intercept ~ 0, a straight line
    assert line["slope"] == pytest.approx(pooled.mean(), abs=4 * pooled.std() / math.sqrt(min(map(len, fcs))))
    assert abs(line["intercept"]) < 4 * line["intercept_se"] + 1.0
    assert line["r2"] > 0.99
    assert (tmp_path / "cal.png").is_file()
    p = run_cli("calibrate", "--predict", "EH", str(cal_path), "--json")
    assert p.returncode == 0, p.stderr
    pr = json.loads(p.stdout)
    assert pr["extrapolated"] is True
    assert pr["channels"]["r"]["fc_hz"] == pytest.approx(line["intercept"] + line["slope"] * 1093752)
    bad = run_cli("calibrate", outs[0], "--out", str(tmp_path / "x.json"))
    assert bad.returncode == 2 and "at least two" in bad.stderr


def test_figures_drawn_in_processes_are_the_same_bytes(analyzed, tmp_path):
    from tlsnoise.report.figures import make_figures

    out, _, _ = analyzed
    doc = json.loads((out / "result.json").read_text())
    one = make_figures(doc, tmp_path / "one", workers=1)
    two = make_figures(doc, tmp_path / "two", workers=2, svg=True)
    for name, paths in one.items():
        assert Path(paths["png"]).read_bytes() == Path(two[name]["png"]).read_bytes()
        assert Path(two[name]["svg"]).stat().st_size > 1000
    assert not list((tmp_path / "one").glob("*.svg"))


def test_prior_scale_is_checked(tmp_path):
    """A prior range noise 4x too small: sigma0 near 4, outside its interval, and the warning gives
    the implied range noise; with the true prior, no warning."""
    nz = {
        "r": ChannelNoise(1.2e-3, 0.3, 0.9),
        "phi": ChannelNoise(2 * ARCSEC),
        "lam": ChannelNoise(2 * ARCSEC),
    }
    ptx, _ = simulate(tmp_path, "p", preset="H", width=0.3, height=0.3, noise=nz, seed=8)
    base = ["analyze", str(ptx), "--preset", "H", "--min-length", "64", "--no-report", "--quiet"]
    res = run_cli(*base, "--out", str(tmp_path / "a"), "--sigma-range", "0.3")
    assert res.returncode == 0, res.stderr
    pc = json.loads((tmp_path / "a" / "result.json").read_text())["plane"]["prior_check"]
    assert pc["rescale"] and 3.2 < pc["sigma0"] < 4.8 and not pc["ci95"][0] <= pc["sigma0"] <= pc["ci95"][1]
    m = re.search(r"range noise of about ([0-9.]+) mm", res.stdout)
    assert m and 0.96 < float(m.group(1)) < 1.44  # the true 1.2 mm within 20 %
    ok = run_cli(*base, "--out", str(tmp_path / "b"), "--sigma-range", "1.2")
    assert ok.returncode == 0 and "sigma0 =" in ok.stdout and "lies outside" not in ok.stdout
    # --rescale-prior: one variance component, every prior sd times sigma0 of the first fit
    rs = run_cli(*base, "--out", str(tmp_path / "c"), "--sigma-range", "0.3", "--rescale-prior")
    assert rs.returncode == 0, rs.stderr
    doc = json.loads((tmp_path / "c" / "result.json").read_text())
    info = doc["options"]["prior_rescale"]
    assert info["factor"] == pytest.approx(pc["sigma0"], rel=1e-9)
    assert info["prior_used"]["range_a_m"] == pytest.approx(0.3e-3 * pc["sigma0"], rel=1e-9)
    assert info["prior_used"]["phi_rad"] == pytest.approx(2 * ARCSEC * pc["sigma0"], rel=1e-9)
    assert doc["plane"]["sigma0"] == pytest.approx(1.0, abs=1e-6)  # the scale is absorbed
    assert "prior rescaled by sigma0" in rs.stdout and "lies outside" not in rs.stdout
    # the plane does not change (its weights are relative); unidentified sources hold the new prior
    a = json.loads((tmp_path / "a" / "result.json").read_text())
    assert doc["plane"]["normal"] == pytest.approx(a["plane"]["normal"], abs=1e-12)
    for c in ("phi", "lam"):
        src = doc["model"]["sources"][c]
        if not src["identified"]["sigma"]:
            assert src["sigma"] == pytest.approx(info["prior_used"][f"{c}_rad"], rel=1e-12)


def test_psd_figure_data_is_the_pooled_fit(analyzed):
    """The PSD figure draws the pooled fit of model.json: white level sigma^2 (1 - R) / (2 pi), and
    the corner where the flicker part equals it."""
    from tlsnoise.noise.spectra import fgn_basis, fgn_sd_and_dH

    out, _, _ = analyzed
    d = json.loads((out / "result.json").read_text())
    for c in ("r", "phi", "lam"):
        m = d["plots"]["spectra"][c]["model"]
        pc = d["model"]["residual_channels"][c]
        assert m["white"] == pytest.approx(pc["sigma"] ** 2 * (1 - pc["R"]) / (2 * np.pi), rel=1e-9)
        assert m["H"] == pytest.approx(pc["H"], rel=1e-12)
        wc = m["corner_w_rad_per_sample"]
        if wc is not None:
            w = np.array([wc])
            g = fgn_sd_and_dH(w, np.array([[m["H"]]]), fgn_basis(w))[0][0][0]
            assert pc["sigma"] ** 2 * pc["R"] * g == pytest.approx(m["white"], rel=1e-3)
