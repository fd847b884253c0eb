"""Several settings (paper Fig. 5 right, Sec. 3.2.2): straight lines of the cut-off ``fc`` [Hz],
``R_FN/tot`` and ``r_c`` against the laser measuring frequency, and the model they predict.

The source model's estimates (``result.json`` ``sources``: the noise of range, phi and lam
themselves) get their lines too, ``sources.{r,phi,lam}.{sigma,R,H}``, from the settings where the
parameter is identified (the others are left out and counted in ``n``).

Each input is the ``result.json`` of one analysis at one ``f_laser``; the per-scan means are fitted by
ordinary least squares (``scipy.stats.linregress``: slope, intercept, their standard errors, R^2).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import TlsnoiseError
from ..observations import CHANNELS

__all__ = ["SCHEMA", "calibrate", "predict"]

SCHEMA = "tlsnoise.calibration/1"

QUANTITIES = ("fc_hz", "R_fn_tot", "R_joint", "H")
SOURCE_QUANTITIES = ("sigma", "R", "H")


def _source_values(doc: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """The identified source estimates of a ``result.json`` (None where not identified or absent)."""
    src = (doc.get("sources") or {}).get("sources") or {}
    out = {}
    for c in CHANNELS:
        p = src.get(c) or {}
        idf = p.get("identified") or {}
        out[c] = {q: (p.get(q) if idf.get(q) else None) for q in SOURCE_QUANTITIES}
    return out


def _line(x: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2 or np.ptp(x) == 0:
        return {
            "n": int(x.size),
            "slope": None,
            "intercept": None,
            "slope_se": None,
            "intercept_se": None,
            "r2": None,
        }
    from scipy import stats  # imported here: scipy.stats takes half a second to import

    r = stats.linregress(x, y)
    se_ok = x.size > 2

    def fin(v: float) -> float | None:
        return float(v) if math.isfinite(v) else None

    return {
        "n": int(x.size),
        "slope": float(r.slope),
        "intercept": float(r.intercept),
        "slope_se": fin(r.stderr) if se_ok else None,
        "intercept_se": fin(r.intercept_stderr) if se_ok else None,
        "r2": fin(r.rvalue**2),
    }


def calibrate(results: list[dict[str, Any]], names: list[str] | None = None) -> dict[str, Any]:
    """Straight-line fits against ``f_laser`` from several ``result.json`` documents."""
    if len(results) < 2:
        raise TlsnoiseError(
            "calibration needs at least two results at different laser frequencies", field="results"
        )
    names = names or [str(i) for i in range(len(results))]
    f = []
    for nm, r in zip(names, results, strict=True):
        fl = r.get("scan", {}).get("f_laser_hz")
        if fl is None:
            raise TlsnoiseError(
                "the result has no laser measuring frequency (analyze with --preset or --f-laser)",
                path=nm,
                field="f_laser_hz",
            )
        f.append(float(fl))
    x = np.array(f)
    if np.unique(x).size < 2:
        raise TlsnoiseError("all results have the same laser frequency", field="f_laser_hz")
    settings = []
    for nm, r, fl in zip(names, results, f, strict=True):
        s = r["summary"]
        settings.append(
            {
                "source": nm,
                "f_laser_hz": fl,
                **{c: {q: s[c][q]["mean"] for q in QUANTITIES} for c in CHANNELS},
                "r_c": s.get("r_c", {}).get("mean"),
                "sources": _source_values(r),
            }
        )

    def col(c: str, q: str) -> np.ndarray:
        return np.array([np.nan if st[c][q] is None else st[c][q] for st in settings], float)

    chans = {c: {q: _line(x, col(c, q)) for q in QUANTITIES} for c in CHANNELS}
    srcs = {
        c: {
            q: _line(
                x,
                np.array([np.nan if st["sources"][c][q] is None else st["sources"][c][q] for st in settings]),
            )
            for q in SOURCE_QUANTITIES
        }
        for c in CHANNELS
    }
    rc = np.array([np.nan if st["r_c"] is None else st["r_c"] for st in settings], float)
    return {
        "schema": SCHEMA,
        "tlsnoise_version": __version__,
        "x": "f_laser_hz",
        "settings": settings,
        "channels": chans,
        "r_c": _line(x, rc),
        "sources": srcs,
    }


def predict(cal: dict[str, Any], f_laser: float) -> dict[str, Any]:
    """The quantities the calibration lines predict at ``f_laser`` (clipped to their valid ranges)."""
    if cal.get("schema") != SCHEMA:
        raise TlsnoiseError(f"expected schema {SCHEMA!r}", field="schema")

    def at(line: dict[str, Any]) -> float | None:
        if line.get("slope") is None:
            return None
        return line["intercept"] + line["slope"] * f_laser

    out: dict[str, Any] = {"f_laser_hz": f_laser, "channels": {}}
    for c, qs in cal["channels"].items():
        p = {q: at(line) for q, line in qs.items()}
        for q in ("R_fn_tot", "R_joint"):
            if p.get(q) is not None:
                p[q] = min(max(p[q], 0.0), 100.0)
        if p.get("fc_hz") is not None:
            p["fc_hz"] = min(max(p["fc_hz"], 0.0), 0.5 * f_laser)
            p["fc_cycles_per_sample"] = p["fc_hz"] / f_laser
        out["channels"][c] = p
    out["sources"] = {}
    for c, qs in (cal.get("sources") or {}).items():
        p = {q: at(line) for q, line in qs.items()}
        if p.get("sigma") is not None:
            p["sigma"] = max(p["sigma"], 0.0)
        if p.get("R") is not None:
            p["R"] = min(max(p["R"], 0.0), 1.0)
        out["sources"][c] = p
    rc = at(cal["r_c"])
    out["r_c"] = None if rc is None else min(max(rc, 0.0), 1.0)
    fr = [s["f_laser_hz"] for s in cal["settings"]]
    out["extrapolated"] = not (min(fr) <= f_laser <= max(fr))
    return out
