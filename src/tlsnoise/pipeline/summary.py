"""The answer of an analysis as a table (:class:`AnalysisSummary`, ``print(result.summary())``) and
its one-line view (:func:`one_line`, ``repr(result)``): the targets' essentials and the source
model's table (:class:`~tlsnoise.noise.sources.view.SourceSummary`)."""

from __future__ import annotations

import math
import os
import textwrap
from dataclasses import dataclass
from typing import Any

from ..noise.sources.view import SourceSummary, sigma_line

__all__ = ["AnalysisSummary", "one_line", "target_rows"]


def target_rows(targets: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per target (``AnalysisResult.to_targets()``) its name, file, points on the plane, outliers,
    the plane's ``sigma0`` and the residual series."""
    out = []
    for t in targets:
        pl = t.get("plane") or {}
        out.append(
            {
                # a target named by its file: the file's name (the path is in ``file``)
                "name": os.path.basename(t["name"])
                if t.get("name") and t.get("name") == t.get("file")
                else t.get("name") or "",
                "file": t.get("file"),
                "n_points": pl.get("n_points"),
                "n_outliers": pl.get("n_outliers"),
                "sigma0": pl.get("sigma0"),
                "n_series": t.get("n_series"),
            }
        )
    return out


@dataclass(frozen=True)
class AnalysisSummary:
    """What an analysis found, printable (``str``) and as data (:meth:`to_dict`).

    Attributes
    ----------
    targets
        Per target the essentials of :func:`target_rows`.
    sources
        The source model's table, or ``None`` without a source fit (then ``source_error`` says why).
    f_laser
        The laser measuring frequency the analysis used [Hz], or ``None``.
    source_error
        Why there is no source fit.
    """

    targets: tuple[dict[str, Any], ...]
    sources: SourceSummary | None
    f_laser: float | None = None
    source_error: str | None = None

    def __getitem__(self, key: str) -> Any:
        raise TypeError(
            "AnalysisResult.summary() is the answer table (print it, or .to_dict()); the per-line "
            f"residual statistics it returned before ({key!r}) are AnalysisResult.residual_summary()"
        )

    def __str__(self) -> str:
        f_l = f"f_laser {self.f_laser:.0f} Hz" if self.f_laser else "f_laser unknown"
        out = [f"tlsnoise analysis: {len(self.targets)} target(s), {f_l}"]
        rows = [("target", "points", "outliers", "sigma0", "series")]
        for t in self.targets:
            s0 = t["sigma0"]
            rows.append(
                (
                    str(t["name"]),
                    str(t["n_points"]),
                    str(t["n_outliers"]),
                    f"{s0:.3f}" if isinstance(s0, float) and math.isfinite(s0) else "–",
                    str(t["n_series"]),
                )
            )
        w = [max(len(r[j]) for r in rows) for j in range(5)]
        out += ["  ".join(c.ljust(w[j]) if j == 0 else c.rjust(w[j]) for j, c in enumerate(r)) for r in rows]
        out.append("")
        if self.sources is not None:
            out.append(str(self.sources))
        else:
            out += textwrap.wrap(f"no source model: {self.source_error}", 100, subsequent_indent="  ")
        return "\n".join(out)

    __repr__ = __str__

    def to_dict(self) -> dict[str, Any]:
        """``targets``, ``sources`` (:meth:`~tlsnoise.noise.sources.view.SourceSummary.to_dict`, or
        ``None``), ``f_laser`` and ``source_error``."""
        return {
            "targets": [dict(t) for t in self.targets],
            "sources": self.sources.to_dict() if self.sources is not None else None,
            "f_laser": self.f_laser,
            "source_error": self.source_error,
        }


def one_line(result: Any) -> str:
    """``<AnalysisResult: 1 target, 34966 points; sigma_r 0.2945±0.0042 mm, ...>``: the result's
    ``repr`` (the targets and the sources' sigmas, or why there is no source fit)."""
    tg = list(result.targets)  # empty: this target alone (no residual statistics computed for a repr)
    n_t = len(tg) or 1
    n_pts = sum(int((t.get("plane") or {}).get("n_points") or 0) for t in tg) if tg else result.plane.n_points
    head = f"{n_t} target{'' if n_t == 1 else 's'}, {n_pts} points"
    if result.sources is not None:
        tail = sigma_line(result.sources.parameters)
    else:
        err = str(result.source_error or "not fitted")
        tail = "no source fit: " + (err if len(err) <= 60 else err[:57] + "...")
    return f"<AnalysisResult: {head}; {tail}>"
