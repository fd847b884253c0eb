"""Instrument presets: laser measuring frequency per resolution setting (docs/method.md, step 1).

The presets are data (``data/presets.json``), not code.  Users extend them with
:func:`register_preset` or by pointing the environment variable ``TLSNOISE_PRESETS`` to a JSON file of
the same schema.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .errors import TlsnoiseError

__all__ = [
    "F_LASER_RANGE",
    "SETTING_STEP_TOLERANCE",
    "Preset",
    "angular_step",
    "check_f_laser",
    "get_preset",
    "guess_preset",
    "list_presets",
    "register_preset",
    "resolve_f_laser",
    "steps_differ",
]


@dataclass(frozen=True)
class Preset:
    """A resolution setting of a scanner.

    Attributes
    ----------
    key
        Short name, e.g. ``"SH"``.
    f_laser_hz
        Laser measuring frequency [Hz] (points per second).
    mirror_rev_per_s
        Revolutions per second of the vertical mirror.
    name
        Long name.
    """

    key: str
    f_laser_hz: float
    mirror_rev_per_s: float = 14.0
    name: str = ""

    @property
    def dt(self) -> float:
        """Time between two consecutive points of a line [s]."""
        return 1.0 / self.f_laser_hz

    @property
    def step(self) -> float:
        """Angular step between consecutive points [rad] (``2 pi * rev/s / f_laser``)."""
        return angular_step(self.f_laser_hz, self.mirror_rev_per_s)


def angular_step(f_laser_hz: float, mirror_rev_per_s: float = 14.0) -> float:
    """Angular step [rad] between consecutive points: ``2 pi * mirror_rev_per_s / f_laser``."""
    return 2.0 * math.pi * mirror_rev_per_s / f_laser_hz


_REGISTRY: dict[str, Preset] = {}


# a laser measuring frequency a scanner can have [Hz]: outside, 1e-300 gave a line period of 1e304 s
# and 1e300 numbers of 300 digits
F_LASER_RANGE = (1.0, 1e8)


def check_f_laser(value: object, field: str = "f_laser", path: str | None = None) -> float:
    """``value`` as a laser measuring frequency [Hz] within :data:`F_LASER_RANGE`, or an error naming
    ``field``."""
    lo, hi = F_LASER_RANGE
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not (ok and lo <= value <= hi):  # type: ignore[operator]
        raise TlsnoiseError(
            f"expected a laser measuring frequency in [{lo:g}, {hi:g}] Hz, got {value!r}",
            path=path,
            field=field,
        )
    return float(value)  # type: ignore[arg-type]


SETTING_STEP_TOLERANCE = 0.02  # angular steps further apart than this (relative) are two settings


def steps_differ(steps: list[float | None]) -> bool:
    """The known angular steps [rad] of several scans are those of different scan settings (more than
    :data:`SETTING_STEP_TOLERANCE` apart)."""
    st = [v for v in steps if v is not None and math.isfinite(v)]
    return len(st) > 1 and (max(st) - min(st)) > SETTING_STEP_TOLERANCE * min(st)


def _load_file(text: str, origin: str) -> None:
    try:
        doc = json.loads(text)
        entries = doc["presets"]
        for key, val in entries.items():
            register_preset(
                key,
                float(val["f_laser_hz"]),
                float(val.get("mirror_rev_per_s", 14.0)),
                str(val.get("name", "")),
            )
    except (KeyError, TypeError, ValueError, AttributeError, RecursionError) as exc:
        raise TlsnoiseError(
            f"not a preset file (expected {{'presets': {{KEY: {{'f_laser_hz': ..}}}}}}): {exc}",
            path=origin,
        ) from None


def _ensure_loaded() -> None:
    if _REGISTRY:
        return
    text = resources.files("tlsnoise").joinpath("data/presets.json").read_text()
    _load_file(text, "tlsnoise/data/presets.json")
    extra = os.environ.get("TLSNOISE_PRESETS")
    if extra:
        try:
            text = Path(extra).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            why = getattr(exc, "strerror", None) or "not a text file"
            raise TlsnoiseError(
                f"cannot read the preset file named by TLSNOISE_PRESETS ({why})", path=extra
            ) from None
        _load_file(text, extra)


def register_preset(key: str, f_laser_hz: float, mirror_rev_per_s: float = 14.0, name: str = "") -> Preset:
    """Add (or replace) a preset and return it."""
    if not (f_laser_hz > 0 and math.isfinite(f_laser_hz)):
        raise TlsnoiseError(f"f_laser_hz must be a positive number, got {f_laser_hz}", field=key)
    p = Preset(key, float(f_laser_hz), float(mirror_rev_per_s), name)
    _REGISTRY[key.upper()] = p
    return p


def list_presets() -> list[Preset]:
    """All known presets, by decreasing laser frequency."""
    _ensure_loaded()
    return sorted(_REGISTRY.values(), key=lambda p: -p.f_laser_hz)


def get_preset(key: str) -> Preset:
    """Look a preset up by its key (case-insensitive)."""
    _ensure_loaded()
    try:
        return _REGISTRY[key.upper()]
    except KeyError:
        known = ", ".join(p.key for p in list_presets())
        raise TlsnoiseError(f"unknown preset '{key}' (known: {known})", field="preset") from None


def resolve_f_laser(preset: str | None = None, f_laser: float | None = None) -> float | None:
    """Laser measuring frequency from an explicit value or a preset key (explicit wins)."""
    if f_laser is not None:
        return check_f_laser(f_laser)
    if preset is not None:
        return get_preset(preset).f_laser_hz
    return None


def guess_preset(step_rad: float, rel_tol: float = 0.05) -> Preset | None:
    """The preset whose angular step is within ``rel_tol`` of ``step_rad``, if any."""
    if not (step_rad > 0 and math.isfinite(step_rad)):
        return None
    best = min(list_presets(), key=lambda p: abs(math.log(p.step / step_rad)))
    return best if abs(best.step / step_rad - 1.0) <= rel_tol else None
