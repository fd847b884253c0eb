"""Build the API reference (HTML, from the docstrings) with pdoc.

    python docs/build_api.py [--out docs/api]

Every warning pdoc raises (a docstring it cannot parse, a reference it cannot resolve, a module that
does not import) is an error here; the test suite runs this build (tests/test_docs.py).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

# the public API, in the order of the pipeline: reading, region and plane, residual series, noise
# estimators, source model, stochastic model and VCM, adjustment and deformation, outputs and
# report, the whole jobs (a package here brings its submodules)
MODULES = [
    "tlsnoise",
    "tlsnoise.io",
    "tlsnoise.pipeline.targets",
    "tlsnoise.scan",
    "tlsnoise.presets",
    "tlsnoise.geometry",
    "tlsnoise.extraction.roi",
    "tlsnoise.extraction.target",
    "tlsnoise.extraction.residuals",
    "tlsnoise.extraction.timing",
    "tlsnoise.noise.characterize",
    "tlsnoise.noise.butterworth",
    "tlsnoise.noise.estimators",
    "tlsnoise.noise.crosscorr",
    "tlsnoise.noise.spectra",
    "tlsnoise.noise.adequacy",
    "tlsnoise.noise.intervals",
    "tlsnoise.noise.bias",
    "tlsnoise.noise.sources",
    "tlsnoise.model",
    "tlsnoise.adjustment",
    "tlsnoise.report",
    "tlsnoise.pipeline.api",
    "tlsnoise.pipeline.result",
    "tlsnoise.pipeline.summary",
    "tlsnoise.pipeline.analysis",
    "tlsnoise.pipeline.calibration",
    "tlsnoise.pipeline.campaign",
    "tlsnoise.pipeline.executors",
    "tlsnoise.progress",
    "tlsnoise.simulation",
    "tlsnoise.simulation.plan",
]


def build(out: str | Path) -> list[Path]:
    """Write the reference into ``out``; returns the pages written.  Warnings raise."""
    # NumPy 1.26's numpy.testing (which SciPy imports) runs lscpu when first imported, which pdoc
    # refuses while it imports the documented modules: import it before
    import numpy.testing  # noqa: F401
    import pdoc
    import pdoc.render

    import tlsnoise

    # the package root loads its names on first use (PEP 562); pdoc reads the module's dict
    for name in tlsnoise.__all__:
        getattr(tlsnoise, name)
    pdoc.render.configure(docformat="numpy", show_source=False, search=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        pdoc.pdoc(*MODULES, output_directory=Path(out))
    return sorted(Path(out).rglob("*.html"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(Path(__file__).with_name("api")), help="output folder")
    args = ap.parse_args()
    pages = build(args.out)
    print(f"{len(pages)} pages in {args.out} (open {Path(args.out) / 'index.html'})")


if __name__ == "__main__":
    main()
