"""Signals under load: SIGTERM at random moments of ``analyze``, ``campaign`` and ``deform`` while the
other core is busy.  Every run ends within 10 s (exit 0 if it had finished, 130 if interrupted), leaves
the old or the new output set (never a mix, no temporaries), and no process of it survives.  A signal
in the first tenths of a second, before the interpreter has set up the handler, ends the process by
the default action before any work (exit -15).

The number of interruptions is ``TLSNOISE_SIGNAL_ROUNDS`` (default 9; the acceptance run in
BENCHMARKS.md is 50: ``TLSNOISE_SIGNAL_ROUNDS=50 python -m pytest tests/test_signals.py``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli, tlsnoise_exe
from test_reliability import assert_one_set
from tlsnoise.signals import children
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

ROUNDS = int(os.environ.get("TLSNOISE_SIGNAL_ROUNDS", "9"))
END_WITHIN_S = 10.0
TAG = "TLSNOISE_SIGNAL_TEST"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("signals")
    a = write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=21)), tmp / "a"
    )["ptx"]
    b = write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, seed=22)), tmp / "b"
    )["ptx"]
    for seed in (1, 2, 3):  # the campaign's versions: its seed is an option of the file
        (tmp / f"k{seed}.toml").write_text(
            f"[options]\nreport = false\nseed = {seed}\n"
            + "".join(
                f'[[setting]]\nname = "{n}"\npreset = "SH"\nscans = ["{p}"]\n'
                for n, p in (("A", a), ("B", b))
            )
        )
    return tmp, a, b


def _tagged() -> list[int]:
    """Processes (other than this one) whose environment carries the test's tag."""
    found = []
    for e in os.scandir("/proc"):
        if not e.name.isdigit() or int(e.name) == os.getpid():
            continue
        try:
            env = Path(f"/proc/{e.name}/environ").read_bytes()
        except OSError:
            continue
        if f"{TAG}=".encode() in env:
            found.append(int(e.name))
    return found


def _busy_core() -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def _command(name: str, seed: int, tmp: Path, a: Path, b: Path) -> tuple[list[str], Path | None]:
    """The command line of version ``seed`` of a command, and its output folder."""
    if name == "analyze":
        return [
            "analyze",
            str(a),
            "--out",
            str(tmp / "A"),
            "--preset",
            "SH",
            "--quiet",
            "--seed",
            str(seed),
        ], (tmp / "A")
    if name == "campaign":
        return ["campaign", str(tmp / f"k{seed}.toml"), "--out", str(tmp / "K"), "--quiet"], tmp / "K"
    return ["deform", str(a), str(b), "--preset", "SH", "--json", "--quiet", "--seed", str(seed)], None


NAMES = ("analyze", "campaign", "deform")


