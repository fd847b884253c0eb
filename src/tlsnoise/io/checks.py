"""Checks every reader applies to the coordinates it returns (docs/method.md, step 1: points are in the
scanner's own frame).

* Finite values, and ``|x|, |y|, |z| <= 1e7 m`` (anything larger is a corrupt file, not a scan).
* The scanner is near the points: when even the closest point is more than :data:`MAX_RANGE` from the
  origin, the coordinates are georeferenced (UTM, a site grid) and the angles computed from the origin
  mean nothing; the error asks for the scanner position (``--origin X,Y,Z``), which is subtracted
  before any angle is computed.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import TlsnoiseError

__all__ = ["MAX_COORD", "MAX_RANGE", "check_coordinates", "parse_origin", "time_stamps_or_note"]

MAX_COORD = 1e7  # metres
MAX_RANGE = 1e4  # metres: no terrestrial laser scanner measures further than about 6 km


def parse_origin(text: str | ArrayLike | None) -> NDArray[np.float64] | None:
    """``X,Y,Z`` (metres) or a sequence of three numbers -> array, or None."""
    if text is None:
        return None
    parts = text.split(",") if isinstance(text, str) else list(np.ravel(text))
    try:
        v = np.array([float(p) for p in parts], float)
    except (TypeError, ValueError):
        raise TlsnoiseError(f"expected X,Y,Z in metres, got {text!r}", field="origin") from None
    if v.shape != (3,) or not np.isfinite(v).all():
        raise TlsnoiseError(f"expected three finite numbers X,Y,Z, got {text!r}", field="origin")
    return v


def check_coordinates(
    xyz: NDArray[np.float64],
    path: str,
    origin: ArrayLike | None = None,
    what: str = "point",
    valid: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """``xyz - origin`` after the checks of the module docstring (``valid`` selects the points that
    count; ``what`` names a point in the messages, e.g. ``record``)."""
    xyz = np.asarray(xyz, float)
    pts = xyz if valid is None else xyz[valid]
    if pts.size and not np.isfinite(pts).all():
        bad = int(np.flatnonzero(~np.isfinite(pts).all(axis=-1))[0])
        raise TlsnoiseError(f"non-finite coordinates in {what} {bad + 1}", path=path)
    if pts.size and not np.abs(pts).max() <= MAX_COORD:
        bad = int(np.flatnonzero((np.abs(pts) > MAX_COORD).any(axis=-1))[0])
        raise TlsnoiseError(
            f"coordinates of {what} {bad + 1} exceed {MAX_COORD:.0e} m; expected a scan in metres",
            path=path,
        )
    o = parse_origin(origin)
    if o is not None:
        xyz = xyz - o
        pts = xyz if valid is None else xyz[valid]
    if pts.size:
        closest = float(np.sqrt(np.min(np.einsum("ij,ij->i", pts.reshape(-1, 3), pts.reshape(-1, 3)))))
        if closest > MAX_RANGE:
            where = "the origin given" if o is not None else "the origin (0, 0, 0)"
            raise TlsnoiseError(
                f"even the closest point is {closest:.4g} m from {where}: the coordinates look "
                "georeferenced, not in the scanner's frame; give the scanner position with "
                "--origin X,Y,Z (metres, in the file's coordinates)",
                path=path,
                field="origin",
            )
    return xyz


def time_stamps_or_note(stamps: NDArray[np.float64], name: str, notes: list[str]) -> NDArray | None:
    """The per-cell time stamps ``stamps`` of a reader (NaN where none), or ``None`` with a note in
    ``notes`` where they are all equal: a constant ``name`` (``gps_time``, ``timeStamp``) is no
    point's time (a span of 0 s)."""
    ts = np.asarray(stamps, float)
    fin = ts[np.isfinite(ts)]
    if fin.size > 1 and float(fin.max()) == float(fin.min()):
        notes.append(
            f"{name} is the same ({float(fin[0]):.10g}) for every point: not taken as the points' time "
            "stamps; their times follow the line period (--line-period, --preset or the angular step)"
        )
        return None
    return ts
