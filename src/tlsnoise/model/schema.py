"""The stochastic model file (docs/method.md, step 10): versioned JSON, written by ``analyze``, read
by ``vcm``, ``adjust`` and ``deform``.

Schema ``tlsnoise.model/3`` (:data:`SCHEMA`) is schema 2 with ``time`` (the time model, required)
and ``surface``; schema 2 files still read, their lines independent.  Schema 2::

    {"schema": "tlsnoise.model/2",
     "units": "metres, radians, seconds", "f_laser_hz": float | null, "preset": str | null,
     "source": {...as in schema 1...},
     "sources": {"r" | "phi" | "lam": {            # the noise of the observations themselves
         "sigma": float, "R": float, "H": float,   # the values the VCM uses [m or rad; share; 1]
         "se": {"sigma", "R", "H"},                # null where the value is the prior
         "identified": {"sigma", "R", "H"},        # by the rule of tlsnoise.noise.sources
         "origin": {"sigma", "R", "H"},            # "estimate", "prior" or, for H, "bound"
         "unit": "m" | "rad", "note": str (when not identified)}},
     "cross": {"rho": float, "H": float, "se": {"rho"}, "identified": {"rho"},
               "origin": "estimate" | "prior", "r_c": null} | null,
     "range_model": {"kind": "constant" | "incidence" | ..., "kappa": float, "b": float, ...},
     "estimation": {"names": ["r.sigma", "r.R", "r.H", ...], "cov": [[...]]} | null,
                                      # joint covariance of the estimated parameters (cluster-robust,
                                      # optional)
     "across_lines": {"verdict": str, "p_independent": float | null, "independent": bool | null,
                      "time_model": "lines_independent",
                      "T_line_s": float | null, "T_line_source": str | null} | null,
                                      # (optional) the test of independent lines; the covariance
                                      # treats lines as independent; T_line: one line's time
     "time": {"model": "continuous" | "lines_independent", "samples_per_line": float | null,
              "T_line_s": float | null, "T_line_source": str | null, "chosen_by": str,
              "neg2loglik": {...}, "adequacy": {...}},     # schema 3: the time model (required)
     "surface": {"sigma_m", "se_sigma_m", "length_m", "detected", "n_repeats", ...} | null,
                                      # schema 3, from repeated scans (analyze --repeat): the
                                      # repeatable surface term; it cancels in deform between epochs
                                      # seen on the same cells
     "targets": [{"name", "file"}, ...],
     "residual_channels": {...schema 1's "channels": statistics of the residual series...},
     "residual_cross": {...schema 1's "cross"...} | null,
     "notes": [str, ...]}

A parameter that the geometry does not identify holds the prior: ``sigma`` of the analysis' prior,
``R = 0`` (white), ``H = 0.5``; ``origin`` says so.  The residual statistics stay in the file,
labelled as such: they describe the misclosure seen through each residual channel, not the noise
of the observation.

Schema ``tlsnoise.model/1`` (still read: its ``channels`` are used as the observation noise)::

    {"schema": "tlsnoise.model/1",
     "units": "metres, radians, seconds",
     "f_laser_hz": float | null, "preset": str | null,
     "source": {"file": str, "tlsnoise_version": str, "command": [..], "estimator": str},
     "channels": {"r" | "phi" | "lam": {
         "sigma": float,          # standard deviation of the channel's noise [m or rad]
         "R": float,              # flicker share of the model variance, 0..1
         "H": float | null,       # Hurst exponent of the fGn part (fn_model "fgn")
         "d": float | null,       # exponent of the power-law part (fn_model "powerlaw")
         "fn_model": "fgn" | "powerlaw",
         "fc_hz": float | null, "fc_cycles_per_sample": float | null,   # paper's cut-off (mean)
         "R_fn_tot_paper": float | null,                               # paper's R_FN/tot [%] (mean)
         "n_lines": int, "se": {"sigma": .., "R": .., "H": ..}}},
     "cross": {"sigma2_phi_lam": float, "r_c": float, "shrunk_by": float (when shrunk)} | null,
     "notes": [str, ...] (when there is something to say)}

The per-channel ``sigma, R, H`` come from one joint white + fGn Whittle fit pooled over all lines of the
scan (:func:`tlsnoise.noise.estimators.fit_pooled`); ``sigma2_phi_lam`` and ``r_c`` are the
length-weighted means over the lines, the cross block shrunk where it would make the covariance of
the scan's longest line not positive definite (:func:`usable_model`): every model file tlsnoise
writes passes ``tlsnoise vcm``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .._version import __version__
from ..errors import TlsnoiseError
from ..observations import CHANNELS

__all__ = ["SCHEMA", "load_model", "validate_model"]

SCHEMA = "tlsnoise.model/3"
SCHEMA_2 = "tlsnoise.model/2"
SCHEMA_1 = "tlsnoise.model/1"
SCHEMAS = (SCHEMA_1, SCHEMA_2, SCHEMA)
SOURCE_SCHEMAS = (SCHEMA_2, SCHEMA)  # the observation noise as "sources"

# plausible standard deviations: below the rounding of float coordinates, above a metre or a radian
# there is no scanner noise (and the squares stay far from float overflow and underflow)
SIGMA_RANGE = {"r": (1e-12, 10.0, "m"), "phi": (1e-15, 0.1, "rad"), "lam": (1e-15, 0.1, "rad")}


def _num(
    doc: dict,
    key: str,
    where: str,
    path: str | None,
    lo: float | None = None,
    hi: float | None = None,
    optional: bool = False,
) -> float | None:
    v = doc.get(key)
    if v is None and optional:
        return None
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) > 1e300:
        v = math.inf
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise TlsnoiseError(f"expected a finite number, got {v!r}", path=path, field=f"{where}.{key}")
    if lo is not None and v < lo:
        raise TlsnoiseError(f"must be >= {lo}, got {v}", path=path, field=f"{where}.{key}")
    if hi is not None and v > hi:
        raise TlsnoiseError(f"must be <= {hi}, got {v}", path=path, field=f"{where}.{key}")
    return float(v)


def validate_model(doc: Any, path: str | None = None) -> dict[str, Any]:
    """Check a model document against schema ``tlsnoise.model/3``, ``/2`` or ``/1``; returns it or
    raises."""
    if not isinstance(doc, dict):
        raise TlsnoiseError("expected a JSON object", path=path)
    if doc.get("schema") not in SCHEMAS:
        raise TlsnoiseError(
            f"expected schema {SCHEMA!r} (or the older {SCHEMA_2!r}, {SCHEMA_1!r}), "
            f"found {doc.get('schema')!r}",
            path=path,
            field="schema",
        )
    key = "sources" if doc["schema"] in SOURCE_SCHEMAS else "channels"
    chans = doc.get(key)
    if not isinstance(chans, dict) or not chans:
        raise TlsnoiseError(f"expected an object of {key}", path=path, field=key)
    for c, ch in chans.items():
        if c not in CHANNELS:
            raise TlsnoiseError(f"unknown {key[:-1]} {c!r} (expected r, phi, lam)", path=path, field=key)
        if not isinstance(ch, dict):
            raise TlsnoiseError("expected an object", path=path, field=f"{key}.{c}")
        where = f"{key}.{c}"
        lo, hi, unit = SIGMA_RANGE[c]
        sig = _num(ch, "sigma", where, path)
        if not lo <= sig <= hi:
            raise TlsnoiseError(
                f"the standard deviation must lie in [{lo:g}, {hi:g}] {unit}, got {sig:g}",
                path=path,
                field=f"{where}.sigma",
            )
        _num(ch, "R", where, path, 0.0, 1.0)
        fm = ch.get("fn_model", "fgn")
        if fm not in ("fgn", "powerlaw"):
            raise TlsnoiseError(
                f"expected 'fgn' or 'powerlaw', got {fm!r}", path=path, field=f"{where}.fn_model"
            )
        if fm == "fgn":
            _open_unit(_num(ch, "H", where, path, 0.0, 1.0), path, f"{where}.H")
        else:
            _num(ch, "d", where, path, -0.5, 1.5)
        if key == "sources":
            _check_flags(ch, where, path)
    cross = doc.get("cross")
    if cross is not None:
        if not isinstance(cross, dict):
            raise TlsnoiseError("expected an object or null", path=path, field="cross")
        if key == "sources":
            _num(cross, "rho", "cross", path, -1.0, 1.0)
            _open_unit(_num(cross, "H", "cross", path, 0.0, 1.0), path, "cross.H")
        else:
            _num(cross, "sigma2_phi_lam", "cross", path)
            _num(cross, "r_c", "cross", path, 0.0, 1.0)
    _num(doc, "f_laser_hz", "model", path, 0.0, optional=True)
    if doc.get("estimation") is not None:
        _check_estimation(doc["estimation"], path)
    if doc["schema"] == SCHEMA:
        _check_time(doc.get("time"), path)
        _check_surface(doc.get("surface"), path)
    return doc


def _check_time(t: Any, path: str | None) -> None:
    """Schema 3's ``time``: the time model and, for ``"continuous"``, the samples of a line period."""
    from .stochastic import TIME_MODELS

    if not isinstance(t, dict):
        raise TlsnoiseError("expected an object with 'model' (the time model)", path=path, field="time")
    if t.get("model") not in TIME_MODELS:
        raise TlsnoiseError(
            f"expected one of {', '.join(TIME_MODELS)}, got {t.get('model')!r}", path=path, field="time.model"
        )
    cont = t["model"] == "continuous"
    _num(t, "samples_per_line", "time", path, 1.0, MAX_SAMPLES_PER_LINE, optional=not cont)
    _num(t, "T_line_s", "time", path, 0.0, MAX_T_LINE_S, optional=True)
    for key in ("T_line_source", "chosen_by"):
        _kind(t, key, str, "a string or null", "time", path)
    for key in ("neg2loglik", "adequacy"):
        _kind(t, key, dict, "an object or null", "time", path)


