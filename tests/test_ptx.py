from __future__ import annotations

import numpy as np
import pytest

from tlsnoise.errors import TlsnoiseError
from tlsnoise.geometry.polar import polar_to_cartesian
from tlsnoise.io import iter_ptx_columns, read_scans, write_ptx
from tlsnoise.scan import Scan, ScanMeta


def grid_scan(n_cols: int, n_rows: int, rgb: bool = False, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    step = 3e-4
    lam = (np.arange(n_cols) - n_cols / 2) * step
    phi = np.pi / 2 + (np.arange(n_rows) - n_rows / 2) * step
    L, P = np.meshgrid(lam, phi, indexing="ij")
    r = 5.0 + rng.normal(0, 1e-3, L.shape)
    xyz = np.round(polar_to_cartesian(r, P, L), 6)
    valid = rng.random(L.shape) > 0.1
    xyz[~valid] = 0.0
    inten = np.round(rng.random(L.shape), 6)
    colours = rng.integers(0, 256, (*L.shape, 3)).astype(np.uint8) if rgb else None
    meta = ScanMeta(
        scanner_position=np.array([1.0, 2.0, 3.0]),
        transform=np.array([[1, 0, 0, 1.0], [0, 1, 0, 2.0], [0, 0, 1, 3.0], [0, 0, 0, 1]]),
    )
    return Scan(xyz, valid, inten, colours, meta)


@pytest.mark.parametrize("rgb", [False, True])
def test_round_trip_exact(tmp_path, rgb):
    scan = grid_scan(7, 11, rgb=rgb)
    p = tmp_path / "a.ptx"
    write_ptx(p, scan)
    (back,) = read_scans(p)
    assert back.shape == (7, 11)
    np.testing.assert_array_equal(back.valid, scan.valid)
    np.testing.assert_array_equal(back.xyz[back.valid], scan.xyz[scan.valid])
    np.testing.assert_array_equal(back.intensity, scan.intensity)
    np.testing.assert_array_equal(back.meta.transform, scan.meta.transform)
    np.testing.assert_array_equal(back.meta.scanner_position, [1.0, 2.0, 3.0])
    if rgb:
        np.testing.assert_array_equal(back.rgb, scan.rgb)
    else:
        assert back.rgb is None
    p2 = tmp_path / "b.ptx"
    write_ptx(p2, back)
    assert p.read_bytes() == p2.read_bytes()


def test_zero_is_no_return(tmp_path):
    scan = grid_scan(3, 5)
    p = tmp_path / "a.ptx"
    write_ptx(p, scan)
    text = p.read_text().splitlines()[10:]
    zeros = [i for i, ln in enumerate(text) if ln.split()[:3] == ["0.000000"] * 3]
    assert len(zeros) == int((~scan.valid).sum())
    (back,) = read_scans(p)
    assert not back.valid.reshape(-1)[zeros].any()
    assert np.isnan(back.r[~back.valid]).all()


def test_multi_scan(tmp_path):
    a, b = grid_scan(4, 6, seed=1), grid_scan(5, 3, seed=2, rgb=False)
    p = tmp_path / "m.ptx"
    write_ptx(p, [a, b])
    scans = read_scans(p)
    assert [s.shape for s in scans] == [(4, 6), (5, 3)]
    assert [s.meta.index for s in scans] == [0, 1]
    np.testing.assert_array_equal(scans[1].xyz, b.xyz)


def test_columns_are_file_blocks(tmp_path):
    scan = grid_scan(4, 6)
    p = tmp_path / "a.ptx"
    write_ptx(p, scan)
    lines = p.read_text().splitlines()[10:]
    # the 6 lines of block 2 are column 2, rows 0..5
    vals = np.array([[float(v) for v in ln.split()[:3]] for ln in lines[12:18]])
    np.testing.assert_array_equal(vals, np.where(scan.valid[2][:, None], scan.xyz[2], 0.0))


def test_swapped_header_detected(tmp_path):
    scan = grid_scan(9, 40)
    p = tmp_path / "a.ptx"
    write_ptx(p, scan)
    lines = p.read_text().splitlines(keepends=True)
    lines[0], lines[1] = lines[1], lines[0]
    q = tmp_path / "swapped.ptx"
    q.write_text("".join(lines))
    (back,) = read_scans(q)
    assert back.shape == (9, 40)
    assert any("swapped" in n for n in back.meta.notes)
    np.testing.assert_array_equal(back.xyz, scan.xyz)
    (normal,) = read_scans(p)
    assert not normal.meta.notes


@pytest.mark.parametrize("chunk", [1, 3, 50])
def test_streaming_equals_full_read(tmp_path, chunk):
    a, b = grid_scan(7, 6, seed=3), grid_scan(5, 4, seed=4)
    p = tmp_path / "m.ptx"
    write_ptx(p, [a, b])
    full = read_scans(p)
    got: dict[int, list] = {0: [], 1: []}
    for idx, col0, block in iter_ptx_columns(p, chunk=chunk):
        assert block.n_cols <= chunk
        assert col0 == sum(x.n_cols for x in got[idx])
        got[idx].append(block)
    for i, s in enumerate(full):
        xyz = np.concatenate([blk.xyz for blk in got[i]])
        np.testing.assert_array_equal(xyz, s.xyz)


def write_lines(tmp_path, lines: list[str], name: str = "bad.ptx"):
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def header(cols: int, rows: int) -> list[str]:
    return [
        str(cols),
        str(rows),
        "0 0 0",
        "1 0 0",
        "0 1 0",
        "0 0 1",
        "1 0 0 0",
        "0 1 0 0",
        "0 0 1 0",
        "0 0 0 1",
    ]


POINTS = ["5 0.1 0.2 0.5", "5 0.1 0.3 0.5", "5 0.2 0.2 0.5", "5 0.2 0.3 0.5"]


@pytest.mark.parametrize(
    ("lines", "line_no", "text"),
    [
        (header(2, 2) + POINTS[:3] + ["5 abc 0.3 0.5"], 14, "not a number"),
        (header(2, 2) + POINTS[:3], 14, "file ends after 3 of 4"),
        (header(2, 2) + POINTS[:2] + ["5 0.2 nan 0.5", POINTS[3]], 13, "not finite"),
        (header(2, 2) + POINTS[:2] + ["5 0.2 inf 0.5", POINTS[3]], 13, "not finite"),
        (header(2, 2) + POINTS[:2] + ["5 0.2 0.5", POINTS[3]], 13, "expected 4 or 7 values"),
        (["2", "x", *header(2, 2)[2:], *POINTS], 2, "number of rows"),
        (["2", "2", "0 0", *header(2, 2)[3:], *POINTS], 3, "scanner position"),
        (["2", "2.5", *header(2, 2)[2:], *POINTS], 2, "positive integer"),
        (header(2, 2)[:7], 8, "ends inside a PTX header"),
    ],
)
def test_malformed(tmp_path, lines, line_no, text):
    p = write_lines(tmp_path, lines)
    with pytest.raises(TlsnoiseError) as ei:
        read_scans(p)
    msg = str(ei.value)
    assert str(p) in msg
    assert ei.value.line == line_no, msg
    assert text in msg


def test_empty_and_blank(tmp_path):
    p = tmp_path / "e.ptx"
    p.write_text("")
    with pytest.raises(TlsnoiseError, match="empty file"):
        read_scans(p)
    p.write_text("\n\n  \n")
    with pytest.raises(TlsnoiseError, match="empty file"):
        read_scans(p)


def test_unknown_extension(tmp_path):
    p = tmp_path / "scan.foo"
    p.write_text("1 2 3")
    with pytest.raises(TlsnoiseError, match=r"unknown file extension '\.foo'"):
        read_scans(p)


def test_inputs_not_modified(tmp_path):
    p = write_lines(tmp_path, header(2, 2) + POINTS, "ok.ptx")
    before = p.read_bytes()
    mtime = p.stat().st_mtime_ns
    read_scans(p)
    assert p.read_bytes() == before and p.stat().st_mtime_ns == mtime


def test_direct_parse_errors_name_their_line(tmp_path):
    """Blocks are parsed straight from the file; a bad value found after parsing is still reported
    at its own line, and a second scan after the first is read from the right place."""
    a, b = grid_scan(6, 5, seed=1), grid_scan(4, 3, seed=2)
    p = tmp_path / "two.ptx"
    write_ptx(p, [a, b])
    first, second = read_scans(p)
    np.testing.assert_array_equal(first.xyz, a.xyz)
    np.testing.assert_array_equal(second.xyz, b.xyz)
    blocks = [(i, c0, blk.n_cols) for i, c0, blk in iter_ptx_columns(p, 2)]
    assert blocks == [(0, 0, 2), (0, 2, 2), (0, 4, 2), (1, 0, 2), (1, 2, 2)]
    lines = p.read_text().splitlines()
    lines[10 + 17] = "1.0 2.0 3e9 0.5"  # parses, but is no coordinate
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TlsnoiseError, match=r"line 28\b.*1e\+07"):
        read_scans(p)
    lines[10 + 17] = "1.0 2.0 3.0 nan"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TlsnoiseError, match=r"line 28\b"):
        read_scans(p)


