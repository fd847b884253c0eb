"""Red-team round 6: ASCII exports, the rebuilt grid, dark/bright targets and repeats as a user (or
an awkward file) meets them; each test fails without its fix."""

from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.geometry.polar import cartesian_to_polar
from tlsnoise.io import read_scans
from tlsnoise.io.grid import rebuild_grid
from tlsnoise.simulation import PanelScenario, simulate_panel


def _stream(width: float = 0.2, height: float = 0.2, distance: float = 5.0, seed: int = 3, q: float = 1e-4):
    """A simulated scan's valid points in scan order, rounded to ``q``: (points, line, intensity)."""
    s = simulate_panel(PanelScenario(width=width, height=height, distance=distance, seed=seed)).scan
    col, row = np.nonzero(s.valid)
    return np.round(s.xyz[col, row] / q) * q, col, s.intensity[col, row]


def _write(path, header, rows):
    with open(path, "w", encoding="ascii") as fh:
        if header is not None:
            fh.write(header + "\n")
        fh.writelines(r + "\n" for r in rows)


def test_a_word_that_is_no_number_is_named_by_its_line_not_a_numpy_traceback(tmp_path):
    """NumPy >= 2.3's parser raises ValueError on a word it cannot read: the record is named."""
    p = tmp_path / "bad.txt"
    _write(p, "X Y Z", ["5 0.1 0.2", "5 0.1 abc", "5 0.1 0.3"])
    with pytest.raises(TlsnoiseError, match=r"malformed record: expected 3 numbers, got '5 0\.1 abc'") as ei:
        read_scans(p)
    assert ei.value.line == 3


def test_quoted_numbers_are_the_numbers(tmp_path):
    xyz, _, inten = _stream()
    p = tmp_path / "quoted.csv"
    rows = [",".join(f'"{v:.4f}"' for v in (*x, i)) for x, i in zip(xyz, inten, strict=True)]
    _write(p, '"X","Y","Z","Intensity"', rows)
    (scan,) = read_scans(p)
    assert scan.n_valid == xyz.shape[0]
    np.testing.assert_allclose(np.sort(scan.intensity[scan.valid]), np.sort(np.round(inten, 4)))
    _write(p, '"X","Y","Z"', ['"5","0.1",""', '"5","0.1","0.2"'])  # a quoted empty field: malformed
    with pytest.raises(TlsnoiseError, match="malformed record") as ei:
        read_scans(p)
    assert ei.value.line == 2


def test_pts_intensities_of_minus_2048_to_2047_are_shifted_to_positive(tmp_path):
    """Leica PTS writes intensities -2048 .. 2047: left negative, a dark field (all negative) fell out
    of the dark/bright classes and the intensity range model (both need log intensity) silently; on a
    0.5 mm checkerboard sigma_r went 0.30 -> 0.95 mm."""
    xyz, col, _inten = _stream()
    code = np.where(col % 20 < 10, -1800, -300)  # two fields, both negative in PTS's scale
    p = tmp_path / "scan.pts"
    _write(
        p,
        None,
        [f"{xyz.shape[0]}"]
        + [f"{x:.4f} {y:.4f} {z:.4f} {c} 1 2 3" for (x, y, z), c in zip(xyz, code, strict=True)],
    )
    (scan,) = read_scans(p)
    got = scan.intensity[scan.valid]
    assert set(np.unique(got)) == {248.0, 1748.0}
    assert any("shifted by +2048" in n for n in scan.meta.notes)
    # intensities that are not PTS's integers are left as they are
    _write(p, None, [f"{x:.4f} {y:.4f} {z:.4f} -0.5 1 2 3" for x, y, z in xyz])
    (scan,) = read_scans(p)
    assert np.all(scan.intensity[scan.valid] == -0.5)


