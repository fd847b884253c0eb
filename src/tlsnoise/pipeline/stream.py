"""Streaming the region of interest out of a large PTX file (issue: 10 M points in bounded memory).

A PTX file is read in blocks of whole columns (:func:`tlsnoise.io.iter_ptx_columns`); of each block only
the region's points are kept, compactly (grid cell as two ``int32`` and ``x, y, z``: 32 bytes per point
instead of the whole grid with intensities and the text), together with what the scan summary needs.
The automatic largest-plane region needs all points at once and is not streamed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.roi import Region, criteria_mask
from ..extraction.target import Points
from ..io.ptx import iter_ptx_columns
from ..scan import ScanMeta, extent_dict, extents, merge_extents, summary_dict

__all__ = ["stream_points", "stream_regions"]


def stream_points(
    path: str | Path, scan_index: int = 0, region: Region | None = None, chunk: int = 256
) -> tuple[Points, dict[str, Any], ScanMeta]:
    """The region's points of scan ``scan_index`` of a PTX file, its summary and its metadata.

    Parameters
    ----------
    path
        PTX file.
    scan_index
        Scan number in a multi-scan file.
    region
        Region of interest (windows and box; ``auto_plane`` is not supported here).
    chunk
        Columns per block.

    Returns
    -------
    points, summary, meta
        :class:`~tlsnoise.extraction.target.Points`, the dict of :func:`tlsnoise.scan.summarize`, the
        :class:`~tlsnoise.scan.ScanMeta` of the scan.
    """
    out = stream_regions(path, scan_index, [region], chunk)[0]
    if out is None:
        whole = region is None or region.is_empty()
        raise TlsnoiseError(
            "the scan holds no valid point (every cell is a no-return)"
            if whole
            else "the region of interest holds no valid point",
            path=str(path),
            field="region",
        )
    return out


def stream_regions(
    path: str | Path, scan_index: int, regions: list[Region | None], chunk: int = 256
) -> list[tuple[Points, dict[str, Any], ScanMeta] | None]:
    """:func:`stream_points` for several regions of one scan in one pass over the file (the targets
    of ``analyze --scene`` or of a targets file on one scan): one ``(points, summary, meta)`` per
    region, in order, ``None`` for a region that holds no valid point."""
    for region in regions:
        if region is not None and region.auto_plane:
            raise TlsnoiseError("the automatic plane region cannot be streamed", field="auto_plane")
    k = len(regions)
    cols: list[list[np.ndarray]] = [[] for _ in range(k)]
    rows: list[list[np.ndarray]] = [[] for _ in range(k)]
    xyz: list[list[np.ndarray]] = [[] for _ in range(k)]
    meta = None
    n_cols = n_rows = n_valid = 0
    steps = (float("nan"), float("nan"))
    rmin, rmax = np.inf, -np.inf
    n_scans = 0
    from ..progress import reporter

    rep = reporter()
    ext = None
    for index, col0, block in iter_ptx_columns(path, chunk):
        n_scans = max(n_scans, index + 1)
        if index != scan_index:
            continue
        if meta is None:
            meta = block.meta
            n_rows = block.n_rows
            rep.start("read", unit="lines")
        rep.advance(block.n_cols)
        if block.n_cols >= 2 and not np.isfinite(steps[0]):
            steps = block.angular_steps()
        n_cols = col0 + block.n_cols
        n_valid += block.n_valid
        r = block.r[block.valid]
        if r.size:
            rmin, rmax = min(rmin, float(r.min())), max(rmax, float(r.max()))
        ext = merge_extents(ext, extents(block))
        for j, region in enumerate(regions):
            mask = criteria_mask(block, region, col0)
            c, rw = np.nonzero(mask)
            cols[j].append((c + col0).astype(np.int32))
            rows[j].append(rw.astype(np.int32))
            xyz[j].append(block.xyz[c, rw])
    if meta is None:
        raise TlsnoiseError(f"scan index {scan_index} out of range (file holds {n_scans})", path=path)
    rng = (rmin, rmax) if n_valid else (None, None)
    info = summary_dict(meta, n_cols, n_rows, n_valid, steps[0], steps[1], rng)
    info.update(extent_dict(ext))
    out = []
    for j in range(k):
        pts = Points(
            (n_cols, n_rows),
            np.concatenate(cols[j]),
            np.concatenate(rows[j]),
            np.concatenate(xyz[j]) if xyz[j] else np.zeros((0, 3)),
        )
        out.append((pts, dict(info), meta) if pts.size else None)
    return out
