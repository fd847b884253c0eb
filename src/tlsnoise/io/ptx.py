"""PTX reader (Leica / Z+F ASCII point grids; the writer in :mod:`tlsnoise.io.ptx_write`), method step 1.

Per scan a 10-line header: number of columns, number of rows, scanner position (3 values), scanner
axes X, Y, Z (3 lines of 3), and a 4x4 transform (4 lines of 4, translation in the last line).  Then
``columns x rows`` point lines ``x y z intensity [r g b]``, column after column; ``0 0 0`` means no
return.  Several scans may follow each other in one file.

The full read parses each scan's point block in one call of NumPy's C tokenizer
(:func:`numpy.loadtxt`), straight from the file's lines; only when that fails is the block read into
memory and walked line by line to name the offending line.  :func:`iter_ptx_columns` streams blocks
of whole columns with bounded memory.
"""

from __future__ import annotations

import io
import itertools
import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError
from ..scan import Scan, ScanMeta
from .checks import MAX_COORD
from .ptx_write import write_ptx

__all__ = ["PtxHeader", "iter_ptx_columns", "read_ptx", "write_ptx"]

_BLOCK = 1 << 24  # bytes read at a time by the streaming reader
# A number as NumPy's tokenizer reads it (Python's float() also takes "1_0", "nan", "infinity").
_NUMBER = re.compile(rb"^[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?$")


@dataclass
class PtxHeader:
    """The 10-line header of one PTX scan."""

    n_cols: int
    n_rows: int
    position: NDArray[np.float64]
    axes: NDArray[np.float64]
    transform: NDArray[np.float64]  # column-vector convention (translation in last column)
    line: int  # 1-based line number of the first header line
    swapped: bool = False


class _LineReader:
    """Reads whole lines from a binary file in large blocks, counting line numbers.

    The unread data is ``buf[pos:]``; consuming a line moves ``pos`` instead of copying the buffer.
    """

    def __init__(self, fh: BinaryIO, path: str, block: int = _BLOCK) -> None:
        self.fh = fh
        self.path = path
        self.block = block
        self.buf = b""
        self.pos = 0
        self.eof = False
        self.line_no = 0  # lines consumed so far

    def _more(self) -> bool:
        """Append one block to the unread data; False at end of file."""
        if self.eof:
            return False
        data = self.fh.read(self.block)
        if not data:
            self.eof = True
            return False
        self.buf = self.buf[self.pos :] + data
        self.pos = 0
        return True

    def readline(self) -> bytes | None:
        """One line without its end, or None at end of file."""
        while True:
            i = self.buf.find(b"\n", self.pos)
            if i >= 0:
                line = self.buf[self.pos : i]
                self.pos = i + 1
                self.line_no += 1
                return line.rstrip(b"\r")
            if not self._more():
                if self.pos < len(self.buf):
                    line = self.buf[self.pos :]
                    self.buf, self.pos = b"", 0
                    self.line_no += 1
                    return line.rstrip(b"\r")
                return None

    def read_lines(self, k: int) -> tuple[bytes, int]:
        """Up to ``k`` whole lines as one bytes object, and how many lines it holds."""
        head = self.buf[self.pos :]
        chunks = [head]
        counts = [head.count(b"\n")]
        total = counts[0]
        while total < k and not self.eof:
            data = self.fh.read(self.block)
            if not data:
                self.eof = True
                break
            chunks.append(data)
            counts.append(data.count(b"\n"))
            total += counts[-1]
        if total >= k:
            # the k-th line end lies in the last chunk: index only that one
            before = total - counts[-1]
            last = np.frombuffer(chunks[-1], dtype=np.uint8)
            cut_last = int(np.flatnonzero(last == 10)[k - before - 1]) + 1
            out = b"".join([*chunks[:-1], chunks[-1][:cut_last]])
            self.buf, self.pos = chunks[-1], cut_last
            got = k
        else:
            out = b"".join(chunks)
            self.buf, self.pos = b"", 0
            got = total + (1 if out and not out.endswith(b"\n") else 0)
        self.line_no += got
        return out, got

    def offset(self) -> int:
        """File offset of the first unread byte."""
        return self.fh.tell() - (len(self.buf) - self.pos)

    def parse_direct(self, k: int) -> NDArray[np.float64] | None:
        """Parse the next ``k`` lines straight from the file with NumPy's tokenizer (no copy of
        the block into memory first).  Returns the numbers, or ``None`` (file position and state
        unchanged) when the file cannot seek or the lines do not parse as ``k`` rows, so that the
        caller reads them again and names the problem."""
        if not self.fh.seekable():
            return None
        start = self.offset()
        self.fh.seek(start)
        pts = _parse_halves(self.fh, self.path, start, k) if k >= PARALLEL_PARSE_LINES else None
        if pts is None:
            self.fh.seek(start)
            pts = _loadtxt(self.fh, k)
        if pts is None or pts.shape[0] != k:
            self.fh.seek(start)
            self.buf, self.pos, self.eof = b"", 0, False
            return None
        self.buf, self.pos, self.eof = b"", 0, False
        self.line_no += k
        return pts

    def skip_blank(self) -> bool:
        """Skip blank lines; True if a non-blank line follows."""
        while True:
            i = self.buf.find(b"\n", self.pos)
            if i < 0:
                if self._more():
                    continue
                return bool(self.buf[self.pos :].strip())
            if self.buf[self.pos : i].strip():
                return True
            self.pos = i + 1
            self.line_no += 1


