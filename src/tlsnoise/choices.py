"""Names of options with a fixed set of values, in a module that imports nothing heavy (the CLI's
parser is built from them for ``--help``, which needs no NumPy)."""

RANGE_MODELS = ("constant", "incidence", "intensity", "incidence+intensity")
