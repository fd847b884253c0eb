"""ASCII exports as scanners write them (io/ascii.py) and the grid rebuilt from the point order
(io/grid.py): the truth is a simulated scan's own grid, written out without indices."""

from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.geometry.polar import cartesian_to_polar
from tlsnoise.io import read_scans
from tlsnoise.io.ascii import parse_columns, rounding_step
from tlsnoise.io.grid import rebuild_grid
from tlsnoise.simulation import PanelScenario, simulate_panel


def _stream(sc: PanelScenario, q: float | None = None, drop: float = 0.0, seed: int = 0):
    """A simulated scan's valid points in scan order (line after line), optionally rounded to ``q``
    and with a share ``drop`` of them left out: (points, true line, true row, intensity)."""
    s = simulate_panel(sc).scan
    col, row = np.nonzero(s.valid)
    if drop:
        keep = np.random.default_rng(seed).random(col.size) >= drop
        col, row = col[keep], row[keep]
    xyz = s.xyz[col, row]
    if q is not None:
        xyz = np.round(xyz / q) * q
    return xyz, col, row, s.intensity[col, row]


def _same_grid(g, col, row) -> tuple[int, int]:
    """How many distinct line and row shifts map the rebuilt grid onto the truth (1 and 1 when the
    grid is the truth's up to where it starts)."""
    ok = g.placed
    return np.unique((g.line - col)[ok]).size, np.unique((g.row - row)[ok]).size


@pytest.mark.parametrize(
    ("preset", "distance", "q", "drop"),
    [
        ("SH", 5.0, 1e-4, 0.03),  # 0.1 mm rounding, 3 % of the points missing
        ("SH", 19.6, 2.5e-4, 0.0),  # the Z+F exports: 0.25 mm at 20 m
        ("SH", 3.6, 2.5e-4, 0.03),
        (None, 10.0, None, 0.0),  # the default preset, full precision
    ],
)
def test_the_grid_rebuilt_from_the_point_order_is_the_scanners(preset, distance, q, drop):
    kw = {"preset": preset} if preset else {}
    xyz, col, row, _ = _stream(PanelScenario(width=0.5, height=0.5, distance=distance, seed=1, **kw), q, drop)
    _, phi, lam = cartesian_to_polar(xyz)
    g = rebuild_grid(phi, lam)
    assert g.unplaced == 0
    assert _same_grid(g, col, row) == (1, 1)
    assert g.n_lines == col.max() - col.min() + 1 and g.n_rows == row.max() - row.min() + 1


def test_a_fine_resolution_whose_encoder_noise_is_a_good_part_of_a_step():
    """EH at 10 m: the angles' noise (2 arcsec, flicker-dominated) is 0.12 of the 0.0046 deg step and
    whole lines wander by up to 0.3 step; with 0.1 mm rounding and 3 % missing points the lines and
    rows stay the scanner's, a handful of points (noise beyond half a step) are not placed."""
    xyz, col, row, _ = _stream(
        PanelScenario(width=0.5, height=0.5, distance=10.0, seed=1, preset="EH"), 1e-4, 0.03
    )
    _, phi, lam = cartesian_to_polar(xyz)
    g = rebuild_grid(phi, lam)
    assert g.n_lines == col.max() - col.min() + 1
    n_lines, _ = _same_grid(g, col, row)
    assert n_lines == 1
    wrong_row = np.sum(g.placed & ((g.row - row) != np.median((g.row - row)[g.placed])))
    assert g.unplaced + wrong_row < 1e-4 * col.size, (g.unplaced, wrong_row)


