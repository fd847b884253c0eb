"""``tlsnoise series`` as a library call: characterise residual series one already has (one column
per channel), with the layout of one line of ``result.json`` plus the model verdict and, at a bound,
the one-sided profile bounds (docs/method.md, steps 7-8b)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import detrend as _detrend
from ..io.series import read_series
from ..noise.adequacy import series_adequacy
from ..noise.characterize import characterize
from ..noise.intervals import edge_bounds

__all__ = ["BYTES_PER_SAMPLE", "characterize_columns", "characterize_file"]

# memory of the estimators per sample of a channel, beside the start-grid blocks (which take at most
# a quarter of the budget, tlsnoise.noise.estimators.optimiser.grid_start): measured 720 MB peak for
# 10^6 samples of 3 channels under a 1 GiB budget (BENCHMARKS.md), i.e. about 125 bytes a sample
BYTES_PER_SAMPLE = 160


def characterize_file(
    path: str | Path,
    f_laser: float | None = None,
    *,
    detrend: str = "constant",
    zero_phase: bool = False,
    debiased: bool = False,
) -> dict[str, Any]:
    """:func:`characterize_columns` of the columns of a text/CSV or ``.npy`` file."""
    return characterize_columns(
        read_series(path),
        f_laser,
        detrend=detrend,
        zero_phase=zero_phase,
        debiased=debiased,
        source=str(path),
    )


def characterize_columns(
    columns: dict[str, np.ndarray],
    f_laser: float | None = None,
    *,
    detrend: str = "constant",
    zero_phase: bool = False,
    debiased: bool = False,
    source: str | None = None,
) -> dict[str, Any]:
    """Every estimator of one series per channel (``{name: (n,) array}``).

    Returns ``{"file", "f_laser_hz", "n", "channels", "cross", "r_c", "adequacy", "bounds"}``:
    ``channels``/``cross``/``r_c`` as one entry of ``result.json``'s ``lines`` (the short-line bias
    correction of ``R`` needs many lines and is ``None`` here), ``adequacy`` the verdict on the white +
    fGn model per channel (:func:`tlsnoise.noise.adequacy.series_adequacy`), ``bounds`` the one-sided
    profile bounds where an estimate sits at a bound (:func:`tlsnoise.noise.intervals.edge_bounds`).
    """
    from ..memory import budget, check_allocation, format_bytes

    n_samples = sum(int(np.size(v)) for v in columns.values())
    check_allocation(
        n_samples * BYTES_PER_SAMPLE / 0.75,
        f"characterising {n_samples} samples ({len(columns)} channel(s); {BYTES_PER_SAMPLE} bytes a "
        f"sample and a quarter of the budget, {format_bytes(budget() / 4)}, for the start grid)",
        "give a shorter series (fewer rows), fewer columns, or raise --max-memory",
        path=source,
    )
    for k, v in columns.items():
        n_obs = int(np.sum(~np.isnan(v)))
        if n_obs < 8:
            raise TlsnoiseError(
                f"only {n_obs} observed samples; expected a series of at least 8", path=source, field=k
            )
        if not np.nanmax(v) - np.nanmin(v) > 0:
            raise TlsnoiseError(
                "the series is constant (no variance): nothing to estimate", path=source, field=k
            )
    series = {k: _detrend(v, detrend, name=k) for k, v in columns.items()}
    res = characterize(series, f_laser, zero_phase=zero_phase, debiased=debiased)
    doc = res.to_json(0)
    cross = doc.get("cross", {}).get("phi,lam")
    n = next(iter(doc["channels"].values()))["n"]
    out = {"file": source, "f_laser_hz": f_laser, "n": n, "channels": doc["channels"]}
    # missing samples (nan in the file) stay gaps in time inside the series (tlsnoise.noise.missing)
    out["n_missing"] = {k: int(np.isnan(v).sum()) for k, v in columns.items()}
    for ch in out["channels"].values():
        ch["joint_wn_fgn"]["R_model_corrected"] = None
    out["cross"] = cross
    out["r_c"] = cross["r_c"] if cross else None
    out["adequacy"] = {k: series_adequacy(ch["joint_wn_fgn"]) for k, ch in out["channels"].items()}
    out["bounds"] = {}
    for k, ch in out["channels"].items():
        jf = ch["joint_wn_fgn"]
        if jf["H"] is None:
            continue
        out["bounds"][k] = edge_bounds(
            series[k],
            jf["R_model"] / 100,
            jf["H"],
            "at_upper_bound" in jf["flags"],
            jf["gof"]["flicker_lr"] if jf["gof"]["flicker_lr"] is not None else math.nan,
        )
    return out
