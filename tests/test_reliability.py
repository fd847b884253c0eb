"""Nothing lost (atomic outputs under interruption), inputs untouched, reproducible numbers."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import run_cli, tlsnoise_exe
from tlsnoise.errors import TlsnoiseError
from tlsnoise.io.atomic import atomic_write
from tlsnoise.io.transaction import MANIFEST, OutputFolder
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


@pytest.fixture(scope="module")
def scan_file(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rel")
    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, outlier_radius=0.04, seed=5))
    return write_simulation(sim, tmp / "s")["ptx"]


def digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_atomic_write_leaves_old_file_on_error(tmp_path):
    p = tmp_path / "f.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_write(p) as fh:
        fh.write("new, half")
        raise RuntimeError("boom")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["f.txt"]


def test_same_input_same_bytes(scan_file, tmp_path):
    out = tmp_path / "o"
    args = ("analyze", str(scan_file), "--out", str(out), "--preset", "SH", "--seed", "3", "--quiet")
    assert run_cli(*args).returncode == 0
    first = {f: digest(out / f) for f in ("result.json", "model.json", "lines.csv")}
    assert run_cli(*args).returncode == 0
    assert first == {f: digest(out / f) for f in ("result.json", "model.json", "lines.csv")}
    d = json.loads((out / "result.json").read_text())
    assert d["tlsnoise_version"] and d["options"]["seed"] == 3
    assert d["options"]["command"] == ["tlsnoise", *args]


def test_inputs_never_modified(scan_file, tmp_path):
    before = (digest(scan_file), scan_file.stat().st_mtime_ns)
    assert (
        run_cli("analyze", str(scan_file), "--out", str(tmp_path / "o"), "--quiet", "--no-report").returncode
        == 0
    )
    assert (digest(scan_file), scan_file.stat().st_mtime_ns) == before
    # an output folder that is the input's own folder keeps the input (and every other file in it)
    others = {p.name: digest(p) for p in scan_file.parent.iterdir() if p.is_file() and p.name[0] != "."}
    res = run_cli("analyze", str(scan_file), "--out", str(scan_file.parent), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    assert (digest(scan_file), scan_file.stat().st_mtime_ns) == before
    assert all(digest(scan_file.parent / n) == d for n, d in others.items())
    assert (scan_file.parent / "result.json").is_file()


@pytest.mark.slow
def test_interrupted_run_leaves_old_or_new_outputs(scan_file, tmp_path):
    out = tmp_path / "o"
    base = ["analyze", str(scan_file), "--out", str(out), "--preset", "SH", "--quiet"]
    assert run_cli(*base, "--seed", "1").returncode == 0
    old_channels = json.loads((out / "model.json").read_text())["residual_channels"]
    ref = tmp_path / "ref"
    assert (
        run_cli(
            "analyze", str(scan_file), "--out", str(ref), "--preset", "SH", "--quiet", "--seed", "2"
        ).returncode
        == 0
    )
    new_channels = json.loads((ref / "model.json").read_text())["residual_channels"]
    assert new_channels != old_channels
    seen_interrupt = 0
    for delay in (0.5, 1.5, 2.5, 3.5, 4.5):
        proc = subprocess.Popen(
            [*tlsnoise_exe(), *base, "--seed", "2"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=os.environ.copy(),
        )
        time.sleep(delay)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
        seen_interrupt += proc.returncode == 130
        leftovers = [p.name for p in out.parent.rglob("*") if "tlsnoise-new" in p.name or p.suffix == ".tmp"]
        assert not leftovers, leftovers
        for f in ("result.json", "model.json"):
            json.loads((out / f).read_text())  # never torn
        assert json.loads((out / "model.json").read_text())["residual_channels"] in (
            old_channels,
            new_channels,
        )
        assert_one_set(out)
    assert seen_interrupt >= 1


def assert_one_set(out: Path) -> None:
    """Every file of an output folder is the one its manifest names: one run's set, never a mix."""
    man = json.loads((out / MANIFEST).read_text())["files"]
    present = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != MANIFEST)
    assert present == sorted(man), (present, sorted(man))
    assert all(digest(out / rel) == h for rel, h in man.items())


def test_interrupt_stops_worker_processes_at_once(scan_file, tmp_path):
    """SIGTERM while local worker processes characterise the lines: the workers are terminated (not
    waited for), nothing is written, and no worker traceback reaches the user."""
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [
            *tlsnoise_exe(),
            "analyze",
            str(scan_file),
            "--out",
            str(out),
            "--preset",
            "SH",
            "--quiet",
            "--executor",
            "processes",
            "--chunk-lines",
            "2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=os.environ.copy(),
    )
    children_file = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
    if not children_file.exists():
        proc.kill()
        pytest.skip("needs /proc/PID/task/PID/children (Linux)")
    workers: list[int] = []
    deadline = time.monotonic() + 60
    while not workers and proc.poll() is None and time.monotonic() < deadline:
        try:
            workers = [int(p) for p in children_file.read_text().split()]
        except OSError:
            break
        time.sleep(0.05)
    if proc.poll() is not None or not workers:
        proc.kill()
        pytest.skip("the run ended before its worker processes could be seen")
    time.sleep(0.3)
    if proc.poll() is not None:
        pytest.skip("the run ended before it could be interrupted")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert time.monotonic() - t0 < 10
    assert "Traceback" not in err.decode() and "interrupted" in err.decode()
    assert not out.exists()
    time.sleep(0.5)
    assert not [p for p in workers if Path(f"/proc/{p}").exists()]