def test_a_missing_line_leaves_an_empty_column_and_time_stamps_split_lines():
    xyz, col, row, _ = _stream(PanelScenario(width=0.3, height=0.3, distance=5.0, seed=2))
    keep = col != col.min() + 10
    _, phi, lam = cartesian_to_polar(xyz[keep])
    g = rebuild_grid(phi, lam)
    assert _same_grid(g, col[keep], row[keep]) == (1, 1)
    assert "1 empty column(s)" in g.notes[0]
    # two lines of a target whose elevation ranges do not overlap: no fall-back of the vertical angle,
    # the horizontal step alone starts the new line
    a = (col == col.min()) & (row < row.min() + 20)
    b = (col == col.min() + 1) & (row > row.min() + 30)
    sel = a | b
    _, phi, lam = cartesian_to_polar(xyz[sel])
    g = rebuild_grid(phi, lam)
    assert g.n_lines == 2 and _same_grid(g, col[sel], row[sel]) == (1, 1)


def _write(path, header, rows, fmt="{:.4f}", sep=" "):
    with open(path, "w", encoding="ascii") as fh:
        if header:
            fh.write(header + "\n")
        for r in rows:
            fh.write(sep.join(fmt.format(v) if isinstance(v, float) else str(v) for v in r) + "\n")


def test_a_zf_export_is_read_as_it_is(tmp_path):
    """Z+F LaserControl's ASCII export: '//X Y Z R G B Intensity', points in scan order, no indices,
    0.1 mm: read without conversion, R is red (beside X Y Z), the intensity kept, the grid the
    scanner's, the rounding named."""
    xyz, col, row, inten = _stream(PanelScenario(width=0.3, height=0.3, distance=19.6, seed=1), 1e-4)
    p = tmp_path / "T2.1.txt"
    _write(
        p, "//X Y Z R G B Intensity", [(*x, 200, 100, 50, float(i)) for x, i in zip(xyz, inten, strict=True)]
    )
    (scan,) = read_scans(p)
    assert scan.meta.line_structure == "reconstructed" and not scan.meta.structured
    assert scan.n_valid == xyz.shape[0]
    c, r = np.nonzero(scan.valid)
    order = np.lexsort((r, c))
    np.testing.assert_allclose(scan.xyz[c[order], r[order]], xyz, atol=1e-12)  # scan order kept
    assert np.all(scan.rgb[c, r] == [200, 100, 50])
    np.testing.assert_allclose(scan.intensity[c[order], r[order]], np.round(inten, 4), atol=1e-9)
    notes = " ".join(scan.meta.notes)
    assert "coordinates rounded to 0.1 mm" in notes and "0 point(s) could not be placed" in notes
    assert scan.shape == (col.max() - col.min() + 1, row.max() - row.min() + 1)


@pytest.mark.parametrize(
    ("suffix", "header", "width", "sep"),
    [
        (".asc", None, 3, " "),  # x y z
        (".xyz", None, 4, "\t"),  # x y z intensity
        (".txt", "//X,Y,Z,Intensity", 4, ","),  # CloudCompare
        (".csv", "x;y;z;scalar_Intensity", 4, ";"),
        (".txt", "# X Y Z Reflectance", 4, " "),
    ],
)
def test_headers_separators_and_extensions(tmp_path, suffix, header, width, sep):
    xyz, _, _, inten = _stream(PanelScenario(width=0.2, height=0.2, distance=5.0, seed=3))
    p = tmp_path / f"scan{suffix}"
    _write(p, header, [(*x, float(i))[:width] for x, i in zip(xyz, inten, strict=True)], "{:.6f}", sep)
    (scan,) = read_scans(p)
    assert scan.n_valid == xyz.shape[0]
    if width == 4:
        assert np.isfinite(scan.intensity[scan.valid]).all()


