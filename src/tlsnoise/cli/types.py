"""Argument types of the command line: every number is checked when it is parsed, before any work.

Each function takes the option's text and returns the value, or raises
:class:`argparse.ArgumentTypeError` with what was expected (argparse then prints
``tlsnoise: error: argument --seed: expected an integer >= 0, got '-1'`` and exits with 2).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

__all__ = [
    "finite_float",
    "fraction",
    "int_at_least",
    "laser_frequency",
    "nonneg_float",
    "open_fraction",
    "positive_float",
    "scheduler_address",
]


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def finite_float(text: str) -> float:
    """Any finite number."""
    return _float(text)


def positive_float(text: str) -> float:
    """A finite number > 0."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def laser_frequency(text: str) -> float:
    """A laser measuring frequency [Hz] a scanner can have (:data:`tlsnoise.presets.F_LASER_RANGE`)."""
    from ..presets import F_LASER_RANGE

    v, (lo, hi) = _float(text), F_LASER_RANGE
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(
            f"expected a laser measuring frequency in [{lo:g}, {hi:g}] Hz, got {text!r}"
        )
    return v


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def fraction(text: str) -> float:
    """A number in [0, 1]."""
    v = _float(text)
    if not 0 <= v <= 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return v


def open_fraction(text: str) -> float:
    """A number in (0, 1), e.g. a significance level."""
    v = _float(text)
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"expected a number strictly between 0 and 1, got {text!r}")
    return v


def int_or_auto(lo: int) -> Callable[[str], int | str]:
    """``auto`` or an integer >= ``lo``."""
    inner = int_at_least(lo)

    def parse(text: str) -> int | str:
        if text.strip().lower() == "auto":
            return "auto"
        try:
            return inner(text)
        except argparse.ArgumentTypeError:
            raise argparse.ArgumentTypeError(f"expected auto or an integer >= {lo}, got {text!r}") from None

    parse.__name__ = f"auto|int>={lo}"
    return parse


def int_at_least(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An integer >= ``lo`` (and <= ``hi``)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise argparse.ArgumentTypeError(f"expected an integer {rng}, got {text!r}")
        return v

    parse.__name__ = f"int>={lo}"
    return parse


def scheduler_address(text: str) -> str:
    """A Dask scheduler address: ``tcp://HOST:PORT``, ``HOST:PORT`` (tcp assumed) or ``inproc://...``."""
    from ..errors import TlsnoiseError
    from ..pipeline.executors import parse_scheduler

    try:
        return parse_scheduler(text)[0]
    except TlsnoiseError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None