# a line of more than 1e9 samples or lasting more than a day is no scanner's (and 1e300 samples per
# line gave lags beyond floating point); a repeatable surface of more than 1 m sd is not a target's,
# one correlated over less than a micrometre is below every scanner's footprint
MAX_SAMPLES_PER_LINE = 1e9
MAX_T_LINE_S = 86400.0
SURFACE_SIGMA_MAX = 1.0
SURFACE_LENGTH = (1e-6, 1e4)


def _kind(doc: dict, key: str, types: type | tuple, what: str, where: str, path: str | None) -> None:
    """``doc[key]``, where present and not null, is of ``types``."""
    v = doc.get(key)
    if v is not None and not isinstance(v, types):
        raise TlsnoiseError(f"expected {what}, got {v!r}", path=path, field=f"{where}.{key}")


def _check_surface(sf: Any, path: str | None) -> None:
    """Schema 3's ``surface`` (null, or the repeatable surface term of repeated scans): ``detected``
    a boolean, ``sigma_m`` in [0, 1] m, ``length_m`` in [1e-6, 1e4] m, both required when
    ``detected``; ``se_sigma_m`` >= 0; the counts non-negative integers."""
    if sf is None:
        return
    if not isinstance(sf, dict):
        raise TlsnoiseError("expected an object or null", path=path, field="surface")
    det = sf.get("detected", False)
    if not isinstance(det, bool):
        raise TlsnoiseError(f"expected true or false, got {det!r}", path=path, field="surface.detected")
    _num(sf, "sigma_m", "surface", path, 0.0, SURFACE_SIGMA_MAX, optional=not det)
    _num(sf, "se_sigma_m", "surface", path, 0.0, optional=True)
    lo, hi = SURFACE_LENGTH
    _num(sf, "length_m", "surface", path, lo, hi, optional=not det)
    for key in ("n_repeats", "n_cells"):
        v = sf.get(key)
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 1e15):
            raise TlsnoiseError(
                f"expected a non-negative integer, got {v!r}", path=path, field=f"surface.{key}"
            )
    for key in ("note", "covariance", "method"):
        _kind(sf, key, str, "a string or null", "surface", path)
    _kind(sf, "covariogram", list, "a list or null", "surface", path)
    _kind(sf, "attribution", dict, "an object or null", "surface", path)


