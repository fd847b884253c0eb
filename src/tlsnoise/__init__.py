"""tlsnoise: how noisy and how correlated is your terrestrial laser scanner?

``tlsnoise.analyze(path, preset="SH")`` runs what ``tlsnoise analyze`` does and returns an
:class:`~tlsnoise.pipeline.result.AnalysisResult`: ``print(res.summary())`` is the answer table,
``res.sources.params``, ``res.sources.bse``, ``res.sources.cov_params()`` and
``res.sources.conf_int()`` the numbers (statsmodels' pattern).  The options are an
:class:`~tlsnoise.pipeline.options.AnalysisOptions`, a target of several a
:class:`~tlsnoise.pipeline.spec.TargetSpec` with its :class:`~tlsnoise.extraction.roi.Region`;
:func:`~tlsnoise.io.read_scan` reads a scan.  Library first: :mod:`tlsnoise.io` (scan
readers/writers), :mod:`tlsnoise.simulation` (digital twin), :mod:`tlsnoise.geometry` (plane fits),
:mod:`tlsnoise.noise` (noise characterisation), :mod:`tlsnoise.pipeline` (whole jobs).  Radians,
metres and seconds everywhere inside; other units only at the CLI and in reports.
"""

from ._version import __version__
from .errors import TlsnoiseError, TlsnoiseWarning

# the rest on first use (PEP 562): `import tlsnoise` and `tlsnoise --help` need no NumPy
_LAZY = {
    "analyze": "pipeline.api",
    "AnalysisOptions": "pipeline.options",
    "AnalysisResult": "pipeline.result",
    "TargetSpec": "pipeline.spec",
    "Region": "extraction.roi",
    "read_scan": "io",
    "read_scans": "io",
    "Preset": "presets",
    "get_preset": "presets",
    "list_presets": "presets",
    "register_preset": "presets",
    "Scan": "scan",
    "ScanMeta": "scan",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'tlsnoise' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


__all__ = [
    "AnalysisOptions",
    "AnalysisResult",
    "Preset",
    "Region",
    "Scan",
    "ScanMeta",
    "TargetSpec",
    "TlsnoiseError",
    "TlsnoiseWarning",
    "__version__",
    "analyze",
    "get_preset",
    "list_presets",
    "read_scan",
    "read_scans",
    "register_preset",
]
