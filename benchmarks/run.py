"""Benchmarks of issue 7, each against a baseline measured in the same run; writes BENCHMARKS.md.

    bash benchmarks/run.sh            # creates a private Hector venv, then runs this script
    python benchmarks/run.py [--quick] [--hector PATH/TO/estimatetrend] [--skip-10m]

a. noise characterisation, 1000 lines x 1000 samples x 3 channels (paper + joint WN+fGn + r_c),
   against a straightforward per-line SciPy loop timed on a subset (same answers checked);
b. Hector (hector-ts, never a project dependency) on 20 lines of white + flicker noise: time per line
   and accuracy of the flicker fraction and exponent, next to tlsnoise's joint WN + power law;
c. PTX read throughput, full and streaming, against numpy.loadtxt on the same bytes;
d. `tlsnoise analyze` on a simulated 10-million-point scan: wall time and peak RSS (/usr/bin/time -v);
e. structured VCM: a 3-channel solve with 1e3 .. 1e5 observations per channel (PCG) next to dense
   Cholesky where it fits;
f. executors: serial against 2 local processes on 4,000 lines.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from threadpoolctl import threadpool_limits

from tlsnoise import __version__
from tlsnoise.noise._reference import naive_joint, naive_paper, naive_rc
from tlsnoise.noise.acvf import williams_filter
from tlsnoise.noise.butterworth import paper_separation
from tlsnoise.noise.crosscorr import cross_correlation
from tlsnoise.noise.estimators import fit_wn_fgn, fit_wn_powerlaw
from tlsnoise.simulation import fgn

ROOT = Path(__file__).resolve().parents[1]
OUT: list[str] = []


def say(line: str = "") -> None:
    print(line, flush=True)
    OUT.append(line)


def median_time(f, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


# ----------------------------------------------------------------------------------------- a
def bench_noise(lines: int, n: int, repeat: int, subset: int) -> None:
    rng = np.random.default_rng(0)
    X = {
        c: np.sqrt(0.6) * fgn(0.95, n, lines, rng) + np.sqrt(0.4) * rng.standard_normal((lines, n))
        for c in ("r", "phi", "lam")
    }
    X["lam"] = 0.5 * X["phi"] + np.sqrt(0.75) * X["lam"]

    half = lines // 2

    def ours(method: str) -> dict:
        def one(c, sl):
            return paper_separation(X[c][sl], method=method), fit_wn_fgn(X[c][sl])

        # seven independent jobs (each channel in two halves of its lines, and r_c) on two threads, BLAS
        # on one thread; every series' numbers are the same in any batch (tested), so halves change none
        halves = (slice(0, half), slice(half, lines))
        with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(2) as ex:
            rc = ex.submit(cross_correlation, X["phi"], X["lam"])  # the shortest job first
            futs = {c: [ex.submit(one, c, sl) for sl in halves] for c in X}
            res = {c: [f.result() for f in fs] for c, fs in futs.items()}
            res["rc"] = rc.result()
        for c in X:
            (p1, j1), (p2, j2) = res[c]
            res[c] = (
                np.concatenate([p1.R_fn_tot, p2.R_fn_tot]),
                np.concatenate([p1.fc_cycles_per_sample, p2.fc_cycles_per_sample]),
                {k: np.concatenate([j1[k], j2[k]]) for k in ("H", "R")},
            )
        return res

    say(f"## a. Noise characterisation: {lines} lines x {n} samples x 3 channels")
    say("")
    say(
        "tlsnoise: paper's method + joint WN + fGn per channel + r_c as seven jobs (each channel in two halves "
        "of its lines, and r_c) on 2 threads, one process. "
        f"Baseline: per-line SciPy loop (lfilter + minimize_scalar in a bisection; L-BFGS-B with two starts "
        f"for the joint fit), timed on {subset} lines x 3 channels and scaled to {lines}."
    )
    say("")
    t_time = median_time(lambda: ours("time"), repeat)
    t_freq = median_time(lambda: ours("frequency"), repeat)
    res = ours("time")
    t0 = time.perf_counter()
    naive = {
        c: [(naive_paper(X[c][i]), naive_joint(X[c][i])) for i in range(subset)] for c in ("r", "phi", "lam")
    }
    rcs = [naive_rc(X["phi"][i], X["lam"][i]) for i in range(subset)]
    t_naive = (time.perf_counter() - t0) * lines / subset
    dR = max(abs(naive[c][i][0][0] - res[c][0][i]) for c in naive for i in range(subset))
    dfc = max(abs(naive[c][i][0][1] / res[c][1][i] - 1) for c in naive for i in range(subset))
    dH = [abs(naive[c][i][1][1] - res[c][2]["H"][i]) for c in naive for i in range(subset)]
    dRj = [abs(naive[c][i][1][0] - 100 * res[c][2]["R"][i]) for c in naive for i in range(subset)]
    drc = max(abs(rcs[i] - res["rc"].r_c[i]) for i in range(subset))
    say("| implementation | median wall [s] | per line and channel [ms] | speed-up vs baseline | target |")
    say("|---|---|---|---|---|")
    say(f"| baseline SciPy loop (extrapolated) | {t_naive:.1f} | {1e3 * t_naive / (3 * lines):.2f} | 1 | |")
    say(
        f"| tlsnoise, paper's method in the time domain (default) | {t_time:.2f} | {1e3 * t_time / (3 * lines):.3f} | "
        f"{t_naive / t_time:.0f}x | <= 3 s, >= 100x |"
    )
    say(
        f"| tlsnoise, paper's method, frequency-domain fast path | {t_freq:.2f} | {1e3 * t_freq / (3 * lines):.3f} | "
        f"{t_naive / t_freq:.0f}x | <= 3 s, >= 100x |"
    )
    say("")
    say(
        f"Same answers on the {subset} x 3 compared series: paper R_FN/tot max |diff| {dR:.2e} points, cut-off max "
        f"relative diff {dfc:.1e}; joint H median |diff| {np.median(dH):.1e} (max {max(dH):.1e}, the baseline's "
        f"L-BFGS-B stops earlier), joint R median |diff| {np.median(dRj):.1e} points; r_c max |diff| {drc:.1e}."
    )
    say("")
    # where the time goes: each part alone, one thread, on the r channel
    x = X["r"]
    with threadpool_limits(limits=1, user_api="blas"):
        t_p, p_ab = timed(lambda: paper_separation(x))
        p_ill = paper_separation(x, root="illinois")
        p_bis = paper_separation(x, root="bisection")
        t_j, jf = timed(lambda: fit_wn_fgn(x))
        t_c, _ = timed(lambda: cross_correlation(X["phi"], X["lam"]))
    say(
        f"Parts, one thread, per line: paper's method {1e3 * t_p / lines:.2f} ms "
        f"({p_ab.iterations.mean():.1f} trial cut-offs per series with Anderson-Bjorck; Illinois would take "
        f"{p_ill.iterations.mean():.1f}, bisection {p_bis.iterations.mean():.1f}), joint WN + fGn {1e3 * t_j / lines:.2f} ms "
        f"({jf.iterations.mean():.1f} Levenberg-Marquardt steps), r_c {1e3 * t_c / lines:.2f} ms."
    )
    say("")


def timed(f):
    t = time.perf_counter()
    out = f()
    return time.perf_counter() - t, out


# ----------------------------------------------------------------------------------------- b
def bench_hector(hector: str | None, n_lines: int) -> None:
    say(f"## b. Hector side by side ({n_lines} lines of white + flicker noise, n = 1000)")
    say("")
    rng = np.random.default_rng(5)
    n, rho, d = 1000, 0.6, 0.5
    h = williams_filter(d, n)
    X = np.stack(
        [
            np.sqrt(rho) * np.convolve(rng.standard_normal(n), h)[:n]
            + np.sqrt(1 - rho) * rng.standard_normal(n)
            for _ in range(n_lines)
        ]
    )
    t = median_time(lambda: fit_wn_powerlaw(X), 5)
    ours = fit_wn_powerlaw(X)
    rows = [("tlsnoise joint WN + power law", t / n_lines, ours["rho"], ours["d"])]
    if hector is None:
        say(
            "Hector (`estimatetrend` of hector-ts) was not found: run `bash benchmarks/run.sh`, which installs it in a "
            "private virtual environment."
        )
    else:
        fr, dd, times = [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(n_lines):
                with open(Path(tmp) / "x.mom", "w") as fh:
                    fh.write("# sampling period 1.0\n")
                    fh.writelines(f"{50000 + k:.1f} {v:.10f}\n" for k, v in enumerate(X[i]))
                (Path(tmp) / "estimatetrend.ctl").write_text(
                    "DataFile x.mom\nDataDirectory .\nOutputFile out.mom\ninterpolate no\nPhysicalUnit mm\n"
                    "TimeUnit days\nScaleFactor 1.0\nestimateoffsets no\nNoiseModels Powerlaw White\n"
                    "useRMLE no\nVerbose no\nDegreePolynomial 0\n"
                )
                t0 = time.perf_counter()
                subprocess.run([hector, "-i", "estimatetrend.ctl"], cwd=tmp, capture_output=True, check=True)
                times.append(time.perf_counter() - t0)
                nm = json.loads((Path(tmp) / "estimatetrend.json").read_text())["NoiseModel"]
                fr.append(nm["Powerlaw"]["fraction"])
                dd.append(nm["Powerlaw"]["d"])
        rows.append(
            ("Hector estimatetrend (Powerlaw + White)", statistics.median(times), np.array(fr), np.array(dd))
        )
    say(
        f"Truth: flicker fraction of the driving noise {rho}, d = {d} (Williams filter, both tools' definition)."
    )
    say("")
    say("| tool | time per line [s] | fraction: bias | sd | d: bias | sd |")
    say("|---|---|---|---|---|---|")
    for name, tl, f, dv in rows:
        say(
            f"| {name} | {tl:.2e} | {np.mean(f) - rho:+.3f} | {np.std(f, ddof=1):.3f} | {np.mean(dv) - d:+.3f} | "
            f"{np.std(dv, ddof=1):.3f} |"
        )
    if len(rows) == 2:
        say("")
        say(
            f"Speed-up per line: {rows[1][1] / rows[0][1]:.0f}x (target >= 300x); Hector's time includes its "
            "process start, as a user running it per series pays it."
        )
    say("")


# ----------------------------------------------------------------------------------------- c
def bench_ptx(repeat: int) -> None:
    from tlsnoise.io import iter_ptx_columns, read_ptx
    from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

    say("## c. PTX read throughput")
    say("")
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_panel(PanelScenario(preset="UH", width=1.0, height=1.0, seed=1))
        p = write_simulation(sim, Path(tmp) / "big")["ptx"]
        mb = p.stat().st_size / 1e6
        body = p.read_bytes().split(b"\n", 10)[10]
        t_base = median_time(lambda: np.loadtxt(io.BytesIO(body)), repeat)
        t_full = median_time(lambda: read_ptx(p), repeat)

        def stream():
            for _ in iter_ptx_columns(p, 256):
                pass

        t_str = median_time(stream, repeat)
        peak = _peak_rss(
            [
                sys.executable,
                "-c",
                f"from tlsnoise.io import iter_ptx_columns\nfor _ in iter_ptx_columns({str(p)!r}, 256): pass",
            ]
        )
        peak_full = _peak_rss(
            [sys.executable, "-c", f"from tlsnoise.io import read_ptx; read_ptx({str(p)!r})"]
        )
    say(f"File: {mb:.0f} MB, {sim.scan.n_cols} x {sim.scan.n_rows} cells (UH, 1 x 1 m at 5 m).")
    say("")
    say("| reader | median [s] | MB/s | peak RSS [MB] | target |")
    say("|---|---|---|---|---|")
    say(f"| numpy.loadtxt on the point block (baseline) | {t_base:.2f} | {mb / t_base:.0f} | | |")
    say(f"| read_ptx (full) | {t_full:.2f} | {mb / t_full:.0f} | {peak_full:.0f} | >= 100 MB/s |")
    say(
        f"| iter_ptx_columns (256 columns per block) | {t_str:.2f} | {mb / t_str:.0f} | {peak:.0f} | bounded memory |"
    )
    say("")


def _peak_rss(cmd: list[str]) -> float:
    r = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    for line in r.stderr.splitlines():
        if "Maximum resident set size" in line:
            return int(line.split()[-1]) / 1024
    return float("nan")


# ----------------------------------------------------------------------------------------- d
def bench_10m() -> None:
    from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

    say("## d. `tlsnoise analyze` on a simulated 10-million-point scan")
    say("")
    exe = shutil.which("tlsnoise") or str(Path(sys.executable).with_name("tlsnoise"))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sim = simulate_panel(PanelScenario(preset="EH", width=1.26, height=1.26, seed=3))
        n_pts = sim.scan.n_valid
        p = write_simulation(sim, Path(tmp) / "ten")["ptx"]
        del sim
        t_sim = time.perf_counter() - t0
        mb = p.stat().st_size / 1e6
        cmd = [
            "/usr/bin/time",
            "-v",
            exe,
            "analyze",
            str(p),
            "--out",
            str(Path(tmp) / "o"),
            "--preset",
            "EH",
            "--quiet",
            "--no-report",
        ]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        head = (r.stdout.strip().splitlines() or ["?"])[0]
        rss = next(
            (int(x.split()[-1]) / 1024 for x in r.stderr.splitlines() if "Maximum resident" in x),
            float("nan"),
        )
        ok = r.returncode == 0
    say(f"Scan: {n_pts / 1e6:.1f} M points, PTX {mb:.0f} MB (simulated and written in {t_sim:.0f} s).")
    say("")
    say(
        "Command: `/usr/bin/time -v tlsnoise analyze ten.ptx --out o --preset EH --quiet --no-report` "
        "(default executor `auto`: 2 local processes here). It printed: `" + head.split(": ", 1)[-1] + "`."
    )
    say("")
    say("| run | wall [s] | peak RSS [MB] | target |")
    say("|---|---|---|---|")
    say(f"| tlsnoise analyze (exit {r.returncode}) | {wall:.0f} | {rss:.0f} | <= 90 s, <= 2048 MB |")
    if not ok:
        say("")
        say("Error: " + (r.stderr.strip().splitlines() or ["?"])[0])
    say("")


# ----------------------------------------------------------------------------------------- e
def bench_vcm(max_n: int) -> None:
    from tlsnoise.model.stochastic import ChannelModel, StochasticModel

    say("## e. Structured VCM: one solve with the 3-channel covariance (r, phi, lam)")
    say("")
    m = StochasticModel(
        {
            "r": ChannelModel(3e-4, 0.6, 0.95),
            "phi": ChannelModel(1e-5, 0.6, 0.95),
            "lam": ChannelModel(1e-5, 0.5, 0.9),
        },
        0.3e-10,
        0.6,
    )
    say("| n per channel | unknowns | PCG [s] | iterations | relative residual | dense Cholesky [s] |")
    say("|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for n in (1000, 3000, 10_000, 30_000, 100_000):
        if n > max_n:
            break
        op = m.operator(n)
        b = rng.standard_normal(3 * n)
        t = median_time(lambda op=op, b=b: op.solve(b, "pcg"), 3)
        x = op.solve(b, "pcg")
        res = np.linalg.norm(op.matvec(x) - b) / np.linalg.norm(b)
        dense = "-"
        if 3 * n <= 9000:
            S = op.dense()
            dense = f"{median_time(lambda S=S, b=b: cho_solve(cho_factor(S), b), 1):.2f}"
        say(f"| {n} | {3 * n} | {t:.3f} | {op.last_iterations[0]} | {res:.1e} | {dense} |")
    say("")
    say("Target: 100,000 observations per channel in <= 2 s.")
    say("")


# ----------------------------------------------------------------------------------------- f
def bench_executors(lines: int) -> None:
    from tlsnoise.extraction.residuals import LineSegment, LineSeries
    from tlsnoise.pipeline.analysis import characterize_lines

    say(f"## f. Executors: {lines} lines of 500 samples, serial against 2 local processes")
    say("")
    rng = np.random.default_rng(2)
    segs = []
    for i in range(lines):
        vals = {c: rng.standard_normal(500) for c in ("r", "phi", "lam")}
        segs.append(LineSegment(i, 0, 0, 500, np.arange(500), vals))
    series = LineSeries(segs, "split", 128, "constant", lines)
    t_1 = median_time(lambda: characterize_lines(series, None, "serial", threads=1), 3)
    t_s = median_time(lambda: characterize_lines(series, None, "serial", threads=2), 3)
    t_p = median_time(lambda: characterize_lines(series, None, "processes", chunk_lines=lines // 8), 3)
    say("| executor | wall [s] | speed-up over serial on one core |")
    say("|---|---|---|")
    say(f"| serial, one thread (the default below 2 M samples) | {t_1:.1f} | 1 |")
    say(f"| serial, channels on 2 threads | {t_s:.1f} | {t_1 / t_s:.2f}x |")
    say(
        f"| processes (2 workers, one thread each; the default above 2 M samples) | {t_p:.1f} | "
        f"{t_1 / t_p:.2f}x (target >= 1.5x) |"
    )
    say("")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="smaller sizes (smoke test)")
    ap.add_argument("--hector", default=os.environ.get("HECTOR_BIN") or shutil.which("estimatetrend"))
    ap.add_argument("--skip-10m", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "BENCHMARKS.md"))
    a = ap.parse_args()
    say("# Benchmarks")
    say("")
    say(
        f"Command: `python benchmarks/run.py{' --quick' if a.quick else ''}` (or `bash benchmarks/run.sh`); "
        f"tlsnoise {__version__}, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"{os.cpu_count()} CPUs, {platform.machine()}. Medians of repeated runs; every ratio is against a baseline "
        "measured in the same run."
    )
    say("")
    q = a.quick
    bench_noise(200 if q else 1000, 1000, 1 if q else 5, 3 if q else 10)
    bench_hector(a.hector, 5 if q else 20)
    bench_ptx(1 if q else 3)
    if not a.skip_10m and not q:
        bench_10m()
    bench_vcm(10_000 if q else 100_000)
    bench_executors(400 if q else 4000)
    text = "\n".join(OUT) + "\n"
    old = Path(a.out).read_text() if Path(a.out).exists() else ""
    if "\n## Profiles" in old:  # hand-written section from benchmarks/profile_ragged.py runs: kept
        text += "\n" + old[old.index("\n## Profiles") + 1 :]
    Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