def test_a_pts_count_line_that_does_not_fit_its_block_is_refused(tmp_path):
    """The count lines were not checked: a wrong count passed, and a stray integer line split one
    scan into two silently."""
    xyz, _, _ = _stream()
    rows = [f"{x:.4f} {y:.4f} {z:.4f} 100 1 2 3" for x, y, z in xyz]
    p = tmp_path / "scan.pts"
    _write(p, None, [str(len(rows) - 5), *rows])
    with pytest.raises(TlsnoiseError, match=f"count line says {len(rows) - 5} points, but {len(rows)}") as ei:
        read_scans(p)
    assert ei.value.line == 1
    _write(p, None, [str(len(rows)), *rows[:100], "7", *rows[100:]])  # a stray integer
    with pytest.raises(TlsnoiseError, match=f"says {len(rows)} points, but 100 records follow") as ei:
        read_scans(p)
    _write(p, None, [str(len(rows)), *rows])
    (scan,) = read_scans(p)
    assert scan.n_valid == len(rows)


def test_points_not_in_scan_order_are_refused_not_rebuilt_into_a_grid_that_drops_most(tmp_path):
    """A shuffled export made a 'grid' of thousands of lines of a few rows, 78 % of the points left
    out, said in a note only."""
    xyz, _, _ = _stream()
    p = tmp_path / "shuffled.xyz"
    perm = np.random.default_rng(0).permutation(xyz.shape[0])
    _write(p, None, [f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in xyz[perm]])
    with pytest.raises(
        TlsnoiseError, match=r"fall on grid cells already taken.*expected the points in scan order"
    ):
        read_scans(p)


@pytest.mark.parametrize("roll", [5.0, 10.0])
def test_a_tilted_scanners_lines_are_its_lines(roll):
    """A scanner rolled by a few degrees: the horizontal angle drifts along each line by a part of a
    step per point; taken for line jumps, the 0.2 m panel was cut into thousands of pieces."""
    xyz, col, _ = _stream()
    a = np.radians(roll)
    rot = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    _, phi, lam = cartesian_to_polar(np.round(xyz @ rot.T, 4))
    g = rebuild_grid(phi, lam)
    assert g.n_lines == col.max() - col.min() + 1 and g.unplaced == 0
    assert np.unique(g.line - col).size == 1  # each point on its own line


@pytest.mark.parametrize("sky", [0, 40])
def test_a_panorama_whose_lines_pass_the_zenith_keeps_one_line_per_revolution(sky):
    """A full-circle profile passes the zenith, where lam turns by 180 deg: each half was taken for a
    line of its own, the columns alternating front and back and the horizontal step printed as
    180 deg.  Now one line per revolution, rows in time order (with ``sky`` rows about the zenith
    that returned no point, too)."""
    from tlsnoise.geometry.polar import polar_to_cartesian

    st = np.radians(0.5)
    k = np.arange(-300, 300) + 0.5  # the signed index through the zenith: the far side for k > 0
    k = k[np.abs(k) > sky / 2]
    rng = np.random.default_rng(1)
    lines = [
        polar_to_cartesian(
            10 + rng.normal(0, 3e-4, k.size), np.abs(k) * st, np.where(k < 0, j * st, j * st + np.pi)
        )
        for j in range(60)
    ]
    _, phi, lam = cartesian_to_polar(np.round(np.concatenate(lines), 4))
    g = rebuild_grid(phi, lam)
    assert g.n_lines == 60 and g.unplaced == 0
    assert np.degrees(g.line_step) == pytest.approx(0.5, abs=1e-3)
    line = np.repeat(np.arange(60), k.size)
    assert np.unique(g.line - line).size == 1
    rows = g.row.reshape(60, k.size)
    assert np.all(np.diff(rows, axis=1) * np.sign(rows[0, -1] - rows[0, 0]) > 0)  # time order kept
    assert "60 line(s) pass the zenith" in g.notes[0]


