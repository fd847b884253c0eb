"""Whole commands as a user runs them (issues 18 and 42), against the code of a baseline commit in the
same run.

    python benchmarks/commands.py [--baseline 95773c6] [--repeat 3] [--out BENCHMARKS.md]

The baseline commit and the current one (HEAD; commit your changes first) are each checked out into
a temporary git worktree and installed into a virtual environment of their own, as a user installs
them (compiled bytecode, no editable install); every command then runs ``--repeat`` times with each version, alternately, in fresh
output folders, and the medians of the wall times are compared.  Commands (targets of issue 18):

* ``tlsnoise demo`` (<= 2 s, issue 42), ``tlsnoise report`` of the demo folder (<= 1.5 s);
* ``tlsnoise analyze`` of the real floor of ``pumpAVisualReferenceImage.e57`` (no slower than the
  baseline; the default baseline 95773c6 is the release of 2026-12-17; the file is in
  ``tests/data/e57``, else ``$TLSNOISE_SHARED/data``; the row is left out without it);
* ``tlsnoise analyze`` of a small target: a simulated stand-in of a real 10,652-point export, 143
  lines x 75 rows at 20 m, EH, ``--min-length 64`` (<= 2 s, issue 42);
* ``tlsnoise analyze --scene`` of the simulated hall of the README (<= 10 s; a baseline without
  ``--scene`` shows a dash);
* ``tlsnoise adjust`` of the demo scan with its model (<= 10 s);
* ``tlsnoise deform`` of two simulated 35,000-point SH epochs (<= 5 s), and the same with the other
  core kept busy by a second process (<= 1.5 x the idle time).

With ``--suite N`` the test suite is also timed ``N`` times on a fresh clone of HEAD installed as the
README says (``pip install '.[test]'``, then ``python -m pytest``; target <= 4 min).

The section "Whole commands" of BENCHMARKS.md is replaced (``benchmarks/run.py`` keeps it: it is
after "Profiles").
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOOR = ["--cols", "0:128", "--box=-10:10,-10:10,-1.95:-1.75", "--sigma-range", "1"]


def sh(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=True, capture_output=True, text=True, **kw)


def install(ref: str, tmp: Path) -> Path:
    """The ``tlsnoise`` executable of commit ``ref`` in its own virtual environment."""
    tree = tmp / f"tree-{ref}"
    sh(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), ref])
    venv = tmp / f"venv-{ref}"
    sh([sys.executable, "-m", "venv", str(venv)])
    sh([str(venv / "bin" / "pip"), "install", "-q", f"{tree}[e57]"])
    return venv / "bin" / "tlsnoise"


def timed(cmd: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def timed_or_nan(cmd: list[str], cwd: Path) -> float:
    """:func:`timed`, or NaN when the command fails (a baseline without the option)."""
    try:
        return timed(cmd, cwd)
    except subprocess.CalledProcessError:
        return float("nan")


def floor_file() -> Path | None:
    p = ROOT / "tests" / "data" / "e57" / "pumpAVisualReferenceImage.e57"
    if p.is_file():
        return p
    base = Path(os.environ.get("TLSNOISE_SHARED", ROOT.parent / "shared"))
    p = base / "data" / "pumpAVisualReferenceImage.e57"
    return p if p.is_file() else None


def run_commands(exe: Path, work: Path, k: int, epochs: list[str]) -> dict[str, float]:
    """Wall time of each command, run number ``k`` of one version, in folders of its own."""
    w = work / f"run{k}"
    w.mkdir(parents=True)
    x = str(exe)
    out = {"demo": timed([x, "demo", "--out", "d"], w)}
    out["report"] = timed([x, "report", "d"], w)
    floor = floor_file()
    if floor is not None:
        out["analyze (real floor)"] = timed([x, "analyze", str(floor), "--out", "f", "--quiet", *FLOOR], w)
    out["analyze (small target, 143 x 75 at 20 m)"] = timed(
        [x, "analyze", str(work.parent / "small.ptx"), "--out", "s", "--quiet", "--min-length", "64"], w
    )
    out["analyze --scene (hall)"] = timed_or_nan(
        [x, "analyze", str(work.parent / "hall.ptx"), "--scene", "--out", "h", "--quiet"], w
    )
    # the demo's scan: one panel in older versions, three (the facing one adjusted here) since
    scan = "d/scan/facing.ptx" if (w / "d" / "scan" / "facing.ptx").exists() else "d/scan/demo_scan.ptx"
    out["adjust (demo scan)"] = timed([x, "adjust", scan, "--model", "d/model.json"], w)
    ep = epochs
    out["deform (2 x 35,000 points)"] = timed([x, "deform", *ep], w)
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        out["deform, other core busy"] = timed([x, "deform", *ep], w)
    finally:
        busy.kill()
        busy.wait()
    return out


TARGETS = {
    "demo": "<= 2 s",
    "report": "<= 1.5 s",
    "analyze (real floor)": "<= baseline",
    "analyze (small target, 143 x 75 at 20 m)": "<= 2 s",
    "analyze --scene (hall)": "<= 10 s",
    "adjust (demo scan)": "<= 10 s",
    "deform (2 x 35,000 points)": "<= 5 s",
    "deform, other core busy": "<= 1.5 x idle",
}


def met(name: str, v: float, res: dict[str, float], base: dict[str, float]) -> bool:
    if name == "deform, other core busy":
        return v <= 1.5 * res["deform (2 x 35,000 points)"]
    if TARGETS[name] == "<= baseline":
        return v <= base[name]
    return v <= float(TARGETS[name].split()[1])


def time_suite(tmp: Path, n: int) -> list[float]:
    """Wall times of the README's test command on a fresh clone of HEAD (installed once)."""
    clone = tmp / "clone"
    sh(["git", "clone", "-q", str(ROOT), str(clone)])
    sh([sys.executable, "-m", "venv", str(clone / ".venv")])
    sh([str(clone / ".venv" / "bin" / "pip"), "install", "-q", ".[test]"], cwd=clone)
    out = []
    for _ in range(n):
        t = time.perf_counter()
        subprocess.run(
            [str(clone / ".venv" / "bin" / "python"), "-m", "pytest", "-q"],
            check=True,
            cwd=clone,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        out.append(time.perf_counter() - t)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--baseline",
        default="95773c6",
        help="commit to compare with (default 95773c6, the release of 2026-12-17)",
    )
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    ap.add_argument("--suite", type=int, default=0, help="also time the test suite N times on a fresh clone")
    a = ap.parse_args()
    head = sh(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"]).stdout.strip()
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        try:
            base = install(a.baseline, tmp)
            current = install(head, tmp)
            # the small target and the hall, written by the current code
            sh([str(current), "simulate", "--out", str(tmp / "small"), "--preset", "EH", "--distance", "20",
                "--width", "0.23", "--height", "0.12", "--seed", "1"])  # fmt: skip
            sh([str(current), "simulate", "--scene", "hall", "--preset", "H", "--sigma-phi", "3.094",
                "--sigma-lam", "1.65", "--seed", "1", "--out", str(tmp / "hall")])  # fmt: skip
            for i in (1, 2):  # the two epochs of the deformation test, written by the current code
                sh(
                    [
                        str(current),
                        "simulate",
                        "--out",
                        str(tmp / f"e{i}"),
                        "--preset",
                        "SH",
                        "--seed",
                        str(i),
                        "--width",
                        "0.3",
                        "--height",
                        "0.3",
                    ]
                )
            runs: dict[str, list[dict[str, float]]] = {"current": [], "baseline": []}
            for k in range(a.repeat):
                epochs = [str(tmp / "e1.ptx"), str(tmp / "e2.ptx")]
                runs["baseline"].append(run_commands(base, tmp / "baseline", k, epochs))
                runs["current"].append(run_commands(current, tmp / "current", k, epochs))
            suite = time_suite(tmp, a.suite) if a.suite else []
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "prune"], check=False)
    med = {v: {n: statistics.median(r[n] for r in rs) for n in rs[0]} for v, rs in runs.items()}
    rows = [
        "## Whole commands",
        "",
        f"Command: `python benchmarks/commands.py --baseline {a.baseline} --repeat {a.repeat}` at {head} "
        f"({time.strftime('%Y-%m-%d')}); medians of {a.repeat} runs of each version, alternating, wall "
        "time of the whole command as a user runs it (imports, reading, fitting, figures, writing).",
        "",
        f"| command | baseline {a.baseline} [s] | current [s] | speed-up | target | met (median) | runs meeting it |",
        "|---|---|---|---|---|---|---|",
    ]
    cur = med["current"]
    base = med["baseline"]
    for n, v in cur.items():
        b = base[n]
        k = sum(met(n, r[n], r, base) for r in runs["current"])
        bs, sp = ("–", "–") if b != b else (f"{b:.2f}", f"{b / v:.2f}x")
        rows.append(
            f"| {n} | {bs} | {v:.2f} | {sp} | {TARGETS[n]} | {'yes' if met(n, v, cur, base) else 'NO'} "
            f"| {k} of {len(runs['current'])} |"
        )
    if suite:
        m = statistics.median(suite)
        rows.append(
            f"| test suite, fresh clone (`python -m pytest`) | - | {m:.0f} | - | <= 240 s | "
            f"{'yes' if m <= 240 else 'NO'} | {sum(t <= 240 for t in suite)} of {len(suite)} |"
        )
    rows.append("")
    rows.append(
        "Every run (current): "
        + "; ".join(f"{n} " + ", ".join(f"{r[n]:.2f}" for r in runs["current"]) for n in cur)
        + (f"; test suite {', '.join(f'{t:.0f}' for t in suite)} s" if suite else "")
        + "."
    )
    text = "\n".join(rows) + "\n"
    print(text)
    p = Path(a.out)
    old = p.read_text() if p.exists() else ""
    mark = "\n## Whole commands\n"  # exactly this heading (not "## Whole commands: where ...")
    if mark in old:
        head = old[: old.index(mark) + 1]
        rest = old[old.index(mark) + 1 :]
        nxt = rest.find("\n## ", 3)
        old = head + (rest[nxt + 1 :] if nxt >= 0 else "")
    p.write_text(old.rstrip("\n") + "\n\n" + text)


if __name__ == "__main__":
    main()