def _open_unit(v: float | None, path: str | None, field: str) -> None:
    """A Hurst exponent of fGn lies strictly between 0 and 1."""
    if v is not None and not 0.0 < v < 1.0:
        raise TlsnoiseError(f"a Hurst exponent of fGn must lie in (0, 1), got {v:g}", path=path, field=field)


PARAMETERS = ("sigma", "R", "H")
ORIGINS = ("estimate", "prior", "bound")


def _check_flags(ch: dict[str, Any], where: str, path: str | None) -> None:
    """A source's ``origin`` (per parameter "estimate", "prior" or "bound") and ``identified`` (per
    parameter true or false), where present."""
    for key, ok, what in (
        ("origin", lambda v: v in ORIGINS, f"one of {', '.join(ORIGINS)}"),
        ("identified", lambda v: isinstance(v, bool), "true or false"),
    ):
        if key not in ch:
            continue
        v = ch[key]
        if not isinstance(v, dict) or not set(v) <= set(PARAMETERS):
            raise TlsnoiseError(
                f"expected an object with keys among {', '.join(PARAMETERS)}",
                path=path,
                field=f"{where}.{key}",
            )
        for par, x in v.items():
            if not ok(x):
                raise TlsnoiseError(f"expected {what}, got {x!r}", path=path, field=f"{where}.{key}.{par}")


