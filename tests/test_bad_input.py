"""The catalogue of bad inputs through the CLI: exit code 2, one clear line, no traceback, nothing written."""

from __future__ import annotations

import json
import math
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import expect_error, run_cli, shared_file, tlsnoise_exe
from tlsnoise.io import write_ptx
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation

HEADER = ["2", "2", "0 0 0", "1 0 0", "0 1 0", "0 0 1", "1 0 0 0", "0 1 0 0", "0 0 1 0", "0 0 0 1"]
POINTS = ["5 0.1 0.2 0.5", "5 0.1 0.3 0.5", "5 0.2 0.2 0.5", "5 0.2 0.3 0.5"]


def ptx(tmp_path: Path, lines: list[str], name: str = "bad.ptx") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def analyze(tmp_path: Path, scan: Path, *extra: str):
    out = tmp_path / "out"
    res = run_cli("analyze", str(scan), "--out", str(out), "--quiet", *extra)
    return res, out


@pytest.mark.parametrize(
    ("lines", "needles"),
    [
        ([], ("empty file",)),
        (HEADER[:5], ("line 6", "ends inside a PTX header")),
        ([*HEADER, POINTS[0], "5 0.1", *POINTS[2:]], ("line 12", "expected 4 or 7 values")),
        ([*HEADER, *POINTS[:3]], ("line 14", "file ends after 3 of 4 point lines")),
        ([*HEADER, *POINTS, POINTS[0]], ("line 15", "number of columns")),
        ([*HEADER, *POINTS[:2], "5 abc 0.2 0.5", POINTS[3]], ("line 13", "not a number")),
        ([*HEADER, *POINTS[:2], "5 nan 0.2 0.5", POINTS[3]], ("line 13", "not finite")),
        ([*HEADER, *POINTS[:2], "5 inf 0.2 0.5", POINTS[3]], ("line 13", "not finite")),
        (["x", *HEADER[1:], *POINTS], ("line 1", "number of columns")),
    ],
)
def test_malformed_ptx(tmp_path, lines, needles):
    p = tmp_path / "bad.ptx"
    p.write_text("\n".join(lines) + ("\n" if lines else ""))
    res, out = analyze(tmp_path, p)
    expect_error(res, str(p), *needles)
    assert not out.exists()


def test_all_zero_scan(tmp_path):
    p = ptx(tmp_path, [*HEADER, *(["0 0 0 0.5"] * 4)])
    res, out = analyze(tmp_path, p)
    expect_error(res, "no valid point")
    assert not out.exists()


def test_e57_without_grid(tmp_path):
    res, out = analyze(tmp_path, shared_file("tiny_spherical.e57"))
    expect_error(res, "no scan-line structure", "rowIndex")
    assert not out.exists()


def test_las_without_gps_time(tmp_path):
    laspy = pytest.importorskip("laspy")
    hdr = laspy.LasHeader(point_format=0, version="1.2")
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = np.ones(5), np.arange(5.0), np.zeros(5)
    p = tmp_path / "a.las"
    las.write(str(p))
    res, out = analyze(tmp_path, p)
    expect_error(res, "gps_time")
    assert not out.exists()


@pytest.fixture(scope="module")
def panel(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("panel")
    sim = simulate_panel(PanelScenario(preset="SH", width=0.15, height=0.3, seed=1))
    return write_simulation(sim, tmp / "p")["ptx"], sim


def test_empty_region(tmp_path, panel):
    res, out = analyze(tmp_path, panel[0], "--box=10:11,0:1,0:1")
    expect_error(res, "region of interest holds no valid point")
    assert not out.exists()


def test_not_a_plane(tmp_path, panel):
    _, sim = panel
    s = sim.scan.subset()  # a copy: the fixture is shared
    rng = np.random.default_rng(0)
    s.xyz[s.valid] = rng.uniform(-1, 1, (s.n_valid, 3)) * [0.5, 0.3, 0.3] + [5.5, 0, 0]
    p = tmp_path / "clutter.ptx"
    write_ptx(p, s)
    res, out = analyze(tmp_path, p)
    expect_error(res, "LMedS breaks down", "tighter region")
    assert not out.exists()


def test_lines_too_short(tmp_path):
    sim = simulate_panel(PanelScenario(preset="H", width=0.3, height=0.05, seed=2))
    p = write_simulation(sim, tmp_path / "short")["ptx"]
    res, out = analyze(tmp_path, p)
    expect_error(res, "no residual series of at least 32 samples", "--min-length")
    assert not out.exists()


def test_constant_and_nan_series(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("r,phi\n" + "".join(f"{math.sin(i)},1.0\n" for i in range(50)))
    expect_error(run_cli("series", str(p)), "'phi'", "constant")
    p.write_text(
        "r,phi\n" + "".join(f"{math.sin(i)},{math.cos(i) if i != 7 else 'inf'}\n" for i in range(50))
    )
    expect_error(run_cli("series", str(p)), "line 9", "'phi'", "infinite value")
    # nan is a missing sample: a gap in time inside the series
    p.write_text(
        "r,phi\n" + "".join(f"{math.sin(i)},{math.cos(1.3 * i) if i != 7 else 'nan'}\n" for i in range(50))
    )
    res = run_cli("series", str(p), "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["n_missing"] == {"r": 0, "phi": 1}


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, panel):
    tmp = tmp_path_factory.mktemp("model")
    res = run_cli("analyze", str(panel[0]), "--out", str(tmp / "a"), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    return tmp / "a" / "model.json"


@pytest.mark.parametrize(
    ("edit", "needles"),
    [
        (lambda d: d.update(schema="tlsnoise.model/9"), ("schema", "tlsnoise.model/2")),
        (lambda d: d["sources"]["r"].update(sigma=-1e-4), ("sources.r.sigma", "must lie in")),
        (lambda d: d["sources"]["phi"].update(R=1.5), ("sources.phi.R", "<= 1.0")),
        (lambda d: d["sources"]["lam"].pop("H"), ("sources.lam.H",)),
    ],
)
def test_bad_model_file(tmp_path, model_file, edit, needles):
    d = json.loads(model_file.read_text())
    edit(d)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "v.npz"
    expect_error(run_cli("vcm", str(p), "--n", "10", "--out", str(out)), str(p), *needles)
    assert not out.exists()


def test_model_file_not_json(tmp_path):
    p = tmp_path / "m.json"
    p.write_text('{"schema": "tlsnoise.model/1",\n "channels": {')
    expect_error(
        run_cli("vcm", str(p), "--n", "10", "--out", str(tmp_path / "v.npz")), "not valid JSON", "line 2"
    )


def test_vcm_not_positive_definite(tmp_path, model_file):
    d = json.loads(model_file.read_text())
    # a schema-1 file (still read) with an Eq. 5 cross block too strong for the channel blocks
    d = {"schema": "tlsnoise.model/1", "channels": d["sources"]}
    s_phi, s_lam = d["channels"]["phi"]["sigma"], d["channels"]["lam"]["sigma"]
    d["cross"] = {"sigma2_phi_lam": 3 * s_phi * s_lam, "r_c": 0.9}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "v.npz"
    expect_error(
        run_cli("vcm", str(p), "--n", "20", "--out", str(out)), "not positive definite", "--shrink-cross"
    )
    assert not out.exists()
    ok = run_cli("vcm", str(p), "--n", "20", "--out", str(out), "--shrink-cross", "0.01")
    assert ok.returncode == 0, ok.stderr


def test_epochs_with_different_regions(tmp_path, panel, model_file):
    _, sim = panel
    part = sim.scan.subset(cols=slice(0, sim.scan.n_cols // 3))
    p2 = tmp_path / "part.ptx"
    write_ptx(p2, part)
    res = run_cli("deform", str(panel[0]), str(p2), "--model", str(model_file))
    expect_error(res, "do not cover the same region")


def test_unknown_option_values(tmp_path, panel):
    expect_error(run_cli("analyze", str(panel[0]), "--out", str(tmp_path / "o"), "--cols", "5"), "LOW:HIGH")
    expect_error(
        run_cli("analyze", str(panel[0]), "--out", str(tmp_path / "o"), "--preset", "ZZ"), "unknown preset"
    )
    assert not (tmp_path / "o").exists()


def test_noise_values_are_finite_in_simulator_options(tmp_path):
    res = run_cli("simulate", "--out", str(tmp_path / "s"), "--R-range", "1.5")
    expect_error(res, "R must lie in [0, 1]")
    assert not (tmp_path / "s.ptx").exists()


# ------------------------------------------------------------------ the second catalogue (issue 14)
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("small")
    sim = simulate_panel(PanelScenario(preset="H", width=0.15, height=0.15, seed=2))
    paths = write_simulation(sim, tmp / "s")
    model = tmp / "m" / "model.json"
    res = run_cli(
        "analyze",
        str(paths["ptx"]),
        "--out",
        str(model.parent),
        "--quiet",
        "--no-report",
        "--min-length",
        "32",
    )
    assert res.returncode == 0, res.stderr
    return paths, model, sim


def csv_scan(tmp_path: Path, header: str, rows: list[str], name: str = "c.csv", bom: bool = False) -> Path:
    p = tmp_path / name
    p.write_bytes((b"\xef\xbb\xbf" if bom else b"") + ("\n".join([header, *rows]) + "\n").encode())
    return p


def test_memory_blow_ups_are_refused_before_allocating(tmp_path, small):
    rows = [f"{j},{i},5,{0.001 * i},{0.001 * j}" for j in range(3) for i in range(4)]
    p = csv_scan(tmp_path, "line,row,x,y,z", [*rows, "3,1000000000000,5,0.1,0.1"])
    expect_error(run_cli("info", str(p)), "indices look corrupt")
    _, model, _ = small
    expect_error(
        run_cli("vcm", str(model), "--n", "1000000000000", "--out", str(tmp_path / "v.npz")),
        "memory budget",
        "--n",
    )
    expect_error(
        run_cli(
            "--max-memory",
            "2G",
            "vcm",
            str(model),
            "--n",
            "100000000",
            "--structured",
            "--out",
            str(tmp_path / "w.npz"),
        ),
        "memory budget",
    )
    assert not list(tmp_path.glob("*.npz"))
    expect_error(run_cli("--max-memory", "lots", "info", str(p)), "max-memory")


def test_e57_indices_above_16_bits(tmp_path):
    pye57 = pytest.importorskip("pye57")
    import pye57.e57 as pe

    n = 8
    data = {
        "cartesianX": np.linspace(1, 2, n),
        "cartesianY": np.linspace(0, 1, n),
        "cartesianZ": np.ones(n),
        "rowIndex": np.array([0, 1, 2, 3, 0, 1, 2, 2_000_000_000], np.int64),
        "columnIndex": np.array([0, 0, 0, 0, 1, 1, 1, 1], np.int64),
    }
    saved = dict(pe.SUPPORTED_POINT_FIELDS)
    pe.SUPPORTED_POINT_FIELDS.update(rowIndex="d", columnIndex="d")  # write the true 31-bit values
    try:
        e = pye57.E57(str(tmp_path / "wide.e57"), mode="w")
        e.write_scan_raw(data)
        e.close()
    finally:
        pe.SUPPORTED_POINT_FIELDS.clear()
        pe.SUPPORTED_POINT_FIELDS.update(saved)
    # pye57's own 16-bit buffers cannot read 2e9; tlsnoise reads it and refuses the absurd grid
    expect_error(run_cli("info", str(tmp_path / "wide.e57")), "2000000001", "indices look corrupt")


def test_os_errors_are_one_line(tmp_path, small):
    paths, model, _ = small
    f = tmp_path / "file"
    f.write_text("x")
    expect_error(run_cli("analyze", str(paths["ptx"]), "--out", str(f / "o"), "--quiet"), "not a folder")
    expect_error(run_cli("analyze", str(paths["ptx"]), "--out", str(f), "--quiet"), "not a folder")
    (tmp_path / "o" / "figures").parent.mkdir()
    (tmp_path / "o" / "figures").write_text("a file")
    expect_error(run_cli("analyze", str(paths["ptx"]), "--out", str(tmp_path / "o"), "--quiet"), "figures")
    (tmp_path / "v.npz").mkdir()
    expect_error(run_cli("vcm", str(model), "--n", "10", "--out", str(tmp_path / "v.npz")), "is a folder")
    expect_error(run_cli("calibrate", str(model.parent), "--out", str(tmp_path)), "is a folder")
    expect_error(run_cli("vcm", str(tmp_path), "--n", "10", "--out", str(tmp_path / "v.npz")), "is a folder")
    res = subprocess.run(
        [*tlsnoise_exe(), "info", str(paths["ptx"])],
        env={**os.environ, "TLSNOISE_PRESETS": str(tmp_path / "nowhere.json")},
        capture_output=True,
        text=True,
    )
    expect_error(res, "TLSNOISE_PRESETS")
    trunc = tmp_path / "t.npz"
    trunc.write_bytes(paths["npz"].read_bytes()[:500])
    expect_error(run_cli("info", str(trunc)), "not a readable NPZ")
    npy = tmp_path / "a.npz"
    np.save(tmp_path / "a.npy", np.zeros(5))
    (tmp_path / "a.npy").rename(npy)
    expect_error(run_cli("info", str(npy)), "single .npy array")
    fifo = tmp_path / "f.csv"
    os.mkfifo(fifo)
    expect_error(run_cli("info", str(fifo)), "FIFO")
    # output piped to a reader that stops early: one line, no BrokenPipeError traceback
    pipe = subprocess.run(
        f"{tlsnoise_exe()[0]} info {paths['ptx']} --json | head -c 1",
        shell=True,
        capture_output=True,
        text=True,
    )
    assert "Traceback" not in pipe.stderr and "BrokenPipe" not in pipe.stderr


def test_read_only_output_folder(tmp_path, small):
    paths, _, _ = small
    ro = tmp_path / "ro"
    ro.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)]).returncode != 0:
        pytest.skip("mounting a read-only tmpfs needs privileges this run does not have")
    try:
        res = run_cli("analyze", str(paths["ptx"]), "--out", str(ro / "o"), "--quiet")
        expect_error(res, "Read-only file system")
    finally:
        subprocess.run(["umount", str(ro)])


def test_vcm_never_writes_an_invalid_covariance(tmp_path, small):
    _, model, _ = small
    base = json.loads(model.read_text())
    for change, needle in (
        (lambda d: d["sources"]["r"].update(sigma=1e200), "must lie in"),
        (lambda d: d["sources"]["phi"].update(sigma=1e-200), "must lie in"),
        (
            lambda d: d.update(
                schema="tlsnoise.model/1", channels=d["sources"], cross={"sigma2_phi_lam": 1e300, "r_c": 0.5}
            ),
            "--shrink-cross",
        ),
    ):
        doc = json.loads(json.dumps(base))
        change(doc)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(doc))
        for n in ("10", "3000"):
            expect_error(run_cli("vcm", str(bad), "--n", n, "--out", str(tmp_path / "v.npz")), needle)
    assert not (tmp_path / "v.npz").exists()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('{"schema": "tlsnoise.model/1", "channels": {"r": {"sigma": ' + "1" * 401 + "}}}", "401 digits"),
        ('{"schema": "tlsnoise.model/1", "x": ' + "7" * 5001 + "}", "digits"),
        ("[" * 100_000 + "]" * 100_000, "nested"),
        ('{"schema": "tlsnoise.model/1", "channels": {"r": {"sigma": NaN}}}', "not a JSON number"),
    ],
)
def test_hostile_model_json(tmp_path, text, needle):
    p = tmp_path / "m.json"
    p.write_text(text)
    expect_error(run_cli("vcm", str(p), "--n", "5", "--out", str(tmp_path / "v.npz")), needle)


