"""``tlsnoise vcm``.

Export the covariance matrix of a model (dense below a size limit, else first columns); with
``--lines`` several consecutive lines, the blocks across lines those of the model's time model.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import TlsnoiseError
from .options import DENSE_EXPORT_MAX, load_stochastic_model
from .types import fraction, int_at_least
from .vcm_xyz import add_xyz_arguments, run_xyz

HELP = "export the covariance matrix of a model (dense below a size limit, else first columns)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="model.json written by tlsnoise analyze")
    p.add_argument(
        "--n", type=int_at_least(1), default=None, help="observations per channel (points of one line)"
    )
    p.add_argument("--out", required=True, help="output file: .npz or .mat")
    p.add_argument("--channels", default="r,phi,lam", help="channels, comma separated (default r,phi,lam)")
    p.add_argument(
        "--ordering",
        choices=["channel", "point"],
        default="channel",
        help="rows by channel (all r, then phi, ...) or by point (r, phi, lam of each point)",
    )
    p.add_argument(
        "--lines",
        type=int_at_least(1),
        default=1,
        help="consecutive lines (mirror revolutions) of --n observations each: with the continuous time "
        "model the blocks across lines too (default 1)",
    )
    p.add_argument("--shrink-cross", type=fraction, default=None, help="scale the phi/lam cross block (0..1)")
    p.add_argument("--structured", action="store_true", help="write first columns even when dense would fit")
    p.add_argument("--force", action="store_true", help="replace an output file tlsnoise did not write")
    p.add_argument(
        "--frame",
        choices=["polar", "xyz"],
        default="polar",
        help="polar: the observations r, phi, lam of lines of --n (default); xyz: the x, y, z of the "
        "points of --scan in its registered frame",
    )
    add_xyz_arguments(p)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from scipy.io import savemat

    from ..io.transaction import OutputFiles
    from ..memory import check_allocation

    if args.frame == "xyz":
        return run_xyz(args)
    xyz_only = [
        f"--{k.replace('_', '-')}" for k in ("scan", "cols", "rows", "box") if getattr(args, k) is not None
    ]
    if xyz_only or args.scan_index != 0:
        raise TlsnoiseError(
            f"{', '.join(xyz_only or ['--scan-index'])} select the points of --frame xyz; the polar "
            "frame (the default) writes lines of --n observations: add --frame xyz or leave them out",
            field="frame",
        )
    if args.n is None:
        raise TlsnoiseError("give --n, the observations per channel (points of one line)", field="n")

    chans = tuple(c.strip() for c in args.channels.split(","))
    if not all(chans) or len(set(chans)) != len(chans) or not set(chans) <= {"r", "phi", "lam"}:
        raise TlsnoiseError(
            f"expected a comma-separated list of distinct channels among r, phi, lam, got {args.channels!r}",
            field="channels",
        )
    m = load_stochastic_model(args.model, args.shrink_cross)
    missing = [c for c in chans if c not in m.channels]
    if missing:
        raise TlsnoiseError(
            f"the model has no {', '.join(missing)}; choose --channels among "
            f"{', '.join(c for c in ('r', 'phi', 'lam') if c in m.channels)}",
            path=args.model,
            field="channels",
        )
    out = Path(args.out)
    if out.suffix.lower() not in (".npz", ".mat"):
        raise TlsnoiseError("expected an output file ending in .npz or .mat", path=out, field="out")
    files = OutputFiles([out], force=args.force)  # checked before any work
    size = len(chans) * args.n * args.lines
    dense = size <= DENSE_EXPORT_MAX and not args.structured
    k = len(chans)
    m.check_line_period(args.n, args.lines, args.model)
    # structured: the first columns and, for --lines, the (lines - 1, k, k, 2 n - 1) generators across
    # lines (built as a list, then stacked: twice)
    across = 0 if dense else (args.lines - 1) * k * k * (2 * args.n - 1)
    check_allocation(
        (size * size if dense else k * k * args.n + across) * 8 * 2,
        f"the covariance of {k} channel(s) x {args.n} observations"
        + (f" x {args.lines} lines" if args.lines > 1 else ""),
        "choose a smaller --n"
        + (" or fewer --lines" if args.lines > 1 else "")
        + " (the blocks are Toeplitz: the first columns of n observations describe every shorter line too)",
        field="lines" if across > k * k * args.n else "n",
    )
    m.check_spd(args.n, chans)
    if dense:
        data = {
            "covariance": m.dense(args.n, chans, args.ordering)
            if args.lines == 1
            else m.dense_lines(args.n, args.lines, chans, args.ordering)
        }
    else:
        data = {"first_columns": m.blocks(args.n, chans)}
        if args.lines > 1:
            # (lines - 1, k, k, 2 n - 1): the Toeplitz generators of the blocks across lines
            data["across_lines"] = np.stack(
                [m.across_blocks(args.n, ell, chans) for ell in range(1, args.lines)]
            )
    if dense and args.lines > 1:
        C = data["covariance"]
        d = np.sqrt(np.diag(C))
        try:
            np.linalg.cholesky(C / np.outer(d, d))
        except np.linalg.LinAlgError:
            raise TlsnoiseError(
                f"the covariance of {args.lines} lines of {args.n} observations is not positive definite",
                path=args.model,
                field="lines",
            ) from None
    if not all(np.isfinite(v).all() for v in data.values()):
        raise TlsnoiseError("the covariance has non-finite entries (a sigma out of range?)", path=args.model)
    data["channels"] = np.array(chans)
    data["time_model"] = np.array(m.time.kind)
    data["lines"] = np.array(args.lines)
    # SI inside and in the file: the range in metres, the angles in radians
    data["channel_units"] = np.array(["m" if c == "r" else "rad" for c in chans])
    data["units"] = np.array(
        "SI: entry (i, j) in unit_i * unit_j of channel_units (m^2 for range, rad^2 for angles, m rad across)"
    )
    data["ordering"] = np.array(args.ordering if dense else "blocks (k, k, n): first columns")
    with files, open(files.tmp(out), "wb") as fh:
        if out.suffix.lower() == ".npz":
            np.savez(fh, **data)
        else:
            savemat(fh, data)
    kind = (
        f"dense {size} x {size}"
        if dense
        else f"structured: (k, k, n) = ({len(chans)}, {len(chans)}, {args.n}) first columns"
        + (
            f" and (L - 1, k, k, 2 n - 1) = ({args.lines - 1}, {len(chans)}, {len(chans)}, {2 * args.n - 1}) "
            "across lines"
            if args.lines > 1
            else ""
        )
    )
    per = f"{args.lines} lines of " if args.lines > 1 else ""
    tm = (
        "flicker continuous in time: the lines are correlated"
        if m.time.continuous
        else "lines independent: the blocks across lines are zero"
    )
    print(f"{out}: {kind} covariance of channels {', '.join(chans)} ({per}{args.n} observations; {tm})")
    return 0
