from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("TLSNOISE_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"
# reference values of independent implementations, copied into the repository (tests/data/reference/
# README.md says where they come from; validation/reference_exact_mle.py recomputes the exact ones)
REFERENCE = ROOT / "tests" / "data" / "reference"


E57 = ROOT / "tests" / "data" / "e57"  # real scans written by other software (README.md there)


def pytest_configure(config):
    """BLAS on one thread in every test process and the CLI runs they start: the xdist workers are
    the parallelism (one per CPU), and BLAS threads of two workers on two cores busy-wait against each
    other (the package does the same for its own worker processes).  No number depends on it."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def shared_file(name: str) -> Path:
    """A real scan file of ``tests/data/e57`` (copied into the repository; a missing copy is an
    error), or of ``$TLSNOISE_SHARED/data`` for files not copied."""
    p = E57 / name
    if p.is_file():
        return p
    q = DATA / name
    if not q.is_file():
        pytest.fail(f"{name} is in neither {E57} nor {DATA}")
    return q


def reference_dir() -> Path:
    """The reference values in the repository (a missing copy is an error, not a skip)."""
    assert (REFERENCE / "reference.json").is_file(), f"{REFERENCE} is missing from the repository"
    return REFERENCE


def tlsnoise_exe() -> list[str]:
    exe = Path(sys.executable).with_name("tlsnoise")
    if not exe.exists():
        pytest.skip("the tlsnoise entry point is not installed next to this Python")
    return [str(exe)]


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*tlsnoise_exe(), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def expect_error(res, *needles: str) -> str:
    """The command failed with exit code 2 and one error line holding every needle."""
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("tlsnoise: error: ")
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def flat(d, out, pre="", kind=(int, float)):
    """Every number of a JSON document, ``{"/path/to/it": value}`` (booleans left out; ``kind=int``:
    the integers only, as integers)."""
    if isinstance(d, dict):
        for k, v in d.items():
            flat(v, out, f"{pre}/{k}", kind)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            flat(v, out, f"{pre}/{i}", kind)
    elif isinstance(d, kind) and not isinstance(d, bool):
        out[pre] = d if kind is int else float(d)
    return out


# Two paths to one number (streamed or read whole, serial or on workers) agree in the last bits
# only: NumPy's vector kernels may round by the arrays' alignment and a worker's BLAS differently
# from the parent's (NumPy 1.26 on an AMD EPYC: the plane's normal one unit in the last place apart
# from run to run, and its OpenBLAS initialised for one thread in a worker, for all CPUs in the
# parent).  The fits carry that up: an argmin found by comparing values resolves to about the square
# root of the objective's rounding, a standard error at a bound comes from a Hessian of condition
# 1e10 (seen: 3e-6 relative in a line's r_c, 5e-7 in such an SE).  RTOL is far below any standard
# error of these numbers (a per-line estimate is uncertain to more than 1 %), so a line fitted from
# another line's data, a lost chunk or block, or an option not passed on still fails.
RTOL = 1e-4
# differences of -2 log L, between two optima ("delta") or two models (a line's "flicker_lr", 0 where
# the flicker fit ends at white noise: 0.0 against 9e-13 seen), are differences of numbers of up to
# 1e6: they are compared in units of -2 log L (RTOL of a unit; two optima within 0.05 are one)
UNIT_FLOOR = {"delta": 1.0, "flicker_lr": 1.0}


def max_difference(a: dict, b: dict) -> float:
    """The largest relative difference of two JSON documents' numbers (:func:`flat`; both NaN:
    equal; the keys of :data:`UNIT_FLOOR` relative to at least that floor); their integers (counts,
    flags, indices) must be equal."""
    assert flat(a, {}, kind=int) == flat(b, {}, kind=int)
    fa, fb = flat(a, {}), flat(b, {})
    assert set(fa) == set(fb)
    diffs = [
        abs(fa[k] - fb[k]) / max(abs(fa[k]), abs(fb[k]), UNIT_FLOOR.get(k.rsplit("/", 1)[-1], 0.0))
        for k in fa
        if (np.isfinite(fa[k]) or np.isfinite(fb[k])) and fa[k] != fb[k]
    ]
    return max(diffs, default=0.0)