def test_degenerate_data_is_not_characterised(tmp_path):
    from tlsnoise.simulation import ChannelNoise

    quiet = {c: ChannelNoise(0.0, 0.5, 0.9) for c in ("r", "phi", "lam")}
    sim = simulate_panel(PanelScenario(preset="H", width=0.2, height=0.2, noise=quiet, seed=1))
    p = write_simulation(sim, tmp_path / "flat")["ptx"]
    res, out = analyze(tmp_path, p)
    expect_error(res, "rounding level")
    assert not out.exists()
    # a header whose grid has the right size but the wrong shape
    sim = simulate_panel(PanelScenario(preset="H", width=0.3, height=0.3, seed=1))
    nc, nr = sim.scan.shape
    k = next(f for f in (2, 3, 5, 7, 11, 13) if nc % f == 0)
    good = write_simulation(sim, tmp_path / "g")["ptx"]
    lines = good.read_text().split("\n")
    lines[0], lines[1] = str(nc // k), str(nr * k)
    bad = tmp_path / "wrong_grid.ptx"
    bad.write_text("\n".join(lines))
    expect_error(run_cli("info", str(bad)), "contradicts", f"perhaps {nc} columns x {nr} rows")
    # duplicated, quoted, BOM-prefixed CSV headers
    rows = [f"{j},{i},5,{0.001 * i},{0.001 * j}" for j in range(3) for i in range(4)]
    expect_error(run_cli("info", str(csv_scan(tmp_path, "line,row,x,y,z,x", rows))), "'x' appears twice")
    ok = csv_scan(tmp_path, '"line","row","x","y","z"', rows, "q.csv", bom=True)
    assert run_cli("info", str(ok)).returncode == 0


def test_georeferenced_coordinates_need_the_origin(tmp_path):
    laspy = pytest.importorskip("laspy")
    sim = simulate_panel(PanelScenario(preset="H", width=0.3, height=0.3, seed=4))
    col, row = np.nonzero(sim.scan.valid)
    pts = sim.scan.xyz[col, row]
    shift = np.array([500_000.0, 5_400_000.0, 300.0])
    for z_far, needle in ((shift, "--origin"), (np.array([1e9, 0, 0]), "exceed")):
        hdr = laspy.LasHeader(point_format=1, version="1.4")
        hdr.scales = np.array([1e-6, 1e-6, 1e-6]) if z_far[0] < 1e8 else np.array([1e-3] * 3)
        hdr.offsets = z_far
        las = laspy.LasData(hdr)
        las.x, las.y, las.z = (pts + z_far).T
        las.gps_time = (col * 1000 + row) / 136719.0
        p = tmp_path / f"geo{int(z_far[0])}.las"
        las.write(str(p))
        expect_error(run_cli("info", str(p)), needle)
    p = tmp_path / f"geo{int(shift[0])}.las"
    res = run_cli(
        "analyze",
        str(p),
        "--out",
        str(tmp_path / "o"),
        "--origin",
        ",".join(map(str, shift)),
        "--quiet",
        "--min-length",
        "32",
    )
    assert res.returncode == 0, res.stderr
    # three echoes per pulse: later returns are left out instead of a huge grid
    hdr = laspy.LasHeader(point_format=1, version="1.4")
    hdr.scales, hdr.offsets = np.array([1e-6] * 3), np.zeros(3)
    las = laspy.LasData(hdr)
    rep = np.repeat(pts, 3, axis=0) * np.repeat([[1.0], [1.001], [1.002]], len(pts), axis=1).T.reshape(-1, 1)
    las.x, las.y, las.z = rep.T
    las.gps_time = np.repeat((col * 1000 + row) / 136719.0, 3)
    las.return_number = np.tile([1, 2, 3], len(pts))
    las.number_of_returns = np.full(3 * len(pts), 3)
    p = tmp_path / "echoes.las"
    las.write(str(p))
    res = run_cli("info", str(p))
    assert res.returncode == 0 and "later returns" in res.stdout, res.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("simulate", "--out", "S", "--seed=-1"), "--seed"),
        (("simulate", "--out", "S", "--f-laser", "0"), "--f-laser"),
        (("simulate", "--out", "S", "--f-laser", "nan"), "finite"),
        (("simulate", "--out", "S", "--precision", "-1"), "--precision"),
        (("analyze", "SCAN", "--out", "O", "--executor", "dask", "--scheduler", "127.0.0.1:1"), "no Dask"),
        (("analyze", "SCAN", "--out", "O", "--scheduler", "not a url"), "scheduler address"),
        (("analyze", "SCAN", "--out", "O", "--executor", "serial", "--scheduler", "127.0.0.1:1"), "dask"),
        (("deform", "SCAN", "SCAN", "--alpha", "1.5"), "--alpha"),
        (("vcm", "MODEL", "--n", "10", "--channels", "", "--out", "V.npz"), "channels"),
        (("vcm", "MODEL", "--n", "10", "--channels", "r,r", "--out", "V.npz"), "channels"),
        (("calibrate", "MODEL", "--predict", "nan"), "positive frequency"),
        (("calibrate", "MODEL", "--predict", "-1"), "positive frequency"),
        (("calibrate", "MODEL", "--predict", "inf"), "positive frequency"),
    ],
)
def test_bad_option_values(tmp_path, small, args, needle):
    paths, model, _ = small
    subst = {
        "S": str(tmp_path / "s"),
        "SCAN": str(paths["ptx"]),
        "O": str(tmp_path / "o"),
        "MODEL": str(model),
        "V.npz": str(tmp_path / "v.npz"),
    }
    t0 = time.monotonic()
    expect_error(run_cli(*[subst.get(a, a) for a in args]), needle)
    assert time.monotonic() - t0 < 20  # checked before the work, not after it
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_report_of_an_incomplete_result(tmp_path, small):
    _, model, _ = small
    doc = json.loads((model.parent / "result.json").read_text())
    for drop in ("plots", "summary", "scan"):
        d = tmp_path / drop
        d.mkdir()
        (d / "result.json").write_text(json.dumps({k: v for k, v in doc.items() if k != drop}))
        expect_error(run_cli("report", str(d)), drop)
        assert sorted(p.name for p in d.iterdir()) == ["result.json"]
    d = tmp_path / "deep"
    d.mkdir()
    broken = json.loads(json.dumps(doc))
    del broken["plots"]["spectra"]
    (d / "result.json").write_text(json.dumps(broken))
    expect_error(run_cli("report", str(d)), "spectra")
    assert sorted(p.name for p in d.iterdir()) == ["result.json"]


def test_readers_and_messages(tmp_path, small):
    paths, _, _ = small
    # the simulator's own NPZ reads as a scan
    res = run_cli("info", str(paths["npz"]), "--json")
    assert res.returncode == 0, res.stderr
    np.save(tmp_path / "wide.npy", np.zeros((10, 5000)))
    expect_error(run_cli("series", str(tmp_path / "wide.npy")), "transpose")
    garbage = tmp_path / "g.ptx"
    garbage.write_bytes(bytes(range(256)) * 200)
    line = expect_error(run_cli("info", str(garbage)))
    assert len(line) <= 450
    # a PTX value Python's float() would take but that is not a number in a scan file
    p = ptx(tmp_path, [*HEADER, *POINTS[:3], "5 1_0 0.3 0.5"])
    expect_error(run_cli("info", str(p)), "line 14", "not a number: '1_0'")