def test_report_interrupted_keeps_a_whole_folder(scan_file, tmp_path):
    """SIGTERM during "--detrend linear" rewriting a folder with a report: old or new set, never mixed."""
    out = tmp_path / "o"
    base = ["analyze", str(scan_file), "--out", str(out), "--preset", "SH", "--quiet"]
    assert run_cli(*base).returncode == 0
    before = {p: digest(out / p) for p in ("result.json", "report.html", "model.json")}
    for delay in (1.0, 2.5, 4.0):
        proc = subprocess.Popen([*tlsnoise_exe(), *base, "--detrend", "linear"], stderr=subprocess.PIPE)
        time.sleep(delay)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
        assert_one_set(out)
        now = {p: digest(out / p) for p in before}
        assert now == before or all(now[p] != before[p] for p in before)
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_sigkill_leftovers_are_removed_by_the_next_run(scan_file, tmp_path):
    out = tmp_path / "o"
    proc = subprocess.Popen([*tlsnoise_exe(), "analyze", str(scan_file), "--out", str(out), "--quiet"])
    for _ in range(200):  # wait until the staging folder exists, then kill without a chance to clean
        if any(p.name.startswith(".o.tlsnoise-new.") for p in tmp_path.iterdir()):
            break
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    stale = [p for p in tmp_path.iterdir() if p.name.startswith(".o.tlsnoise-new.")]
    assert stale, "the staging folder should survive SIGKILL"
    assert not out.exists()
    assert run_cli("analyze", str(scan_file), "--out", str(out), "--quiet", "--no-report").returncode == 0
    assert [p.name for p in tmp_path.iterdir()] == ["o"]
    assert_one_set(out)


