"""No silent fallback: an analysis whose source fit could not run is an error unless the user asked
for a partial result (``--allow-partial``, ``AnalysisOptions(allow_partial=True)``); a model whose
sources all hold the prior is warned about by the commands that use it."""

from __future__ import annotations

import warnings
from typing import Any

from ..errors import SourceFitError, TlsnoiseWarning

__all__ = ["SourceFitError", "estimate_model", "require_sources", "warn_if_priors", "warn_on_result"]

REMEDY = "fix that, or give --allow-partial (allow_partial=True) for a model whose sources hold the prior"


def require_sources(result: Any, allow_partial: bool = False) -> Any:
    """``result`` (an :class:`~tlsnoise.pipeline.analysis.AnalysisResult`), or
    :class:`SourceFitError` when its source fit failed and ``allow_partial`` is false; warns where
    the numbers may not describe one plane (:func:`warn_on_result`)."""
    err = getattr(result, "source_error", None)
    if err and getattr(result, "sources", None) is None and not allow_partial:
        raise SourceFitError(f"no source fit: {err}; {REMEDY}")
    warn_on_result(result)
    return result


OUTLIER_SHARE = 0.25  # of a region's points rejected by LMedS: above, the region holds more than a plane


def warn_on_result(result: Any) -> None:
    """Warn (not only note) when a target's region lost more than :data:`OUTLIER_SHARE` of its points
    as outliers of its plane (a second plane, clutter), and when the source likelihood is multimodal:
    then the estimates describe the plane LMedS kept, or are not unique for this geometry."""
    targets = getattr(result, "targets", ()) or ()
    if targets:
        planes = [(t.get("name"), t.get("plane") or {}) for t in targets]
    else:
        pl = result.plane
        planes = [(result.scan_info.get("source"), {"n_points": pl.n_points, "n_outliers": pl.n_outliers})]
    for name, pl in planes:
        n, o = pl.get("n_points"), pl.get("n_outliers")
        if n and o is not None and o > OUTLIER_SHARE * (n + o):
            warnings.warn(
                f"{name}: {o} of the region's {n + o} points ({100 * o / (n + o):.0f} %) are outliers of "
                "its plane: the region holds more than one plane (or clutter), and the estimates describe "
                "the plane kept; choose a tighter region (tlsnoise preview shows the candidates) or "
                "analyze --scene",
                TlsnoiseWarning,
                stacklevel=3,
            )
    fit = getattr(result, "sources", None)
    if fit is not None and getattr(fit, "multimodal", False):
        warnings.warn(
            "the likelihood of the source fit is multimodal: another start reached an optimum of nearly the "
            "same likelihood with estimates more than one standard error away (result.json sources.optima), "
            "so the estimates are not unique for this geometry; more targets, or targets of other tilts "
            "(tlsnoise plan), would decide",
            TlsnoiseWarning,
            stacklevel=3,
        )


def warn_if_priors(doc: dict[str, Any], what: str) -> None:
    """Warn when every source of the model document ``doc`` (``what``: the file or epoch, for the
    message) holds its prior: its covariance is the prior's, not an estimate."""
    srcs = doc.get("sources") if isinstance(doc, dict) else None
    if not isinstance(srcs, dict) or not srcs:
        return
    origins = [(s.get("origin") or {}).get("sigma") for s in srcs.values() if isinstance(s, dict)]
    if origins and all(o == "prior" for o in origins):
        warnings.warn(
            f"{what}: every source holds its prior (white noise at the analysis' prior; no source was "
            "estimated, e.g. a run with --allow-partial): the covariance is the prior's, not the scanner's",
            TlsnoiseWarning,
            stacklevel=3,
        )


def estimate_model(scan: Any, source: str = "", allow_partial: bool = False, **kw: Any) -> Any:
    """The stochastic model of one scan as a :class:`~tlsnoise.model.stochastic.StochasticModel`,
    without writing files: :func:`~tlsnoise.pipeline.analysis.analyze_scan` (``kw`` its options;
    its source fit required unless ``allow_partial``), then the model document ``analyze`` writes to
    ``model.json`` (:func:`tlsnoise.model.schema.build_model`; ``source`` its file name).  What
    ``deform`` uses for the models of its epochs."""
    from ..model.schema import build_model
    from ..model.stochastic import StochasticModel
    from .single import analyze_scan

    doc = build_model(require_sources(analyze_scan(scan, **kw), allow_partial), source)
    warn_if_priors(doc, source or "the scan's model")
    return StochasticModel.from_dict(doc)