def test_negative_values_without_equals(tmp_path, small):
    paths, _, _ = small
    res = run_cli(
        "analyze",
        str(paths["ptx"]),
        "--out",
        str(tmp_path / "o"),
        "--quiet",
        "--no-report",
        "--box",
        "-10:10,-10:10,-10:10",
        "--min-length",
        "32",
    )
    assert res.returncode == 0, res.stderr


def test_library_validates_its_input():
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.noise.butterworth import paper_separation
    from tlsnoise.noise.crosscorr import cross_correlation
    from tlsnoise.noise.estimators import fit_wn_fgn

    for bad in (np.zeros((0, 100)), [], [[1.0, 2.0]], [np.ones(100), "abc"]):
        with pytest.raises(TlsnoiseError):
            fit_wn_fgn(bad)
    x = list(np.random.default_rng(0).normal(size=256))
    assert fit_wn_fgn(x).n.tolist() == [256]  # a plain list of numbers is one series
    assert paper_separation(x).R_fn_tot.shape == (1,)
    assert cross_correlation(x, x).r_c.shape == (1,)


# ------------------------------------------------------------------ the third catalogue (issue 29)
@pytest.fixture(scope="module")
def third(tmp_path_factory):
    """Two small panels of one H scan setting, their model, and one EH scan."""
    tmp = tmp_path_factory.mktemp("third")
    paths = write_simulation(
        simulate_panel(PanelScenario(preset="H", width=0.3, height=0.3, seed=3)), tmp / "s"
    )
    eh = write_simulation(
        simulate_panel(PanelScenario(preset="EH", width=0.1, height=0.1, seed=4)), tmp / "eh"
    )
    res = run_cli(
        "analyze", str(paths["ptx"]), "--out", str(tmp / "m"), "--quiet", "--no-report", "--min-length", "64"
    )
    assert res.returncode == 0, res.stderr
    return paths["ptx"], eh["ptx"], tmp / "m" / "model.json"


def test_plan_never_replaces_a_file_and_refuses_what_it_cannot_plan(tmp_path):
    """Items 1, 10, 14: an existing --json-out is kept; H 0.5, rho 1.5, targets at the scanner,
    absurd noise and frequencies give one line naming the option, no traceback."""
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    expect_error(run_cli("plan", "--target=20,0.5,0.5,0,0", "--json-out", str(notes)), "exists", "--force")
    expect_error(run_cli("plan", "--target=20,0.5,0.5,0,0", "--json-out", str(tmp_path)), "exists")
    assert notes.read_text() == "mine"
    cases = [
        (["--hurst", "0.5"], "--hurst"),
        (["--rho", "1.5"], "--rho"),
        (["--range-incidence", "1e6"], "--range-incidence"),
        (["--sigma-range", "1e300"], "--sigma-range"),
        (["--sigma-angle", "1e-300"], "--sigma-phi"),
        (["--f-laser", "1e300"], "[1, 1e+08] Hz"),
        (["--f-laser", "1e8", "--target=20,30,30,0,0"], "grid cells"),
        (["--target=1e-9,0.5,0.5,0,0"], "within 10 % of the scanner"),
        (["--target=0.5,5,5,0,0"], "within 10 % of the scanner"),
    ]
    for extra, needle in cases:
        expect_error(run_cli("plan", "--target=20,0.5,0.5,0,0", *extra), needle)