def test_a_large_block_parsed_in_two_halves_reads_the_same(tmp_path, monkeypatch):
    """Blocks of PARALLEL_PARSE_LINES lines or more are parsed in two halves at once (the second
    in a forked process): the same numbers, the second scan of the file read from the right place,
    and a bad line in either half still named at its own line."""
    import tlsnoise.io.ptx as ptx

    a, b = grid_scan(7, 5, seed=3), grid_scan(4, 3, seed=4)
    p = tmp_path / "two.ptx"
    write_ptx(p, [a, b])
    serial = read_scans(p)
    calls = []
    halves = ptx._parse_halves

    def spy(*args):
        out = halves(*args)
        calls.append((args[-1], out is not None))
        return out

    monkeypatch.setattr(ptx, "_parse_halves", spy)
    monkeypatch.setattr(ptx, "PARALLEL_PARSE_LINES", 10)
    first, second = read_scans(p)
    assert calls == [(35, True), (12, True)]  # both scans' blocks parsed in halves
    for got, want in zip((first, second), serial, strict=True):
        np.testing.assert_array_equal(got.xyz, want.xyz)
        np.testing.assert_array_equal(got.intensity, want.intensity)
    lines = p.read_text().splitlines()
    for bad in (10 + 3, 10 + 30):  # in the first half, in the second
        broken = list(lines)
        broken[bad] = "1.0 abc 3.0 0.5"
        p.write_text("\n".join(broken) + "\n")
        with pytest.raises(TlsnoiseError) as ei:
            read_scans(p)
        assert ei.value.line == bad + 1
