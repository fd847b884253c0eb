"""Streaming analyze: a PTX file read in column blocks gives the numbers of the in-memory pipeline."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import RTOL, max_difference
from tlsnoise.errors import TlsnoiseError
from tlsnoise.extraction.roi import Region, criteria_mask, region_mask
from tlsnoise.extraction.target import Points
from tlsnoise.io import read_scan
from tlsnoise.pipeline.analysis import analyze_file
from tlsnoise.pipeline.stream import stream_points
from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation


@pytest.fixture(scope="module")
def ptx(tmp_path_factory):
    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, outlier_radius=0.04, seed=7))
    return write_simulation(sim, tmp_path_factory.mktemp("stream") / "s")["ptx"]


def _diff(x, y, path=""):
    """Every leaf where two JSON-like documents differ (NaN equals NaN)."""
    out = []
    if isinstance(x, dict):
        assert set(x) == set(y), path
        for k in x:
            out += _diff(x[k], y[k], f"{path}/{k}")
    elif isinstance(x, list):
        assert len(x) == len(y), path
        for i, (u, v) in enumerate(zip(x, y, strict=True)):
            out += _diff(u, v, f"{path}[{i}]")
    elif x != y and not (isinstance(x, float) and x != x and y != y):
        out.append((path, x, y))
    return out


@pytest.mark.parametrize(
    "region", [None, Region(cols=(3, 150), box=((-10.0, 10.0), (-10.0, 10.0), (-10.0, 10.0)))]
)
def test_streamed_equals_in_memory(ptx, region):
    """Streamed and read whole: the same texts, flags and counts, the numbers to RTOL (bit for bit
    in most runs; conftest.py says why not in all)."""
    a = analyze_file(ptx, region=region, stream=True).to_dict()
    b = analyze_file(ptx, region=region, stream=False).to_dict()
    assert [d for d in _diff(a, b) if not (isinstance(d[1], float) and isinstance(d[2], float))] == []
    assert max_difference(a, b) <= RTOL
    assert a["plane"]["n_points"] > 10_000


def test_stream_points_match_the_grid(ptx):
    scan = read_scan(ptx)
    region = Region(cols=(5, 90), rows=(10, 200))
    ref = Points.from_mask(scan, region_mask(scan, region))
    for chunk in (1, 7, 256):
        pts, info, meta = stream_points(ptx, 0, region, chunk=chunk)
        np.testing.assert_array_equal(pts.cols, ref.cols)
        np.testing.assert_array_equal(pts.rows, ref.rows)
        np.testing.assert_array_equal(pts.xyz, ref.xyz)
        assert pts.shape == scan.shape and info["n_valid"] == scan.n_valid and meta.format == "ptx"
    # a block of columns starting at column 40 sees the global column window
    block = scan.subset(cols=slice(40, 60))
    m = criteria_mask(block, Region(cols=(50, 100)), col0=40)
    assert not m[:10].any() and m[10:].sum() == block.valid[10:].sum()


def test_stream_errors(ptx):
    with pytest.raises(TlsnoiseError, match="scan index 2 out of range"):
        stream_points(ptx, 2)
    with pytest.raises(TlsnoiseError, match="holds no valid point"):
        stream_points(ptx, 0, Region(box=((50.0, 60.0), (0.0, 1.0), (0.0, 1.0))))
    with pytest.raises(TlsnoiseError, match="cannot be streamed"):
        stream_points(ptx, 0, Region(auto_plane=True))


def assert_summaries_agree(a: dict, b: dict) -> None:
    """Two scan summaries: the same keys, texts, counts and flags; their floats to 1e-9 relative (a
    pass over several regions sums a summary's statistics over other blocks than a pass over one:
    the last bits may differ, NumPy 1.26 gave 7e-13 in ``vertical_step_rad``)."""
    assert a.keys() == b.keys()
    for k, v in b.items():
        if isinstance(v, float) or (isinstance(v, list) and v and all(isinstance(x, float) for x in v)):
            assert a[k] == pytest.approx(v, rel=1e-9, abs=0), k
        else:
            assert a[k] == v, k


def test_several_regions_in_one_pass_are_each_region_streamed_alone(ptx):
    """stream_regions (the targets of one scan read together): each region's points, summary and
    metadata equal stream_points of that region alone; a region without a point gives None."""
    from tlsnoise.pipeline.stream import stream_regions

    regions = [Region(cols=(3, 60)), None, Region(rows=(10, 40), cols=(50, 90)), Region(cols=(5000, 5001))]
    together = stream_regions(ptx, 0, regions, chunk=16)
    assert together[3] is None
    for region, got in zip(regions[:3], together[:3], strict=True):
        pts, info, meta = stream_points(ptx, 0, region, chunk=16)
        np.testing.assert_array_equal(got[0].cols, pts.cols)
        np.testing.assert_array_equal(got[0].rows, pts.rows)
        np.testing.assert_array_equal(got[0].xyz, pts.xyz)
        assert_summaries_agree(got[1], info)
        assert repr(got[2]) == repr(meta)
    with pytest.raises(TlsnoiseError):
        stream_points(ptx, 0, regions[3])