def test_targets_file_refuses_unknown_tables_fifos_and_non_booleans(tmp_path, third):
    """Items 6, 8, 15: an unknown top-level table, auto_plane = "no", and a FIFO as the targets file."""
    scan = third[0]
    t = tmp_path / "t.toml"
    t.write_text(f'[[tagret]]\nscan = "{scan}"\n[[target]]\nscan = "{scan}"\n')
    expect_error(run_cli("analyze", "--targets", str(t), "--out", str(tmp_path / "o")), "tagret", str(t))
    t.write_text(f'[[target]]\nscan = "{scan}"\nauto_plane = "no"\n')
    expect_error(
        run_cli("analyze", "--targets", str(t), "--out", str(tmp_path / "o")), "auto_plane", "true or false"
    )
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    res = subprocess.run(
        [*tlsnoise_exe(), "analyze", "--targets", str(fifo), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    expect_error(res, "not a regular file")
    res = subprocess.run(
        [*tlsnoise_exe(), "campaign", str(fifo), "--out", str(tmp_path / "c")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    expect_error(res, "not a regular file")
    assert not (tmp_path / "o").exists() and not (tmp_path / "c").exists()


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("f_laser = inf", "laser measuring frequency in [1, 1e+08] Hz"),
        ('preset = "H"\n[setting.options]\nmin-length = 64\nmin_length = 32', "given twice"),
    ],
)
def test_campaign_values(tmp_path, third, setting, needle):
    c = tmp_path / "c.toml"
    c.write_text(f'[[setting]]\nname = "a"\nscans = ["{third[0]}"]\n{setting}\n')
    expect_error(run_cli("campaign", str(c), "--out", str(tmp_path / "K")), needle, str(c))


def test_the_same_points_twice_are_refused(tmp_path, third):
    """Item 4: the same file twice, a copy, overlapping regions of one scan; disjoint regions run."""
    scan = third[0]
    copy = tmp_path / "copy.ptx"
    copy.write_bytes(Path(scan).read_bytes())
    for args in ([str(scan), str(scan)], [str(scan), str(copy)]):
        expect_error(
            run_cli("analyze", *args, "--out", str(tmp_path / "o"), "--min-length", "64"), "share", "points"
        )
    t = tmp_path / "t.toml"
    t.write_text(
        f'[[target]]\nscan = "{scan}"\ncols = "0:60"\n[[target]]\nscan = "{scan}"\ncols = "40:120"\n'
    )
    expect_error(
        run_cli("analyze", "--targets", str(t), "--out", str(tmp_path / "o"), "--min-length", "64"),
        "share",
        "do not overlap",
    )
    c = tmp_path / "c.toml"
    c.write_text(f'[[setting]]\nname = "a"\npreset = "H"\nscans = ["{scan}", "{copy}"]\n')
    expect_error(run_cli("campaign", str(c), "--out", str(tmp_path / "K")), "share")
    assert not (tmp_path / "o").exists()


def test_a_region_of_one_line_is_refused(tmp_path, third):
    """Item 5: one column determines no plane (it gave a plane 90 degrees off with exit 0)."""
    res, out = analyze(tmp_path, third[0], "--cols", "5:6", "--min-length", "64")
    expect_error(res, "1 scanning line", "does not determine a plane")
    assert not out.exists()
    # a strip of 4 lines is accepted, and result.json reports how badly its tilts are conditioned
    # (the spread along the lines against across them; a square region is near 1)
    conds = {}
    for cols in ("5:9", "0:200"):
        res, out = analyze(tmp_path, third[0], "--cols", cols, "--min-length", "64", "--no-report")
        assert res.returncode == 0, res.stderr
        conds[cols] = json.loads((out / "result.json").read_text())["plane"]["tilt_condition"]
    assert conds["5:9"] > 100 * conds["0:200"] and 0.5 < conds["0:200"] < 2, conds


def test_mixed_settings_are_refused(tmp_path, third):
    """Item 11: an H and an EH scan in one model even with --preset, and as the two epochs of deform."""
    h, eh, model = third
    t = tmp_path / "t.toml"
    t.write_text(f'[[target]]\nscan = "{h}"\n[[target]]\nscan = "{eh}"\n')
    res = run_cli("analyze", "--targets", str(t), "--out", str(tmp_path / "o"), "--preset", "H")
    expect_error(res, "different settings")
    expect_error(run_cli("deform", str(h), str(eh), "--model", str(model)), "different settings")


def test_deform_model_checks(tmp_path, third):
    """Items 9 and 14: estimation.cov not positive semi-definite or with a name twice; a model without
    the angles; an origin that is not a table of origins."""
    h, _, model = third
    doc = json.loads(Path(model).read_text())
    names = doc["estimation"]["names"]
    k = len(names)
    bad = []
    d = json.loads(json.dumps(doc))
    d["estimation"]["cov"] = [[1.0 if i == j else 2.0 for j in range(k)] for i in range(k)]
    bad.append((d, ("estimation.cov", "not positive semi-definite")))
    d = json.loads(json.dumps(doc))
    d["estimation"]["names"] = [names[0], *names[:-1]]
    bad.append((d, ("estimation.names", "more than once")))
    d = json.loads(json.dumps(doc))
    for c in ("phi", "lam"):
        d["sources"].pop(c)
    d["estimation"] = None
    bad.append((d, ("has no phi, lam",)))
    d = json.loads(json.dumps(doc))
    d["sources"]["r"]["origin"] = "bogus"
    bad.append((d, ("sources.r.origin",)))
    for i, (d, needles) in enumerate(bad):
        p = tmp_path / f"m{i}.json"
        p.write_text(json.dumps(d))
        for cmd in (["deform", str(h), str(h)], ["adjust", str(h)]):
            expect_error(run_cli(*cmd, "--model", str(p)), str(p), *needles)


def test_deform_draws_are_checked_against_the_memory_budget(third):
    """Item 13: --draws 100000000 is refused before the draws are allocated."""
    h, _, model = third
    expect_error(
        run_cli("deform", str(h), str(h), "--model", str(model), "--draws", "100000000"),
        "memory budget",
        "--draws",
    )


@pytest.mark.parametrize("scale", [1e300, 1e-300])
def test_series_out_of_floating_point_range(tmp_path, scale):
    """Item 14: a series scaled by 1e300 or 1e-300 gave KeyError 'milhoj_p' (and exit 0 with --json)."""
    p = tmp_path / "s.csv"
    x = np.random.default_rng(3).standard_normal((200, 1)) * scale
    np.savetxt(p, x, delimiter=",", header="r", comments="")
    for extra in ([], ["--json"]):
        expect_error(run_cli("series", str(p), *extra), str(p), "'r'", "unit")


def test_series_answer_does_not_depend_on_the_unit(tmp_path):
    """The reason the range above is safe: the same series at 1e-90 and 1e90 gives the same answer."""
    from tlsnoise.noise.generators import fgn

    rng = np.random.default_rng(3)
    x = (0.8 * fgn(0.9, 500, 1, rng) + 0.6 * rng.standard_normal((1, 500))).T
    out = []
    for s in (1e-90, 1.0, 1e90):
        p = tmp_path / f"s{s:g}.csv"
        np.savetxt(p, x * s, delimiter=",", header="r", comments="")
        res = run_cli("series", str(p), "--json")
        assert res.returncode == 0, res.stderr
        jf = json.loads(res.stdout)["channels"]["r"]["joint_wn_fgn"]
        out.append([jf["R_fn_tot"], jf["H"], jf["sigma2_wn"] / s**2, jf["sigma2_fn"] / s**2])
    assert out[1][1] is not None and 0.6 < out[1][1] < 1  # the flicker is seen
    for o in (out[0], out[2]):  # within the optimiser's tolerance (1e-6 seen), far inside the SEs
        assert o == pytest.approx(out[1], rel=1e-4)


def test_a_scan_that_changes_while_read_is_refused(tmp_path, third, monkeypatch):
    """Item 3: the file's size, time or inode before and after the read differ: an error, not a plane
    from two versions."""
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.pipeline import analysis, stream

    scan = tmp_path / "s.ptx"
    scan.write_bytes(Path(third[0]).read_bytes())
    real = stream.stream_points

    def writer_meanwhile(path, *a, **k):
        out = real(path, *a, **k)
        with open(path, "ab") as fh:  # another program appends while we read
            fh.write(b"\n")
        return out

    monkeypatch.setattr(stream, "stream_points", writer_meanwhile)
    with pytest.raises(TlsnoiseError, match="changed while it was read"):
        analysis.read_points(scan)
    from tlsnoise.io import read_scan, unchanged_while_read

    read_scan(scan)  # unchanged: reads
    with pytest.raises(TlsnoiseError, match="changed while it was read"), unchanged_while_read(scan):
        scan.write_bytes(scan.read_bytes() + b"\n")


def test_series_memory_is_checked_and_the_grid_kept_within_the_budget(tmp_path):
    """Item 13: 10^6 samples took 4.7 GB whatever --max-memory said (the whole start-grid table of
    the Whittle fits at once); now the grid goes block by block within a quarter of the budget, and a
    series too long for the budget is refused before any estimator runs."""
    from tlsnoise.memory import budget, set_budget
    from tlsnoise.noise.estimators import fit_wn_fgn

    p = tmp_path / "s.npy"
    np.save(p, np.random.default_rng(1).standard_normal((20_000, 3)))
    line = expect_error(run_cli("--max-memory", "1M", "series", str(p)), str(p), "--max-memory", "shorter")
    assert "60000 samples" in line
    # the start values do not depend on the block size the budget gives
    x = np.random.default_rng(2).standard_normal(4096)
    before = budget()
    try:
        starts = []
        for b in (1 << 20, 1 << 34):
            set_budget(b)
            f = fit_wn_fgn(x)
            starts.append([float(f.estimates[k][0]) for k in ("sigma2_wn", "sigma2_fn", "H")])
    finally:
        set_budget(before)
    assert starts[0] == pytest.approx(starts[1], rel=1e-9)


def test_campaign_names_outputs_and_failures(tmp_path, third):
    """Item 18: a setting named like a campaign output; a failed first campaign leaves no empty --out;
    an absurd prior is refused naming the option, not as a singular plane fit."""
    c = tmp_path / "c.toml"
    c.write_text(f'[[setting]]\nname = "campaign.json"\npreset = "H"\nscans = ["{third[0]}"]\n')
    expect_error(run_cli("campaign", str(c), "--out", str(tmp_path / "K")), "campaign output", "name")
    assert not (tmp_path / "K").exists()
    c.write_text(
        f'[[setting]]\nname = "a"\npreset = "H"\n[[setting.target]]\nscan = "{third[0]}"\ncols = "0:2"\n'
    )
    expect_error(run_cli("campaign", str(c), "--out", str(tmp_path / "K")), "setting 'a'")
    assert not (tmp_path / "K").exists()
    c.write_text(
        f'[options]\nsigma_range = 1e300\n[[setting]]\nname = "a"\npreset = "H"\nscans = ["{third[0]}"]\n'
    )
    expect_error(
        run_cli("campaign", str(c), "--out", str(tmp_path / "K")), "sigma_range", "range of the source model"
    )
    expect_error(
        run_cli("analyze", str(third[0]), "--out", str(tmp_path / "o"), "--sigma-angle", "1e-9"),
        "sigma_angle",
        "arcsec",
    )


def test_memory_remedy_names_the_commands_own_options():
    """Item 18: "choose --cols/--rows/--box or a smaller --n" was printed by commands without them."""
    from tlsnoise.cli.main import _describe

    assert "--n" in _describe(MemoryError(), "vcm") and "--cols" not in _describe(MemoryError(), "vcm")
    assert "shorter series" in _describe(MemoryError(), "series")
    assert "--cols" in _describe(MemoryError(), "analyze") and "--n" not in _describe(
        MemoryError(), "analyze"
    )


def test_model_messages_name_the_file_early(tmp_path, third):
    """Item 18: H = 0 and a schema-2 model without phi were refused late, naming a field but no file."""
    model = json.loads(Path(third[2]).read_text())
    h0 = dict(model, sources={**model["sources"], "r": {**model["sources"]["r"], "H": 0.0}})
    p = tmp_path / "h0.json"
    p.write_text(json.dumps(h0))
    expect_error(
        run_cli("vcm", str(p), "--n", "100", "--out", str(tmp_path / "v.npz")),
        str(p),
        "sources.r.H",
        "(0, 1)",
    )
    nophi = dict(model, sources={c: v for c, v in model["sources"].items() if c != "phi"})
    nophi["estimation"] = None
    q = tmp_path / "nophi.json"
    q.write_text(json.dumps(nophi))
    expect_error(
        run_cli("vcm", str(q), "--n", "100", "--out", str(tmp_path / "v.npz")), str(q), "no phi", "r, lam"
    )
    res = run_cli("vcm", str(q), "--n", "100", "--channels", "r,lam", "--out", str(tmp_path / "v.npz"))
    assert res.returncode == 0, res.stderr


def test_shared_cells_are_counted_and_named(tmp_path):
    """The check of shared cells (one grid of owners per scan): the first owner is named with the
    number of cells the two share; targets of different scans or disjoint cells pass."""
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.extraction.target import Points
    from tlsnoise.pipeline.analysis import TargetSpec, _check_no_shared_points

    scan = tmp_path / "s.ptx"
    scan.write_text("x")

    def pts(c0, c1, r0=0, r1=10):
        c, r = (a.ravel() for a in np.meshgrid(np.arange(c0, c1), np.arange(r0, r1), indexing="ij"))
        return Points((50, 10), c, r, np.ones((c.size, 3)))

    specs = [TargetSpec(str(scan), None, 0, n) for n in ("a", "b", "c")]
    _check_no_shared_points(specs, ["a", "b", "c"], [pts(0, 10), pts(10, 20), pts(20, 30)])
    other = [TargetSpec(str(scan), None, 0, "a"), TargetSpec(str(scan), None, 1, "b")]
    _check_no_shared_points(other, ["a", "b"], [pts(0, 10), pts(0, 10)])  # another scan index
    with pytest.raises(TlsnoiseError) as e:
        _check_no_shared_points(specs, ["a", "b", "c"], [pts(0, 10), pts(10, 20), pts(15, 30, 5, 10)])
    assert "'b' and 'c' share 25 points" in e.value.message  # cols 15-19 x rows 5-9


# ------------------------------------------------------------------ the fourth catalogue (issue 40)
SURFACE = {"sigma_m": 2e-4, "se_sigma_m": 2e-5, "length_m": 0.05, "detected": True, "n_repeats": 3}


@pytest.mark.parametrize(
    ("surface", "time_entry", "needles"),
    [
        ({"sigma_m": 1e10}, None, ("surface.sigma_m", "<= 1")),
        ({"sigma_m": -1e-4}, None, ("surface.sigma_m", ">= 0")),
        ({"length_m": 1e-300}, None, ("surface.length_m", ">= 1e-06")),
        ({"length_m": 0}, None, ("surface.length_m", ">= 1e-06")),
        ({"length_m": None}, None, ("surface.length_m", "finite number")),
        ({"sigma_m": "0.2 mm"}, None, ("surface.sigma_m", "finite number")),
        ({"sigma_m": True}, None, ("surface.sigma_m", "finite number")),
        ({"detected": "yes"}, None, ("surface.detected", "true or false")),
        ({"n_repeats": 2.5}, None, ("surface.n_repeats", "integer")),
        ({"se_sigma_m": -1.0}, None, ("surface.se_sigma_m", ">= 0")),
        ([1, 2], None, ("surface", "object or null")),
        (None, {"model": "continuous", "samples_per_line": 1e300}, ("time.samples_per_line", "1000000000")),
        (None, {"model": "continuous", "samples_per_line": "many"}, ("time.samples_per_line", "finite")),
        (None, {"model": "lines_independent", "T_line_s": 1e300}, ("time.T_line_s", "<=")),
        (None, {"model": "lines_independent", "T_line_source": 5}, ("time.T_line_source", "string")),
    ],
)
def test_model_surface_and_time_fields_are_validated(tmp_path, third, surface, time_entry, needles):
    """Items 11, 17, 24: every field of model.json's ``surface`` and ``time`` is checked on load (type,
    finite, range) and named: sigma_m = 1e10 gave sd(d) = 2e12 mm, length_m = 1e-300 nan, a string a
    ValueError traceback in vcm, adjust and deform; samples_per_line = 1e300 passed."""
    h, _, model = third
    doc = json.loads(Path(model).read_text())
    if surface is not None:
        doc["surface"] = {**SURFACE, **surface} if isinstance(surface, dict) else surface
    if time_entry is not None:
        doc["time"] = {**doc["time"], **time_entry}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    out = tmp_path / "v.npz"
    expect_error(run_cli("vcm", str(p), "--n", "10", "--out", str(out)), str(p), *needles)
    assert not out.exists()
    if isinstance(surface, dict) and isinstance(next(iter(surface.values())), str):
        for cmd in (["deform", str(h), str(h)], ["adjust", str(h)]):
            expect_error(run_cli(*cmd, "--model", str(p)), str(p), *needles)


def test_a_valid_surface_entry_still_loads(tmp_path, third):
    """The bounds of the surface and time entries leave a real model's values alone."""
    doc = json.loads(Path(third[2]).read_text())
    doc["surface"] = dict(SURFACE, covariogram=[], note="a repeatable surface")
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    res = run_cli("vcm", str(p), "--n", "10", "--out", str(tmp_path / "v.npz"))
    assert res.returncode == 0, res.stderr


def continuous_model(tmp_path: Path, model: Path, samples_per_line: float) -> Path:
    """``model`` with flicker continuous in time, ``samples_per_line`` samples per line period."""
    doc = json.loads(Path(model).read_text())
    doc["time"] = {**doc["time"], "model": "continuous", "samples_per_line": samples_per_line}
    for c in ("r", "phi", "lam"):
        doc["sources"][c].update(R=0.5, H=0.9)
    p = tmp_path / "continuous.json"
    p.write_text(json.dumps(doc))
    return p


def test_vcm_lines_shorter_than_n_are_refused(tmp_path, third):
    """Item 10: a line period of 500 samples with --n 1000 made lines overlap in time (exit 0)."""
    p = continuous_model(tmp_path, third[2], 500.0)
    out = tmp_path / "v.npz"
    for extra in ([], ["--structured"]):
        expect_error(
            run_cli("vcm", str(p), "--n", "1000", "--lines", "3", "--out", str(out), *extra),
            str(p),
            "'n'",
            "500 samples",
            "overlap",
        )
    assert not out.exists()
    res = run_cli("vcm", str(p), "--n", "500", "--lines", "3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.model.schema import load_model
    from tlsnoise.model.stochastic import StochasticModel

    with pytest.raises(TlsnoiseError, match="overlap"):
        StochasticModel.from_dict(load_model(p)).dense_lines(501, 2)


def test_vcm_lines_count_the_across_line_arrays(tmp_path, third):
    """Item 15: --max-memory 10M with --n 2001 --lines 200 wrote 57 MB of across-line generators
    after checking only the first columns (288 kB)."""
    p = continuous_model(tmp_path, third[2], 5000.0)
    out = tmp_path / "v.npz"
    expect_error(
        run_cli("--max-memory", "10M", "vcm", str(p), "--n", "2001", "--lines", "200", "--out", str(out)),
        "memory budget",
        "--lines",
    )
    assert not out.exists()


@pytest.mark.parametrize("period", ["1e-6", "0.0005"])
def test_a_line_period_shorter_than_a_line_is_refused(tmp_path, panel, period):
    """Item 8: --line-period 1e-6 (0.27 samples per line) was silently "unknown" and 0.0005 s (137
    samples for 316 rows) ended as a model of priors with exit 0; both are refused with the remedy."""
    res, out = analyze(tmp_path, panel[0], "--line-period", period)
    expect_error(res, str(panel[0]), "line_period", "rows", "one mirror revolution", "--line-period out")
    assert not out.exists()


@pytest.mark.parametrize(
    "args",
    [
        ("simulate", "--out", "S", "--f-laser", "1e-300"),
        ("simulate", "--out", "S", "--f-laser", "1e300"),
        ("analyze", "SCAN", "--out", "O", "--f-laser", "1e-300"),
        ("analyze", "SCAN", "--out", "O", "--f-laser", "1e300"),
        ("plan", "--target=20,0.5,0.5,0,0", "--f-laser", "0.5"),
        ("series", "SCAN", "--f-laser", "2e8"),
    ],
)
def test_implausible_laser_frequencies_are_refused(tmp_path, panel, args):
    """Item 12: --f-laser 1e-300 gave a line period of 1e304 s, 1e300 numbers of 300 digits."""
    subst = {"S": str(tmp_path / "s"), "SCAN": str(panel[0]), "O": str(tmp_path / "o")}
    expect_error(run_cli(*[subst.get(a, a) for a in args]), "--f-laser", "[1, 1e+08] Hz")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_laser_frequency_bounds_in_the_library_and_campaigns(tmp_path, third):
    """Item 12 (and 18): the same bounds in AnalysisOptions and a campaign's f_laser; True is no
    frequency."""
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.pipeline.options import AnalysisOptions

    for bad in (1e-300, 1e300, True):
        with pytest.raises(TlsnoiseError, match=r"f_laser.*\[1, 1e\+08\] Hz"):
            AnalysisOptions(f_laser=bad)
    c = tmp_path / "c.toml"
    c.write_text(f'[[setting]]\nname = "a"\nf_laser = 1e-300\nscans = ["{third[0]}"]\n')
    expect_error(run_cli("campaign", str(c), "--out", str(tmp_path / "K")), str(c), "f_laser", "1e+08")


def test_simulate_refuses_a_scan_without_points(tmp_path):
    """Item 12: simulate --f-laser 1 wrote a PTX of 0 points with exit 0."""
    res = run_cli("simulate", "--out", str(tmp_path / "s"), "--f-laser", "1")
    expect_error(res, "--f-laser", "no point falls on the panel")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_constant_las_time_stamps_are_not_taken_as_times(tmp_path):
    """Item 12: a LAS whose gps_time is one value was "file time stamps" with a span of 0 s."""
    laspy = pytest.importorskip("laspy")
    sim = simulate_panel(PanelScenario(preset="H", width=0.2, height=0.2, seed=4))
    col, row = np.nonzero(sim.scan.valid)
    hdr = laspy.LasHeader(point_format=1, version="1.4")
    hdr.scales, hdr.offsets = np.array([1e-6] * 3), np.zeros(3)
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = sim.scan.xyz[col, row].T
    las.gps_time = np.full(col.size, 1234.5)
    p = tmp_path / "const.las"
    las.write(str(p))
    res = run_cli("info", str(p), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)["scans"][0]
    assert s["time_source"] != "time stamps", s
    assert any("gps_time is the same" in n for n in s["notes"]), s["notes"]


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("analyze", "SCAN", "--out", "O", "--max-patches", "3"), ("max_patches", "with --scene")),
        (("preview", "SCAN", "--out", "O.png", "--max-patches", "6"), ("max_patches", "with --scene")),
        (("simulate", "--out", "S", "--window", "-5:5,80:100"), ("window", "with --scene")),
        (("simulate", "--out", "S", "--window=5:9,80:100"), ("window", "with --scene")),
        (("simulate", "--out", "S", "--scene", "room", "--rho", "0.5"), ("simulate --scene", "--rho")),
        (("simulate", "--out", "S", "--scene", "room", "--range-intensity", "1"), ("--range-intensity",)),
        (("simulate", "--out", "S", "--scene", "room", "--time", "continuous"), ("--time",)),
        (("simulate", "--out", "S", "--scene", "room", "--surface", "0.1,20"), ("--surface",)),
        (("simulate", "--out", "S", "--scene", "room", "--f-laser", "50000"), ("--f-laser",)),
        (("simulate", "--out", "S", "--scene", "room", "--width", "0.5", "--yaw", "3"), ("--width, --yaw",)),
    ],
)
def test_options_a_command_does_not_use_are_refused(tmp_path, small, args, needles):
    """Items 6 and 26: --max-patches and --window without --scene, and simulate --scene's panel and
    time options, were accepted and ignored (simulate --scene wrote byte-identical files)."""
    paths, _, _ = small
    subst = {"S": str(tmp_path / "s"), "SCAN": str(paths["ptx"]), "O": str(tmp_path / "o")}
    subst["O.png"] = str(tmp_path / "o.png")
    expect_error(run_cli(*[subst.get(a, a) for a in args]), *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_scene_memory_remedy_names_its_own_options(tmp_path):
    """Item 23: simulate --scene's memory refusal suggested --lam, --phi (it has --window)."""
    line = expect_error(
        run_cli("--max-memory", "1M", "simulate", "--scene", "hall", "--out", str(tmp_path / "h")),
        "memory budget",
        "--window",
        "--preset",
    )
    assert "--lam" not in line


def test_an_all_zero_scan_names_its_file(tmp_path):
    """Item 22: an all-zero scan gave "field 'region': ... no valid point" without the file."""
    p = ptx(tmp_path, [*HEADER, *(["0 0 0 0.5"] * 4)])
    expect_error(
        run_cli("analyze", str(p), "--out", str(tmp_path / "o")), str(p), "scan holds no valid point"
    )
    assert not (tmp_path / "o").exists()


def test_scene_of_the_same_scan_twice_is_refused_as_the_same_points(tmp_path, small):
    """Item 20: analyze X X --scene was refused as "the region holds no valid point"."""
    paths, _, _ = small
    copy = tmp_path / "copy.ptx"
    copy.write_bytes(paths["ptx"].read_bytes())
    for other in (paths["ptx"], copy):
        res = run_cli("analyze", str(paths["ptx"]), str(other), "--scene", "--out", str(tmp_path / "o"))
        expect_error(res, "same points", "give each scan once")
    assert not (tmp_path / "o").exists()


def test_a_preset_of_another_angular_step_is_warned_about(tmp_path, third):
    """Item 7: --preset SH on an H scan (f_laser doubled, 19531 samples per line for a grid of
    9766) was accepted without a word; the matching preset gives no such warning."""
    args = ("--out", str(tmp_path / "o"), "--no-report", "--min-length", "64")
    res = run_cli("analyze", str(third[0]), "--preset", "SH", *args)
    assert res.returncode == 0, res.stderr
    line = next((ln for ln in res.stderr.splitlines() if "--preset SH" in ln), "")
    assert line.startswith("tlsnoise: warning:") and "preset H's" in line and "2 times" in line, res.stderr
    res = run_cli("analyze", str(third[0]), "--preset", "H", *args)
    assert res.returncode == 0 and "--preset" not in res.stderr, res.stderr


def test_a_source_fit_that_cannot_run_is_an_error_unless_partial_is_asked_for(tmp_path, third):
    """Item 2: an error inside the source fit (here the continuous time model on a target of too few
    lines) gave exit 0 and a model whose every source held its white prior; deform then judged with
    it.  Now: exit 2 naming the cause and --allow-partial, nothing written; with --allow-partial the
    model is written and vcm and adjust warn on it; the Python API raises SourceFitError."""
    scan = third[0]
    bad = ("--cols", "0:6", "--time-model", "continuous", "--min-length", "64")
    res, out = analyze(tmp_path, scan, *bad)
    expect_error(res, "no source fit", "time_model", "at least 10 lines", "--allow-partial")
    assert not out.exists()
    res, out = analyze(tmp_path, scan, *bad, "--allow-partial", "--no-report")
    assert res.returncode == 0, res.stderr
    model = out / "model.json"
    for cmd in (["vcm", str(model), "--n", "10", "--out", str(tmp_path / "v.npz")], ["adjust", str(scan)]):
        res = run_cli(*cmd, *(["--model", str(model)] if cmd[0] == "adjust" else []))
        assert res.returncode == 0, res.stderr
        assert "tlsnoise: warning:" in res.stderr and "every source holds its prior" in res.stderr, res.stderr
    import tlsnoise
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.extraction.roi import Region
    from tlsnoise.pipeline.partial import SourceFitError

    assert issubclass(SourceFitError, TlsnoiseError)
    kw = {"region": Region(cols=(0, 6)), "time_model": "continuous", "min_length": 64}
    with pytest.raises(SourceFitError, match="allow_partial"):
        tlsnoise.analyze(scan, **kw)
    assert tlsnoise.analyze(scan, allow_partial=True, **kw).sources is None
    # deform's models of its epochs (estimate_model) alike
    from tlsnoise.io import read_scan
    from tlsnoise.pipeline.analysis import estimate_model

    s = read_scan(scan)
    kw = {"region": Region(cols=(0, 6)), "time_model": "continuous", "min_length": 64}
    with pytest.raises(SourceFitError, match="allow-partial"):
        estimate_model(s, str(scan), **kw)
    with pytest.warns(tlsnoise.TlsnoiseWarning, match="every source holds its prior"):
        estimate_model(s, str(scan), allow_partial=True, **kw)


def test_the_python_api_checks_its_arguments_at_the_front_door(third):
    """Item 18: wrong argument types raised from deep inside (a string region, cols='0:50', float
    rows, a string prior) or were accepted (a box of two pairs, f_laser=True); a bytes path was "no
    such file".  Each is a TlsnoiseError naming the field, before any file is read."""
    import tlsnoise
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.extraction.roi import Region
    from tlsnoise.pipeline.analysis import TargetSpec
    from tlsnoise.pipeline.options import AnalysisOptions

    scan = str(third[0])
    prior = {"range_a_m": "0.3", "range_b": 0.0, "phi_rad": 1e-5, "lam_rad": 1e-5}
    cases = [
        (lambda: tlsnoise.analyze(scan, options="SH"), "options"),
        (lambda: tlsnoise.analyze(scan, options={"min_lenght": 64}), "min_lenght"),
        (lambda: tlsnoise.analyze(scan, region="0:10"), "region"),
        (lambda: tlsnoise.analyze(3.5), "scans"),
        (lambda: Region(cols="0:50"), "cols"),
        (lambda: Region(rows=(0.5, 50.5)), "rows"),
        (lambda: Region(box=((0, 1), (0, 1))), "box"),
        (lambda: Region(lam=("a", "b")), "lam"),
        (lambda: Region(auto_plane="yes"), "auto_plane"),
        (lambda: TargetSpec(scan, "cols=0:10"), "region"),
        (lambda: TargetSpec(scan, None, -1), "scan_index"),
        (lambda: AnalysisOptions.from_dict({"prior": prior}), "prior.range_a"),
        (lambda: AnalysisOptions(prior="0.3 mm"), "prior"),
        (lambda: AnalysisOptions(f_laser=True), "f_laser"),
        (lambda: AnalysisOptions(chunk_lines=True), "chunk_lines"),
    ]
    for call, field in cases:
        with pytest.raises(TlsnoiseError) as e:
            call()
        assert e.value.field == field, (field, e.value)
    # what is well-typed still works: lists and NumPy integers for windows, a bytes path, a dict
    assert Region(cols=[np.int64(0), 50]).cols == (0, 50)
    res = tlsnoise.analyze(os.fsencode(scan), options={"min_length": 64})
    assert res.sources is not None


def write_e57_with_time(path: Path, data: dict) -> None:
    """A structured E57 with the fields of ``data`` (pye57's writer has no timeStamp): libE57 direct."""
    import uuid

    pye57 = pytest.importorskip("pye57")
    from pye57 import libe57

    e = pye57.E57(str(path), mode="w")
    img = e.image_file
    scan = libe57.StructureNode(img)
    scan.set("guid", libe57.StringNode(img, f"{{{uuid.uuid4()}}}"))
    proto = libe57.StructureNode(img)
    arrays = {}
    for name, v in data.items():
        v = np.asarray(v)
        lo, hi = v.min().item(), v.max().item()
        if name in ("rowIndex", "columnIndex"):
            proto.set(name, libe57.IntegerNode(img, 0, 0, int(hi)))
        else:
            proto.set(name, libe57.FloatNode(img, float(lo), libe57.E57_DOUBLE, float(lo), float(hi)))
        arrays[name] = np.ascontiguousarray(v, np.float64)
    points = libe57.CompressedVectorNode(img, proto, libe57.VectorNode(img, True))
    scan.set("points", points)
    e.data3d.append(scan)
    bufs = libe57.VectorSourceDestBuffer()
    for name, arr in arrays.items():
        bufs.append(libe57.SourceDestBuffer(img, name, arr, arr.size, True, True))
    w = points.writer(bufs)
    w.write(len(data["cartesianX"]))
    w.close()
    e.close()


def test_e57_time_stamps_are_read(tmp_path):
    """Item 4: E57 timeStamp was never read (pye57's fields lack it): a scan stamped at 1 s per line
    was timed from the preset (1/14 s per line) without a note."""
    sim = simulate_panel(PanelScenario(preset="H", width=0.2, height=0.2, seed=4))
    col, row = np.nonzero(sim.scan.valid)
    xyz = sim.scan.xyz[col, row]
    p = tmp_path / "stamped.e57"
    write_e57_with_time(
        p,
        {
            "cartesianX": xyz[:, 0],
            "cartesianY": xyz[:, 1],
            "cartesianZ": xyz[:, 2],
            "rowIndex": row,
            "columnIndex": col,
            "timeStamp": col * 1.0 + row / 136719.0,  # 1 s per line
        },
    )
    res = run_cli("info", str(p), "--json")
    assert res.returncode == 0, res.stderr
    s = json.loads(res.stdout)["scans"][0]
    assert s["time_source"] == "time stamps", s
    span = col.max() - col.min() + (row[col == col.max()].max() - row[col == col.min()].min()) / 136719.0
    assert s["time_span_s"] == pytest.approx(span, rel=1e-6)
    from tlsnoise.io import read_scan
    from tlsnoise.pipeline.analysis import scan_timing

    scan = read_scan(p)
    t = scan_timing(136719.0, {"vertical_step_rad": None}, scan.meta, None, {})
    assert (t.source, t.T_line_s) == ("time_stamps", pytest.approx(1.0))


def test_the_same_points_in_two_formats_are_refused(tmp_path, small):
    """Item 3: a PTX and its NPZ (simulate writes both; the NPZ's grid is numbered otherwise) were two
    targets: 4 targets instead of 2 with --scene and an SE smaller by sqrt(2); only byte-identical
    files were caught.  Independent scans of the same panel are not the same points."""
    from tlsnoise.pipeline.sameness import same_points

    paths, _, sim = small
    for extra in ([], ["--scene"]):
        res = run_cli(
            "analyze",
            str(paths["ptx"]),
            str(paths["npz"]),
            *extra,
            "--out",
            str(tmp_path / "o"),
            "--quiet",
            "--min-length",
            "32",
            "--no-report",
        )
        expect_error(res, "hold the same points", "give each scan once")
    assert not (tmp_path / "o").exists()
    other = simulate_panel(PanelScenario(preset="H", width=0.15, height=0.15, seed=3))
    a, b = (s.scan.xyz[s.scan.valid] for s in (sim, other))
    assert same_points(a, b) < 0.3 and same_points(a, np.round(a, 6)[::-1]) == 1.0


def test_repeats_are_paired_by_direction_and_other_targets_refused(tmp_path):
    """Item 1: --repeat paired cells by grid index: a panel yawed 40 deg as the "repeat" gave range
    0.57 mm (truth 0.3) with exit 0; a repeat whose first 25 columns were cut (the same directions,
    other column numbers) gave 0.65 mm (the aligned repeat 0.30) on a target with a surface.  Now
    the cells are paired by direction, the overlap reported, and a different plane is refused."""
    from tlsnoise.pipeline.analysis import TargetSpec, analyze_targets

    # a repeatable surface (sd 0.2 mm, correlation length 30 mm): pairing the wrong cells leaves it in
    # the contrasts (0.82 mm for the cut repeat before)
    sc = {"preset": "H", "width": 0.4, "height": 0.4, "surface_sigma": 0.2e-3, "surface_length": 0.03}
    a = simulate_panel(PanelScenario(seed=1, **sc)).scan
    b = simulate_panel(PanelScenario(seed=2, **sc)).scan
    yawed = simulate_panel(PanelScenario(seed=2, yaw=np.radians(40.0), **sc)).scan
    files = {}
    for name, s in (("a", a), ("b", b), ("cut", b.subset(cols=slice(25, None))), ("yawed", yawed)):
        files[name] = tmp_path / f"{name}.ptx"
        write_ptx(files[name], s)
    res = run_cli(
        "analyze",
        str(files["a"]),
        str(files["yawed"]),
        "--repeat",
        "--out",
        str(tmp_path / "o"),
        "--min-length",
        "64",
    )
    expect_error(res, "yawed.ptx", "plane lies 39.99 deg", "not repeated scans of one unmoved target")
    assert not (tmp_path / "o").exists()
    sig = {}
    for other in ("b", "cut"):
        res = analyze_targets(
            [TargetSpec(str(files["a"])), TargetSpec(str(files[other]))], repeat=True, min_length=64
        )
        sig[other] = res.sources.params["r"]["sigma"]
        assert "paired by direction" in res.sources.surface["note"]
    assert sig["b"] == pytest.approx(0.3e-3, rel=0.1)
    assert sig["cut"] == pytest.approx(sig["b"], rel=0.05)


def test_scene_on_a_ptx_counts_the_grid_against_the_budget(tmp_path):
    """Item 16: analyze --scene on a PTX read the whole scan into memory whatever --max-memory said
    (a 5M budget, 284-291 MB resident; the NPZ was refused)."""
    from tlsnoise.simulation.scene import SceneScenario, simulate_scene

    sim = simulate_scene(SceneScenario("room", "H", (-10.0, 10.0), (80.0, 100.0), seed=1))
    p = tmp_path / "room.ptx"
    write_ptx(p, sim.scan)
    res = run_cli("--max-memory", "1M", "analyze", str(p), "--scene", "--out", str(tmp_path / "o"))
    expect_error(res, str(p), "memory budget", "raise --max-memory", "without --scene streams")
    assert not (tmp_path / "o").exists()


def test_the_scene_targets_file_records_the_origin(tmp_path):
    """Item 9: targets.toml of analyze --scene --origin X did not record the origin, so that its
    re-run found "no valid point" (the planes are in the coordinates with X subtracted); and the scene
    run dropped the PTX's intensities, which the re-run (read whole with --origin) kept: 1 range
    model tried against 2, other numbers."""
    ptx = tmp_path / "ri"
    res = run_cli("simulate", "--out", str(ptx), "--yaw", "40", "--range-intensity", "0.5", "--seed", "3")
    assert res.returncode == 0, res.stderr
    common = ("--quiet", "--no-report")
    d = tmp_path / "D"
    res = run_cli("analyze", f"{ptx}.ptx", "--scene", "--origin", "0.01,0,0", "--out", str(d), *common)
    assert res.returncode == 0, res.stderr
    assert 'origin = "0.01,0,0"' in (d / "targets.toml").read_text()
    e = tmp_path / "E"
    res = run_cli("analyze", "--targets", str(d / "targets.toml"), "--out", str(e), *common)
    assert res.returncode == 0, res.stderr
    first, again = (json.loads((f / "result.json").read_text())["sources"] for f in (d, e))
    assert [c["range_model"] for c in first["comparison"]] == [c["range_model"] for c in again["comparison"]]
    assert again["sources"]["r"]["sigma"] == pytest.approx(first["sources"]["r"]["sigma"], rel=1e-6)
    res = run_cli(
        "analyze", "--targets", str(d / "targets.toml"), "--origin", "0,0,0", "--out", str(e), *common
    )
    expect_error(res, "targets.toml", "origin", "differs")


def test_repeats_with_the_same_noise_are_refused(tmp_path):
    """Item 21: two "repeats" with the same noise (one simulation, written with 6 and with 4
    decimals) were not recognised; their contrasts held the rounding only."""
    sim = simulate_panel(PanelScenario(preset="H", width=0.4, height=0.4, seed=1))
    files = [write_simulation(sim, tmp_path / f"p{k}", precision=k)["ptx"] for k in (6, 4)]
    res = run_cli(
        *("analyze", *map(str, files), "--repeat", "--min-length", "64", "--out", str(tmp_path / "o"))
    )
    expect_error(res, "carry the same noise", "re-rounded", "give each scan once")
    assert not (tmp_path / "o").exists()


def test_no_patch_found_says_why_and_what_to_relax(tmp_path):
    """Item 25: a flat room with 3 mm noise: "no planar patch found" with no rejected candidate
    listed and no setting to relax.  Now the message says why (no window locally planar) and names
    --patch-window / --patch-variation, with which the patches are found."""
    from tlsnoise.simulation import ChannelNoise
    from tlsnoise.simulation.scene import SceneScenario, simulate_scene

    noise = {
        "r": ChannelNoise(3e-3, 0.0, 0.9),
        "phi": ChannelNoise(1e-5, 0.0, 0.9),
        "lam": ChannelNoise(1e-5, 0.0, 0.9),
    }
    sim = simulate_scene(SceneScenario("room", "H", (-10.0, 10.0), (80.0, 100.0), noise, seed=1))
    p = tmp_path / "room.ptx"
    write_ptx(p, sim.scan)
    out = tmp_path / "o"
    res = run_cli("analyze", str(p), "--scene", "--out", str(out), "--no-report")
    expect_error(res, "no planar patch", "locally planar", "median surface variation", "--patch-window")
    res = run_cli("analyze", str(p), "--out", str(out), "--patch-window", "31")
    expect_error(res, "--patch-window", "with --scene")
    assert not out.exists()
    res = run_cli("preview", str(p), "--scene", "--patch-window", "31", "--out", str(tmp_path / "p.png"))
    assert res.returncode == 0 and "1 planar patch(es)" in res.stdout, res.stdout + res.stderr


def test_a_region_of_two_planes_is_warned_about(tmp_path):
    """Item 5: a scan of a wall and the floor analysed as one plane gave numbers with exit 0 and
    only a "multimodal" note hidden without --verbose; now a warning says that the region holds
    more than one plane (half its points outliers of the plane kept), in the CLI and the API."""
    import tlsnoise
    from tlsnoise.simulation.scene import SceneScenario, simulate_scene

    sim = simulate_scene(SceneScenario("room", "H", (-8.0, 8.0), (95.0, 125.0), seed=1))
    p = tmp_path / "two.ptx"
    write_ptx(p, sim.scan)
    res = run_cli("analyze", str(p), "--out", str(tmp_path / "o"), "--quiet", "--no-report")
    assert res.returncode == 0, res.stderr
    line = next((ln for ln in res.stderr.splitlines() if "outliers of its plane" in ln), "")
    assert line.startswith("tlsnoise: warning:") and "more than one plane" in line, res.stderr
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tlsnoise.analyze(p)
    assert any(
        issubclass(w.category, tlsnoise.TlsnoiseWarning) and "more than one plane" in str(w.message)
        for w in caught
    ), [str(w.message) for w in caught]


def test_repeat_on_disjoint_regions_is_an_error(tmp_path, third):
    """Item 2 (--repeat): two disjoint regions given as repeats ended as exit 0 with a model of
    priors ("no source fit" on stdout); the guide promises an error."""
    scan = third[0]
    t = tmp_path / "t.toml"
    t.write_text(
        f'[[target]]\nscan = "{scan}"\ncols = "0:60"\n[[target]]\nscan = "{scan}"\ncols = "80:140"\n'
    )
    res = run_cli(
        "analyze", "--targets", str(t), "--repeat", "--out", str(tmp_path / "o"), "--min-length", "64"
    )
    expect_error(res, "no source fit", "repeat", "not repeated scans", "--allow-partial")
    assert not (tmp_path / "o").exists()


# ---- round 5 (issue 40): change, vcm --frame xyz, simulate's free forms, the reliability options


@pytest.fixture(scope="module")
def epochs(tmp_path_factory):
    """Two epochs of a small panel (H), a scan of another panel 20 m away, its files and a model."""
    tmp = tmp_path_factory.mktemp("epochs")
    sc = {"preset": "H", "width": 0.2, "height": 0.2, "distance": 4.0}
    files = {}
    for name, extra in (("e1", {"seed": 1}), ("e2", {"seed": 2}), ("far", {"seed": 3, "distance": 20.0})):
        paths = write_simulation(simulate_panel(PanelScenario(**{**sc, **extra})), tmp / name)
        files[name], files[f"{name}.npz"] = paths["ptx"], paths["npz"]
    np.savez(tmp / "cp_far.npz", xyz=np.array([[100.0, 0.0, 0.0], [100.0, 0.1, 0.0]]))
    files["cp_far"] = tmp / "cp_far.npz"
    fifo = tmp / "model.json"
    os.mkfifo(fifo)
    files["fifo"] = fifo
    return files


GIVEN = ("--sigma-range", "0.3", "--sigma-angle", "2")


@pytest.mark.parametrize(
    ("second", "args", "needles"),
    [
        # epochs that do not overlap: "no significant change at any of 0 core points", exit 0
        ("far", GIVEN, ("none of the", "nothing was tested", "one registered frame")),
        ("e2", (*GIVEN, "--corepoints", "CP_FAR"), ("nothing was tested", "corepoints", "on the surface")),
        # given noise beyond the bounds of a model file's sigma: exit 0 "no change" (1e300 mm), exit 1
        # "every core point changed" (1e-300 mm)
        ("e2", ("--sigma-range", "1e300", "--sigma-angle", "2"), ("--sigma-range", "mm")),
        ("e2", ("--sigma-range", "1e5", "--sigma-angle", "2"), ("--sigma-range", "[1e-09, 1e+04] mm")),
        ("e2", ("--sigma-range", "1e-300", "--sigma-angle", "2"), ("--sigma-range",)),
        ("e2", ("--sigma-range", "0.3", "--sigma-angle", "1e6"), ("--sigma-angle", "arcsec")),
        ("e2", ("--sigma-range", "0.3", "--sigma-phi", "2", "--sigma-lam", "1e300"), ("--sigma-lam",)),
        # --f-laser without the bound of every other command (1e300 accepted): change no longer takes
        # it (the line period comes from the preset, the time stamps or the angular step)
        ("e2", (*GIVEN, "--f-laser", "1e300"), ("unrecognized arguments: --f-laser",)),
        # an empty --preset was taken for none
        ("e2", (*GIVEN, "--preset="), ("unknown preset",)),
        # a FIFO as the model file: the run hung reading it
        ("e2", ("--model", "FIFO"), ("FIFO", "model")),
        # max_distance / radius of 5e7 slabs: the run hung (py4dgeo searches slab after slab)
        ("e2", (*GIVEN, "--radius", "1e-9"), ("radius", "at most 1000")),
        # a normal radius holding no points: exit 3 (py4dgeo's normals uninitialised, not NaN)
        ("e2", (*GIVEN, "--normal-radius", "1e-9"), ("normal_radii", "no core point has a normal")),
        # a spacing below the point spacing: "expected core points as (k, 3) ..., got (0, 3)"
        ("e2", (*GIVEN, "--spacing", "1e-9"), ("spacing", "holds two points")),
        ("e2", (*GIVEN, "--spacing", "1e-300"), ("spacing", "holds two points")),
        # --spacing beside --corepoints was ignored
        ("e2", (*GIVEN, "--corepoints", "CP_FAR", "--spacing", "0.01"), ("--spacing", "--corepoints")),
        # a malformed --origin: exit 3 (ArgumentTypeError raised after parsing)
        ("e2", (*GIVEN, "--origin", "1,2"), ("--origin", "three finite numbers")),
        ("e2", (*GIVEN, "--origin", "nan,0,0"), ("--origin",)),
        # a core-point file that is no NPZ / LAS: exit 3 (BadZipFile, LaspyException)
        ("e2", (*GIVEN, "--corepoints", "GARBAGE_NPZ"), ("bad.npz", "cannot read the core points")),
        ("e2", (*GIVEN, "--corepoints", "GARBAGE_LAS"), ("bad.las", "cannot read the core points")),
    ],
)
def test_change_refuses_what_it_cannot_test(tmp_path, epochs, second, args, needles):
    subst = {"CP_FAR": str(epochs["cp_far"]), "FIFO": str(epochs["fifo"])}
    for name, data in (("GARBAGE_NPZ", b"PK\x03\x04garbage"), ("GARBAGE_LAS", b"LASF" + bytes(10))):
        subst[name] = str(tmp_path / f"bad.{name[-3:].lower()}")
        Path(subst[name]).write_bytes(data)
    out = tmp_path / "c"
    res = run_cli(
        "change",
        str(epochs["e1"]),
        str(epochs[second]),
        *[subst.get(a, a) for a in args],
        "--out",
        str(out),
        timeout=60,
    )
    expect_error(res, *needles)
    assert not out.exists()


def test_change_of_one_scan_in_two_files_says_so(tmp_path, epochs):
    """A PTX and its NPZ (or a copy) as two epochs: no word (only the same path was warned about)."""
    out = tmp_path / "c"
    res = run_cli("change", str(epochs["e1"]), str(epochs["e1.npz"]), *GIVEN, "--out", str(out))
    assert res.returncode == 0, res.stderr
    line = next((ln for ln in res.stderr.splitlines() if "hold the same points" in ln), "")
    assert line.startswith("tlsnoise: warning:") and "every distance is 0" in line, res.stderr


def test_given_model_checks_its_arguments():
    """The Python API of the given noise: a string, a bool, an absurd sigma or an unknown time model
    raised TypeError deep inside or were accepted."""
    from tlsnoise.change import given_model
    from tlsnoise.errors import TlsnoiseError

    ok = (3e-4, 1e-5, 1e-5)
    for args, kw, field in [
        (("0.3", 1e-5, 1e-5), {}, "sigma_range"),
        ((1e300, 1e-5, 1e-5), {}, "sigma_range"),
        ((3e-4, True, 1e-5), {}, "sigma_phi"),
        ((3e-4, 1e-5, 5.0), {}, "sigma_lam"),
        (ok, {"R": "0.5"}, "fn_share"),
        (ok, {"H": None}, "hurst"),
        (ok, {"time_model": "lines"}, "time_model"),
    ]:
        with pytest.raises(TlsnoiseError) as e:
            given_model(*args, **kw)
        assert e.value.field == field, (field, e.value)
    assert given_model(*ok, R=0.5, time_model="lines_independent").time.kind == "lines_independent"


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        # the points' options without --frame xyz were ignored (a polar matrix written, exit 0)
        (("--scan", "SCAN", "--n", "5"), ("--scan", "--frame xyz")),
        (("--frame", "polar", "--scan", "SCAN", "--n", "5"), ("--scan", "--frame xyz")),
        (("--n", "5", "--cols", "0:3", "--box", "0:1,0:1,0:1"), ("--cols, --box", "--frame xyz")),
        # an empty window was taken for none (the whole scan)
        (("--frame", "xyz", "--scan", "SCAN", "--cols="), ("cols", "LOW:HIGH")),
        (("--frame", "xyz", "--scan", "SCAN", "--box="), ("box",)),
    ],
)
def test_vcm_points_options_are_used_or_refused(tmp_path, epochs, model_file, args, needles):
    out = tmp_path / "v.npz"
    res = run_cli(
        "vcm", str(model_file), *[str(epochs["e1"]) if a == "SCAN" else a for a in args], "--out", str(out)
    )
    expect_error(res, *needles)
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        # a deformation off the target was simulated as no deformation at all (exit 0)
        (("--bump", "3,30,1e9,0"), ("bump_a", "on the target")),
        (("--bump", "3,30,0,150"), ("bump_b", "on the target")),
        (("--step", "3,1e9"), ("step_a", "cross the target")),
        (("--step", "3,100"), ("step_a", "cross the target")),
        # a bump narrower than the point spacing deformed no point (exit 0)
        (("--bump", "3,1e-9"), ("bump_radius", "half the point spacing")),
    ],
)
def test_simulate_refuses_a_deformation_off_the_target(tmp_path, args, needles):
    res = run_cli(
        "simulate", "--preset", "H", "--width", "0.2", "--height", "0.2", *args, "--out", "s", cwd=tmp_path
    )
    expect_error(res, *needles)
    assert not list(tmp_path.iterdir())


