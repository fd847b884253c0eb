"""tlsnoise campaign: several settings in one run, the Table 2 grid, the calibration lines, reuse."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

from conftest import expect_error, flat, run_cli
from tlsnoise.pipeline.calibration import calibrate
from tlsnoise.pipeline.campaign import read_campaign, run_campaign, task_hash
from tlsnoise.report.outputs import load_result
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel, write_simulation

DEG = math.pi / 180
SIGMA_R = 0.3e-3
# the same panel (facing the scanner at 10 m) at four resolutions; its size doubles with the angular
# step so that every setting has lines of about the same length.  Facing, so that the range noise is
# identified in every setting: on a panel yawed alone, range and lam noise modulate the misclosures
# alike (both Jacobians nearly constant over it) and tlsnoise plan calls neither identified.
SETTINGS = (("EH", 0.12), ("UH", 0.24), ("SH", 0.48), ("H", 0.96))


def _campaign_text(report: str = "false") -> str:
    parts = ['title = "four settings"', "[options]", "min_length = 48", f"report = {report}"]
    for name, _ in SETTINGS:
        parts += ["[[setting]]", f'name = "{name}"', f'preset = "{name}"', f'scans = ["{name}.ptx"]']
    return "\n".join(parts) + "\n"


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("campaign")
    noise = {c: ChannelNoise(s, 0.5, 0.85) for c, s in (("r", SIGMA_R), ("phi", 1e-5), ("lam", 1e-5))}
    for i, (name, size) in enumerate(SETTINGS):
        sc = PanelScenario(preset=name, distance=10.0, width=size, height=size, noise=noise, seed=i)
        write_simulation(simulate_panel(sc), tmp / name)
    (tmp / "campaign.toml").write_text(_campaign_text())
    return tmp


@pytest.fixture(scope="module")
def done(scans):
    out = scans / "out"
    doc = run_campaign(read_campaign(scans / "campaign.toml"), out, executor="processes", workers=2)
    return out, doc


def test_campaign_grid_and_calibration(done):
    out, doc = done
    assert [s["name"] for s in doc["settings"]] == [n for n, _ in SETTINGS]
    assert not any(s["reused"] for s in doc["settings"])
    on_disk = json.loads((out / "campaign.json").read_text())
    assert on_disk["schema"] == "tlsnoise.campaign/1" and len(on_disk["settings"]) == 4
    docs = [load_result(out / n / "result.json") for n, _ in SETTINGS]
    for s, d in zip(doc["settings"], docs, strict=True):
        # the grid holds each analysis' own numbers
        assert s["f_laser_hz"] == d["scan"]["f_laser_hz"]
        for c in ("r", "phi", "lam"):
            assert s["residual"][c]["R_fn_tot"] == d["summary"][c]["R_fn_tot"]["mean"]
            pooled = d["model"]["residual_channels"][c]
            assert s["residual"][c]["R_pooled"] == pytest.approx(100 * pooled["R"], rel=1e-12)
            assert s["residual"][c]["adequacy"] == pooled["adequacy"]["verdict"]
        # the range noise of the observations is identified and within 3 SE of the truth
        r = s["sources"]["r"]
        assert r["identified"]["sigma"]
        assert abs(r["sigma"] - SIGMA_R) < 3 * r["se"]["sigma"], r
    # the calibration is calibrate() of the four results
    ref = calibrate(docs, [n for n, _ in SETTINGS])
    for c in ("phi", "lam"):
        assert doc["calibration"]["channels"][c]["fc_hz"]["slope"] == pytest.approx(
            ref["channels"][c]["fc_hz"]["slope"], rel=1e-12
        )
    assert json.loads((out / "calibration.json").read_text())["schema"] == "tlsnoise.calibration/1"
    page = (out / "campaign.html").read_text()
    assert "Table 2" in page and "Fig. 5" in page and "data:image/png;base64," in page
    for n, _ in SETTINGS:
        assert f"<td>{n}</td>" in page
    assert (out / "calibration.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unchanged_settings_are_reused_and_changed_ones_rerun(done, scans, tmp_path):
    out, first = done
    stamps = {n: (out / n / "result.json").stat().st_mtime_ns for n, _ in SETTINGS}
    again = run_campaign(read_campaign(scans / "campaign.toml"), out, executor="serial")
    assert all(s["reused"] for s in again["settings"])
    assert {n: (out / n / "result.json").stat().st_mtime_ns for n, _ in SETTINGS} == stamps
    assert [s["sources"] for s in again["settings"]] == [s["sources"] for s in first["settings"]]
    # a copy of the campaign with one option of one setting changed: only that setting is analysed
    text = _campaign_text().replace('scans = ["H.ptx"]', 'scans = ["H.ptx"]\n[setting.options]\nseed = 3')
    (scans / "changed.toml").write_text(text)
    camp = read_campaign(scans / "changed.toml")
    assert task_hash(camp.settings[3]) != first["settings"][3]["hash"]
    assert task_hash(camp.settings[0]) == first["settings"][0]["hash"]
    third = run_campaign(camp, out, executor="serial")
    assert [s["reused"] for s in third["settings"]] == [True, True, True, False]
    assert (out / "H" / "result.json").stat().st_mtime_ns != stamps["H"]


def test_a_setting_missing_an_output_is_analysed_again(done, scans):
    """A setting is reused only when every file its manifest lists is there unchanged (a deleted
    model.json was "reused unchanged", and campaign.html linked to what was gone)."""
    out, _ = done
    (out / "EH" / "model.json").unlink()
    stamp = (out / "UH" / "result.json").stat().st_mtime_ns
    camp = read_campaign(scans / "campaign.toml")
    again = {s["name"]: s["reused"] for s in run_campaign(camp, out, executor="serial")["settings"]}
    assert again["EH"] is False and again["UH"] is True and again["SH"] is True
    assert (out / "EH" / "model.json").is_file()
    assert (out / "UH" / "result.json").stat().st_mtime_ns == stamp


def test_serial_and_processes_give_the_same_bits(tmp_path):
    """Item 12: a setting is one task, run with BLAS on one thread on every executor, so its numbers
    are the same bits (this EH panel's plane covariance differed by 1e-16 relative when a serial
    campaign let BLAS use every core)."""
    for i, (name, size) in enumerate((("EH", 0.12), ("SH", 0.3))):
        sc = PanelScenario(preset=name, distance=10.0, width=size, height=size, seed=i)
        write_simulation(simulate_panel(sc), tmp_path / name)
    (tmp_path / "c.toml").write_text(
        "[options]\nmin_length = 48\nreport = false\n"
        + "".join(f'[[setting]]\nname = "{n}"\npreset = "{n}"\nscans = ["{n}.ptx"]\n' for n in ("EH", "SH"))
    )
    camp = read_campaign(tmp_path / "c.toml")
    # as outside the test suite (conftest.py holds BLAS to one thread): BLAS may use every core
    with threadpool_limits(limits=max(2, os.cpu_count() or 1), user_api="blas"):
        for ex in ("serial", "processes"):
            run_campaign(camp, tmp_path / ex, executor=ex, workers=2)
    for n in ("EH", "SH"):
        a, b = (json.loads((tmp_path / ex / n / "result.json").read_text()) for ex in ("serial", "processes"))
        for d in (a, b):
            d["options"].pop("executor", None), d["options"].pop("command", None)
        na, nb = flat(a, {}), flat(b, {})
        assert na.keys() == nb.keys() and len(na) > 100
        differ = [k for k in na if not (na[k] == nb[k] or (math.isnan(na[k]) and math.isnan(nb[k])))]
        assert not differ, [(k, na[k], nb[k]) for k in differ[:5]]


def test_one_campaign_at_a_time_per_out(scans, tmp_path):
    """Two campaigns on one --out mixed their outputs; the second now stops at once naming the first."""
    from tlsnoise.io.transaction import exclusive_run

    out = tmp_path / "K"
    with exclusive_run(out, "tlsnoise campaign"):
        res = run_cli("campaign", str(scans / "campaign.toml"), "--out", str(out))
        expect_error(res, "another tlsnoise campaign", f"process {os.getpid()}")
    assert not out.exists()
    assert not list(tmp_path.glob(".K.tlsnoise-lock"))  # removed when the run ends


def test_hash_follows_file_contents(scans, tmp_path):
    camp = read_campaign(scans / "campaign.toml")
    h = task_hash(camp.settings[0])
    copy = tmp_path / "copy"
    copy.mkdir()
    for n, _ in SETTINGS:
        os.link(scans / f"{n}.ptx", copy / f"{n}.ptx")
    (copy / "campaign.toml").write_text(_campaign_text())
    assert task_hash(read_campaign(copy / "campaign.toml").settings[0]) == h  # same bytes elsewhere
    (copy / "EH.ptx").unlink()
    data = (scans / "EH.ptx").read_bytes()
    (copy / "EH.ptx").write_bytes(data.replace(b"0.0", b"0.1", 1))
    assert task_hash(read_campaign(copy / "campaign.toml").settings[0]) != h


def test_campaign_cli(scans, tmp_path):
    toml, out = str(scans / "campaign.toml"), str(tmp_path / "c")
    res = run_cli("campaign", toml, "--out", out, "--executor", "serial")
    assert res.returncode == 0, res.stderr
    assert "4 settings (4 analysed, 0 reused unchanged)" in res.stdout
    assert "phi fc [Hz] =" in res.stdout and "campaign.html" in res.stdout
    # the range column of every setting holds an estimate
    rows = [ln for ln in res.stdout.splitlines() if ln.strip().split(" ")[0] in {n for n, _ in SETTINGS}]
    assert len(rows) == 4 and all("+-" in r.split()[2] + r.split()[3] for r in rows)


ONE = "[[setting]]\nname='a'\npreset='SH'\nscans=['EH.ptx']\n"


@pytest.mark.parametrize(
    "text, needles",
    [
        ("[[setting]]\nname='a'\npreset='SH'\n", ["setting[1].scans", "expected scans"]),
        ("[[setting]]\nname='a'\nscans=['EH.ptx']\n", ["setting[1].preset", "either preset"]),
        (
            "[[setting]]\nname='a'\npreset='SH'\nf_laser=1.0\nscans=['EH.ptx']\n",
            ["setting[1].preset", "either preset"],
        ),
        ("[[setting]]\nname='a'\npreset='XX'\nscans=['EH.ptx']\n", ["setting[1].preset", "unknown preset"]),
        ("[[setting]]\nname='a/b'\npreset='SH'\nscans=['EH.ptx']\n", ["setting[1].name", "folder name"]),
        ("[[setting]]\nname='a'\npreset='SH'\nscans=['nope.ptx']\n", ["setting[1].scans[1]", "no such scan"]),
        (
            "[[setting]]\nname='a'\npreset='SH'\nscans=['EH.ptx']\n[[setting]]\nname='a'\npreset='H'\n"
            "scans=['H.ptx']\n",
            ["setting[2].name", "two settings"],
        ),
        ("[options]\nmin_length=4\n" + ONE, ["options.min_length"]),
        ("[options]\nsigma_rnge=1\n" + ONE, ["unknown option"]),
        (
            "[[setting]]\nname='a'\npreset='SH'\n[[setting.target]]\nscan='EH.ptx'\ncols='9:3'\n",
            ["setting[1].target[1].cols"],
        ),
        ("nonsense = 1\n", ["unknown key"]),
        ("[[setting\n", ["not valid TOML"]),
    ],
)
def test_bad_campaign_file(scans, tmp_path, text, needles):
    f = tmp_path / "c.toml"
    for n in ("EH", "H"):
        os.link(scans / f"{n}.ptx", tmp_path / f"{n}.ptx")
    f.write_text(text)
    res = run_cli("campaign", str(f), "--out", str(tmp_path / "o"))
    expect_error(res, "c.toml", *needles)
    assert not (tmp_path / "o").exists()


def test_foreign_files_are_refused_before_any_work(scans, tmp_path):
    out = tmp_path / "o"
    (out / "SH").mkdir(parents=True)
    (out / "SH" / "result.json").write_text("my own notes")
    res = run_cli("campaign", str(scans / "campaign.toml"), "--out", str(out))
    expect_error(res, "--force")
    assert (out / "SH" / "result.json").read_text() == "my own notes"
    assert not (out / "EH").exists()
    assert Path(out / "SH").is_dir()


def test_an_error_inside_a_setting_names_it(scans, tmp_path):
    c = tmp_path / "c.toml"
    c.write_text(
        f'[[setting]]\nname = "wide"\npreset = "EH"\n[[setting.target]]\nscan = "{scans / "EH.ptx"}"\n'
        'cols = "0:2"\n'
    )
    line = expect_error(
        run_cli("campaign", str(c), "--out", str(tmp_path / "K")), "setting 'wide': ", "region"
    )
    assert line.startswith("tlsnoise: error: setting 'wide': "), line