def test_pts_count_lines_make_one_scan_per_block(tmp_path):
    """Leica PTS: a count line before each scan's 'x y z intensity r g b' records."""
    a = _stream(PanelScenario(width=0.2, height=0.2, distance=5.0, seed=4))
    b = _stream(PanelScenario(width=0.3, height=0.2, distance=8.0, seed=5))
    p = tmp_path / "two.pts"
    with open(p, "w", encoding="ascii") as fh:
        for xyz, _, _, inten in (a, b):
            fh.write(f"{xyz.shape[0]}\n")
            for x, i in zip(xyz, inten, strict=True):
                fh.write(f"{x[0]:.5f} {x[1]:.5f} {x[2]:.5f} {int(i * 2000) - 1000} 10 20 30\n")
    s1, s2 = read_scans(p)
    assert (s1.n_valid, s2.n_valid) == (a[0].shape[0], b[0].shape[0])
    assert s2.meta.index == 1 and np.all(s2.rgb[s2.valid] == [10, 20, 30])


def test_columns_mapping_and_refusals_that_name_the_remedy(tmp_path):
    xyz, *_ = _stream(PanelScenario(width=0.2, height=0.2, distance=5.0, seed=3))
    p = tmp_path / "five.txt"
    _write(p, None, [(9.0, *x, 1.0) for x in xyz], "{:.6f}")  # an id column first, a flag last
    with pytest.raises(TlsnoiseError, match="5 columns without a header: name them with --columns") as ei:
        read_scans(p)
    assert str(p) in str(ei.value)
    (scan,) = read_scans(p, columns="_,x,y,z,_")
    assert scan.n_valid == xyz.shape[0]
    assert parse_columns("_, X, Y, Z, int") == ["_", "x", "y", "z", "intensity"]
    with pytest.raises(TlsnoiseError, match="column 2 is named 'q'"):
        parse_columns("x,q,y,z")
    with pytest.raises(TlsnoiseError, match="named twice"):
        parse_columns("x,y,z,x")
    with pytest.raises(TlsnoiseError, match="hold no coordinates"):
        parse_columns("x,y,intensity")
    with pytest.raises(TlsnoiseError, match=r"4 column names .* records of 5 fields"):
        read_scans(p, columns="x,y,z,_")
    q = tmp_path / "bad.asc"
    _write(q, "//X Y Z Foo", [(*x, 1.0) for x in xyz[:10]])
    with pytest.raises(TlsnoiseError, match=r"header column 4 is .Foo.*--columns") as ei:
        read_scans(q)
    assert ei.value.line == 1
    r = tmp_path / "ragged.asc"
    _write(r, None, [(*x,) for x in xyz[:10]] + [(1.0, 2.0)])
    with pytest.raises(TlsnoiseError, match="malformed record: expected 3 numbers") as ei:
        read_scans(r)
    assert ei.value.line == 11
    with pytest.raises(TlsnoiseError, match="names the columns of an ASCII export"):
        read_scans(tmp_path / "five.txt", format="npz", columns="x,y,z")


def test_rounding_step_is_the_coarsest_step_all_coordinates_fit():
    rng = np.random.default_rng(0)
    v = rng.uniform(-20, 20, (1000, 3))
    for q in (1e-3, 2.5e-4, 1e-4, 1e-5):
        assert rounding_step(np.round(v / q) * q) == q
    assert rounding_step(v) is None


def test_an_ascii_export_gives_the_numbers_of_the_scan_it_came_from(tmp_path):
    """The same simulated target as its PTX and as ASCII exports without indices: at full precision
    the rebuilt grid is the scanner's and the range noise is the same to 1 % of its standard error;
    rounded to 0.1 mm (as Z+F writes), the rounding adds (0.029 mm)^2 to the coordinates' variance,
    0.46 % of sigma_r = 0.3 mm (0.26 of its SE here), and the estimate moves by about that."""
    import tlsnoise
    from tlsnoise.simulation import write_simulation

    sim = simulate_panel(PanelScenario(width=0.5, height=0.5, distance=10.0, seed=7))
    ptx = write_simulation(sim, tmp_path / "panel")["ptx"]
    s = sim.scan
    c, r = np.nonzero(s.valid)
    rows = [(*x, float(i)) for x, i in zip(s.xyz[c, r], s.intensity[c, r], strict=True)]
    _write(tmp_path / "full.txt", "//X Y Z Intensity", rows, "{:.10f}")
    _write(tmp_path / "zf.txt", "//X Y Z Intensity", rows, "{:.4f}")
    ra = tlsnoise.analyze(ptx, preset="SH").sources["r"]
    rb = tlsnoise.analyze(tmp_path / "full.txt", preset="SH").sources["r"]
    rc = tlsnoise.analyze(tmp_path / "zf.txt", preset="SH").sources["r"]
    se = ra.se["sigma"]
    assert ra.identified["sigma"] and rb.identified["sigma"] and rc.identified["sigma"]
    assert abs(ra.sigma - rb.sigma) < 0.01 * se, (ra.sigma, rb.sigma, se)
    inflation = np.sqrt(ra.sigma**2 + 1e-8 / 12) - ra.sigma  # q = 0.1 mm
    assert 0 < rc.sigma - ra.sigma < inflation + 0.2 * se, (ra.sigma, rc.sigma, inflation, se)


