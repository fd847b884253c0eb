"""Options and helpers shared by the commands: argument groups, the region and analysis keyword
arguments from them, JSON and number output, the model file, exit codes."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from ..errors import TlsnoiseError
from ..units import ARCSEC, DEG, MM
from .types import (
    finite_float,
    int_at_least,
    int_or_auto,
    laser_frequency,
    nonneg_float,
    open_fraction,
    positive_float,
    scheduler_address,
)


def print_json(obj: Any) -> None:
    from ..io.atomic import dumps  # here: importing tlsnoise.io loads NumPy, which --help does not need

    sys.stdout.write(dumps(obj) + "\n")


def fmt(v: Any, spec: str = ".6g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec) if isinstance(v, (int, float)) else str(v)


def relative_se_text(v: float) -> str:
    """A relative standard error as the scene's lines print it: ``0.71 %``, ``> 100 %``."""
    return "> 100 %" if not v < 1.0 else f"{100 * v:.2g} %"


# the noise simulate draws and plan assumes unless told otherwise (one set of defaults for both)
NOISE_DEFAULTS = {"sigma_range_mm": 0.3, "sigma_angle_arcsec": 2.0, "H": 0.95}
FN_SHARE_DEFAULTS = {"range": 0.5, "phi": 0.6, "lam": 0.55}


def add_noise_options(p: argparse.ArgumentParser, title: str, sigma_type: Any) -> Any:
    """The noise of the three channels, spelt the same in ``simulate`` and ``plan``: ``--sigma-*``,
    ``--fn-share`` (all channels) and ``--fn-share-*``, ``--hurst``, ``--rho``, ``--range-incidence``.
    The first names (``--R-*``, ``--H``) still work.  Returns the argument group."""
    n = p.add_argument_group(title)
    d = NOISE_DEFAULTS
    n.add_argument(
        "--sigma-range", type=sigma_type, default=d["sigma_range_mm"], help="range sd [mm] (default 0.3)"
    )
    n.add_argument(
        "--sigma-angle",
        type=sigma_type,
        default=d["sigma_angle_arcsec"],
        help="sd of both angles [arcsec] (default 2)",
    )
    n.add_argument("--sigma-phi", type=sigma_type, default=None, help="vertical-angle sd [arcsec]")
    n.add_argument("--sigma-lam", type=sigma_type, default=None, help="horizontal-angle sd [arcsec]")
    n.add_argument(
        "--fn-share",
        dest="fn_share",
        type=finite_float,
        default=None,
        help="flicker share of the noise variance of every channel (0..1); --fn-share-* override it",
    )
    for ch, default in FN_SHARE_DEFAULTS.items():
        n.add_argument(
            f"--fn-share-{ch}",
            f"--R-{ch}",
            dest=f"R_{ch}",
            type=finite_float,
            default=None,
            help=f"flicker share of the {ch} noise variance (0..1, default {default})",
        )
    n.add_argument(
        "--hurst",
        "--H",
        dest="H",
        type=open_fraction,
        default=d["H"],
        help=f"Hurst exponent of the fGn of every channel (default {d['H']}); --hurst-* override it",
    )
    for ch in FN_SHARE_DEFAULTS:
        n.add_argument(
            f"--hurst-{ch}",
            dest=f"H_{ch}",
            type=open_fraction,
            default=None,
            help=f"Hurst exponent of the {ch} fGn (default --hurst)",
        )
    n.add_argument(
        "--rho", type=finite_float, default=0.0, help="correlation of the phi/lam FN parts (-1..1, default 0)"
    )
    n.add_argument(
        "--range-incidence",
        type=finite_float,
        default=0.0,
        metavar="KAPPA",
        help="range noise grows as (cos incidence)^-KAPPA (default 0; 1 = Soudarissanane's 1/cos)",
    )
    return n


def fn_shares(args: argparse.Namespace) -> dict[str, float]:
    """Flicker share per channel: ``--fn-share-*``, else ``--fn-share``, else the default."""
    out = {}
    for ch, default in FN_SHARE_DEFAULTS.items():
        v, option = getattr(args, f"R_{ch}"), f"--fn-share-{ch}"
        if v is None:
            v, option = (default, "") if args.fn_share is None else (args.fn_share, "--fn-share")
        if not 0.0 <= v <= 1.0:
            raise TlsnoiseError(f"the flicker share R must lie in [0, 1], got {v}", field=option)
        out[ch] = v
    return out


