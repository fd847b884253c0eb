from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_cli, shared_file
from tlsnoise.errors import TlsnoiseError
from tlsnoise.io import read_scans

pye57 = pytest.importorskip("pye57")


def test_pump_grid():
    (scan,) = read_scans(shared_file("pumpAVisualReferenceImage.e57"))
    assert scan.shape == (345, 1074)  # (columns = lines, rows)
    assert scan.n_valid == 155_201
    assert scan.meta.structured
    assert scan.rgb is not None
    # columns are vertical scanning lines: the horizontal angle is constant along a column and the
    # vertical angle changes monotonically with the row index
    lam_spread = np.nanstd(
        np.unwrap(np.where(scan.valid, scan.lam, 0.0), axis=1) * np.where(scan.valid, 1.0, np.nan),
        axis=1,
    )
    v_step, h_step = scan.angular_steps()
    phi_span = np.nanmax(scan.phi, axis=1) - np.nanmin(scan.phi, axis=1)
    assert np.nanmax(lam_spread / phi_span) < 0.05
    # and the lines are ordered in azimuth, one horizontal step apart
    dlam = np.diff(np.unwrap(np.nanmedian(scan.lam, axis=1)))
    assert np.all(dlam * np.sign(np.median(dlam)) > 0)
    assert np.median(np.abs(dlam)) == pytest.approx(h_step, rel=0.05)
    dphi = np.diff(scan.phi, axis=1)
    dphi = dphi[np.isfinite(dphi)]
    frac_decreasing = np.mean(dphi < 0)
    assert frac_decreasing > 0.99  # row index grows with elevation: phi (from zenith) decreases
    assert np.degrees(v_step) == pytest.approx(0.0675, abs=0.001)
    assert np.degrees(h_step) == pytest.approx(0.25, abs=0.01)
    r = scan.r[scan.valid]
    assert r.min() == pytest.approx(1.98, abs=0.01) and r.max() == pytest.approx(5.43, abs=0.01)


def test_pump_points_match_pye57():
    path = shared_file("pumpAVisualReferenceImage.e57")
    (scan,) = read_scans(path)
    raw = pye57.E57(str(path)).read_scan_raw(0)
    col, row = raw["columnIndex"].astype(int), raw["rowIndex"].astype(int)
    np.testing.assert_array_equal(scan.xyz[col, row, 0], raw["cartesianX"])
    np.testing.assert_array_equal(scan.xyz[col, row, 2], raw["cartesianZ"])


def test_tiny_spherical():
    path = shared_file("tiny_spherical.e57")
    (scan,) = read_scans(path)
    raw = pye57.E57(str(path)).read_scan_raw(0)
    assert scan.n_cols * scan.n_rows == 360
    valid = raw["sphericalInvalidState"] == 0
    assert scan.n_valid == int(valid.sum())
    assert not scan.meta.structured and "lost" in scan.meta.notes[0]
    np.testing.assert_allclose(scan.r[0][valid], raw["sphericalRange"][valid], rtol=1e-12)
    # elevation from the horizontal plane -> phi from the zenith
    el, az = raw["sphericalElevation"][valid], raw["sphericalAzimuth"][valid]
    expect = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    np.testing.assert_allclose(scan.xyz[0][valid], expect, atol=1e-12)
    front = el < np.pi / 2
    np.testing.assert_allclose(scan.phi[0][valid][front], np.pi / 2 - el[front], atol=1e-12)


def test_require_grid_error():
    from tlsnoise.io.e57 import read_e57

    with pytest.raises(TlsnoiseError, match="no structured grid"):
        read_e57(shared_file("tiny_spherical.e57"), require_grid=True)


def test_not_an_e57(tmp_path):
    p = tmp_path / "x.e57"
    p.write_bytes(b"this is not an e57 file at all" * 10)
    with pytest.raises(TlsnoiseError, match="not a readable E57"):
        read_scans(p)