PARALLEL_PARSE_LINES = 2_000_000  # point lines from which a block is parsed in two halves at once


def _loadtxt(fh: BinaryIO, k: int) -> NDArray[np.float64] | None:
    """The next ``k`` lines of ``fh`` as numbers (NumPy's tokenizer), or None where they do not parse."""
    try:
        with warnings.catch_warnings():  # no point line at all: diagnosed by the caller, not warned
            warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
            return np.loadtxt(itertools.islice(fh, k), dtype=float, ndmin=2, comments=None, encoding="latin1")
    except ValueError:
        return None


def _parse_file_lines(job: tuple[str, int, int]) -> NDArray[np.float64] | None:
    """``k`` lines of the file at ``path`` from byte ``offset`` (the second half, in a forked process)."""
    path, offset, k = job
    with open(path, "rb") as fh:
        fh.seek(offset)
        return _loadtxt(fh, k)


def _parse_halves(fh: BinaryIO, path: str, start: int, k: int) -> NDArray[np.float64] | None:
    """The ``k`` lines from byte ``start`` parsed in two halves at once, the second by a forked
    process reading the same file (NumPy's tokenizer holds one core: a large PTX block is parsed in
    about half the time).  None where that cannot be done (not a plain file, no fork, one CPU, the
    file shorter than ``k`` lines) or the lines do not parse; ``fh`` is then left anywhere (the
    caller seeks back).  On success ``fh`` stands after the ``k`` lines, as after one parse."""
    import multiprocessing
    import os

    from ..signals import ignore_sigint

    if (
        (os.cpu_count() or 1) < 2
        or "fork" not in multiprocessing.get_all_start_methods()
        or multiprocessing.current_process().daemon
        or not isinstance(fh, io.BufferedReader)
        or not Path(path).is_file()
        or Path(getattr(fh, "name", "")).resolve() != Path(path).resolve()
    ):
        return None
    # the byte offsets of the half's first line and of the end of the k-th line
    half = k // 2
    fh.seek(start)
    seen, pos, mid, end = 0, start, None, None
    while end is None:
        data = fh.read(1 << 24)
        if not data:
            return None  # fewer than k lines
        n = data.count(b"\n")
        if mid is None and seen + n >= half:
            nl = np.flatnonzero(np.frombuffer(data, np.uint8) == 10)
            mid = pos + int(nl[half - seen - 1]) + 1
        if seen + n >= k:
            nl = np.flatnonzero(np.frombuffer(data, np.uint8) == 10)
            end = pos + int(nl[k - seen - 1]) + 1
        seen += n
        pos += len(data)
    with multiprocessing.get_context("fork").Pool(1, initializer=ignore_sigint) as pool:
        second = pool.apply_async(_parse_file_lines, ((path, mid, k - half),))
        fh.seek(start)
        first = _loadtxt(fh, half)
        try:
            rest = second.get()
        except Exception:  # the caller parses the block again and names what is wrong
            return None
    if first is None or rest is None or first.shape[0] != half or rest.shape[0] != k - half:
        return None
    if first.shape[1] != rest.shape[1]:
        return None
    fh.seek(end)
    return np.concatenate([first, rest])


_SPECIAL = (b"nan", b"inf", b"infinity")


def _bad(p: bytes) -> float:
    raise ValueError(p)