def _fake_fit(sigma_r: float):
    from types import SimpleNamespace

    def src(sig):
        return SimpleNamespace(
            sigma=sig,
            R=0.5,
            H=0.9,
            se={"sigma": 0.01, "R": 0.02, "H": 0.01},
            identified={"sigma": True, "R": True, "H": True},
            origin={"H": SimpleNamespace(value="fit")},
        )

    return {"r": src(sigma_r), "phi": src(1e-5), "lam": src(1e-5)}


def test_a_repeat_whose_own_fit_fails_is_named_and_the_others_still_tested(capsys):
    """One of three repeats failing its own fit made the verdict 'no parameter identified in every
    repeat' (the failure and its reason dropped) and no test ran over the two that fitted."""
    from tlsnoise.cli.analyze import _print_repeats
    from tlsnoise.pipeline.repeats import repeat_estimates

    fits = [
        (_fake_fit(1.0), None),
        (None, "no run of at least 32 samples along a line"),
        (_fake_fit(1.01), None),
    ]
    doc = repeat_estimates(fits, ["a#0", "b#1", "c#2"])
    assert doc["tests"]["r"]["sigma"]["dof"] == 1 and doc["tests"]["r"]["sigma"]["agree"]
    assert "b#1's failed: no run of at least 32 samples" in doc["verdict"]
    assert doc["repeats"][1]["error"].startswith("no run of at least 32")
    _print_repeats(doc)  # the failed repeat has no sigma to print
    out = capsys.readouterr().out
    assert "sigma per repeat 1000 ± 10, 1010 ± 10 mm" in out.replace("1e+03", "1000")
    doc = repeat_estimates([(_fake_fit(1.0), None), (None, "too few points")], ["a#0", "b#1"])
    assert not doc["tests"] and "own fit of b#1 failed (too few points)" in doc["verdict"]


@pytest.mark.parametrize(
    "lines",
    [
        ["# Exported by CloudCompare v2.13", "//X Y Z Intensity"],
        ["// Z+F LaserControl export, 2 scans", "//X Y Z Intensity"],
        ["# Exported by CloudCompare v2.13", "X Y Z Intensity"],
        ["//X Y Z Intensity", "# units: metres"],
    ],
)
def test_a_comment_line_before_the_header_is_not_taken_for_it(tmp_path, lines):
    """'# Exported by ...' above the header was read as the header: 'header column 1 is
    'Exported', which tlsnoise does not know'."""
    xyz, _, inten = _stream()
    p = tmp_path / "scan.txt"
    _write(
        p,
        "\n".join(lines),
        [f"{x:.4f} {y:.4f} {z:.4f} {i:.4f}" for (x, y, z), i in zip(xyz, inten, strict=True)],
    )
    (scan,) = read_scans(p)
    assert scan.n_valid == xyz.shape[0] and np.isfinite(scan.intensity[scan.valid]).all()


@pytest.mark.parametrize(
    ("header", "sep"), [("X;Y;Z;Intensity", ";"), ("X\tY\tZ\tIntensity", "\t"), (None, " ")]
)
def test_decimal_commas_as_european_locales_write_them(tmp_path, header, sep):
    """'4,9997;-0,2496;0,2496;0,4300' (Excel in a German locale, as a Z+F user's CSV) was refused as
    '4 column names for records of 5 fields'; now read as the numbers."""
    xyz, _, inten = _stream()
    p = tmp_path / "scan.csv"
    rows = [sep.join(f"{v:.4f}".replace(".", ",") for v in (*x, i)) for x, i in zip(xyz, inten, strict=True)]
    _write(p, header, rows)
    (scan,) = read_scans(p)
    assert scan.n_valid == xyz.shape[0]
    c, r = np.nonzero(scan.valid)
    order = np.lexsort((r, c))
    np.testing.assert_allclose(scan.xyz[c[order], r[order]], xyz, atol=1e-9)
    np.testing.assert_allclose(scan.intensity[c[order], r[order]], np.round(inten, 4), atol=1e-9)


