"""The time of every point: a scan is one process in time.

A line (a column of the grid) is one revolution of the vertical mirror, and the points of a line
follow each other at the laser measuring frequency, so the point in column ``j`` and row ``i`` was
measured at

    t = j * T_line + i / f_laser                                        [s from the scan's first line]

``T_line`` is one mirror revolution.  Where it comes from, in this order: ``line_period`` given by the
user; the file's own time stamps (E57 ``timeStamp``, LAS ``gps_time``: the median, over rows seen in
neighbouring lines, of the time from one line to the next); the preset's mirror speed
(``1 / mirror_rev_per_s``); the scan's vertical angular step with ``f_laser`` (one step is
``2 pi rev_per_s / f_laser``, so ``rev_per_s = step f_laser / (2 pi)``).  Where the file has time
stamps they are the points' times; a ``T_line`` from another source that disagrees with them by more
than :data:`STAMP_TOLERANCE` is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import TlsnoiseError

__all__ = [
    "STAMP_TOLERANCE",
    "LineTiming",
    "line_period_from_stamps",
    "line_timing",
    "point_times",
    "scan_timing",
]

STAMP_TOLERANCE = 0.05  # relative difference of two line periods reported as a disagreement
SOURCES = ("option", "time_stamps", "preset", "angular_step", "unknown")


def point_times(
    cols: NDArray[np.integer], rows: NDArray[np.integer], T_line: float, f_laser: float
) -> NDArray[np.float64]:
    """``t = cols * T_line + rows / f_laser`` [s] (the module's formula), any shape.

    >>> point_times(np.array([0, 0, 1]), np.array([0, 1, 0]), 1 / 14, 273438.0).round(6).tolist()
    [0.0, 4e-06, 0.071429]
    """
    return np.asarray(cols, float) * T_line + np.asarray(rows, float) / f_laser


def line_period_from_stamps(stamps: NDArray[np.float64]) -> float | None:
    """The median time from one line to the next at the same row [s], from per-cell time stamps
    ``(n_cols, n_rows)`` (NaN where unknown); ``None`` with fewer than two lines stamped."""
    ts = np.asarray(stamps, float)
    if ts.ndim != 2 or ts.shape[0] < 2:
        return None
    d = ts[1:] - ts[:-1]
    d = d[np.isfinite(d) & (d > 0)]
    return float(np.median(d)) if d.size else None


@dataclass(frozen=True)
class LineTiming:
    """When the points of a scan were measured (see the module docstring).

    Attributes
    ----------
    T_line_s
        The time of one line (mirror revolution) [s], or ``None`` where nothing gives it.
    source
        Where ``T_line_s`` comes from: ``"option"``, ``"time_stamps"``, ``"preset"``,
        ``"angular_step"`` or ``"unknown"``.
    f_laser_hz
        The laser measuring frequency [Hz] of the within-line times, or ``None``.
    time_stamps
        The file has per-point time stamps (then they are the points' times).
    stamps_T_line_s
        The line period the time stamps give, where they do.
    notes
        Disagreements (a ``T_line`` not matching the time stamps) and what is missing.
    """

    T_line_s: float | None
    source: str
    f_laser_hz: float | None
    time_stamps: bool = False
    stamps_T_line_s: float | None = None
    notes: tuple[str, ...] = ()

    @property
    def samples_per_line(self) -> float | None:
        """``P = T_line f_laser``: laser samples from one line to the next (``None`` if unknown)."""
        if self.T_line_s is None or self.f_laser_hz is None:
            return None
        return float(self.T_line_s * self.f_laser_hz)

    @property
    def known(self) -> bool:
        """The points' times can be given: time stamps, or ``T_line`` and ``f_laser``."""
        return self.time_stamps or (self.T_line_s is not None and self.f_laser_hz is not None)

    def times(
        self,
        cols: NDArray[np.integer],
        rows: NDArray[np.integer],
        stamps: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64] | None:
        """The times [s] of the points in cells ``(cols, rows)``: the file's stamps (relative to the
        earliest one of the scan) where given, else :func:`point_times`; ``None`` if unknown."""
        if self.time_stamps and stamps is not None:
            t0 = float(np.nanmin(stamps))
            return np.asarray(stamps, float)[cols, rows] - t0
        if self.T_line_s is None or self.f_laser_hz is None:
            return None
        return point_times(cols, rows, self.T_line_s, self.f_laser_hz)

    def to_dict(self, times: NDArray[np.float64] | None = None) -> dict[str, Any]:
        """``result.json``'s ``time``: the line period and its source, the formula, and with
        ``times`` (the region's points) their first and last time and span."""
        d: dict[str, Any] = {
            "T_line_s": self.T_line_s,
            "T_line_source": self.source,
            "f_laser_hz": self.f_laser_hz,
            "formula": "file time stamps"
            if self.time_stamps
            else ("t = line * T_line + row / f_laser" if self.known else None),
            "time_stamps": self.time_stamps,
            "stamps_T_line_s": self.stamps_T_line_s,
            "notes": list(self.notes),
        }
        ok = times is not None and np.isfinite(times).any()
        d["first_s"] = float(np.nanmin(times)) if ok else None
        d["last_s"] = float(np.nanmax(times)) if ok else None
        d["span_s"] = d["last_s"] - d["first_s"] if ok else None
        return d


def _check_period(value: float, field: str) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= 3600):
        raise TlsnoiseError(f"expected a line period in seconds, in (0, 3600], got {value!r}", field=field)
    return float(value)


def line_timing(
    f_laser: float | None,
    *,
    line_period: float | None = None,
    preset: str | None = None,
    vertical_step: float | None = None,
    stamps: NDArray[np.float64] | None = None,
) -> LineTiming:
    """The :class:`LineTiming` of a scan from what is known about it (the module docstring gives the
    order of the sources).

    Parameters
    ----------
    f_laser
        Laser measuring frequency [Hz], or ``None``.
    line_period
        ``T_line`` [s] given by the user (``--line-period``).
    preset
        The scan setting's preset key (its mirror speed).
    vertical_step
        The scan's median vertical angular step [rad].
    stamps
        Per-cell time stamps ``(n_cols, n_rows)`` [s] of the file (NaN where unknown), or ``None``.
    """
    has_stamps = stamps is not None and bool(np.isfinite(stamps).any())
    from_stamps = line_period_from_stamps(stamps) if has_stamps else None
    notes: list[str] = []
    if line_period is not None:
        T, source = _check_period(line_period, "line_period"), "option"
    elif from_stamps is not None:
        T, source = from_stamps, "time_stamps"
    elif preset is not None:
        from ..presets import get_preset

        T, source = 1.0 / get_preset(preset).mirror_rev_per_s, "preset"
    elif (
        vertical_step is not None
        and f_laser is not None
        and math.isfinite(vertical_step)
        and vertical_step > 0
    ):
        T, source = 2.0 * math.pi / (vertical_step * f_laser), "angular_step"
    else:
        T, source = None, "unknown"
        notes.append(
            "the line period is unknown: give --line-period, --preset or --f-laser (with the scan's "
            "angular step it gives the mirror speed)"
        )
    if T is not None and from_stamps is not None and source != "time_stamps":
        if abs(T - from_stamps) > STAMP_TOLERANCE * from_stamps:
            notes.append(
                f"the line period {T:.6g} s ({source}) differs from the file's time stamps "
                f"({from_stamps:.6g} s per line)"
            )
    return LineTiming(T, source, f_laser, has_stamps, from_stamps, tuple(notes))


def scan_timing(
    f_laser: float | None, info: dict[str, Any], meta: Any, line_period: float | None, options_record: Any
) -> LineTiming:
    """The :class:`LineTiming` of a scan (``info`` its summary, :func:`tlsnoise.scan.summarize`): the
    option, its time stamps, the preset's mirror speed or its angular step.  A ``line_period`` given
    that holds fewer laser samples than the rows of the scan's lines is refused: one line period
    holds a whole line."""
    timing = line_timing(
        f_laser,
        line_period=line_period,
        preset=(options_record or {}).get("preset"),
        vertical_step=info.get("vertical_step_rad"),
        stamps=meta.time_stamps,
    )
    _check_preset_step((options_record or {}).get("preset"), info.get("vertical_step_rad"), meta)
    P, rows = timing.samples_per_line, info.get("n_rows")
    if timing.source == "option" and P is not None and rows and P < rows:
        step = info.get("vertical_step_rad")
        hint = (
            f" (the scan's angular step gives {2.0 * math.pi / (step * f_laser):.4g} s)"
            if step and f_laser and math.isfinite(step) and step > 0
            else ""
        )
        raise TlsnoiseError(
            f"a line period of {line_period:g} s holds {P:.3g} laser samples at {f_laser:g} Hz, fewer "
            f"than the {rows} rows of the scan's lines: one line period holds a whole line; give the time "
            f"of one mirror revolution in seconds{hint}, or leave --line-period out",
            path=getattr(meta, "source", None),
            field="line_period",
        )
    return timing


def _check_preset_step(preset: str | None, step: float | None, meta: Any) -> None:
    """Warn when the preset given (``--preset``) has another angular step than the scan: its laser
    frequency (and every time and frequency from it) is then not the scan's."""
    if not preset or step is None or not (math.isfinite(step) and step > 0):
        return
    import warnings

    from ..errors import TlsnoiseWarning
    from ..presets import get_preset, guess_preset, steps_differ

    p = get_preset(preset)
    if not steps_differ([p.step, step]):
        return
    other = guess_preset(step)
    says = f"preset {other.key}'s" if other is not None else "no preset's"
    warnings.warn(
        f"{getattr(meta, 'source', None) or 'the scan'}: --preset {p.key} scans at an angular step of "
        f"{math.degrees(p.step):.5f} deg, the scan's vertical step is {math.degrees(step):.5f} deg "
        f"({says}): its f_laser {p.f_laser_hz:g} Hz is {step / p.step:.3g} times the scan's; check "
        "--preset (or give --f-laser)",
        TlsnoiseWarning,
        stacklevel=3,
    )