def _check_estimation(est: Any, path: str | None) -> None:
    """``estimation``: parameter names ``source.parameter`` and their symmetric covariance."""
    names = est.get("names") if isinstance(est, dict) else None
    cov = est.get("cov") if isinstance(est, dict) else None
    if not isinstance(names, list) or not isinstance(cov, list):
        raise TlsnoiseError("expected an object with 'names' and 'cov'", path=path, field="estimation")
    for n in names:
        src, _, par = str(n).partition(".")
        if not isinstance(n, str) or src not in CHANNELS or par not in PARAMETERS:
            raise TlsnoiseError(
                f"expected names like 'r.sigma', 'phi.R', 'lam.H', got {n!r}",
                path=path,
                field="estimation.names",
            )
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise TlsnoiseError(f"names given more than once: {dup}", path=path, field="estimation.names")
    try:
        C = [[float(x) for x in row] for row in cov]
    except (TypeError, ValueError):
        raise TlsnoiseError("expected a matrix of numbers", path=path, field="estimation.cov") from None
    k = len(names)
    if len(C) != k or any(len(row) != k for row in C):
        raise TlsnoiseError(
            f"expected a {k} x {k} matrix (one row per name)", path=path, field="estimation.cov"
        )
    for i in range(k):
        if not all(math.isfinite(x) for x in C[i]) or C[i][i] < 0:
            raise TlsnoiseError(
                "expected finite numbers and non-negative variances", path=path, field="estimation.cov"
            )
        for j in range(i):
            if abs(C[i][j] - C[j][i]) > 1e-9 * math.sqrt(C[i][i] * C[j][j]) + 1e-300:
                raise TlsnoiseError("the matrix must be symmetric", path=path, field="estimation.cov")
    # positive semi-definite, judged scale-free on the correlation matrix (a sigma in metres beside an
    # H of order 1 would make an absolute tolerance meaningless)
    import numpy as np

    A = np.array(C, float).reshape(k, k)
    d = np.sqrt(np.diag(A))
    pos = d > 0
    if np.any(np.abs(A[~pos]) > 0):
        raise TlsnoiseError(
            "a parameter with variance 0 has non-zero covariances", path=path, field="estimation.cov"
        )
    Rm = A[np.ix_(pos, pos)] / np.outer(d[pos], d[pos])
    if Rm.size and float(np.linalg.eigvalsh(Rm)[0]) < -1e-8:
        raise TlsnoiseError(
            f"not positive semi-definite (smallest eigenvalue of its correlation matrix "
            f"{float(np.linalg.eigvalsh(Rm)[0]):.3g}): not a covariance",
            path=path,
            field="estimation.cov",
        )


def load_model(path: str | Path) -> dict[str, Any]:
    """Read and validate a model file."""
    from ..io.atomic import read_json

    return validate_model(read_json(path, "a tlsnoise model file"), str(path))