def test_the_change_api_checks_its_arguments_at_the_front_door(epochs):
    """The Python API of change: wrong types raised AttributeError, TypeError or IndexError from deep
    inside (a dict of options, one model, a Scan for its points, a bytes path) or were accepted
    (radius=True, min_points=True, m3c2ep='yes'); NumPy integers were refused."""
    from tlsnoise.change import ChangeOptions, RangeModel, detect_change, epoch_points, given_model
    from tlsnoise.change.epoch import read_corepoints
    from tlsnoise.errors import TlsnoiseError
    from tlsnoise.io import read_scan

    scan = read_scan(epochs["e1"])
    e = epoch_points(scan)
    m = given_model(3e-4, 1e-5, 1e-5)
    cases = [
        (lambda: ChangeOptions(radius=True).validate(), "radius"),
        (lambda: ChangeOptions(normal_radii=0.05).validate(), "normal_radii"),
        (lambda: ChangeOptions(min_points=True).validate(), "min_points"),
        (lambda: ChangeOptions(m3c2ep="yes").validate(), "m3c2ep"),
        (lambda: detect_change(e, e, (m, m), {"radius": 0.02}), "options"),
        (lambda: detect_change(e, e, m), "models"),
        (lambda: detect_change(e, e, (m,)), "models"),
        (lambda: detect_change(e, e, (None, None)), "models"),
        (lambda: detect_change(scan, e, (m, m)), "e1"),
        (lambda: detect_change(e, e.xyz, (m, m)), "e2"),
        (lambda: detect_change(e, e, (m, m), corepoints="cp.npz"), "corepoints"),
        (lambda: detect_change(e, e, (m, m), range_models=None), "range_models"),
        (lambda: epoch_points(None), "scan"),
        (lambda: epoch_points(str(epochs["e1"])), "scan"),
        (lambda: read_corepoints(3), "corepoints"),
        (lambda: given_model(3e-4, 1e-5, 1e-5, R=0.5, samples_per_line="x"), "samples_per_line"),
    ]
    for call, field in cases:
        with pytest.raises(TlsnoiseError) as exc:
            call()
        assert exc.value.field == field, (field, exc.value)
    # what is well-typed still works: NumPy numbers, a list of core points, a bytes path
    opts = ChangeOptions(min_points=np.int64(5), spacing=np.float64(0.05))
    core = e.xyz[::400].tolist()
    res = detect_change(e, epoch_points(read_scan(epochs["e2"])), (m, m), opts, core, (RangeModel(),) * 2)
    assert res.summary["n_tested"] > 0
    np.savez(epochs["e1"].parent / "cp.npz", xyz=np.asarray(core))
    assert read_corepoints(os.fsencode(epochs["e1"].parent / "cp.npz")).shape == (len(core), 3)