def test_full_disk_leaves_the_previous_folder(scan_file, tmp_path, monkeypatch):
    """ENOSPC while writing the new outputs (simulated in-process: a tmpfs mount needs privileges the
    test cannot count on): one error line, the previous folder untouched, no temporary left."""
    import errno

    from tlsnoise.cli.main import main
    from tlsnoise.report import figures

    out = tmp_path / "o"
    assert main(["analyze", str(scan_file), "--out", str(out), "--quiet"]) == 0
    before = {p.name: digest(p) for p in out.iterdir() if p.is_file()}

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device", str(out / "figures" / "psd.png"))

    monkeypatch.setattr(figures, "save_figure", full)
    assert main(["analyze", str(scan_file), "--out", str(out), "--quiet", "--seed", "4"]) == 2
    assert {p.name: digest(p) for p in out.iterdir() if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["o"]


def test_output_folder_swap_and_ownership(tmp_path):
    out = tmp_path / "o"
    with OutputFolder(out, ["a.txt", "figs"]) as f:
        (f.path / "a.txt").write_text("1")
        (f.path / "figs").mkdir()
        (f.path / "figs" / "p.png").write_text("x")
    (out / "mine.txt").write_text("user")
    with OutputFolder(out, ["a.txt", "figs"]) as f:  # the old figure is not written again: dropped
        (f.path / "a.txt").write_text("2")
    assert (out / "a.txt").read_text() == "2" and (out / "mine.txt").read_text() == "user"
    assert not (out / "figs").exists()
    (out / "a.txt").write_text("edited")
    with pytest.raises(TlsnoiseError, match="--force"):
        OutputFolder(out, ["a.txt"])
    with pytest.raises(RuntimeError), OutputFolder(out, ["a.txt"], force=True) as f:
        (f.path / "a.txt").write_text("3")
        raise RuntimeError("boom")
    assert (out / "a.txt").read_text() == "edited"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def test_single_file_outputs_are_not_replaced_unless_written_by_tlsnoise(tmp_path):
    site = tmp_path / "site.ptx"
    site.write_text("my own scan")
    r = run_cli("simulate", "--out", str(tmp_path / "site"), "--preset", "H", "--width", "0.1")
    assert r.returncode == 2 and "--force" in r.stderr and site.read_text() == "my own scan"
    assert not (tmp_path / "site.npz").exists()
    r = run_cli("simulate", "--out", str(tmp_path / "twice"), "--preset", "H", "--width", "0.1")
    assert r.returncode == 0
    r = run_cli(
        "simulate", "--out", str(tmp_path / "twice"), "--preset", "H", "--width", "0.1", "--seed", "3"
    )
    assert r.returncode == 0, r.stderr  # its own earlier output is replaced
    cal = tmp_path / "calibration.json"
    cal.write_text("{}")
    r = run_cli("calibrate", str(tmp_path), "--out", str(cal))
    assert r.returncode == 2 and "--force" in r.stderr and cal.read_text() == "{}"


def test_stale_scene_scratch_folders_are_removed(scan_file, tmp_path):
    """Issue 40 item 26: an analyze --scene killed with SIGKILL left an empty tlsnoise-scene-*
    folder in the temporary folder that no later run removed; now the folder carries its process
    number and the next --scene run removes those of dead processes (a live one's stays)."""
    tmp = tmp_path / "tmp"
    dead = tmp / "tlsnoise-scene-999999999-abc123"  # above every pid_max: no such process
    live = tmp / f"tlsnoise-scene-{os.getpid()}-def456"
    dead.mkdir(parents=True)
    live.mkdir()
    res = subprocess.run(
        [*tlsnoise_exe(), "analyze", str(scan_file), "--scene", "--out", str(tmp_path / "o"), "--quiet"],
        env={**os.environ, "TMPDIR": str(tmp)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in tmp.iterdir()) == [live.name]


def test_a_targets_file_the_run_does_not_write_is_kept(scan_file, tmp_path):
    """Issue 40 item 13: the documented re-run ``analyze --targets D/targets.toml --out D`` deleted
    D/targets.toml (its own input), with --force a hand-edited one was read and then deleted, and a
    user's own targets.toml made an unrelated run refuse ("would replace")."""
    d = tmp_path / "D"
    res = run_cli("analyze", str(scan_file), "--scene", "--out", str(d), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    toml = d / "targets.toml"
    before = toml.read_bytes()
    for extra in ([], ["--force"]):
        res = run_cli("analyze", "--targets", str(toml), "--out", str(d), "--quiet", "--no-report", *extra)
        assert res.returncode == 0, res.stderr
        assert toml.read_bytes() == before
        assert_one_set(d)
    toml.write_bytes(before + b"# my note\n")  # hand-edited: no longer tlsnoise's
    res = run_cli("analyze", "--targets", str(toml), "--out", str(d), "--quiet", "--no-report", "--force")
    assert res.returncode == 0, res.stderr
    assert toml.read_bytes() == before + b"# my note\n"
    e = tmp_path / "E"
    e.mkdir()
    (e / "targets.toml").write_text("# the user's own\n")
    res = run_cli("analyze", str(scan_file), "--out", str(e), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    assert (e / "targets.toml").read_text() == "# the user's own\n"


def test_report_keeps_the_scene_picture(scan_file, tmp_path):
    """Issue 40 item 14: ``tlsnoise report DIR`` on an analyze --scene folder deleted
    figures/scene.png, which cannot be drawn again from result.json; it is kept and still shown."""
    d = tmp_path / "D"
    res = run_cli("analyze", str(scan_file), "--scene", "--out", str(d), "--quiet")
    assert res.returncode == 0, res.stderr
    pic = d / "figures" / "scene.png"
    before = digest(pic)
    assert "id='fig-scene'" in (d / "report.html").read_text()
    res = run_cli("report", str(d))
    assert res.returncode == 0, res.stderr
    assert digest(pic) == before
    assert "id='fig-scene'" in (d / "report.html").read_text()
    assert_one_set(d)


def test_targets_file_escapes_scan_names(scan_file, tmp_path):
    """Issue 40 item 19: targets.toml did not escape file names: a quote made it invalid TOML, a tab
    changed on the re-run.  Names with a quote, a tab and a backslash round-trip."""
    import tomllib

    from tlsnoise.extraction.roi import Region
    from tlsnoise.pipeline.analysis import TargetSpec
    from tlsnoise.pipeline.targets import targets_toml

    odd = tmp_path / 'it\'s "a"\tb\\c.ptx'
    odd.write_bytes(scan_file.read_bytes())
    d = tmp_path / "D"
    res = run_cli("analyze", str(odd), "--scene", "--out", str(d), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    doc = tomllib.loads((d / "targets.toml").read_text(encoding="utf-8"))
    assert [(d / t["scan"]).resolve() for t in doc["target"]] == [odd.resolve()] * len(doc["target"])
    assert all(t["name"].startswith(odd.name) for t in doc["target"])
    res = run_cli("analyze", "--targets", str(d / "targets.toml"), "--out", str(d), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    # control characters too, in the library's writer
    spec = TargetSpec(str(tmp_path / "x\x01y.ptx"), Region(cols=(0, 5)), 0, "x\x01y.ptx patch 1")
    got = tomllib.loads(targets_toml([spec], tmp_path))["target"][0]
    assert (got["scan"], got["name"]) == ("x\x01y.ptx", "x\x01y.ptx patch 1")