def build_model(result: Any, source_file: str = "", command: list[str] | None = None) -> dict[str, Any]:
    """The model document of an :class:`~tlsnoise.pipeline.analysis.AnalysisResult`."""
    from ..noise.estimators.results import finite_or_none

    summ = result.residual_summary()
    # estimated by the analysis (tlsnoise.pipeline.analysis.pooled_fits): writing a model estimates
    # nothing
    pooled = result.pooled
    if pooled is None:
        raise TlsnoiseError(
            "the result holds no pooled fits (an AnalysisResult from tlsnoise.pipeline.analysis has "
            "them): nothing to write into the model",
            field="pooled",
        )
    chans = {}
    for c in CHANNELS:
        series = result.series.channel(c)
        pf = pooled[c]
        var = float(pf["sigma2_wn"][0] + pf["sigma2_fn"][0])
        se_var = math.hypot(float(pf.se["sigma2_wn"][0]), float(pf.se["sigma2_fn"][0]))
        chans[c] = {
            "sigma": math.sqrt(var),
            "R": float(pf["R_model"][0]),
            "H": float(pf["H"][0]),
            "d": None,
            "unit": "m" if c == "r" else "rad",  # of sigma; R in 0..1
            "fn_model": "fgn",
            "fc_hz": summ[c]["fc_hz"]["mean"],
            "fc_cycles_per_sample": summ[c]["fc_cycles_per_sample"]["mean"],
            "R_fn_tot_paper": summ[c]["R_fn_tot"]["mean"],
            "n_lines": len(series),
            "se": {
                "sigma": se_var / (2 * math.sqrt(var)) if var > 0 else None,
                "R": float(pf.se["R_model"][0]),
                "H": float(pf.se["H"][0]),
            },
            "flags": pf.flag_names(0),
            # adequacy of the pooled fit (tlsnoise.noise.adequacy) and, at a bound, the one-sided
            # profile bound (tlsnoise.noise.intervals): R <= .. when no flicker is detected, H >= ..
            "gof": {
                "milhoj_p": finite_or_none(pf["gof_p"][0]),
                "low_band_p": finite_or_none(pf["gof_low_p"][0]),
                "flicker_lr": finite_or_none(pf.options.get("flicker_lr", math.nan)),
            },
            "bounds": pf.options.get("edge_bounds", {}),
            "adequacy": summ[c]["adequacy"],
        }
    cross = None
    if "r_c" in summ and summ["r_c"]["weighted_mean"] is not None:
        cross = {
            "sigma2_phi_lam": summ["sigma2_phi_lam"]["weighted_mean"],
            "r_c": summ["r_c"]["weighted_mean"],
            "corr0": summ["corr0_phi_lam"]["weighted_mean"],
        }
    doc = {
        "schema": SCHEMA,
        "units": "metres, radians, seconds",
        "f_laser_hz": result.f_laser,
        "preset": result.scan_info.get("likely_preset"),
        "source": {
            "file": source_file,
            "tlsnoise_version": __version__,
            "command": command or [],
            "estimator": "observation noise: maximum Whittle likelihood of the misclosures of every "
            "target (tlsnoise.noise.sources); residual statistics: joint white + fGn Whittle, pooled "
            "over lines",
        },
        # the across-line verdict before the numbers: the covariance below treats lines as
        # independent; where the test rejects that, the model does not describe the correlation
        # across lines
        "across_lines": _across_summary(result),
        "time": time_entry(result),
        "surface": getattr(result.sources, "surface", None) if result.sources is not None else None,
        **model_sources(result.sources, result.plane.prior),
        "targets": [{"name": t.get("name"), "file": t.get("file")} for t in result.to_targets()],
        "residual_channels": chans,
        "residual_cross": cross,
    }
    if result.sources is None:
        doc["notes"] = [f"no source fit ({result.source_error}): every source holds the prior (white noise)"]
    elif result.sources.notes:
        doc["notes"] = list(result.sources.notes)
    return usable_model(doc, int(result.series.lengths.max()))


PRIOR_R, PRIOR_H = 0.0, 0.5  # a source whose flicker is not identified: white noise


def time_entry(result: Any) -> dict[str, Any]:
    """Schema 3's ``time``: the time model the source fit chose (``"lines_independent"`` where it
    could not judge: the line period unknown or too few lines) with the samples of a line period."""
    fit = getattr(result, "sources", None)
    tm = getattr(getattr(fit, "across", None), "time", None) if fit is not None else None
    timing = getattr(result, "timing", None) or {}
    out = {
        "model": "lines_independent",
        "samples_per_line": None,
        "T_line_s": timing.get("T_line_s"),
        "T_line_source": timing.get("T_line_source"),
        "chosen_by": "not judged: the line period is unknown or no target has 10 lines",
    }
    if tm:
        out.update(
            model=tm["model"],
            samples_per_line=tm["samples_per_line"],
            chosen_by=tm["note"],
            neg2loglik=tm["neg2loglik"],
        )
        if "adequacy" in tm:
            out["adequacy"] = tm["adequacy"]
    return out


