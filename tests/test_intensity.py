"""Black and white targets (extraction/intensity.py): two intensity classes, the dark fields' range
offset fitted with the plane and taken out before the noise fit; the truth from the simulator's
checkerboard (simulation/panel.py ``checker``)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tlsnoise.extraction.intensity import intensity_classes
from tlsnoise.extraction.target import extract_plane
from tlsnoise.simulation import PanelScenario, simulate_panel

CHECKER = {"checker": 0.1, "dark_range_offset": 5e-4, "dark_noise_factor": 2.5}


def test_one_class_targets_are_left_as_they_are():
    """A uniform grey target and a yawed Lambertian one (intensity smooth with incidence) are one
    class: no offset, no change to the misclosures."""
    for sc in (
        PanelScenario(width=0.3, height=0.3, distance=5.0, seed=1),
        PanelScenario(
            width=1.0, height=0.5, distance=5.0, yaw=math.radians(60), seed=1, intensity_lambertian=True
        ),
    ):
        pl = extract_plane(simulate_panel(sc).scan)
        assert pl.systematics is None
        assert intensity_classes(pl.misclosures.intensity, pl.misclosures.cols, pl.misclosures.rows) is None


def test_the_classes_and_their_boundaries_on_a_checkerboard():
    sim = simulate_panel(PanelScenario(width=0.5, height=0.5, distance=10.0, seed=0, **CHECKER))
    s = sim.scan
    col, row = np.nonzero(s.valid)
    dark, boundary, thr = intensity_classes(s.intensity[col, row], col, row)
    assert 0.43 * 0.15 < thr < 0.43
    np.testing.assert_array_equal(dark, s.intensity[col, row] < 0.2)
    # a boundary point has a 4-neighbour of the other class: 2 rows of cells along every field edge
    n_edges = 2 * 4  # 4 inner edges across and 4 along a 0.5 m panel of 0.1 m fields
    per_edge = np.sqrt(col.size)  # cells along one edge
    assert boundary.sum() == pytest.approx(2 * n_edges * per_edge, rel=0.05)


def test_the_dark_fields_offset_is_recovered_within_its_standard_error():
    """Eight seeds of a 0.5 m checkerboard at 10 m (0.1 m fields, dark fields 2.5x the range noise
    and 0.5 mm farther): each estimate within 3.5 SE of the truth, the mean z within 3 / sqrt(8), and
    the SD of the estimates within the sampling range of the mean SE (chi-square, 7 dof, 0.1 %)."""
    from scipy.stats import chi2

    v, se = [], []
    for seed in range(8):
        pl = extract_plane(
            simulate_panel(PanelScenario(width=0.5, height=0.5, distance=10.0, seed=seed, **CHECKER)).scan
        )
        off = pl.systematics["intensity_offset"]
        v.append(off["value"])
        se.append(off["se"])
        assert off["noise_ratio"] == pytest.approx(2.5, rel=0.1)
    v, se = np.array(v), np.array(se)
    z = (v - 5e-4) / se
    assert np.all(np.abs(z) < 3.5), z
    assert abs(z.mean()) < 3 / math.sqrt(8), z
    ratio = np.var(v, ddof=1) / np.mean(se) ** 2
    assert chi2.ppf(0.001, 7) / 7 < ratio < chi2.ppf(0.999, 7) / 7, ratio


def test_a_checkerboard_written_as_an_ascii_export_gives_its_offset(tmp_path):
    """The issue's case: a black/white checkerboard (0.1 m fields, dark fields 2.5x the noise and
    +0.5 mm in range) written as Z+F exports it, read as it is: the offset within 3 SE of 0.5 mm in
    result.json's ``systematics.intensity_offset``, and the range noise of the bright fields within
    3 SE of 0.3 mm (the offset taken out, the fields do not become flicker)."""
    from conftest import run_cli
    from tlsnoise.simulation import write_simulation

    sim = simulate_panel(PanelScenario(width=0.5, height=0.5, distance=10.0, seed=3, **CHECKER))
    paths = write_simulation(sim, tmp_path / "chk", ascii_step=1e-4)
    r = run_cli("analyze", str(paths["ascii"]), "--out", "res", "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "dark and bright fields: the dark ones +0.5" in r.stdout
    doc = json.loads((tmp_path / "res" / "result.json").read_text())
    off = doc["systematics"]["intensity_offset"]
    assert abs(off["value"] - 5e-4) < 3 * off["se"], off
    rng = doc["sources"]["sources"]["r"]
    assert rng["identified"]["sigma"]
    assert abs(rng["sigma"] - 3e-4) < 3 * rng["se"]["sigma"], rng


def test_a_disc_of_outliers_of_another_intensity_is_not_a_field():
    """The simulator's outliers (a disc 5-30 mm off the plane, intensity 1.0 against 0.43) form an
    intensity class of 8 % of the points: not a field of the target (their scale 60x the panel's),
    so they are cut as outliers and no offset is fitted (as without intensities)."""
    from tlsnoise.extraction.target import Points

    sim = simulate_panel(PanelScenario(preset="SH", width=0.2, height=0.3, outlier_radius=0.04, seed=7))
    with_i = extract_plane(sim.scan)
    assert with_i.systematics is None
    s = sim.scan
    col, row = np.nonzero(s.valid)
    n_out = int(sim.outlier[col, row].sum())
    mc = with_i.misclosures
    assert mc.cols.size <= col.size - 0.9 * n_out  # the disc's points are not kept for the noise
    bare = Points(s.shape, col.astype(np.int32), row.astype(np.int32), s.xyz[col, row])
    from tlsnoise.extraction.target import fit_points

    np.testing.assert_array_equal(fit_points(bare).misclosures.w, mc.w)
