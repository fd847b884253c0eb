"""The residual statistics of a ``result.json`` as the CLI and the report show them: per channel
the verdict on the white + fGn model first, then the numbers, in the user's units.

The channel's R and H are the pooled fit's (``model.json`` ``residual_channels``: one joint white +
fGn Whittle fit over all lines, far less affected by the short-line bias than a mean of per-line
estimates); the lines' H is shown beside it as the median over the lines where H is estimated, with
the count of lines at the bound.  Where the pooled estimate sits at a bound, the one-sided profile
bound replaces estimate +- SE (``R <= x %`` when no flicker is detected, ``H >= x`` at the upper
bound).  Nothing here computes an estimate: it formats what the analysis wrote.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["CHANNEL_ORDER", "residual_channels_view"]

from ..observations import CHANNELS as CHANNEL_ORDER


def _num(v: Any, spec: str, scale: float = 1.0) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v * scale, spec)


def residual_channels_view(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Per channel: ``channel``, ``verdict`` (``"adequate"``, ``"not adequate"`` or ``"not tested"``),
    ``problems``, ``advice``, ``notes`` (sentences), ``evidence`` and ``pooled_evidence`` (the tests
    over the lines and on the pooled fit, one line each) and the
    strings ``R_paper`` [%], ``fc_hz``, ``R`` [%], ``H``, ``H_lines`` and ``R_lines`` (the mean of the
    per-line R, bias-corrected by :mod:`tlsnoise.noise.bias`, with the uncorrected mean)."""
    s = doc["summary"]
    model = doc.get("model") or {}
    pooled = model.get("residual_channels") or {}
    out = []
    for c in CHANNEL_ORDER:
        cs = s[c]
        ad = cs.get("adequacy") or {"verdict": "not tested", "problems": [], "advice": [], "notes": []}
        pc = pooled.get(c) or {}
        bounds = pc.get("bounds") or {}
        if "R_upper" in bounds:
            b = bounds["R_upper"]["bound"]
            R = f"no flicker: R <= {100 * b:.1f} % (95 %)" if b is not None else "no flicker (R not bounded)"
            H = "-"
        else:
            R = f"{_num(pc.get('R'), '.1f', 100)} +- {_num((pc.get('se') or {}).get('R'), '.1f', 100)} %"
            if "H_lower" in bounds:
                b = bounds["H_lower"]["bound"]
                H = f"at the bound: H >= {b:.3f} (95 %)" if b is not None else "at the bound (not bounded)"
            else:
                H = f"{_num(pc.get('H'), '.3f')} +- {_num((pc.get('se') or {}).get('H'), '.3f')}"
        hl = cs["H"]
        n_hi = hl.get("n_at_upper_bound", 0)
        n_all = hl.get("n_all", hl.get("n", 0))
        if hl.get("median_all") is not None:
            H_lines = f"median {_num(hl['median_all'], '.3f')} of {n_all}"
        else:
            H_lines = f"median at the bound of {n_all}"
        if n_hi:
            H_lines += f" ({n_hi} at the bound)"
        rcs = cs.get("R_model_joint_corrected") or {}
        raw = cs.get("R_model_joint") or {}
        if rcs.get("mean") is not None:
            R_lines = (
                f"mean {rcs['mean']:.1f} % of {rcs.get('n', '-')} (bias-corrected, which puts the "
                f"mean near the pooled R by construction; {_num(raw.get('mean'), '.1f')} % uncorrected)"
            )
        else:
            R_lines = f"mean {_num(raw.get('mean'), '.1f')} % (not bias-corrected)"
        mil = ad.get("milhoj") or {}
        low = ad.get("low_band") or {}
        evidence = (
            f"Milhoj's test rejects in {mil.get('lines_rejecting', '-')} of {ad.get('n_lines', '-')} lines "
            f"(binomial p = {_num(mil.get('p_binomial'), '.2g')}), the low-band test in "
            f"{low.get('lines_rejecting', '-')} (p = {_num(low.get('p_binomial'), '.2g')})"
        )
        gof = pc.get("gof") or {}
        pooled_evidence = (
            f"the fit pooled over the lines: Milhoj p = {_num(gof.get('milhoj_p'), '.2g')}, "
            f"low band p = {_num(gof.get('low_band_p'), '.2g')}"
        )
        out.append(
            {
                "channel": c,
                "verdict": ad.get("verdict", "not tested"),
                "problems": list(ad.get("problems", [])),
                "advice": list(ad.get("advice", [])),
                "notes": list(ad.get("notes", [])),
                "evidence": evidence,
                "pooled_evidence": pooled_evidence,
                "R_paper": _num(cs["R_fn_tot"]["mean"], ".1f"),
                "fc_hz": _num(cs["fc_hz"]["mean"], ".4g"),
                "R": R,
                "H": H,
                "H_lines": H_lines,
                "R_lines": R_lines,
            }
        )
    return out
