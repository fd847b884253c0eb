"""Several settings (paper Fig. 5 right, Sec. 3.2.2): straight lines of the cut-off ``fc`` [Hz],
``R_FN/tot`` and ``r_c`` against the laser measuring frequency, and the model they predict.

The source model's estimates (``result.json`` ``sources``: the noise of range, phi and lam
themselves) get their lines too, ``sources.{r,phi,lam}.{sigma,R,H}``, from the settings where the
parameter is identified (the others are left out and counted in ``n``).

Each input is the ``result.json`` of one analysis at one ``f_laser``. The per-scan means of the
per-line statistics are fitted by ordinary least squares (``scipy.stats.linregress``: slope,
intercept, their standard errors, R^2). The source estimates carry their own standard errors: their
lines are weighted least squares with weights ``1 / se_i^2``, and the SEs of slope and intercept are
propagated from the settings' SEs, ``(X' W X)^-1``, inflated by ``chi2 / dof`` where the scatter about
the line exceeds what those SEs allow (the Birge ratio; ``chi2`` and its p-value are reported as a
test of the straight line).  Through two settings a line has no scatter to judge it: it says so
(``warning``) and leaves R^2 out.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import TlsnoiseError
from ..observations import CHANNELS

__all__ = ["SCHEMA", "calibrate", "predict", "weighted_line"]

SCHEMA = "tlsnoise.calibration/1"

QUANTITIES = ("fc_hz", "R_fn_tot", "R_joint", "H")
SOURCE_QUANTITIES = ("sigma", "R", "H")


def _source_values(doc: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """The identified source estimates of a ``result.json`` and their SEs (``se``; None where not
    identified or absent)."""
    src = (doc.get("sources") or {}).get("sources") or {}
    out = {}
    for c in CHANNELS:
        p = src.get(c) or {}
        idf, se = p.get("identified") or {}, p.get("se") or {}
        out[c] = {q: (p.get(q) if idf.get(q) else None) for q in SOURCE_QUANTITIES}
        out[c]["se"] = {q: (se.get(q) if idf.get(q) else None) for q in SOURCE_QUANTITIES}
    return out


TWO_SETTINGS = (
    "two settings: the line passes through both points; nothing tests the straight line, and its "
    "uncertainty comes from the settings' own SEs alone (none where they have none)"
)


def _fin(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _no_line(n: int) -> dict[str, Any]:
    return {"n": n, "slope": None, "intercept": None, "slope_se": None, "intercept_se": None, "r2": None}


def _line(x: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Ordinary least squares of ``y`` on ``x`` (the per-scan means, which carry no SE of their own)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2 or np.ptp(x) == 0:
        return _no_line(int(x.size))
    from scipy import stats  # imported here: scipy.stats takes half a second to import

    r = stats.linregress(x, y)
    out = {"n": int(x.size), "slope": float(r.slope), "intercept": float(r.intercept)}
    if x.size == 2:
        return {**out, "slope_se": None, "intercept_se": None, "r2": None, "warning": TWO_SETTINGS}
    return {
        **out,
        "slope_se": _fin(r.stderr),
        "intercept_se": _fin(r.intercept_stderr),
        "r2": _fin(r.rvalue**2),
    }


def weighted_line(x: np.ndarray, y: np.ndarray, se: np.ndarray) -> dict[str, Any]:
    """Weighted least-squares line of ``y`` on ``x`` with known standard errors ``se`` of ``y``.

    ``slope_se_from_settings`` / ``intercept_se_from_settings`` are propagated from ``se`` alone,
    ``(X' W X)^-1`` with ``W = diag(se^-2)``; ``slope_se`` / ``intercept_se`` are those times
    ``sqrt(max(1, chi2 / dof))``, ``chi2 = sum(w e^2)`` of the residuals ``e``, so that a scatter
    larger than the settings' SEs widens the interval and a smaller one does not narrow it.
    ``p_line`` is ``P(chi2_dof > chi2)``: a small value says the settings do not lie on one line
    within their SEs.  Points without a finite positive SE are left out.
    """
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(se) & (se > 0)
    x, y, se = x[ok], y[ok], se[ok]
    if x.size < 2 or np.ptp(x) == 0:
        return {**_no_line(int(x.size)), "weighted": True}
    from scipy.special import chdtrc

    w = 1.0 / se**2
    X = np.column_stack([np.ones_like(x), x])
    C = np.linalg.inv(X.T @ (w[:, None] * X))  # the propagated covariance of (intercept, slope)
    beta = C @ (X.T @ (w * y))
    e = y - X @ beta
    chi2, dof = float(np.sum(w * e * e)), int(x.size - 2)
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    out = {
        "n": int(x.size),
        "slope": float(beta[1]),
        "intercept": float(beta[0]),
        "slope_se": _fin(math.sqrt(C[1, 1] * scale)),
        "intercept_se": _fin(math.sqrt(C[0, 0] * scale)),
        "slope_se_from_settings": _fin(math.sqrt(C[1, 1])),
        "intercept_se_from_settings": _fin(math.sqrt(C[0, 0])),
        "chi2": chi2 if dof > 0 else None,
        "dof": dof,
        "p_line": float(chdtrc(dof, chi2)) if dof > 0 else None,
        "r2": None,
        "weighted": True,
    }
    if dof > 0:
        ss = float(np.sum(w * (y - np.sum(w * y) / np.sum(w)) ** 2))
        out["r2"] = _fin(1.0 - chi2 / ss) if ss > 0 else None  # all settings equal: nothing to explain
    else:
        out["warning"] = TWO_SETTINGS
    return out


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

    def src_col(c: str, q: str, se: bool = False) -> np.ndarray:
        vals = [(st["sources"][c]["se"] if se else st["sources"][c]).get(q) for st in settings]
        return np.array([np.nan if v is None else v for v in vals], float)

    srcs = {
        c: {q: weighted_line(x, src_col(c, q), src_col(c, q, se=True)) for q in SOURCE_QUANTITIES}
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
