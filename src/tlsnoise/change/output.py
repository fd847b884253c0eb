"""The outputs of ``tlsnoise change``: ``change.csv``, ``change.npz``, ``change.las`` (the core
points with the results as extra dimensions), ``change.json`` (summary, options, model) and the
report, written into a staged output folder (:class:`~tlsnoise.io.transaction.OutputFolder`)."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from ..io.atomic import atomic_write, write_json
from .detect import ChangeResult

__all__ = ["CHANGE_OUTPUTS", "write_change_outputs"]

CHANGE_OUTPUTS = ("change.csv", "change.npz", "change.las", "change.json", "report.html", "figures")


def _csv(res: ChangeResult, path: Path) -> None:
    cols = res.columns()
    names = list(cols)
    with atomic_write(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        data = [cols[k] for k in names]
        for i in range(res.core.shape[0]):
            w.writerow([_cell(d[i]) for d in data])


def _cell(v: Any) -> str:
    if isinstance(v, np.integer | int):
        return str(int(v))
    f = float(v)
    return "" if not np.isfinite(f) else repr(f)


def _las(res: ChangeResult, path: Path) -> bool:
    """The core points as LAS 1.4 with the per-point results as extra dimensions (False without
    laspy)."""
    try:
        import laspy
    except ImportError:  # pragma: no cover - depends on the environment
        return False
    cols = res.columns()
    hdr = laspy.LasHeader(version="1.4", point_format=6)
    lo = res.core.min(axis=0)
    hdr.offsets = lo
    hdr.scales = np.array([1e-5, 1e-5, 1e-5])
    extra = [k for k in cols if k not in ("x", "y", "z")]
    hdr.add_extra_dims([laspy.ExtraBytesParams(name=k, type=np.float64) for k in extra])
    las = laspy.LasData(hdr)
    las.x, las.y, las.z = res.core[:, 0], res.core[:, 1], res.core[:, 2]
    for k in extra:
        las[k] = np.asarray(cols[k], float)
    with atomic_write(path, "wb") as fh:
        las.write(fh)
    return True


def write_change_outputs(res: ChangeResult, doc: dict[str, Any], folder: str | Path) -> list[str]:
    """Write every output into ``folder`` (the staging folder); returns the names written."""
    from ..report.change import change_figure, write_change_report

    folder = Path(folder)
    _csv(res, folder / "change.csv")
    with atomic_write(folder / "change.npz", "wb") as fh:
        np.savez(fh, **{k: np.asarray(v) for k, v in res.columns().items()})
    names = ["change.csv", "change.npz"]
    if _las(res, folder / "change.las"):
        names.append("change.las")
    write_json(folder / "change.json", doc)
    (folder / "figures").mkdir(exist_ok=True)
    fig = folder / "figures" / "change.png"
    change_figure(res, fig)
    write_change_report(doc, fig, folder / "report.html")
    return [*names, "change.json", "report.html"]