def _check_folder(name: str, out: Path) -> None:
    leftovers = [p.name for p in out.parent.iterdir() if ".tlsnoise-new." in p.name]
    assert not leftovers, leftovers
    if name == "analyze":
        assert_one_set(out)
    else:  # a campaign: its table and every setting folder it names are whole
        doc = json.loads((out / "campaign.json").read_text())
        for s in doc["settings"]:
            assert_one_set(out / s["name"])


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc (Linux)")
def test_sigterm_at_random_moments_under_load(files):
    tmp, a, b = files
    # the "old" outputs, and each command's duration on this machine (the moments to interrupt)
    duration = {}
    for name in NAMES:
        t0 = time.monotonic()
        res = run_cli(*_command(name, 1, tmp, a, b)[0])
        assert res.returncode == 0, res.stderr
        duration[name] = time.monotonic() - t0
    rng = np.random.default_rng(2026)
    env = {**os.environ, TAG: uuid.uuid4().hex}
    busy = _busy_core()
    ended, interrupted = [], 0
    try:
        for i in range(ROUNDS):
            name = NAMES[i % len(NAMES)]
            args, out = _command(name, 2 + (i // len(NAMES)) % 2, tmp, a, b)
            proc = subprocess.Popen(
                [*tlsnoise_exe(), *args],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                env=env,
            )
            time.sleep(rng.uniform(0.05, 1.1 * duration[name]))
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            try:
                stdout, stderr = proc.communicate(timeout=END_WITHIN_S)
            except subprocess.TimeoutExpired:
                stuck = [proc.pid, *children(proc.pid)]
                proc.kill()
                for c in stuck:
                    os.kill(c, signal.SIGKILL)
                proc.communicate()
                pytest.fail(f"round {i}: {name} still running {END_WITHIN_S} s after SIGTERM")
            ended.append(time.monotonic() - t0)
            err = stderr.decode()
            # 0: it had finished; 130: interrupted; -SIGTERM: the signal came before Python had set up
            # the handler (the first tenths of a second), before any work
            assert proc.returncode in (0, 130, -signal.SIGTERM), (i, name, proc.returncode, err)
            assert "Traceback" not in err, (i, name, err)
            interrupted += proc.returncode == 130
            if name == "deform" and proc.returncode == 0:
                json.loads(stdout)  # a finished run printed its whole answer
            if out is not None:
                _check_folder(name, out)
            time.sleep(0.3)  # a dying worker's last moment
            left = _tagged()
            assert not left, (i, name, left)
    finally:
        busy.kill()
        busy.wait()
    assert interrupted >= ROUNDS // 3, (interrupted, ROUNDS)
    print(f"{ROUNDS} SIGTERMs, {interrupted} interrupted, longest end {max(ended):.2f} s")


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc (Linux)")
def test_workers_die_with_a_killed_campaign(files):
    """Item 15: SIGKILL of a campaign left its pool workers running on, printing BrokenPipeError
    tracebacks when they tried to send their results; now they die with their parent."""
    tmp, _, _ = files
    env = {**os.environ, TAG: uuid.uuid4().hex}
    proc = subprocess.Popen(
        [*tlsnoise_exe(), "campaign", str(tmp / "k3.toml"), "--out", str(tmp / "KK"), "--quiet", "--force"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    deadline = time.monotonic() + 60
    workers: list[int] = []
    while proc.poll() is None and time.monotonic() < deadline:
        workers = children(proc.pid)
        if len(workers) >= 2:  # the pool of the two settings
            break
        time.sleep(0.02)
    if proc.poll() is not None or len(workers) < 2:
        proc.kill()
        proc.communicate()
        pytest.skip("the campaign ended before its workers could be seen")
    time.sleep(0.2)
    proc.kill()
    proc.wait()  # not communicate(): the workers hold the same pipes and would be waited for
    deadline = time.monotonic() + 1.0  # a setting's analysis takes seconds: the workers must not finish it
    while _tagged() and time.monotonic() < deadline:
        time.sleep(0.02)
    left = _tagged()
    for p in left:
        os.kill(p, signal.SIGKILL)
    _, err = proc.communicate()
    assert not left, left
    assert b"Traceback" not in err


def test_an_exception_after_a_signal_is_the_interruption(monkeypatch, capsys):
    """A SIGTERM that breaks an extension module's initialisation surfaces as ``ImportError:
    initialization failed``, and one that cuts a write short as an ``OSError``: after a signal, the
    run ends as interrupted (130), not as a bug (3) or bad input (2); without a signal the same
    exceptions keep their codes; a later in-process run does not inherit the earlier signal."""
    from tlsnoise import signals
    from tlsnoise.cli import commands
    from tlsnoise.cli.main import EXIT_INTERNAL, main

    def broken(exc):
        def run(args):
            if exc is not None:
                signals._started.set()  # what the handler does when the signal arrives
            raise exc or ImportError("initialization failed")

        return run

    info = commands.COMMANDS["info"]
    for exc, code in ((ImportError("initialization failed"), 130), (OSError(5, "Input/output error"), 130)):
        monkeypatch.setitem(commands.COMMANDS, "info", (info[0], broken(exc)))
        assert main(["info", "x.ptx"]) == code
        assert "tlsnoise: interrupted" in capsys.readouterr().err
    monkeypatch.setitem(commands.COMMANDS, "info", (info[0], broken(None)))
    assert main(["info", "x.ptx"]) == EXIT_INTERNAL  # no signal in this run: a bug
    assert "internal error" in capsys.readouterr().err
