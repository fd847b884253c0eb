"""tlsnoise: how noisy and how correlated is your terrestrial laser scanner?

Library first: :mod:`tlsnoise.io` (scan readers/writers), :mod:`tlsnoise.simulation` (digital twin),
:mod:`tlsnoise.geometry` (plane fits), :mod:`tlsnoise.noise` (noise characterisation).  Radians,
metres and seconds everywhere inside; other units only at the CLI and in reports.
"""

from ._version import __version__
from .errors import TlsnoiseError, TlsnoiseWarning
from .presets import Preset, get_preset, list_presets, register_preset
from .scan import Scan, ScanMeta

__all__ = [
    "Preset",
    "Scan",
    "ScanMeta",
    "TlsnoiseError",
    "TlsnoiseWarning",
    "__version__",
    "get_preset",
    "list_presets",
    "register_preset",
]
