"""The Python entry point: ``tlsnoise.analyze(...)``, what ``tlsnoise analyze`` does, returning typed
results."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..extraction.roi import Region
from .analysis import TargetSpec, analyze_file, analyze_targets
from .options import AnalysisOptions
from .partial import require_sources
from .result import AnalysisResult
from .spec import scan_path

__all__ = ["analyze"]


def analyze(
    *scans: str | Path | TargetSpec,
    options: AnalysisOptions | None = None,
    region: Region | None = None,
    origin: Any = None,
    columns: Any = None,
    **overrides: Any,
) -> AnalysisResult:
    """Analyse one or several targets: one plane each, one source model for all (``tlsnoise analyze``).

    Parameters
    ----------
    *scans
        Scan files (PTX, E57, LAS/LAZ, CSV, NPZ), each one target with ``region``, or
        :class:`~tlsnoise.pipeline.analysis.TargetSpec` for a region of their own.
    options
        The analysis options (:class:`~tlsnoise.pipeline.options.AnalysisOptions`, SI units).
    region, origin
        The region of interest of the scans given as paths; the scanner position of georeferenced files.
    columns
        The names of an ASCII export's columns (``"x,y,z,_,intensity"``; :mod:`tlsnoise.io.ascii`).
    **overrides
        Options by name on top of ``options`` (e.g. ``preset="SH"``, ``min_length=64``); an unknown or
        invalid one fails here, before any file is read, naming it.

    Returns
    -------
    AnalysisResult
        ``result.sources["r"]`` is a :class:`~tlsnoise.noise.sources.SourceEstimate`, ``result.model``
        the stochastic model, ``result.save(dir)`` writes what the command writes.

    Examples
    --------
    >>> import tlsnoise
    >>> from tlsnoise.simulation import PanelScenario, simulate_panel, write_simulation
    >>> import tempfile, pathlib
    >>> tmp = pathlib.Path(tempfile.mkdtemp())
    >>> ptx = write_simulation(simulate_panel(PanelScenario(seed=1)), tmp / "panel")["ptx"]
    >>> res = tlsnoise.analyze(ptx, preset="SH")
    >>> res.sources["r"].identified["sigma"], res.sources["phi"].identified["sigma"]
    (True, False)
    >>> round(res.sources["r"].sigma * 1e3, 1)  # the range noise [mm], simulated 0.3
    0.3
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