def channel_noise(args: argparse.Namespace, d: float | None = None) -> dict[str, Any]:
    """The three channels' :class:`~tlsnoise.simulation.ChannelNoise` from the noise options, each
    checked (a share outside [0, 1] names its field)."""
    from ..simulation import ChannelNoise

    s_phi, s_lam = angle_sds(args)
    R = fn_shares(args)
    H = {ch: args.H if getattr(args, f"H_{ch}", None) is None else getattr(args, f"H_{ch}") for ch in R}
    noise = {
        "r": ChannelNoise(args.sigma_range * MM, R["range"], H["range"], d),
        "phi": ChannelNoise(s_phi * ARCSEC, R["phi"], H["phi"], d),
        "lam": ChannelNoise(s_lam * ARCSEC, R["lam"], H["lam"], d),
    }
    for name, c in noise.items():
        c.validate(name)
    if not -1.0 <= args.rho <= 1.0:
        raise TlsnoiseError(f"must lie in [-1, 1], got {args.rho}", field="--rho")
    return noise


def angle_sds(args: argparse.Namespace) -> tuple[float, float]:
    """``--sigma-phi`` and ``--sigma-lam`` [arcsec], each ``--sigma-angle`` when not given."""
    s_phi = args.sigma_angle if args.sigma_phi is None else args.sigma_phi
    s_lam = args.sigma_angle if args.sigma_lam is None else args.sigma_lam
    return s_phi, s_lam


def _pair(text: str, name: str, cast=float) -> tuple:
    try:
        a, b = text.split(":")
        return (cast(a), cast(b))
    except ValueError:
        raise TlsnoiseError(f"expected LOW:HIGH, got {text!r}", field=name) from None


def _origin(text: str) -> tuple:
    from ..io.checks import parse_origin

    try:
        return tuple(parse_origin(text))
    except TlsnoiseError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None


def _box(text: str) -> tuple:
    parts = text.split(",")
    if len(parts) != 3:
        raise TlsnoiseError(f"expected XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX, got {text!r}", field="box")
    return tuple(_pair(p, "box") for p in parts)


def add_patch_options(p: argparse.ArgumentParser) -> None:
    """How ``--scene`` finds planar patches: the local planarity test (noisy scans need a larger
    window or a looser threshold)."""
    p.add_argument(
        "--patch-window",
        type=int_at_least(3),
        default=None,
        help="with --scene: the window of the local planes, an odd number of cells (default 5; larger "
        "for noisy scans)",
    )
    p.add_argument(
        "--patch-variation",
        type=positive_float,
        default=None,
        help="with --scene: the largest surface variation of a locally planar window (default 0.01)",
    )


def patch_options(args: argparse.Namespace) -> Any:
    """The :class:`~tlsnoise.extraction.patches.PatchOptions` of the command line (``None``: the
    defaults); refused without ``--scene``."""
    given = [f"--patch-{k}" for k in ("window", "variation") if getattr(args, f"patch_{k}", None) is not None]
    if not given:
        return None
    if not args.scene:
        raise TlsnoiseError(
            f"{', '.join(given)} tune the patch search of --scene: give it with --scene", field="scene"
        )
    from ..extraction.patches import PatchOptions

    d = PatchOptions()
    return PatchOptions(
        window=args.patch_window or d.window, max_variation=args.patch_variation or d.max_variation
    )


def add_analysis_options(p: argparse.ArgumentParser) -> None:
    """The options of analyze (and of deform, which estimates a model from each epoch)."""
    add_region_options(p)
    add_estimation_options(p)


COLUMNS_HELP = (
    "names of an ASCII export's columns, in order, _ to skip one (e.g. x,y,z,_,_,_,intensity); "
    "default: the header (also //X Y Z ...) or, without one, x,y,z[,intensity[,red,green,blue]]"
)


def _columns(text: str) -> list[str]:
    from ..io.ascii import parse_columns

    try:
        return parse_columns(text)
    except TlsnoiseError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None