def _numbers(line: bytes | None, count: int, what: str, path: str, line_no: int) -> list[float]:
    if line is None:
        raise TlsnoiseError(f"file ends inside a PTX header; expected {what}", path=path, line=line_no + 1)
    parts = line.split()
    if len(parts) != count:
        raise TlsnoiseError(
            f"expected {what} ({count} number{'s' if count > 1 else ''}), found {len(parts)} fields",
            path=path,
            line=line_no,
        )
    try:
        vals = [
            float(p) if _NUMBER.match(p) or p.lower().lstrip(b"+-") in _SPECIAL else _bad(p) for p in parts
        ]
    except ValueError:
        raise TlsnoiseError(
            f"expected {what}, found non-numeric text {line[:60].decode(errors='replace')!r}",
            path=path,
            line=line_no,
        ) from None
    if not all(np.isfinite(vals)):
        raise TlsnoiseError(f"expected finite numbers for {what}", path=path, line=line_no)
    return vals


def _read_header(lr: _LineReader) -> PtxHeader:
    path = lr.path
    first = lr.line_no + 1
    dims = []
    for what in ("the number of columns", "the number of rows"):
        line = lr.readline()
        ln = lr.line_no
        (v,) = _numbers(line, 1, what, path, ln)
        if v != int(v) or v < 1:
            raise TlsnoiseError(f"expected {what} as a positive integer, got {v}", path=path, line=ln)
        dims.append(int(v))
    pos = np.array(_numbers(lr.readline(), 3, "the scanner position", path, lr.line_no))
    axes = np.array([_numbers(lr.readline(), 3, f"scanner axis {a}", path, lr.line_no) for a in "XYZ"])
    rows = [_numbers(lr.readline(), 4, "a row of the 4x4 transform", path, lr.line_no) for _ in range(4)]
    m = np.array(rows)
    return PtxHeader(dims[0], dims[1], pos, axes, m.T.copy(), first)


def _diagnose(block: bytes, first_line: int, path: str, n_expected: int) -> TlsnoiseError:
    """Walk a point block line by line and describe the first problem."""
    ncols = None
    count = 0
    for i, raw in enumerate(block.splitlines()):
        ln = first_line + i
        parts = raw.split()
        if not parts:
            return TlsnoiseError(
                "blank line inside the point block; expected a point line 'x y z intensity [r g b]'",
                path=path,
                line=ln,
            )
        if len(parts) not in (4, 7):
            return TlsnoiseError(
                f"expected 4 or 7 values (x y z intensity [r g b]), found {len(parts)}",
                path=path,
                line=ln,
            )
        if ncols is None:
            ncols = len(parts)
        elif len(parts) != ncols:
            return TlsnoiseError(
                f"expected {ncols} values like the first point line, found {len(parts)}",
                path=path,
                line=ln,
            )
        for j, p in enumerate(parts):
            try:
                v = float(p)
                if not _NUMBER.match(p) and np.isfinite(v):
                    raise ValueError(p)
            except ValueError:
                return TlsnoiseError(
                    f"value {j + 1} is not a number: {p[:40].decode(errors='replace')!r}",
                    path=path,
                    line=ln,
                )
            if not np.isfinite(v):
                return TlsnoiseError(
                    f"value {j + 1} is not finite ({p.decode(errors='replace')}); "
                    "expected a finite coordinate or intensity",
                    path=path,
                    line=ln,
                )
        count += 1
    return TlsnoiseError(
        f"expected {n_expected} point lines, found {count}", path=path, line=first_line + count
    )


def _parse_block(block: bytes, n_expected: int, first_line: int, path: str) -> NDArray[np.float64]:
    try:
        pts = np.loadtxt(io.BytesIO(block), dtype=float, ndmin=2, comments=None)
    except ValueError:
        raise _diagnose(block, first_line, path, n_expected) from None
    return _check_block(pts, lambda: block, n_expected, first_line, path)


def _check_block(pts, get_block, n_expected: int, first_line: int, path: str) -> NDArray[np.float64]:
    """Shape and value checks of a parsed point block; ``get_block()`` gives its bytes for the
    line-by-line diagnosis."""
    if pts.shape[0] != n_expected or pts.shape[1] not in (4, 7):
        raise _diagnose(get_block(), first_line, path, n_expected)
    # one pass over the coordinates finds NaN, inf and absurd values alike (NaN fails the comparison)
    if not np.max(np.abs(pts[:, :3])) <= MAX_COORD:
        if not np.isfinite(pts[:, :3]).all():
            raise _diagnose(get_block(), first_line, path, n_expected)
        i, j = np.argwhere(np.abs(pts[:, :3]) > MAX_COORD)[0]
        raise TlsnoiseError(
            f"coordinate {j + 1} is {pts[i, j]:.3g} m; expected |x|, |y|, |z| <= {MAX_COORD:.0e} m",
            path=path,
            line=first_line + int(i),
        )
    if not np.isfinite(pts[:, 3:]).all():
        raise _diagnose(get_block(), first_line, path, n_expected)
    return pts


