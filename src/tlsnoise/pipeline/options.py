"""The options of an analysis: one frozen, validated object that the CLI, the campaign and the
Python API build and the pipeline reads.

Inside: SI units (metres, radians, hertz).  Its :meth:`AnalysisOptions.to_dict` is ``result.json``'s
``options`` view of them; :meth:`AnalysisOptions.from_cli_units` reads the units a user types
(millimetres, arcseconds, ppm), as the command line and a campaign file give them.  A misspelt or
invalid option fails on construction, naming it, before any file is read.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from ..choices import RANGE_MODELS
from ..errors import TlsnoiseError
from ..extraction.target import PolarPrior
from ..units import ARCSEC, MM

__all__ = ["CLI_DEFAULTS", "RUN_RECORD", "AnalysisOptions"]

CHOICES = {
    "gaps": ("keep", "split", "concat"),
    "detrend": ("constant", "linear"),
    "observations": ("polar", "cartesian"),
    "paper_method": ("time", "frequency"),
    "executor": ("auto", "serial", "processes", "dask"),
    "range_model": ("auto", *RANGE_MODELS),
    "time_model": ("auto", "continuous", "lines_independent"),
}


@dataclass(frozen=True)
class AnalysisOptions:
    """Every option of ``tlsnoise analyze`` (the CLI help says what each does).

    Attributes
    ----------
    prior
        Prior standard deviations of the observations (metres, radians): the Gauss-Helmert plane's
        weights, one start of the source fit, and what a source the geometry does not identify holds.
    f_laser, preset
        Laser measuring frequency [Hz], or the preset that gives it (at most one of the two; neither:
        the file's, and the preset the scan's angular step points to).
    gaps, max_gap, min_length, detrend
        The residual series (docs/method.md, step 5); ``min_length="auto"``: the largest of 128, 64,
        32 samples that keeps 80 % of the observed samples
        (:func:`~tlsnoise.extraction.residuals.choose_min_length`), an integer >= 8 otherwise.
    observations, seed
        Polar or Cartesian observations of the plane fit; the seed of LMedS.
    paper_method, zero_phase, debiased
        The paper's separation on the series or its periodogram, its filter, the debiased Whittle fits.
    rescale_prior
        Scale the prior by ``sigma0`` of a first plane fit.
    range_model
        The range noise's dependence on incidence and intensity (``"auto"``: chosen by BIC).
    executor, scheduler, chunk_lines
        Where the per-line work runs (the numbers are the same on each).
    line_period
        The time of one line (mirror revolution) [s]; ``None``: the file's time stamps, the preset's
        mirror speed or the angular step with ``f_laser`` (:mod:`tlsnoise.extraction.timing`).
    time_model
        How the noise runs across lines: ``"auto"`` (chosen by the likelihood of the line sums),
        ``"continuous"`` (flicker one process in time over the scan) or ``"lines_independent"``
        (:mod:`tlsnoise.noise.sources.continuous`).
    allow_partial
        A source fit that cannot run gives a result whose sources hold the prior, instead of
        :class:`~tlsnoise.pipeline.partial.SourceFitError`.
    """

    prior: PolarPrior = field(default_factory=PolarPrior)
    f_laser: float | None = None
    preset: str | None = None
    gaps: str = "keep"
    max_gap: int = 3
    min_length: int | str = "auto"
    detrend: str = "constant"
    observations: str = "polar"
    seed: int = 0
    paper_method: str = "time"
    zero_phase: bool = False
    debiased: bool = False
    rescale_prior: bool = False
    range_model: str = "auto"
    executor: str = "auto"
    scheduler: str | None = None
    chunk_lines: int | None = None
    line_period: float | None = None
    time_model: str = "auto"
    allow_partial: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.prior, PolarPrior):
            raise TlsnoiseError(
                f"expected a PolarPrior (tlsnoise.extraction.target.PolarPrior), got {self.prior!r}",
                field="prior",
            )
        for name, allowed in CHOICES.items():
            v = getattr(self, name)
            if v not in allowed:
                raise TlsnoiseError(f"must be one of {', '.join(allowed)}, got {v!r}", field=name)
        for name in ("zero_phase", "debiased", "rescale_prior", "allow_partial"):
            if not isinstance(getattr(self, name), bool):
                raise TlsnoiseError(f"must be true or false, got {getattr(self, name)!r}", field=name)
        for name, lo in (("max_gap", 0), ("min_length", 8), ("seed", 0)):
            v = getattr(self, name)
            if name == "min_length" and v == "auto":
                continue
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                extra = ' or "auto"' if name == "min_length" else ""
                raise TlsnoiseError(f"must be an integer >= {lo}{extra}, got {v!r}", field=name)
        if self.chunk_lines is not None and not (
            isinstance(self.chunk_lines, int)
            and not isinstance(self.chunk_lines, bool)
            and self.chunk_lines >= 1
        ):
            raise TlsnoiseError(f"must be an integer >= 1, got {self.chunk_lines!r}", field="chunk_lines")
        if self.f_laser is not None:
            from ..presets import check_f_laser

            check_f_laser(self.f_laser)
        if self.line_period is not None and not (
            isinstance(self.line_period, (int, float))
            and not isinstance(self.line_period, bool)
            and math.isfinite(self.line_period)
            and 0 < self.line_period <= 3600
        ):
            raise TlsnoiseError(
                f"must be a line period in seconds, in (0, 3600], got {self.line_period!r}",
                field="line_period",
            )
        if self.preset is not None:
            if self.f_laser is not None:
                raise TlsnoiseError("give either a preset or f_laser, not both", field="preset")
            from ..presets import get_preset

            get_preset(self.preset)  # an unknown preset names the known ones
        if not isinstance(self.prior, PolarPrior):
            raise TlsnoiseError("must be a PolarPrior (metres, radians)", field="prior")
        if self.scheduler is not None and self.executor != "dask":
            raise TlsnoiseError("a scheduler address needs executor 'dask'", field="scheduler")

    # ------------------------------------------------------------------ construction

    @classmethod
    def build(cls, **options: Any) -> AnalysisOptions:
        """From keyword arguments in SI units; an unknown name is an error naming it."""
        known = {f.name for f in fields(cls)}
        for k in options:
            if k not in known:
                raise TlsnoiseError(f"unknown option (expected one of {', '.join(sorted(known))})", field=k)
        return cls(**options)

    @classmethod
    def from_cli_units(cls, values: dict[str, Any]) -> AnalysisOptions:
        """From the names and units of the command line and campaign files (``sigma_range`` in mm,
        ``sigma_range_ppm`` in ppm, ``sigma_angle``, ``sigma_phi``, ``sigma_lam`` in arcseconds, the
        rest as :class:`AnalysisOptions`); missing names take their defaults.

        Examples
        --------
        >>> o = AnalysisOptions.from_cli_units({"sigma_range": 0.5, "sigma_angle": 2.0, "preset": "SH"})
        >>> round(o.prior.range_a * 1e3, 6), round(o.prior.phi * 206264.806, 4)  # mm, arcsec
        (0.5, 2.0)
        >>> AnalysisOptions.from_cli_units({"min_lenght": 64})
        Traceback (most recent call last):
        ...
        tlsnoise.errors.TlsnoiseError: field 'min_lenght': unknown option (expected one of ...)
        """
        v = {**CLI_DEFAULTS, **values}
        s_phi = v["sigma_phi"] if v.get("sigma_phi") is not None else v["sigma_angle"]
        s_lam = v["sigma_lam"] if v.get("sigma_lam") is not None else v["sigma_angle"]
        for name, val in (("sigma_range", v["sigma_range"]), ("sigma_phi", s_phi), ("sigma_lam", s_lam)):
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise TlsnoiseError(f"must be a positive number, got {val!r}", field=name)
        if not (isinstance(v["sigma_range_ppm"], (int, float)) and v["sigma_range_ppm"] >= 0):
            raise TlsnoiseError(
                f"must be a number >= 0, got {v['sigma_range_ppm']!r}", field="sigma_range_ppm"
            )
        from ..noise.sources.params import SIGMA_RANGE

        for name, val, c, unit, scale in (
            ("sigma_range", v["sigma_range"], "r", "mm", MM),
            ("sigma_phi", s_phi, "phi", "arcsec", ARCSEC),
            ("sigma_lam", s_lam, "lam", "arcsec", ARCSEC),
        ):
            lo, hi = SIGMA_RANGE[c]
            if not lo <= val * scale <= hi:
                raise TlsnoiseError(
                    f"the prior {val:g} {unit} is outside [{lo / scale:.3g}, {hi / scale:.3g}] {unit}, "
                    "the range of the source model",
                    field=name if c == "r" or values.get(name) is not None else "sigma_angle",
                )
        if v["sigma_range_ppm"] > 1000:
            raise TlsnoiseError(
                f"expected at most 1000 ppm (1 mm per metre), got {v['sigma_range_ppm']:g}",
                field="sigma_range_ppm",
            )
        prior = PolarPrior(v["sigma_range"] * MM, v["sigma_range_ppm"] * 1e-6, s_phi * ARCSEC, s_lam * ARCSEC)
        rest = {k: val for k, val in v.items() if k not in CLI_ONLY}
        return cls.build(prior=prior, **rest)

    def replace(self, **changes: Any) -> AnalysisOptions:
        """A copy with ``changes`` (validated)."""
        known = {f.name for f in fields(self)}
        for k in changes:
            if k not in known:
                raise TlsnoiseError(f"unknown option (expected one of {', '.join(sorted(known))})", field=k)
        return replace(self, **changes)

    # ------------------------------------------------------------------ use

    def pipeline_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :func:`tlsnoise.pipeline.analysis.analyze_points` and
        :func:`~tlsnoise.pipeline.analysis.analyze_targets` (the region and origin come with the
        targets)."""
        from ..presets import resolve_f_laser

        # allow_partial is the front doors' (tlsnoise.pipeline.partial.require_sources)
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("preset", "allow_partial")}
        d["f_laser"] = resolve_f_laser(self.preset, self.f_laser)
        d["options_record"] = self.to_dict()  # what result.json's options hold
        return d

    def to_dict(self) -> dict[str, Any]:
        """JSON view (SI units; the prior as :meth:`PolarPrior.to_dict`): the keys of
        ``result.json``'s ``options`` besides what the run records (:data:`RUN_RECORD`)."""
        d = asdict(self)
        d["prior"] = self.prior.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AnalysisOptions:
        """The inverse of :meth:`to_dict`; also reads ``result.json``'s ``options`` (whose
        :data:`RUN_RECORD` keys, what the run found, are skipped).  An unknown key is an error."""
        if not isinstance(d, dict):
            raise TlsnoiseError("expected a table of options", field="options")
        known = {f.name for f in fields(cls)}
        for k in d:
            if k not in known and k not in RUN_RECORD:
                raise TlsnoiseError(f"unknown option (expected one of {', '.join(sorted(known))})", field=k)
        kw = {k: v for k, v in d.items() if k in known}
        if "prior" in kw:
            p, keys = kw["prior"], ("range_a_m", "range_b", "phi_rad", "lam_rad")
            if not (isinstance(p, dict) and all(k in p for k in keys)):
                raise TlsnoiseError(f"expected a table with {', '.join(keys)}", field="prior")
            kw["prior"] = PolarPrior(*(p[k] for k in keys))
        return cls(**kw)

    @classmethod
    def from_toml(cls, path: str | Path) -> AnalysisOptions:
        """From a TOML file of options in the command line's names and units (the ``[options]``
        table of a campaign file, at the top level: ``sigma_range = 0.3`` [mm], ``sigma_angle`` [arcsec],
        ``min_length = 64``, ``preset = "SH"``, ...); a dash in a name is read as an underscore.
        Errors name the file and the option."""
        from .targets import read_toml

        doc = read_toml(Path(path), "the options file")
        values = {k.replace("-", "_"): v for k, v in doc.items()}
        try:
            return cls.from_cli_units(values)
        except TlsnoiseError as exc:
            raise TlsnoiseError(exc.message, path=str(path), field=exc.field) from exc


# the command line's and campaign files' names and defaults, in their units
CLI_DEFAULTS: dict[str, Any] = {
    "sigma_range": 0.3,
    "sigma_range_ppm": 0.0,
    "sigma_angle": 2.0,
    "sigma_phi": None,
    "sigma_lam": None,
}
CLI_ONLY = set(CLI_DEFAULTS)
# what result.json's options hold besides AnalysisOptions.to_dict: what the run found or was given
# with the scans
RUN_RECORD = frozenset({"region", "prior_rescale", "f_laser_source", "targets", "series_sample"})
