"""``tlsnoise vcm --frame xyz``: the covariance of the x, y, z of a scan's points in the registered
frame (tlsnoise.model.cartesian): each point's 3 x 3 block, and the fully populated matrix of all of
them (along and across lines) below the dense size limit."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import TlsnoiseError
from .options import DENSE_EXPORT_MAX, _box, _pair, load_stochastic_model


def add_xyz_arguments(p: argparse.ArgumentParser) -> None:
    x = p.add_argument_group("--frame xyz: the points whose x, y, z covariance to write")
    x.add_argument("--scan", help="scan file whose points (in its registered frame) the covariance is of")
    x.add_argument("--scan-index", type=int, default=0, help="scan number in a multi-scan file")
    x.add_argument("--cols", help="column window START:STOP of the points")
    x.add_argument("--rows", help="row window START:STOP of the points")
    x.add_argument("--box", help="xyz box XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX [m, scanner frame]")


def run_xyz(args: argparse.Namespace) -> int:
    import numpy as np
    from scipy.io import savemat

    from ..change import epoch_points
    from ..extraction.roi import Region, region_mask
    from ..io import read_scan
    from ..io.transaction import OutputFiles
    from ..memory import check_allocation
    from ..model.cartesian import point_covariance, xyz_covariance

    if not args.scan:
        raise TlsnoiseError("--frame xyz needs the points: give --scan FILE (and a region)", field="scan")
    if args.lines != 1 or args.n is not None or args.channels != "r,phi,lam" or args.ordering != "channel":
        raise TlsnoiseError(
            "--n, --lines, --channels and --ordering describe polar lines; with --frame xyz the points "
            "of --scan set the matrix: leave them out",
            field="frame",
        )
    m = load_stochastic_model(
        args.model, args.shrink_cross, need=("r", "phi", "lam"), command="vcm --frame xyz"
    )
    out = Path(args.out)
    if out.suffix.lower() not in (".npz", ".mat"):
        raise TlsnoiseError("expected an output file ending in .npz or .mat", path=out, field="out")
    files = OutputFiles([out], force=args.force)
    scan = read_scan(args.scan, args.scan_index)
    region = Region(
        cols=_pair(args.cols, "cols", int) if args.cols is not None else None,
        rows=_pair(args.rows, "rows", int) if args.rows is not None else None,
        box=_box(args.box) if args.box is not None else None,
    )
    mask = region_mask(scan, region)
    sub = scan.subset()
    sub.valid = mask
    ep = epoch_points(sub)
    k = ep.m
    dense = 3 * k <= DENSE_EXPORT_MAX and not args.structured
    check_allocation(
        (k * k * 9 * 8 * 3 if dense else k * 9 * 8 * 2),
        f"the x, y, z covariance of {k} points",
        "choose a smaller region (--cols, --rows, --box)",
        field="scan",
    )
    data = {
        "points": ep.xyz,
        "line": ep.line,
        "row": ep.row,
        "point_covariance": point_covariance(m, ep.r, ep.phi, ep.lam, rotation=ep.rotation),
    }
    if dense:
        data["covariance"] = xyz_covariance(m, ep.r, ep.phi, ep.lam, ep.line, ep.row, rotation=ep.rotation)
    if not all(np.isfinite(v).all() for v in data.values()):
        raise TlsnoiseError("the covariance has non-finite entries (a sigma out of range?)", path=args.model)
    data["frame"] = np.array("xyz: the scan's registered frame (its pose applied)")
    data["time_model"] = np.array(m.time.kind)
    data["units"] = np.array("m^2; rows ordered by point (x, y, z of each point in turn)")
    with files, open(files.tmp(out), "wb") as fh:
        if out.suffix.lower() == ".npz":
            np.savez(fh, **data)
        else:
            savemat(fh, data)
    kind = f"dense {3 * k} x {3 * k} and" if dense else f"(above {DENSE_EXPORT_MAX} rows: no dense matrix)"
    tm = "flicker continuous in time: lines correlated" if m.time.continuous else "lines independent"
    print(f"{out}: {kind} per-point (k, 3, 3) x, y, z covariance of {k} points of {args.scan} ({tm})")
    return 0