@pytest.mark.parametrize("flip", ["alternate", "all"])
def test_lines_scanned_the_other_way_keep_every_point(flip):
    """A swinging mirror scans its lines alternately up and down: the refined vertical step came out
    as the first-difference median (0.5 % off at 0.1 mm rounding), and over 150 rows that put ~1 %
    of the points on cells already taken (left out, in a note only).  Lines all scanned bottom-up
    are the same as top-down."""
    xyz, col, _ = _stream(width=0.25, height=0.25)
    parts = []
    for k, c in enumerate(np.unique(col)):
        sel = np.flatnonzero(col == c)
        parts.append(sel[::-1] if (flip == "all" or k % 2) else sel)
    o = np.concatenate(parts)
    _, phi, lam = cartesian_to_polar(xyz[o])
    g = rebuild_grid(phi, lam)
    assert g.unplaced == 0 and g.n_lines == col.max() - col.min() + 1
    s = simulate_panel(PanelScenario(width=0.25, height=0.25, distance=5.0, seed=3)).scan
    rows = np.nonzero(s.valid)[1][o]
    assert np.unique(g.row - rows).size == 1 or np.unique(g.row + rows).size == 1


def test_utf16_is_read_and_a_binary_file_is_named_as_one(tmp_path):
    """PowerShell's '>' writes UTF-16 (its NUL bytes made every line garbage); a binary file with a
    text extension was read as text and refused for a 'PTS count line' of its bytes."""
    xyz, _, _ = _stream()
    text = "//X Y Z\r\n" + "".join(f"{x:.4f} {y:.4f} {z:.4f}\r\n" for x, y, z in xyz)
    p = tmp_path / "ps.txt"
    p.write_bytes(text.encode("utf-16"))
    (scan,) = read_scans(p)
    assert scan.n_valid == xyz.shape[0]
    q = tmp_path / "renamed.txt"
    q.write_bytes(b"PK\x03\x04\x00\x00" + b"12\n1 2 3\n" * 10)
    with pytest.raises(TlsnoiseError, match=r"holds binary data .*expected an ASCII point export"):
        read_scans(q)


def test_a_single_row_is_refused_not_reduced_to_a_few_points():
    """One row of a scan (a horizontal profile: every line one point) kept 9 of 311 points, the rest
    'could not be placed' in a note."""
    s = simulate_panel(PanelScenario(width=0.2, height=0.2, distance=5.0, seed=3)).scan
    c, r = np.nonzero(s.valid)
    sel = r == r.min() + 50
    _, phi, lam = cartesian_to_polar(np.round(s.xyz[c[sel], r[sel]], 4))
    with pytest.raises(TlsnoiseError, match="a single row, a horizontal profile, shows no vertical step"):
        rebuild_grid(phi, lam)


def test_origin_given_for_polar_columns_is_refused_not_ignored(tmp_path):
    xyz, _, _ = _stream()
    r, phi, lam = cartesian_to_polar(xyz)
    p = tmp_path / "polar.txt"
    _write(p, "range phi lam", [f"{a:.5f} {b:.8f} {c:.8f}" for a, b, c in zip(r, phi, lam, strict=True)])
    assert read_scans(p)[0].n_valid == xyz.shape[0]
    with pytest.raises(TlsnoiseError, match="columns are polar") as ei:
        read_scans(p, origin=[1.0, 2.0, 3.0])
    assert ei.value.field == "origin"


def test_simulate_ascii_at_a_quarter_millimetre_writes_a_quarter_millimetre(tmp_path):
    """'simulate --ascii 0.25' wrote 4 decimals: the 0.25 mm multiples rounded again to 0.1 mm, and
    the reader named (and its noise floor took) a 0.1 mm rounding."""
    from tlsnoise.io.ascii import write_ascii

    scan = simulate_panel(PanelScenario(width=0.1, height=0.1, distance=5.0, seed=1)).scan
    p = tmp_path / "q.txt"
    write_ascii(p, scan, 2.5e-4)
    (back,) = read_scans(p)
    v = back.xyz[back.valid] / 2.5e-4
    np.testing.assert_allclose(v, np.rint(v), atol=1e-6)
    assert any("coordinates rounded to 0.25 mm" in n for n in back.meta.notes)