@pytest.mark.slow
def test_preview_and_info_help_choose_the_floor(tmp_path):
    """From the real scan to a region with preview/info alone: the largest candidate is the floor,
    and its flags give an analysis that runs."""
    path = shared_file("pumpAVisualReferenceImage.e57")
    res = run_cli("preview", str(path), "--out", str(tmp_path / "p.png"), "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert (tmp_path / "p.png").stat().st_size > 20_000
    floor = d["candidates"][0]
    assert abs(floor["normal"][2]) > 0.99 and floor["n_points"] > 15_000  # the horizontal floor
    out = run_cli(
        "analyze",
        str(path),
        "--out",
        str(tmp_path / "o"),
        *floor["flags"].split(),
        "--sigma-range",
        "1",
        "--quiet",
        "--no-report",
    )
    assert out.returncode == 0, out.stderr
    assert "residual series from" in out.stdout and "sigma0" in out.stdout
    # the floor's lines miss samples (drop-outs of the real scan): kept as gaps inside the series
    # (--gaps keep), 94 of its 143 lines hold a series of 128 samples; cut at every gap, 57 do, and
    # that is said with the remedy
    series = json.loads((tmp_path / "o" / "result.json").read_text())["series"]
    assert series["policy"] == "keep" and series["n_segments_with_gaps"] > 50 and series["n_missing"] > 300
    assert series["n_lines_used"] >= 90 and "warning: only" not in out.stdout
    split = run_cli(
        "analyze", str(path), "--out", str(tmp_path / "s"), *floor["flags"].split(), "--sigma-range", "1",
        "--gaps", "split", "--min-length", "128", "--quiet", "--no-report",
    )  # fmt: skip
    assert split.returncode == 0, split.stderr
    assert "warning: only 57 of the 143 lines" in split.stdout
    # the shortest series chosen from the data (the default): shorter series keep the lines
    auto = run_cli(
        "analyze", str(path), "--out", str(tmp_path / "a"), *floor["flags"].split(), "--sigma-range", "1",
        "--gaps", "split", "--quiet", "--no-report",
    )  # fmt: skip
    assert auto.returncode == 0, auto.stderr
    ser = json.loads((tmp_path / "a" / "result.json").read_text())["series"]
    assert ser["min_length"] in (32, 64) and ser["n_lines_used"] > 57, ser
    info = run_cli("info", str(path))
    assert "extent: x -2.904 .. 1.722" in info.stdout and "angles: phi 62.441 .. 134.979" in info.stdout
    # the region is outlined when region options are given; a wrong suffix is refused before work
    assert run_cli("preview", str(path), "--out", str(tmp_path / "q.png"), "--cols", "0:128").returncode == 0
    bad = run_cli("preview", str(path), "--out", str(tmp_path / "q.jpg"))
    assert bad.returncode == 2 and ".png" in bad.stderr


@pytest.mark.slow
def test_model_of_the_real_floor_is_usable(tmp_path):
    """The floor (a horizontal target below the scanner) does not let the angle noise into the
    misclosures: the model says so, holds the prior for them, and vcm accepts it.  (The residual
    series' phi/lam cross statistics, r_c = 1 here, stay in residual_cross and are not used.)"""
    path = shared_file("pumpAVisualReferenceImage.e57")
    out = tmp_path / "floor"
    res = run_cli(
        "analyze",
        str(path),
        "--out",
        str(out),
        "--cols",
        "0:128",
        "--box=-10:10,-10:10,-1.95:-1.75",
        "--sigma-range",
        "1",
        "--quiet",
        "--no-report",
    )
    assert res.returncode == 0, res.stderr
    model = json.loads((out / "model.json").read_text())
    n = json.loads((out / "result.json").read_text())["series"]["length_max"]
    for c in ("phi", "lam"):
        assert model["sources"][c]["identified"]["sigma"] is False
        assert model["sources"][c]["origin"]["sigma"] == "prior"
    assert any("not identified" in note for note in model["notes"])
    assert model["cross"] is None and model["residual_cross"]["r_c"] > 0.9
    r = run_cli("vcm", str(out / "model.json"), "--n", str(n), "--out", str(tmp_path / "v.npz"))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("row0_at_zenith", [True, False])
def test_preview_draws_up_up(row0_at_zenith):
    """Whichever way a file orders the rows, the rows nearest the zenith (small phi) are drawn at the
    top of the preview (the issue: the real pump scan showed its floor at the top)."""
    from tlsnoise.extraction.roi import RegionOverview
    from tlsnoise.report.figures import preview_figure

    n_cols, n_rows = 6, 10
    phi = np.linspace(0.6, 2.2, n_rows)  # from the zenith [rad]
    if not row0_at_zenith:
        phi = phi[::-1]
    ov = RegionOverview(
        image=np.ones((n_cols, n_rows)),
        quantity="range",
        lam_of_col=np.linspace(0, 0.1, n_cols),
        phi_of_row=phi,
        region=None,
        candidates=[],
    )
    ax = preview_figure(ov).axes[0]
    to_screen = ax.transData.transform
    y_of = {r: to_screen((0.0, r))[1] for r in (0, n_rows - 1)}  # display y grows upwards
    top_row = 0 if row0_at_zenith else n_rows - 1
    bottom_row = n_rows - 1 - top_row
    assert y_of[top_row] > y_of[bottom_row]