def add_region_options(p: argparse.ArgumentParser) -> None:
    """Where the target is: the options every command that fits a plane takes."""
    r = p.add_argument_group("region of interest (all given criteria must hold)")
    r.add_argument("--scan-index", type=int_at_least(0), default=0, help="scan number in a multi-scan file")
    r.add_argument("--cols", help="column window START:STOP (0-based, stop excluded)")
    r.add_argument("--rows", help="row window START:STOP")
    r.add_argument("--lam", help="horizontal-angle window LO:HI [deg]")
    r.add_argument("--phi", help="vertical-angle window LO:HI [deg, from the zenith]")
    r.add_argument("--box", help="xyz box XMIN:XMAX,YMIN:YMAX,ZMIN:ZMAX [m, scanner frame]")
    r.add_argument("--auto-plane", action="store_true", help="keep only the largest plane (RANSAC)")
    r.add_argument(
        "--origin",
        type=_origin,
        help="scanner position X,Y,Z [m] in the file's coordinates (for georeferenced LAS/CSV)",
    )
    r.add_argument("--columns", type=_columns, help=COLUMNS_HELP)
    r.add_argument(
        "--auto-threshold", type=positive_float, default=5.0, help="RANSAC distance threshold [mm]"
    )
    r.add_argument("--seed", type=int_at_least(0), default=0, help="seed of LMedS (default 0)")


def add_estimation_options(p: argparse.ArgumentParser) -> None:
    """How the noise is estimated: prior model, series, estimators, execution."""
    s = p.add_argument_group("instrument and prior model")
    g = s.add_mutually_exclusive_group()
    g.add_argument("--preset", help="resolution preset (EH, UH, SH, H) giving f_laser")
    g.add_argument("--f-laser", type=laser_frequency, help="laser measuring frequency [Hz]")
    s.add_argument(
        "--line-period",
        type=positive_float,
        help="time of one scanning line (mirror revolution) [s] (default: the file's time stamps, the "
        "preset's mirror speed, or the angular step with f_laser)",
    )
    s.add_argument(
        "--sigma-range", type=positive_float, default=0.3, help="prior range sd a [mm] (default 0.3)"
    )
    s.add_argument("--sigma-range-ppm", type=nonneg_float, default=0.0, help="prior range sd b [ppm of r]")
    s.add_argument(
        "--sigma-angle", type=positive_float, default=2.0, help="prior angle sd [arcsec] (default 2)"
    )
    s.add_argument("--sigma-phi", type=positive_float, help="prior vertical-angle sd [arcsec]")
    s.add_argument("--sigma-lam", type=positive_float, help="prior horizontal-angle sd [arcsec]")
    s.add_argument(
        "--rescale-prior",
        action="store_true",
        help="estimate the prior's scale (sigma0 of a first plane fit) and refit with every prior "
        "sd times it; recorded in result.json (options.prior_rescale)",
    )
    s.add_argument(
        "--allow-partial",
        action="store_true",
        help="when the source fit cannot run, write a model whose sources hold the prior (white noise) "
        "instead of stopping with the error (commands that read such a model warn)",
    )
    s.add_argument(
        "--observations",
        choices=["polar", "cartesian"],
        default="polar",
        help="fit polar (default) or Cartesian observations",
    )
    a = p.add_argument_group("series and estimators")
    a.add_argument(
        "--gaps",
        choices=["keep", "split", "concat"],
        default="keep",
        help="missing samples along a line: keep (default) leaves runs of at most --max-gap missing "
        "samples as gaps in time inside one series (the estimators handle them); split cuts the "
        "line at every missing sample; concat joins all inliers of a line",
    )
    a.add_argument(
        "--max-gap",
        type=int_at_least(0),
        default=3,
        help="longest run of missing samples kept inside a series with --gaps keep (default 3)",
    )
    a.add_argument(
        "--min-length",
        type=int_or_auto(8),
        default="auto",
        help="shortest residual series [samples]: an integer >= 8, or auto (default: the largest of "
        "128, 64, 32 that keeps 80%% of the points)",
    )
    a.add_argument(
        "--detrend",
        choices=["constant", "linear"],
        default="constant",
        help="remove each series' mean (default) or its least-squares straight line before the "
        "estimators (a trend along the line would otherwise pass for flicker noise)",
    )
    a.add_argument(
        "--paper-method",
        choices=["time", "frequency"],
        default="time",
        help="Butterworth search on the series (default) or on the periodogram",
    )
    a.add_argument("--zero-phase", action="store_true", help="zero-phase Butterworth filter")
    a.add_argument("--debiased", action="store_true", help="debiased Whittle for the fGn fits")
    x = p.add_argument_group("execution")
    x.add_argument(
        "--executor",
        choices=["auto", "serial", "processes", "dask"],
        default="auto",
        help="where the per-line analysis runs (default auto: processes above 2 M samples, else serial)",
    )
    x.add_argument(
        "--scheduler",
        type=scheduler_address,
        help="address of a running Dask scheduler, tcp://HOST:PORT (with --executor dask)",
    )
    x.add_argument(
        "--chunk-lines",
        type=int_at_least(1),
        help="lines per task (default: about a million samples per task)",
    )


