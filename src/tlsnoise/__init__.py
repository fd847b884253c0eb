"""tlsnoise: how noisy and how correlated is your terrestrial laser scanner?

``tlsnoise.analyze(path, preset="SH")`` runs what ``tlsnoise analyze`` does and returns typed
results.  Library first: :mod:`tlsnoise.io` (scan readers/writers), :mod:`tlsnoise.simulation`
(digital twin), :mod:`tlsnoise.geometry` (plane fits), :mod:`tlsnoise.noise` (noise
characterisation), :mod:`tlsnoise.pipeline` (whole jobs; the options as
:class:`~tlsnoise.pipeline.options.AnalysisOptions`).  Radians,
metres and seconds everywhere inside; other units only at the CLI and in reports.
"""

from ._version import __version__
from .errors import TlsnoiseError, TlsnoiseWarning

# the rest on first use (PEP 562): `tlsnoise --help` needs no NumPy
_LAZY = {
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


def analyze(*scans, options=None, **overrides):
    """Analyse scans of planar targets (:func:`tlsnoise.pipeline.api.analyze`): one plane per target,
    the noise of range, phi and lam, typed results (``result.sources["r"]``, ``result.model``,
    ``result.save(dir)``)."""
    from .pipeline.api import analyze as _analyze

    return _analyze(*scans, options=options, **overrides)


__all__ = [
    "Preset",
    "Scan",
    "ScanMeta",
    "TlsnoiseError",
    "TlsnoiseWarning",
    "__version__",
    "analyze",
    "get_preset",
    "list_presets",
    "register_preset",
]