def test_a_static_las_with_rounded_coordinates_loses_no_point(tmp_path):
    """A LAS of a static scan stored in 0.1 mm steps (as exporters write it), time-stamped at the
    scanner's rate: every point keeps its cell (the rows count steps; rounding to the nearest angle
    dropped 1,193 points of a real export), and the lines fit in the line period the time gives."""
    laspy = pytest.importorskip("laspy")
    import tlsnoise

    sim = simulate_panel(PanelScenario(width=0.5, height=0.5, distance=20.0, seed=8))
    s = sim.scan
    col, row = np.nonzero(s.valid)
    f_laser, per_line = 273438.0, 273438.0 / 14.0  # SH: samples of one mirror revolution
    t = (col * per_line + row) / f_laser
    hdr = laspy.LasHeader(point_format=1, version="1.4")
    hdr.scales = np.array([1e-4, 1e-4, 1e-4])
    hdr.offsets = np.zeros(3)
    las = laspy.LasData(hdr)
    pts = s.xyz[col, row]
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    las.gps_time = t
    p = tmp_path / "static.las"
    las.write(str(p))
    (scan,) = read_scans(p)
    assert scan.n_valid == col.size
    g = scan.valid
    assert g.shape == (col.max() - col.min() + 1, row.max() - row.min() + 1)
    assert "0 point(s) could not be placed" in " ".join(scan.meta.notes)
    assert "stored in steps of 0.1 mm" in " ".join(scan.meta.notes)
    res = tlsnoise.analyze(p, preset="SH")
    assert res.sources is not None and res.sources["r"].identified["sigma"]


def test_the_readme_ascii_example_prints_what_the_readme_shows(tmp_path):
    """README's ASCII-export commands, run as written: the lines shown (the README elides some with
    '...') printed as shown, numbers within 0.1 % (another machine's last digits)."""
    import re
    import shlex

    from conftest import ROOT, run_cli

    text = (ROOT / "README.md").read_text()
    part = text[text.index("**Your scanner's ASCII export**") :]
    blocks = re.findall(r"```(?:bash)?\n(.*?)```", part, re.S)[:2]
    commands = [ln for ln in blocks[0].splitlines() if ln.startswith("tlsnoise ")]
    shown = [ln for ln in blocks[1].rstrip("\n").splitlines() if ln.strip() != "..."]
    assert [c.split()[1] for c in commands] == ["simulate", "info"]
    for c in commands:
        r = run_cli(*shlex.split(c)[1:], cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    printed = r.stdout.rstrip("\n").splitlines()
    number = re.compile(r"[-+]?\d+(?:\.\d+)?")
    for b in shown:
        match = [a for a in printed if number.sub("#", a) == number.sub("#", b)]
        assert match, (b, printed)
        for x, y in zip(number.findall(match[0]), number.findall(b), strict=True):
            assert abs(float(x) - float(y)) <= 1e-3 * abs(float(y)) + 1e-9, (match[0], b)
