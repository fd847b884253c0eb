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
from tlsnoise.io.atomic import atomic_write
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


def test_interrupted_run_leaves_old_or_new_outputs(scan_file, tmp_path):
    out = tmp_path / "o"
    base = ["analyze", str(scan_file), "--out", str(out), "--preset", "SH", "--quiet"]
    assert run_cli(*base, "--seed", "1").returncode == 0
    old_channels = json.loads((out / "model.json").read_text())["channels"]
    ref = tmp_path / "ref"
    assert (
        run_cli(
            "analyze", str(scan_file), "--out", str(ref), "--preset", "SH", "--quiet", "--seed", "2"
        ).returncode
        == 0
    )
    new_channels = json.loads((ref / "model.json").read_text())["channels"]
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
        leftovers = [p.name for p in out.rglob("*") if p.name.endswith(".tmp")]
        assert not leftovers, leftovers
        for f in ("result.json", "model.json"):
            json.loads((out / f).read_text())  # never torn
        assert json.loads((out / "model.json").read_text())["channels"] in (old_channels, new_channels)
    assert seen_interrupt >= 1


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
