"""The Python entry point: ``tlsnoise.analyze(...)``, what ``tlsnoise analyze`` does, returning typed
results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..extraction.roi import Region
from .multi import analyze_targets
from .options import AnalysisOptions
from .partial import require_sources
from .result import AnalysisResult
from .single import analyze_file
from .spec import TargetSpec, scan_path

__all__ = ["analyze"]


def analyze(
    *scans: str | Path | TargetSpec,
    options: AnalysisOptions | None = None,
    region: Region | None = None,
    origin: Any = None,
    columns: Any = None,
    **overrides: Any,
) -> AnalysisResult:
    """Analyse one or several planar targets: one plane each, one noise model for all.

    What ``tlsnoise analyze`` does (docs/method.md): per target a Gauss-Helmert plane fit (Eq. 1)
    with LMedS outlier rejection, the residual series along the scanning lines, and from the
    misclosures of every target's inliers the noise of each observation, range ``r``, vertical
    angle ``phi`` and horizontal angle ``lam``: white noise plus fractional Gaussian noise, standard
    deviation ``sigma``, flicker share ``R``, Hurst exponent ``H`` (the corrected Eq. 7, step 9).

    Parameters
    ----------
    *scans : str, os.PathLike or TargetSpec
        Scan files (PTX, E57, LAS/LAZ, ASCII exports .txt/.asc/.xyz/.pts/.csv, NPZ), each one target
        cut out by ``region``, or :class:`~tlsnoise.pipeline.spec.TargetSpec` (a file with a region,
        scan index and name of its own).  Several targets share one source model: tilted ones
        identify the angles.
    options : AnalysisOptions, dict or None
        The analysis options (:class:`~tlsnoise.pipeline.options.AnalysisOptions`, SI units; a dict
        goes through :meth:`~tlsnoise.pipeline.options.AnalysisOptions.from_dict`); ``None``: the
        defaults, those of the command line.
    region : Region or None
        The region of interest of the scans given as paths
        (:class:`~tlsnoise.extraction.roi.Region`: index windows, angle windows [rad], a box [m]);
        ``None``: the whole scan.
    origin : array_like of 3 floats or None
        The scanner position ``X, Y, Z`` [m] in the coordinates of a georeferenced file, subtracted
        from every point (:func:`~tlsnoise.io.read_scans`); ``None``: the points as stored.
    columns : str or None
        The names of an ASCII export's columns (``"x,y,z,_,intensity"``; :mod:`tlsnoise.io.ascii`);
        ``None``: from its header, or its number of columns.
    **overrides
        Fields of :class:`~tlsnoise.pipeline.options.AnalysisOptions` on top of ``options``, in SI
        units, e.g. ``preset="SH"`` (the laser frequency and mirror speed of a preset),
        ``f_laser=1.016e6`` [Hz], ``min_length=64`` [samples: the shortest residual series;
        ``"auto"`` the default],
        ``max_gap=3`` [samples], ``line_period=0.02`` [s], ``prior=PolarPrior(range_a=3e-4,
        phi=9.7e-6, lam=9.7e-6)`` [m, rad], ``range_model="constant"``, ``time_model="auto"``,
        ``seed=0``, ``allow_partial=True``.  An unknown or invalid one fails here, before any
        file is read, naming it (:class:`~tlsnoise.errors.TlsnoiseError` with its ``field``).

    Returns
    -------
    AnalysisResult
        :class:`~tlsnoise.pipeline.result.AnalysisResult`: ``print(result.summary())`` the answer
        table; ``result.sources`` the source fit
        (:class:`~tlsnoise.noise.sources.results.SourceFit`) with ``params`` (``params.r.sigma``
        [m]), ``bse`` (standard errors, same names), ``cov_params()`` (their labelled covariance),
        ``conf_int()`` (Wald intervals, NaN where not identified) and ``result.sources["r"]`` (a
        :class:`~tlsnoise.noise.sources.results.SourceEstimate`); ``result.model`` the stochastic
        model; ``result.save(dir)`` writes what the command writes.

    Raises
    ------
    TlsnoiseError
        A bad argument or option, or an unreadable scan; its subclass
        :class:`~tlsnoise.pipeline.partial.SourceFitError` when the source fit cannot run (unless
        ``allow_partial``).

    Examples
    --------
    >>> import tlsnoise
    >>> from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation
    >>> import tempfile, pathlib
    >>> tmp = pathlib.Path(tempfile.mkdtemp())
    >>> ptx = write_simulation(simulate_panel(PanelScenario(seed=1)), tmp / "panel")["ptx"]
    >>> res = tlsnoise.analyze(ptx, preset="SH")
    >>> res  # doctest: +ELLIPSIS
    <AnalysisResult: 1 target, ... points; sigma_r ...±... mm, sigma_phi not identified, ...>
    >>> res.sources["r"].identified["sigma"], res.sources["phi"].identified["sigma"]
    (True, False)
    >>> round(res.sources.params.r.sigma * 1e3, 1)  # the range noise [mm], simulated 0.3
    0.3
    >>> bool(res.sources.bse.r.sigma < 0.1 * res.sources.params.r.sigma)
    True
    >>> res.sources.cov_params().names[0]
    'r.sigma'
    """
    from ..errors import TlsnoiseError

    # the arguments checked here, with the fields the command line names, before any file is read
    if isinstance(options, dict):
        options = AnalysisOptions.from_dict(options)
    elif options is not None and not isinstance(options, AnalysisOptions):
        raise TlsnoiseError(
            f"expected an AnalysisOptions (or a dict for AnalysisOptions.from_dict), got {options!r}",
            field="options",
        )
    if region is not None and not isinstance(region, Region):
        raise TlsnoiseError(
            f"expected a Region (tlsnoise.extraction.roi.Region) or None, got {region!r}", field="region"
        )
    opts = options or AnalysisOptions()
    if overrides:
        opts = opts.replace(**overrides)
    if not scans:
        raise TlsnoiseError("give one or more scans", field="scans")
    specs = [s if isinstance(s, TargetSpec) else TargetSpec(scan_path(s, "scans"), region) for s in scans]
    kw = opts.pipeline_kwargs()
    if len(specs) == 1:
        t = specs[0]
        res = analyze_file(t.path, t.scan_index, region=t.region, origin=origin, columns=columns, **kw)
    else:
        res = analyze_targets(specs, origin=origin, columns=columns, **kw)
    return require_sources(res, opts.allow_partial)
