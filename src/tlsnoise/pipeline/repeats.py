"""Repeats as the referee: each repeat's own noise estimate, their consistency and the pooled value.

Repeated scans of one unmoved target from one position measure the same instrument noise: their
estimates must agree within their standard errors.  ``analyze --repeat`` fits the source model to
each repeat alone (as ``analyze`` of that scan would), and for every parameter identified in all
of them tests that they agree (a repeat whose own fit fails is named and left out of the test):

``chi2 = sum_i (x_i - x_w)^2 / se_i^2`` with ``x_w = sum_i x_i / se_i^2 / sum_i 1 / se_i^2``,
``K - 1`` degrees of freedom (``K`` repeats).  The pooled value is ``x_w`` with
``se_w = (sum_i 1 / se_i^2)^(-1/2)``; where the repeats disagree (``p < 0.05``) the pooled SE is
inflated by the Birge ratio ``sqrt(chi2 / (K - 1))`` (Birge 1932; the scale factor of the
Particle Data Group's averages), and the record says why: the model leaves out something that
differs between the repeats (their SEs are too small for the scatter they show), so no single
repeat's SE is to be believed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ALPHA", "consistency", "repeat_estimates"]

ALPHA = 0.05  # the repeats disagree where the consistency test's p lies below this
PARAMETERS = ("sigma", "R", "H")


def consistency(values: list[float], ses: list[float], alpha: float = ALPHA) -> dict[str, Any]:
    """The consistency test and the pooled value of one parameter over ``K >= 2`` repeats (module
    docstring): ``chi2``, ``dof``, ``p``, ``agree``, ``pooled``, ``pooled_se`` (inflated where they
    disagree), ``birge`` (the inflation factor, 1 where they agree)."""
    from scipy.stats import chi2 as chi2_dist

    x = np.asarray(values, float)
    s = np.asarray(ses, float)
    if x.size < 2 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(s)) and np.all(s > 0)):
        raise ValueError("expected two or more finite values with positive standard errors")
    w = 1.0 / s**2
    xw = float(np.sum(w * x) / np.sum(w))
    c2 = float(np.sum(w * (x - xw) ** 2))
    dof = int(x.size - 1)
    p = float(chi2_dist.sf(c2, dof))
    agree = p >= alpha
    birge = 1.0 if agree else math.sqrt(c2 / dof)
    return {
        "chi2": c2,
        "dof": dof,
        "p": p,
        "agree": agree,
        "pooled": xw,
        "pooled_se": float(birge / math.sqrt(np.sum(w))),
        "birge": birge,
    }


def repeat_estimates(fits: list[Any], names: list[str]) -> dict[str, Any]:
    """Each repeat's estimates (its own source fit, or ``(fit, why)`` as ``source_fit`` returns it;
    ``None`` where it failed) and, per source and parameter identified in every repeat whose own fit
    ran (two or more), :func:`consistency`; ``verdict`` in one line, naming a repeat whose fit failed."""
    per = []
    for f, nm in zip(fits, names, strict=True):
        f, why = f if isinstance(f, tuple) else (f, None)
        if f is None:
            per.append({"name": nm, "sources": None, "error": why or "its own source fit failed"})
            continue
        per.append(
            {
                "name": nm,
                "sources": {
                    s: {
                        "value": {k: float(getattr(f[s], k)) for k in PARAMETERS},
                        "se": {k: f[s].se.get(k) for k in PARAMETERS},
                        "identified": {k: bool(f[s].identified[k]) for k in PARAMETERS},
                        "at_bound": f[s].origin["H"].value == "bound",
                    }
                    for s in ("r", "phi", "lam")
                },
            }
        )
    tests: dict[str, dict[str, Any]] = {}
    for s in ("r", "phi", "lam"):
        for k in PARAMETERS:
            rows = [p["sources"][s] for p in per if p["sources"] is not None]
            if len(rows) < 2:
                continue
            if not all(r["identified"][k] and not r["at_bound"] and r["se"][k] for r in rows):
                continue
            tests.setdefault(s, {})[k] = consistency(
                [r["value"][k] for r in rows], [r["se"][k] for r in rows]
            )
    bad = [f"{s} {k}" for s, d in tests.items() for k, t in d.items() if not t["agree"]]
    failed = [p for p in per if p["sources"] is None]
    if failed and len(per) - len(failed) < 2:
        verdict = (
            "repeats: the own fit of "
            + "; ".join(f"{p['name']} failed ({p['error']})" for p in failed)
            + ", so their consistency cannot be tested"
        )
    elif not tests:
        verdict = "repeats: no parameter identified in every repeat, so their consistency cannot be tested"
    elif bad:
        verdict = (
            f"repeats disagree beyond their standard errors in {', '.join(bad)} (p < {ALPHA:g}): the model "
            "leaves out something that differs between them; the pooled SEs are inflated by the Birge ratio"
        )
    else:
        verdict = f"repeats agree within their standard errors in every tested parameter (p >= {ALPHA:g})"
    if failed and len(per) - len(failed) >= 2:
        verdict += (
            f" (tested over the {len(per) - len(failed)} repeats whose own fit ran; "
            + "; ".join(f"{p['name']}'s failed: {p['error']}" for p in failed)
            + ")"
        )
    return {"repeats": per, "tests": tests, "verdict": verdict}