@pytest.mark.parametrize(("pitch", "roll"), [(45.0, 8.0), (70.0, 2.0), (20.0, 15.0)])
def test_a_scanner_tilted_by_tens_of_degrees_has_its_lines_and_rows(pitch, roll):
    """A scan registered into a frame whose z is not the scanner's axis (a target high up, the
    scanner tilted): its lines no longer lie at one lam, nor its rows at one phi; 1327 points were
    left out (45/8 deg), or the lines cut into 955 pieces (70/2 deg).  Now the axis that all the
    lines' planes hold is found and the angles taken about it."""
    xyz, col, _ = _stream()
    a, b = np.radians(pitch), np.radians(roll)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), np.sin(b)], [0, -np.sin(b), np.cos(b)]])
    _, phi, lam = cartesian_to_polar(np.round(xyz @ (ry @ rx).T, 4))
    g = rebuild_grid(phi, lam)
    assert g.unplaced == 0 and g.n_lines == col.max() - col.min() + 1
    assert np.unique(g.line - col).size == 1
    assert "vertical axis is tilted by" in g.notes[0]


def test_a_narrow_target_far_away_is_not_levelled_by_the_noise_of_its_planes():
    """0.3 m at 19.6 m: its 47 lines' planes fan out by 0.9 deg only, and their axis is known to
    ~0.8 deg: no tilt is claimed (the README's example prints no levelling)."""
    xyz, _, _ = _stream(width=0.3, height=0.3, distance=19.6, seed=1)
    _, phi, lam = cartesian_to_polar(xyz)
    g = rebuild_grid(phi, lam)
    assert "tilted" not in g.notes[0] and g.unplaced == 0


def test_a_large_file_with_line_and_row_columns_is_read_whole(tmp_path):
    """The header is looked for in the file's first MiB: a file with line and row columns past it is
    still read to its end."""
    n_l, n_r = 200, 300
    c, r = np.meshgrid(np.arange(n_l), np.arange(n_r), indexing="ij")
    phi, lam = np.radians(60 + 0.01 * r.ravel()), np.radians(0.01 * c.ravel())
    from tlsnoise.geometry.polar import polar_to_cartesian

    xyz = polar_to_cartesian(10.0 + 0 * phi, phi, lam)
    p = tmp_path / "grid.csv"
    _write(
        p,
        "line,row,x,y,z",
        [
            f"{a},{b},{x:.6f},{y:.6f},{z:.6f}"
            for a, b, (x, y, z) in zip(c.ravel(), r.ravel(), xyz, strict=True)
        ],
    )
    assert p.stat().st_size > 1 << 20
    (scan,) = read_scans(p)
    assert scan.shape == (n_l, n_r) and scan.n_valid == n_l * n_r


@pytest.mark.parametrize("keep", [0.5, 0.3, 0.1])
def test_a_random_subsample_in_scan_order_keeps_its_grid(keep):
    """A random subsample kept in scan order (points missing at random): the moves' median lay
    between one and two steps or at a multiple of the step, so rows were counted wrong: 763 points
    left out at 50 %, 21 % at 20 % (refused)."""
    s = simulate_panel(PanelScenario(width=0.3, height=0.3, distance=5.0, seed=3)).scan
    col, row = np.nonzero(s.valid)
    k = np.random.default_rng(0).random(col.size) < keep
    col, row = col[k], row[k]
    _, phi, lam = cartesian_to_polar(np.round(s.xyz[col, row], 4))
    g = rebuild_grid(phi, lam)
    assert g.unplaced == 0
    assert np.unique(g.line - col).size == 1 and np.unique(g.row - row).size == 1
