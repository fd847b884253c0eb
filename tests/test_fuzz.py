"""Fuzzing of the text readers, the targets and campaign files and the model-file loader, schema 1
and 2 (Hypothesis).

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

from tlsnoise.cli.options import load_stochastic_model
from tlsnoise.errors import TlsnoiseError
from tlsnoise.io import read_scans, write_ptx
from tlsnoise.io.series import read_series
from tlsnoise.io.text import write_text
from tlsnoise.model.propagation import parameter_distribution
from tlsnoise.model.schema import load_model
from tlsnoise.pipeline.campaign import read_campaign
from tlsnoise.pipeline.targets import read_targets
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
    out["model2"] = json.dumps(MODEL2, indent=1).encode()
    scan = (TMP / "v.ptx").as_posix()
    out["targets"] = (
        f'[[target]]\nname = "wall"\nscan = "{scan}"\ncols = "0:3"\nrows = "0:4"\n'
        f'[[target]]\nname = "floor"\nscan = "{scan}"\nscan_index = 1\nbox = "-9:9,-9:9,-9:9"\n'
        "auto_plane = false\n"
    ).encode()
    out["campaign"] = (
        'title = "t"\n[options]\nmin_length = 48\nreport = false\nsigma_range = 0.3\n'
        f'[[setting]]\nname = "A"\npreset = "SH"\nscans = ["{scan}"]\n'
        f'[[setting]]\nname = "B"\nf_laser = 1.0e6\n[[setting.target]]\nscan = "{scan}"\n'
        'cols = "0:2"\n'
    ).encode()
    return out


def _source(sigma: float, R: float, H: float, unit: str) -> dict:
    est = {"sigma": "estimate", "R": "estimate", "H": "estimate"}
    return {
        "sigma": sigma,
        "R": R,
        "H": H,
        "se": {"sigma": sigma / 50, "R": 0.05, "H": 0.01},
        "identified": {"sigma": True, "R": True, "H": True},
        "origin": est,
        "unit": unit,
    }


NAMES2 = ["r.sigma", "r.R", "r.H", "phi.sigma", "lam.sigma"]
MODEL2 = {
    "schema": "tlsnoise.model/2",
    "units": "metres, radians, seconds",
    "f_laser_hz": 273438.0,
    "preset": "SH",
    "sources": {
        "r": _source(3e-4, 0.5, 0.9, "m"),
        "phi": _source(1e-5, 0.6, 0.95, "rad"),
        "lam": _source(1e-5, 0.55, 0.95, "rad"),
    },
    "cross": {"rho": 0.1, "H": 0.9, "se": {"rho": 0.05}, "identified": {"rho": True}, "origin": "estimate"},
    "range_model": {"kind": "constant"},
    "estimation": {
        "names": NAMES2,
        "cov": np.diag([(3e-4 / 50) ** 2, 0.05**2, 0.01**2, (1e-5 / 50) ** 2, (1e-5 / 50) ** 2]).tolist(),
    },
    "targets": [{"name": "wall", "file": "v.ptx"}],
    "notes": [],
}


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


def _use_model(p: Path) -> None:
    """What vcm, adjust and deform do with a model file: load it, build the model, draw from its
    estimation distribution."""
    m = load_stochastic_model(str(p), need=("r", "phi", "lam"), command="deform")
    parameter_distribution(m)


@FUZZ
@given(mutated("model2"))
def test_fuzz_model_schema_2_text(data):
    _check(_use_model, data, ".json")


@FUZZ
@given(mutated("targets"))
def test_fuzz_targets_file(data):
    _check(read_targets, data, ".toml")


@FUZZ
@given(mutated("campaign"))
def test_fuzz_campaign_file(data):
    _check(read_campaign, data, ".toml")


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


KEYS2 = ["sigma", "R", "H", "se", "identified", "origin", "unit", "rho", "names", "cov", "kind", "schema"]


@FUZZ
@given(
    st.sampled_from(["top", "r", "phi", "cross", "estimation", "range_model"]),
    st.sampled_from(KEYS2),
    JSON | st.lists(st.lists(st.floats(allow_nan=True), max_size=6), max_size=6),
)
def test_fuzz_model_schema_2_structure(where, key, value):
    doc = json.loads(VALID["model2"])
    target = doc if where == "top" else doc["sources"].get(where) or doc[where]
    target[key] = value
    _check(_use_model, json.dumps(doc, allow_nan=True).encode(), "_structure2.json")


MODEL3 = {
    **MODEL2,
    "schema": "tlsnoise.model/3",
    "time": {
        "model": "continuous",
        "samples_per_line": 19531.0,
        "T_line_s": 1 / 14,
        "T_line_source": "preset",
        "chosen_by": "given (time_model)",
    },
    "surface": {
        "sigma_m": 2e-4,
        "se_sigma_m": 2e-5,
        "length_m": 0.05,
        "detected": True,
        "n_repeats": 2,
        "n_cells": 1000,
        "note": "a repeatable surface",
    },
}
KEYS3 = {
    "time": ["model", "samples_per_line", "T_line_s", "T_line_source", "chosen_by", "adequacy"],
    "surface": [
        "sigma_m",
        "se_sigma_m",
        "length_m",
        "detected",
        "n_repeats",
        "n_cells",
        "note",
        "covariogram",
    ],
}


def _use_model3(p: Path) -> None:
    """What vcm --lines and adjust use of schema 3: the time model across lines, the surface."""
    m = load_stochastic_model(str(p), need=("r", "phi", "lam"), command="adjust")
    parameter_distribution(m)
    m.dense_lines(4, 2)
    if m.surface is not None:
        assert np.isfinite(m.surface.sigma**2 * np.exp(-1.0 / (2 * m.surface.length**2)))


@FUZZ
@given(st.sampled_from(["time", "surface"]), st.data(), JSON | st.floats(min_value=-1e300, max_value=1e300))
def test_fuzz_model_schema_3_time_and_surface(entry, data, value):
    """Issue 40 items 11, 17, 24: every field of schema 3's time and surface entries, any JSON value:
    only TlsnoiseError escapes (a string sigma_m was a ValueError traceback in vcm, adjust, deform)."""
    doc = json.loads(json.dumps(MODEL3))
    doc[entry][data.draw(st.sampled_from(KEYS3[entry]))] = value
    _check(_use_model3, json.dumps(doc, allow_nan=True).encode(), "_structure3.json")


def test_valid_files_read():
    m = load_stochastic_model(str(_write("ok2.json", VALID["model2"])), need=("r", "phi", "lam"))
    assert parameter_distribution(m).names == tuple(NAMES2)
    assert [t.name for t in read_targets(_write("ok.toml", VALID["targets"]))] == ["wall", "floor"]
    assert [s.name for s in read_campaign(_write("okc.toml", VALID["campaign"])).settings] == ["A", "B"]
    assert len(read_scans(_write("ok.ptx", VALID["ptx"]))) == 2
    assert read_scans(_write("ok.csv", VALID["csv"]))[0].n_valid == 11
    assert set(read_series(_write("ok_s.csv", VALID["series"]))) == {"r", "phi", "lam"}
    assert load_model(_write("ok.json", VALID["model"]))["channels"]["r"]["R"] == 0.5
    _use_model3(_write("ok3.json", json.dumps(MODEL3).encode()))


def _write(name: str, data: bytes) -> Path:
    p = TMP / name
    p.write_bytes(data)
    return p