def estimation_options_given(args: argparse.Namespace) -> list[str]:
    """The estimation options of ``args`` that differ from their defaults, as ``--flag`` names."""
    q = argparse.ArgumentParser(add_help=False)
    add_estimation_options(q)
    defaults = vars(q.parse_args([]))
    return ["--" + k.replace("_", "-") for k, v in defaults.items() if getattr(args, k, v) != v]


def region_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~tlsnoise.extraction.roi.Region` of the region options (units converted here)."""
    from ..extraction.roi import Region

    return Region(
        cols=_pair(args.cols, "cols", int) if args.cols else None,
        rows=_pair(args.rows, "rows", int) if args.rows else None,
        lam=tuple(v * DEG for v in _pair(args.lam, "lam")) if args.lam else None,
        phi=tuple(v * DEG for v in _pair(args.phi, "phi")) if args.phi else None,
        box=_box(args.box) if args.box else None,
        auto_plane=args.auto_plane,
        auto_threshold=args.auto_threshold * MM,
    )


def analysis_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The pipeline's keyword arguments from the command line: the region and origin, and the
    options through :class:`~tlsnoise.pipeline.options.AnalysisOptions` (validated there, SI units)."""
    from ..pipeline.options import AnalysisOptions

    region = region_from_args(args)
    if args.scheduler:
        from ..pipeline.analysis import resolve_executor
        from ..pipeline.executors import check_scheduler

        resolve_executor(args.executor, 0, args.scheduler)
        check_scheduler(args.scheduler)  # before any work
    opts = AnalysisOptions.from_cli_units(
        {
            "sigma_range": args.sigma_range,
            "sigma_range_ppm": args.sigma_range_ppm,
            "sigma_angle": args.sigma_angle,
            "sigma_phi": args.sigma_phi,
            "sigma_lam": args.sigma_lam,
            "f_laser": args.f_laser,
            "preset": args.preset if args.f_laser is None else None,
            "gaps": args.gaps,
            "max_gap": args.max_gap,
            "min_length": args.min_length,
            "detrend": args.detrend,
            "observations": args.observations,
            "seed": args.seed,
            "paper_method": args.paper_method,
            "zero_phase": args.zero_phase,
            "debiased": args.debiased,
            "rescale_prior": args.rescale_prior,
            "range_model": getattr(args, "range_model", "auto"),
            "executor": args.executor,
            "scheduler": args.scheduler,
            "chunk_lines": args.chunk_lines,
            "line_period": getattr(args, "line_period", None),
            "time_model": getattr(args, "time_model", "auto"),
            "allow_partial": getattr(args, "allow_partial", False),
        }
    )
    return {
        "region": region,
        "origin": args.origin,
        "columns": getattr(args, "columns", None),
        **opts.pipeline_kwargs(),
    }


def progress_reporter(quiet: bool) -> Any:
    """Bars on a terminal (tqdm), nothing in logs, pipes or with ``--quiet``."""
    from ..progress import Reporter, TqdmReporter

    return TqdmReporter() if (not quiet and sys.stderr.isatty()) else Reporter()


DENSE_EXPORT_MAX = 6000  # rows of the largest dense matrix `tlsnoise vcm` writes


def load_stochastic_model(
    path: str, shrink: float | None = None, need: tuple[str, ...] = (), command: str = ""
) -> Any:
    """The model file as a :class:`~tlsnoise.model.stochastic.StochasticModel`; ``need``: the channels
    the command cannot do without (an error naming the file and the missing ones)."""
    from ..model.schema import load_model
    from ..model.stochastic import StochasticModel
    from ..pipeline.partial import warn_if_priors

    doc = load_model(path)
    warn_if_priors(doc, path)
    m = StochasticModel.from_dict(doc)
    missing = [c for c in need if c not in m.channels]
    if missing:
        raise TlsnoiseError(
            f"the model has no {', '.join(missing)}: {command} needs the noise of {', '.join(need)}",
            path=path,
            field="sources",
        )
    if shrink is not None:
        m = m.shrink_cross(shrink)
    return m


EXIT_MOVED = 1  # deform: the fully populated VCM rejects "no deformation" (like grep's "found")