@pytest.fixture(scope="module")
def round5_files(tmp_path_factory, epochs, model_file):
    """The hostile files of round 5: empty, garbage, header-only, no points, a folder named .ptx, and
    model files edited to lack phi, the line period of continuous time, a typed surface, a time."""
    tmp = tmp_path_factory.mktemp("round5")
    f = {"E1": epochs["e1"], "E2": epochs["e2"], "MODEL": model_file, "FIFO": epochs["fifo"]}
    for name, data in (
        ("empty.ptx", b""),
        ("garbage.npz", b"PK\x03\x04x"),
        ("empty.txt", b""),
        ("hdr.txt", b"x y z\n"),
    ):
        f[name] = tmp / name
        f[name].write_bytes(data)
    np.savez(tmp / "cp0.npz", xyz=np.zeros((0, 3)))
    np.savez(tmp / "cpnan.npz", xyz=np.array([[5.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    f["cp0.npz"], f["cpnan.npz"] = tmp / "cp0.npz", tmp / "cpnan.npz"
    (tmp / "d.ptx").mkdir()
    f["d.ptx"] = tmp / "d.ptx"
    doc = json.loads(model_file.read_text())
    edits = {
        "nophi": lambda d: d["sources"].pop("phi"),
        "nospl": lambda d: d.update(time={"model": "continuous", "T_line_s": 0.07}),
        "surf": lambda d: d.update(surface={"sigma_m": "x", "length_m": 0.03, "detected": True}),
        "tneg": lambda d: d.update(time={"model": "lines_independent", "T_line_s": -1}),
    }
    for name, edit in edits.items():
        d = json.loads(json.dumps(doc))
        edit(d)
        f[name] = tmp / f"{name}.json"
        f[name].write_text(json.dumps(d))
    return f


_CH = ("change", "E1", "E2")
_G = ("--sigma-range", "0.3", "--sigma-angle", "2")
_VX = ("vcm", "MODEL", "--frame", "xyz", "--scan", "E1")
_SIM = ("simulate", "--preset", "H", "--width", "0.2", "--height", "0.2")


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        # change: the given noise
        ((*_CH, "--sigma-range", "nan", "--sigma-angle", "2"), ("--sigma-range", "finite")),
        ((*_CH, "--sigma-range", "0", "--sigma-angle", "2"), ("--sigma-range", "> 0")),
        ((*_CH, *_G, "--fn-share", "1.1"), ("--fn-share", "[0, 1]")),
        ((*_CH, *_G, "--hurst", "1"), ("--hurst", "between 0 and 1")),
        ((*_CH, *_G, "--time-model", "foo"), ("--time-model", "invalid choice")),
        ((*_CH, *_G, "--preset", "XX"), ("unknown preset 'XX'",)),
        ((*_CH, "--model", "MODEL", "--fn-share", "0.5"), ("--fn-share", "with --model")),
        ((*_CH, "--model", "MODEL", "MODEL", "MODEL"), ("--model", "one for each")),
        (_CH, ("give the stochastic model",)),
        ((*_CH, "--sigma-range", "0.3", "--sigma-phi", "2"), ("--sigma-angle", "--sigma-lam")),
        # change: M3C2 and the tests
        ((*_CH, *_G, "--spacing", "-0.02"), ("--spacing", "> 0")),
        ((*_CH, *_G, "--radius", "inf"), ("--radius", "finite")),
        ((*_CH, *_G, "--normal-radius", "0.05,"), ("--normal-radius", "comma separated")),
        ((*_CH, *_G, "--max-distance", "0"), ("--max-distance", "> 0")),
        ((*_CH, *_G, "--min-points", "2.5"), ("--min-points", "integer")),
        ((*_CH, *_G, "--alpha", "1"), ("--alpha", "between 0 and 1")),
        ((*_CH, *_G, "--fdr", "BH"), ("--fdr", "invalid choice")),
        ((*_CH, *_G, "--scan-index", "1"), ("scan index 1 out of range",)),
        ((*_CH, *_G, "--allow-partial"), ("unrecognized arguments: --allow-partial",)),
        (("--max-memory", "1K", *_CH, *_G), ("max-memory", "at least 1M")),
        # change: core-point files
        ((*_CH, *_G, "--corepoints", "empty.txt"), ("empty.txt", "empty file")),
        ((*_CH, *_G, "--corepoints", "hdr.txt"), ("hdr.txt", "at least one core point")),
        ((*_CH, *_G, "--corepoints", "cp0.npz"), ("cp0.npz", "at least one core point", "(0, 3)")),
        ((*_CH, *_G, "--corepoints", "cpnan.npz"), ("cpnan.npz", "finite")),
        ((*_CH, *_G, "--corepoints", "d.ptx"), ("d.ptx", "is a folder")),
        ((*_CH, *_G, "--corepoints", "FIFO"), ("FIFO (named pipe)",)),
        # change: epochs and output
        (("change", "empty.ptx", "E2", *_G), ("empty.ptx", "empty file")),
        (("change", "E1", "garbage.npz", *_G), ("garbage.npz", "not a readable NPZ")),
        (("change", "d.ptx", "E2", *_G), ("d.ptx", "is a folder")),
        (("change", "E1", "MODEL", *_G), ("model.json", "unknown file extension")),
        # change: edited model files
        ((*_CH, "--model", "nophi"), ("nophi.json", "has no phi")),
        ((*_CH, "--model", "MODEL", "nospl"), ("nospl.json", "time.samples_per_line")),
        ((*_CH, "--model", "surf"), ("surf.json", "surface.sigma_m")),
        ((*_CH, "--model", "tneg"), ("tneg.json", "time.T_line_s")),
        # vcm --frame xyz
        (("vcm", "MODEL", "--frame", "xyz"), ("--scan",)),
        ((*_VX, "--n", "5"), ("--n", "describe polar lines")),
        ((*_VX, "--cols", "3:0"), ("cols", "start < stop")),
        ((*_VX, "--box", "0:1,0:1"), ("box", "XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX")),
        ((*_VX, "--box", "nan:1,0:1,0:1"), ("box", "finite")),
        ((*_VX, "--scan-index", "1"), ("scan index 1 out of range",)),
        (("vcm", "nophi", "--frame", "xyz", "--scan", "E1"), ("nophi.json", "has no phi")),
        (("vcm", "surf", "--frame", "xyz", "--scan", "E1"), ("surf.json", "surface.sigma_m")),
        # simulate's free forms
        ((*_SIM, "--cylinder", "0.05"), ("cylinder_radius", "half the target's width")),
        ((*_SIM, "--cylinder", "nan"), ("--cylinder", "finite")),
        ((*_SIM, "--bump", "3"), ("--bump", "HEIGHT_MM,RADIUS_MM")),
        ((*_SIM, "--bump", "3,0"), ("bump_radius", "> 0")),
        ((*_SIM, "--bump", "1e300,30"), ("bump_height", "smaller than 0.1 m")),
        ((*_SIM, "--step", "3,50,1"), ("--step", "HEIGHT_MM[,A_MM]")),
        ((*_SIM, "--bump", "3,30", "--scene", "room"), ("--bump", "does not use")),
        # the options of the reliability round
        (("analyze", "E1", "--scene", "--patch-window", "4"), ("window", "odd integer")),
        (("analyze", "E1", "--scene", "--patch-window", "2"), ("--patch-window", ">= 3")),
        (("analyze", "E1", "--patch-variation", "0.1"), ("--patch-variation", "with --scene")),
        (("analyze", "E1", "--scene", "--patch-variation", "nan"), ("--patch-variation", "finite")),
        (("preview", "E1", "--patch-window", "31"), ("--patch-window", "with --scene")),
    ],
)
def test_round5_refusals(tmp_path, round5_files, args, needles):
    """Round 5 (issue 40): the attempts on the new surfaces that were refused as promised, kept: one
    line naming the field and what was expected, exit 2, nothing written."""
    f = {k: str(v) for k, v in round5_files.items()}
    argv = [f.get(a, a) for a in args]
    out = tmp_path / "o"
    if argv[0] in ("change", "analyze") or (argv[:2] == ["--max-memory", "1K"]):
        argv += ["--out", str(out)]
    elif argv[0] == "vcm":
        argv += ["--out", str(tmp_path / "v.npz")]
    elif argv[0] == "preview":
        argv += ["--out", str(tmp_path / "p.png")]
    elif argv[0] == "simulate":
        argv += ["--out", str(tmp_path / "s")]
    res = run_cli(*argv, cwd=tmp_path, timeout=120)
    expect_error(res, *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_change_of_epochs_of_other_settings_is_warned_about(tmp_path, epochs, model_file):
    """Epochs of other angular steps (H and SH) with one model for both: exit 1 "changed" without a
    word; the flicker's correlation per sample belongs to one setting.  The model's own preset is
    checked against each epoch's step too."""
    sh = write_simulation(
        simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.2, distance=4.0, seed=5)),
        tmp_path / "sh",
    )["ptx"]
    res = run_cli("change", str(epochs["e1"]), str(sh), *GIVEN, "--out", str(tmp_path / "c"))
    assert res.returncode in (0, 1), res.stderr
    line = next((ln for ln in res.stderr.splitlines() if "other angular steps" in ln), "")
    assert line.startswith("tlsnoise: warning:") and "--model M1 M2" in line, res.stderr
    # model_file is of an SH panel; epochs["e1"] an H scan
    res = run_cli(
        "change", str(epochs["e1"]), str(sh), "--model", str(model_file), "--out", str(tmp_path / "d")
    )
    assert (
        f"the model of {epochs['e1']} was estimated at preset SH; the scan's angular step says H"
        in res.stderr
    )


def test_change_checks_its_output_folder_before_any_work(tmp_path, epochs):
    """An --out that cannot be created (under /proc) was found only after the whole computation,
    and the message named the hidden staging folder (/proc/.x.tlsnoise-new.PID.TOKEN)."""
    if not Path("/proc").is_dir():
        pytest.skip("needs /proc")
    t0 = time.monotonic()
    res = run_cli("change", str(epochs["e1"]), str(epochs["e2"]), *GIVEN, "--out", "/proc/tlsnoise-x")
    line = expect_error(res, "/proc/tlsnoise-x", "field 'out'", "cannot create the output folder")
    assert "tlsnoise-new" not in line
    assert time.monotonic() - t0 < 60
