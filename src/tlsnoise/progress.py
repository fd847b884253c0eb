"""Progress of long work: silent in the library, bars on a terminal in the CLI (tqdm).

Library code reports through :func:`reporter` (a no-op unless someone installed another reporter
with :func:`reporting`), so no function needs a callback argument threaded through it::

    rep = reporter()
    rep.start("noise", total=n_lines, unit="lines")
    ...
    rep.advance(k)

The CLI installs :class:`TqdmReporter` when standard error is a terminal and ``--quiet`` is not
given; in logs and pipes nothing is printed (so that an error stays one line).
"""

from __future__ import annotations

import contextlib
import contextvars
import sys
from collections.abc import Iterator
from typing import Any

__all__ = ["Reporter", "TqdmReporter", "reporter", "reporting"]


class Reporter:
    """Receives progress; this base class ignores it."""

    def start(self, task: str, total: float | None = None, unit: str = "") -> None:
        """A new task (a stage such as ``read`` or ``noise``), with its size if known."""

    def advance(self, n: float = 1) -> None:
        """``n`` more units of the current task are done."""

    def close(self) -> None:
        """No more progress (clears what was shown)."""

    def __call__(self, stage: str) -> None:  # the stage callback of analyze_file & co.
        self.start(stage)


_SILENT = Reporter()
_current: contextvars.ContextVar[Reporter | None] = contextvars.ContextVar("tlsnoise_reporter", default=None)


def reporter() -> Reporter:
    """The reporter in use (a silent one by default)."""
    return _current.get() or _SILENT


@contextlib.contextmanager
def reporting(rep: Reporter) -> Iterator[Reporter]:
    """Use ``rep`` for the progress of the work inside the block."""
    token = _current.set(rep)
    try:
        yield rep
    finally:
        rep.close()
        _current.reset(token)


class TqdmReporter(Reporter):
    """One tqdm bar per task on standard error, replaced by the next task's bar."""

    def __init__(self, prefix: str = "tlsnoise") -> None:
        self.prefix = prefix
        self._bar: Any = None

    def start(self, task: str, total: float | None = None, unit: str = "") -> None:
        """Open a bar for ``stage`` with ``total`` steps of ``unit``."""
        from tqdm import tqdm

        self._close_bar()
        self._bar = tqdm(
            total=total,
            desc=f"{self.prefix} {task}",
            unit=f" {unit}" if unit else "it",
            file=sys.stderr,
            leave=False,
            dynamic_ncols=True,
            mininterval=0.2,
            bar_format=None if (total or unit) else "{desc} ...",
        )
        self._bar.refresh()

    def advance(self, n: float = 1) -> None:
        """Move the bar on by ``n`` steps."""
        if self._bar is not None:
            self._bar.update(n)

    def _close_bar(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def close(self) -> None:
        """Close the open bar."""
        self._close_bar()