def _detect_swap(xyz: NDArray[np.float64], n_cols: int, n_rows: int) -> bool:
    """True if the grid is continuous across columns only when the header's two counts are swapped.

    In the right layout, cell ``(j, i)`` and ``(j + 1, i)`` are horizontal neighbours, one angular step
    apart; in the swapped layout they are a fraction of a column apart.  ``xyz`` holds the first
    points of the scan in file order (whole columns of both layouts are used, at least two of each).
    """
    if n_cols == n_rows:
        return False
    xyz = xyz[: 8 * max(n_cols, n_rows)]  # a few whole columns of either layout decide it
    n = xyz.shape[0]
    m_decl = (n // n_rows) * n_rows
    m_swap = (n // n_cols) * n_cols
    if m_decl < 2 * n_rows or m_swap < 2 * n_cols:
        return False
    as_declared = _neighbour_angle(xyz[:m_decl], m_decl // n_rows, n_rows)
    swapped = _neighbour_angle(xyz[:m_swap], m_swap // n_cols, n_cols)
    return swapped < 0.5 * as_declared


def _column_jumps(xyz: NDArray[np.float64], n_rows: int, max_cols: int = 4) -> int:
    """How many large direction jumps the first columns of the declared layout hold (median over
    the columns; 0 when the columns are continuous).  Cells of one vertical line ``g`` rows apart
    are ``g`` angular steps apart whatever the range; successive valid cells of a declared column
    more than ``g + 20`` median steps apart mean that the header's row count does not match the
    points (e.g. 33 x 579 for 99 x 193: each declared column holds three lines)."""
    k = min(max_cols, xyz.shape[0] // n_rows)
    if k < 1 or n_rows < 8:
        return 0
    g = xyz[: k * n_rows].reshape(k, n_rows, 3)
    norm = np.linalg.norm(g, axis=-1)
    found = []
    steps = []
    for j in range(k):
        idx = np.flatnonzero(norm[j] > 0)
        if idx.size < 8:
            continue
        u = g[j, idx] / norm[j, idx, None]
        ang = np.arccos(np.clip(np.sum(u[1:] * u[:-1], axis=-1), -1.0, 1.0))
        gap = np.diff(idx)
        steps.append(ang[gap == 1])
        found.append((ang, gap))
    one = np.concatenate(steps) if steps else np.zeros(0)
    if one.size < 8 or not np.median(one) > 0:
        return 0
    step = float(np.median(one))
    return int(np.median([np.count_nonzero(ang > (gap + 20) * step) for ang, gap in found]))


def _neighbour_angle(xyz: NDArray[np.float64], nc: int, nr: int) -> float:
    """Median angle between horizontally neighbouring valid cells of an ``nc x nr`` layout."""
    g = xyz.reshape(nc, nr, 3)
    norm = np.linalg.norm(g, axis=-1)
    ok = norm > 0
    u = np.divide(g, norm[..., None], out=np.zeros_like(g), where=ok[..., None])
    pair = ok[1:] & ok[:-1]
    if not pair.any():
        return np.inf
    cosang = np.clip(np.sum(u[1:] * u[:-1], axis=-1)[pair], -1.0, 1.0)
    return float(np.median(np.arccos(cosang)))


def _grid(pts: NDArray[np.float64], hdr: PtxHeader, path: str, index: int) -> Scan:
    n_cols, n_rows = hdr.n_cols, hdr.n_rows
    xyz = pts[:, :3].reshape(n_cols, n_rows, 3)
    valid = ~np.all(xyz == 0.0, axis=-1)
    inten = pts[:, 3].reshape(n_cols, n_rows)
    rgb = None
    if pts.shape[1] == 7:
        c = pts[:, 4:7]
        if np.any((c < 0) | (c > 255) | (c != np.round(c))):
            raise TlsnoiseError("colour values must be integers in 0..255", path=path, line=hdr.line + 10)
        rgb = c.astype(np.uint8).reshape(n_cols, n_rows, 3)
    meta = ScanMeta(
        source=path,
        format="ptx",
        index=index,
        scanner_position=hdr.position,
        scanner_axes=hdr.axes,
        transform=hdr.transform,
    )
    if hdr.swapped:
        meta.notes.append(
            f"scan {index}: the first two header lines (line {hdr.line}) were swapped "
            f"(angular continuity says {n_cols} columns x {n_rows} rows)"
        )
    return Scan(xyz, valid, inten, rgb, meta)  # views of the parsed block: no copy


def _scans(fh: BinaryIO, path: str, chunk: int | None) -> Iterator[tuple[int, int, Scan]]:
    """Yield ``(scan_index, first_column, block)`` for every scan of a PTX stream."""
    lr = _LineReader(fh, path)
    index = 0
    while lr.skip_blank():
        hdr = _read_header(lr)
        total = hdr.n_cols * hdr.n_rows
        step = total if chunk is None else max(1, chunk) * hdr.n_rows
        done = 0
        col0 = 0
        while done < total:
            want = min(step, total - done)
            line0 = lr.line_no + 1
            start = lr.offset()
            pts = lr.parse_direct(want)
            if pts is not None:

                def reread(start=start, want=want, line0=line0):
                    lr.fh.seek(start)
                    lr.buf, lr.pos, lr.eof, lr.line_no = b"", 0, False, line0 - 1
                    return lr.read_lines(want)[0]

                pts = _check_block(pts, reread, want, line0, path)
            else:  # read the lines into memory: the count and the first bad line get named
                block, got = lr.read_lines(want)
                if got < want:
                    raise TlsnoiseError(
                        f"file ends after {done + got} of {total} point lines of scan {index} "
                        f"({hdr.n_cols} columns x {hdr.n_rows} rows, header at line {hdr.line})",
                        path=path,
                        line=line0 + got,
                    )
                pts = _parse_block(block, want, line0, path)
            if done == 0:
                hdr.swapped = _detect_swap(pts[:, :3], hdr.n_cols, hdr.n_rows)
                count = 0 if hdr.swapped else _column_jumps(pts[:, :3], hdr.n_rows)
                if count:
                    total = hdr.n_cols * hdr.n_rows
                    guess = hdr.n_rows // (count + 1)
                    hint = (
                        f" (perhaps {total // guess} columns x {guess} rows)"
                        if hdr.n_rows % (count + 1) == 0
                        else ""
                    )
                    raise TlsnoiseError(
                        f"the header's grid ({hdr.n_cols} columns x {hdr.n_rows} rows) contradicts the "
                        f"points: inside each column the direction jumps back {count} time(s); expected "
                        f"a row count that is the length of one vertical line{hint}",
                        path=path,
                        line=hdr.line,
                    )
                if hdr.swapped:
                    hdr.n_cols, hdr.n_rows = hdr.n_rows, hdr.n_cols
                    if want % hdr.n_rows:
                        raise TlsnoiseError(
                            "swapped PTX header: read this file with the full reader "
                            "(the streaming block is not a whole number of columns)",
                            path=path,
                            line=hdr.line,
                        )
            ncol_block = want // hdr.n_rows
            sub = PtxHeader(
                ncol_block, hdr.n_rows, hdr.position, hdr.axes, hdr.transform, hdr.line, hdr.swapped
            )
            yield index, col0, _grid(pts, sub, path, index)
            done += want
            col0 += ncol_block
        index += 1
    if index == 0:
        raise TlsnoiseError("empty file; expected a PTX header (columns, rows, ...)", path=path, line=1)


def read_ptx(path: str | Path) -> list[Scan]:
    """Read every scan of a PTX file.

    Parameters
    ----------
    path
        The PTX file (opened read-only).

    Returns
    -------
    list of Scan
        One :class:`~tlsnoise.scan.Scan` per header, in file order.

    Raises
    ------
    TlsnoiseError
        With the file and line number for a malformed header, a wrong number of point lines, a
        non-numeric or non-finite value, or an empty file.
    """
    path = str(path)
    try:
        with open(path, "rb") as fh:
            return [s for _, _, s in _scans(fh, path, None)]
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None


def iter_ptx_columns(path: str | Path, chunk: int = 256) -> Iterator[tuple[int, int, Scan]]:
    """Stream a PTX file in blocks of ``chunk`` whole columns.

    Yields ``(scan_index, first_column, block)`` where ``block`` is a :class:`Scan` holding columns
    ``first_column .. first_column + block.n_cols - 1`` of scan ``scan_index``.  Memory is bounded by
    the block size (plus one read buffer of 16 MiB).
    """
    if chunk < 1:
        raise TlsnoiseError(f"chunk must be >= 1, got {chunk}", field="chunk")
    path = str(path)
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise TlsnoiseError(f"cannot read: {exc.strerror}", path=path) from None
    with fh:
        yield from _scans(fh, path, chunk)
