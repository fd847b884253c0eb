from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.io import read_scans
from tlsnoise.io.text import write_text
from tlsnoise.simulation import ChannelNoise, PanelScenario, simulate_panel


def small_sim(seed: int = 0):
    sc = PanelScenario(preset="H", width=0.3, height=0.3, distance=5.0, seed=seed)
    return simulate_panel(sc)


def write_las(path, scan, point_format=1, shuffle=True):
    laspy = pytest.importorskip("laspy")
    col, row = np.nonzero(scan.valid)
    pts = scan.xyz[col, row]
    t = (col * 1000 + row) / 136719.0  # line after line, row = time
    hdr = laspy.LasHeader(point_format=point_format, version="1.4")
    hdr.scales = np.array([1e-6, 1e-6, 1e-6])
    hdr.offsets = np.zeros(3)
    las = laspy.LasData(hdr)
    order = np.random.default_rng(1).permutation(len(t)) if shuffle else np.arange(len(t))
    las.x, las.y, las.z = pts[order, 0], pts[order, 1], pts[order, 2]
    if "gps_time" in las.point_format.dimension_names:
        las.gps_time = t[order]
    las.write(str(path))
    return col, row


def test_las_lines_from_gps_time(tmp_path):
    sim = small_sim()
    p = tmp_path / "s.las"
    col, _row = write_las(p, sim.scan)
    (scan,) = read_scans(p)
    used = np.unique(col)
    assert scan.n_cols == used.size
    assert scan.n_valid == col.size
    per_line = np.bincount(np.searchsorted(used, col))
    np.testing.assert_array_equal(scan.valid.sum(axis=1), per_line)
    # time runs with the row index inside every line
    ts = scan.meta.time_stamps
    d = np.diff(np.where(scan.valid, ts, np.nan), axis=1)
    assert np.nanmin(d) > 0


def test_las_without_gps_time(tmp_path):
    sim = small_sim()
    p = tmp_path / "s.las"
    write_las(p, sim.scan, point_format=0)
    with pytest.raises(TlsnoiseError, match="gps_time"):
        read_scans(p)


def test_text_round_trip(tmp_path):
    sim = small_sim(3)
    for polar in (False, True):
        p = tmp_path / f"s{polar}.csv"
        write_text(p, sim.scan, polar=polar)
        (back,) = read_scans(p)
        used = np.flatnonzero(sim.scan.valid.any(axis=1))
        np.testing.assert_array_equal(back.valid, sim.scan.valid[used][:, : back.n_rows])
        np.testing.assert_allclose(
            back.xyz[back.valid], sim.scan.xyz[used][:, : back.n_rows][back.valid], atol=1e-8
        )


def test_npz_polar(tmp_path):
    p = tmp_path / "s.npz"
    np.savez(
        p,
        line=[0, 0, 1],
        row=[0, 1, 0],
        r=[5.0, 5.0, 5.0],
        phi=[1.5, 1.5003, 1.5],
        lam=[0.0, 0.0, 3e-4],
    )
    (scan,) = read_scans(p)
    assert scan.shape == (2, 2) and scan.n_valid == 3
    np.testing.assert_allclose(scan.r[scan.valid], 5.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("line,row,x,y\n0,0,1,2\n", "expected columns x,y,z or r,phi,lam"),
        ("row,x,y,z\n0,1,2,3\n", "missing column 'line'"),
        ("line,row,x,y,z\n0,0,1,2,nan\n", "non-finite"),
        ("line,row,x,y,z\n0,0.5,1,2,3\n", "expected integer indices"),
        ("line,row,x,y,z\n0,0,1,2,3\n0,0,1,2,3\n", "share one"),
        ("1,2,3,4,5\n", "5 columns without a header: name them with --columns"),
        ("line,row,x,y,z\n0,0,a,2,3\n", "malformed record"),
    ],
)
def test_text_errors(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(TlsnoiseError, match=match) as ei:
        read_scans(p)
    assert str(p) in str(ei.value)


def test_channel_noise_validation():
    with pytest.raises(TlsnoiseError, match="R must lie"):
        simulate_panel(
            PanelScenario(
                noise={
                    "r": ChannelNoise(1e-4, 1.5),
                    "phi": ChannelNoise(1e-5),
                    "lam": ChannelNoise(1e-5),
                }
            )
        )