def _across_summary(result: Any) -> dict[str, Any] | None:
    """The across-line test in the model file: verdict, p-value, and the time model the covariance
    assumes (lines independent: each line's noise starts afresh)."""
    a = result.across_lines() if hasattr(result, "across_lines") else None
    if a is None:
        return None
    timing = getattr(result, "timing", None) or {}
    return {
        "verdict": a["verdict"],
        "p_independent": a["p_independent"],
        "independent": a["independent"],
        "time_model": time_entry(result)["model"],
        "T_line_s": timing.get("T_line_s"),
        "T_line_source": timing.get("T_line_source"),
    }


def model_sources(fit: Any, prior: Any) -> dict[str, Any]:
    """The ``sources``, ``cross`` and ``range_model`` entries of a schema-2 model: estimates where
    identified, the prior elsewhere (``origin`` says which)."""
    pr = {"r": prior.range_a, "phi": prior.phi, "lam": prior.lam}
    out: dict[str, Any] = {}
    for s in CHANNELS:
        p = fit.params[s] if fit is not None else None
        idf = p["identified"] if p is not None else {"sigma": False, "R": False, "H": False}
        # H held at the upper bound of its box (conservative): the model uses it, marked "bound"
        held = p is not None and idf["R"] and p["origin"]["H"] == "bound"
        ent = {
            "sigma": p["sigma"] if idf["sigma"] else pr[s],
            "R": p["R"] if idf["R"] else PRIOR_R,
            "H": p["H"] if (idf["R"] and idf["H"]) or held else PRIOR_H,
        }
        ent["fn_model"] = "fgn"
        ent["se"] = {k: (p["se"][k] if p is not None and idf[k] else None) for k in ("sigma", "R", "H")}
        if p is not None and "flicker" in p:
            ent["flicker"] = p["flicker"]
        ent["identified"] = dict(idf)
        ent["origin"] = {k: "estimate" if idf[k] else "prior" for k in ("sigma", "R", "H")}
        if held:
            ent["origin"]["H"] = "bound"
        ent["unit"] = "m" if s == "r" else "rad"
        if p is not None and "ci95" in p:
            ent["ci95"] = p["ci95"]
            ent["ci95_method"] = p.get("ci95_method")  # profile likelihood or delta method
        if not idf["sigma"]:
            from ..noise.sources import GEOMETRY_HINT

            ent["note"] = f"not identified by this geometry: {GEOMETRY_HINT[s]} would identify it"
        out[s] = ent
    cross = None
    if fit is not None and fit.cross is not None and fit.cross["identified"]["rho"]:
        cross = {
            "rho": fit.cross["rho"],
            "H": fit.cross["H"],
            "se": {"rho": fit.cross["se"]["rho"]},
            "identified": {"rho": True},
            "origin": "estimate",
            "r_c": None,
        }
    rm = dict(fit.range_model) if fit is not None else {"kind": "constant", "kappa": 0.0, "b": 0.0}
    est = getattr(fit, "estimation", None) if fit is not None else None
    return {"sources": out, "cross": cross, "range_model": rm, "estimation": est}


def usable_model(doc: dict[str, Any], n: int, steps: int = 10) -> dict[str, Any]:
    """``doc`` with a covariance that is positive definite for lines of ``n`` samples.

    The channel blocks always are; the phi/lam cross block (Eq. 5, length-weighted means of the
    per-line estimates) can be too strong for them.  Then it is shrunk by the largest factor in
    [0, 1] (bisection, ``steps`` halvings) that passes the check of ``tlsnoise vcm``
    (:meth:`~tlsnoise.model.stochastic.StochasticModel.check_spd`), and ``cross.shrunk_by`` and a
    note record it, so that ``vcm``, ``adjust`` and ``deform`` can use every model file tlsnoise
    writes.
    """
    from .stochastic import StochasticModel

    cross = doc.get("cross")
    key = "rho" if doc.get("schema") in SOURCE_SCHEMAS else "sigma2_phi_lam"
    if not cross or not cross.get(key):
        return doc
    model = StochasticModel.from_dict(doc)

    def ok(factor: float) -> bool:
        try:
            model.shrink_cross(factor).check_spd(n)
        except TlsnoiseError:
            return False
        return True

    if ok(1.0):
        return doc
    lo, hi = 0.0, 1.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    cross = dict(cross, **{key: cross[key] * lo}, shrunk_by=lo)
    note = (
        f"the phi/lam cross block of the line estimates was not positive definite with the channel "
        f"blocks for lines of {n} samples; it was shrunk by the factor {lo:.4f} (the largest that is)"
    )
    return dict(doc, cross=cross, notes=[*doc.get("notes", []), note])
