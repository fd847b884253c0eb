"""Fuzzing of the text readers and the model-file loader (Hypothesis).

Structured mutations of valid files (dropped, duplicated and corrupted lines, random bytes, huge
numbers): only TlsnoiseError may escape, never an IndexError, a NumPy ValueError or a hang.
Fast profile by default; the long one on demand:

    TLSNOISE_FUZZ_EXAMPLES=5000 python -m pytest tests/test_fuzz.py
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tlsnoise.errors import TlsnoiseError
from tlsnoise.io import read_scans, write_ptx
from tlsnoise.io.series import read_series
from tlsnoise.io.text import write_text
from tlsnoise.model.schema import load_model
from tlsnoise.scan import Scan

EXAMPLES = int(os.environ.get("TLSNOISE_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=5000,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=EXAMPLES <= 100,
)
TMP = Path(tempfile.mkdtemp(prefix="tlsnoise-fuzz-"))


def _valid_scan() -> Scan:
    rng = np.random.default_rng(0)
    xyz = np.round(rng.normal(0, 0.1, (3, 4, 3)) + np.array([5.0, 0.0, 0.0]), 6)
    valid = np.ones((3, 4), bool)
    valid[1, 2] = False
    xyz[~valid] = 0
    return Scan(xyz, valid, np.round(rng.random((3, 4)), 6))


def _valid_files() -> dict[str, bytes]:
    s = _valid_scan()
    out = {}
    write_ptx(TMP / "v.ptx", [s, s])
    out["ptx"] = (TMP / "v.ptx").read_bytes()
    write_text(TMP / "v.csv", s)
    out["csv"] = (TMP / "v.csv").read_bytes()
    out["series"] = b"r,phi,lam\n" + b"".join(
        f"{np.sin(i)},{np.cos(i)},{i % 7}\n".encode() for i in range(40)
    )
    model = {
        "schema": "tlsnoise.model/1",
        "channels": {c: {"sigma": 1e-4, "R": 0.5, "H": 0.9, "fn_model": "fgn"} for c in ("r", "phi", "lam")},
        "cross": {"sigma2_phi_lam": 1e-12, "r_c": 0.3},
        "f_laser_hz": 273438.0,
    }
    out["model"] = json.dumps(model, indent=1).encode()
    return out


VALID = _valid_files()
CORRUPT = st.sampled_from(
    [
        b"",
        b"nan",
        b"inf",
        b"-inf",
        b"1e400",
        b"-1e308",
        b"0 0 0",
        b"abc",
        b"\x00\xff\xfe",
        b"1,2,3",
        b" ",
        b"9999999999999999999999",
        b"1 2 3 4 5 6 7 8",
        b"{",
        b"}",
        b'"x"',
        b"null",
        b"[]",
        b"-0",
        b"1e-400",
    ]
)


@st.composite
def mutated(draw, kind: str) -> bytes:
    lines = VALID[kind].split(b"\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["drop", "dup", "replace", "token", "bytes", "truncate", "swap"]))
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        if op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "replace":
            lines[i] = draw(CORRUPT)
        elif op == "token":
            toks = lines[i].replace(b",", b" ").split()
            if toks:
                toks[draw(st.integers(0, len(toks) - 1))] = draw(CORRUPT)
                lines[i] = b" ".join(toks)
        elif op == "bytes":
            lines[i] = draw(st.binary(max_size=40))
        elif op == "truncate":
            lines = lines[: i + 1]
            lines[-1] = lines[-1][: draw(st.integers(0, max(0, len(lines[-1]))))]
        elif op == "swap" and len(lines) > 1:
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
    return b"\n".join(lines)


def _check(reader, data: bytes, suffix: str) -> None:
    p = TMP / f"case{suffix}"
    p.write_bytes(data)
    try:
        reader(p)
    except TlsnoiseError as exc:
        assert str(exc)  # a message, and nothing else escapes


@FUZZ
@given(mutated("ptx"))
def test_fuzz_ptx_reader(data):
    _check(read_scans, data, ".ptx")


@FUZZ
@given(mutated("csv"))
def test_fuzz_csv_scan_reader(data):
    _check(read_scans, data, ".csv")


@FUZZ
@given(mutated("series"))
def test_fuzz_series_reader(data):
    _check(read_series, data, ".csv")


@FUZZ
@given(mutated("model"))
def test_fuzz_model_loader_text(data):
    _check(load_model, data, ".json")


SCALAR = st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=8)
JSON = SCALAR | st.lists(SCALAR, max_size=3) | st.dictionaries(st.text(max_size=8), SCALAR, max_size=3)


@FUZZ
@given(
    st.sampled_from(
        [
            "schema",
            "channels",
            "cross",
            "f_laser_hz",
            "r",
            "phi",
            "sigma",
            "R",
            "H",
            "d",
            "fn_model",
            "r_c",
            "sigma2_phi_lam",
        ]
    ),
    JSON,
    st.booleans(),
)
def test_fuzz_model_loader_structure(key, value, nested):
    doc = json.loads(VALID["model"])
    target = doc["channels"]["phi"] if nested else doc
    target[key] = value
    p = TMP / "structure.json"
    p.write_text(json.dumps(doc, allow_nan=True))
    try:
        load_model(p)
    except TlsnoiseError:
        pass


def test_valid_files_read():
    assert len(read_scans(_write("ok.ptx", VALID["ptx"]))) == 2
    assert read_scans(_write("ok.csv", VALID["csv"]))[0].n_valid == 11
    assert set(read_series(_write("ok_s.csv", VALID["series"]))) == {"r", "phi", "lam"}
    assert load_model(_write("ok.json", VALID["model"]))["channels"]["r"]["R"] == 0.5


def _write(name: str, data: bytes) -> Path:
    p = TMP / name
    p.write_bytes(data)
    return p
