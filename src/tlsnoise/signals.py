"""Signal set-up of worker processes (the pipeline's pools and the figure writer's)."""

from __future__ import annotations

import signal

__all__ = ["ignore_sigint"]


def ignore_sigint() -> None:
    """Worker set-up: Ctrl-C is the parent's to handle; SIGTERM (``Pool.terminate``) ends the worker
    silently (not the CLI's handler that forked workers would otherwise inherit)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
