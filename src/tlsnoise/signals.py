"""Signals: the CLI's termination handler with its watchdog, and the set-up of worker processes.

The CLI turns SIGTERM and SIGHUP (and Ctrl-C) into ``KeyboardInterrupt`` so that a run's staged
outputs are removed on the way out (:mod:`tlsnoise.io.transaction`).  Unwinding can block: a process
pool whose result thread waits on a pipe that a forked side job still holds open, a lock taken when the
signal arrived.  So the first signal also starts a watchdog: if the process has not ended
:data:`GRACE_S` seconds later, the watchdog kills the process's children, removes the run's own
temporaries and ends the process with exit code 130.  Worker processes die with their parent
(``PR_SET_PDEATHSIG`` on Linux): a killed run leaves no orphan working on.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import sys
import threading
from collections.abc import Callable

__all__ = [
    "GRACE_S",
    "children",
    "ignore_sigint",
    "install_termination_handler",
    "interrupted",
    "kill_children",
    "restore_handlers",
]

GRACE_S = 5.0  # seconds from the first signal to the watchdog's forced exit
EXIT_INTERRUPTED = 130
_PR_SET_PDEATHSIG = 1
_started = threading.Event()
_cancelled = threading.Event()
_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_masks: list[set[int]] = []
_fork_hooks = False


def _block_for_fork() -> None:
    _masks.append(signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS))


def _unblock_after_fork() -> None:
    """Restore the mask after a fork.  A signal that arrived during the fork is taken off the
    pending set first and sent again from a helper thread once this hook has returned: unblocked
    here, its handler's ``KeyboardInterrupt`` would be raised inside the hook, where Python prints
    "Exception ignored ... Traceback" and drops it."""
    if not _masks:
        return
    mask = _masks.pop()
    pending = [s for s in _SIGNALS if s in signal.sigpending() and s not in mask]
    for s in pending:
        with contextlib.suppress(OSError):
            signal.sigtimedwait([s], 0)
    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    if pending:
        threading.Thread(target=_send_again, args=(pending,), daemon=True).start()


def _send_again(signals: list[int]) -> None:
    import time

    time.sleep(0.005)  # the fork hook has returned by then
    for s in signals:
        os.kill(os.getpid(), s)


def interrupted() -> bool:
    """Whether a termination signal has arrived (the handler of :func:`install_termination_handler`
    ran): an exception that then ends a run is the interruption's, e.g. an extension module whose
    initialisation the ``KeyboardInterrupt`` broke (``ImportError: initialization failed``)."""
    return _started.is_set()


def ignore_sigint() -> None:
    """Worker set-up: Ctrl-C is the parent's to handle; SIGTERM (``Pool.terminate``) ends the worker
    silently (not the CLI's handler that forked workers would otherwise inherit); the worker dies with
    its parent (no orphan that works on and writes into a closed pipe)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the parent ended before the request took effect
        os._exit(EXIT_INTERRUPTED)


def _die_with_parent() -> None:
    if not sys.platform.startswith("linux"):  # pragma: no cover - depends on the platform
        return
    with contextlib.suppress(OSError, AttributeError, TypeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)


def children(pid: int | None = None) -> list[int]:
    """Process numbers of the descendants of ``pid`` (default: this process), from ``/proc``."""
    pid = os.getpid() if pid is None else pid
    parents: dict[int, list[int]] = {}
    with contextlib.suppress(OSError):
        for e in os.scandir("/proc"):
            if not e.name.isdigit():
                continue
            try:
                with open(f"/proc/{e.name}/stat", "rb") as fh:
                    stat = fh.read()
            except OSError:
                continue
            fields = stat[stat.rfind(b")") + 2 :].split()  # after "(comm)": state, ppid, ...
            if len(fields) > 1:
                parents.setdefault(int(fields[1]), []).append(int(e.name))
    out, todo = [], [pid]
    while todo:
        for c in parents.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def kill_children() -> None:
    """SIGKILL every descendant of this process."""
    for c in children():
        with contextlib.suppress(OSError):
            os.kill(c, signal.SIGKILL)


def _watchdog(grace: float, cleanup: Callable[[], None]) -> None:
    if _cancelled.wait(grace):
        return
    kill_children()
    with contextlib.suppress(Exception):
        cleanup()
    with contextlib.suppress(Exception):
        os.write(2, b"tlsnoise: interrupted\n")
    os._exit(EXIT_INTERRUPTED)


def install_termination_handler(cleanup: Callable[[], None], grace: float = GRACE_S) -> dict[int, object]:
    """SIGTERM, SIGHUP and SIGINT raise ``KeyboardInterrupt`` in the main thread; the first one
    also starts the watchdog (``cleanup`` removes the run's temporaries before the forced exit).

    Returns the previous handlers (for :func:`restore_handlers`)."""

    def _terminate(signum: int, _frame: object) -> None:
        if not _started.is_set():
            _started.set()
            threading.Thread(target=_watchdog, args=(grace, cleanup), daemon=True).start()
        raise KeyboardInterrupt(f"signal {signum}")

    # a new run: a signal of an earlier in-process run (handled, its watchdog cancelled) is not this one's
    _started.clear()
    _cancelled.clear()
    global _fork_hooks
    if not _fork_hooks and hasattr(os, "register_at_fork"):
        # no KeyboardInterrupt inside the fork hooks of other modules (logging's lock release printed
        # "Exception ignored ... Traceback" and lost the signal): the signals wait until the fork is
        # done (registered last, the hook blocks first and unblocks last)
        os.register_at_fork(
            before=_block_for_fork, after_in_parent=_unblock_after_fork, after_in_child=_unblock_after_fork
        )
        _fork_hooks = True
    return {int(s): signal.signal(s, _terminate) for s in _SIGNALS}


def restore_handlers(old: dict[int, object]) -> None:
    """Put back the handlers :func:`install_termination_handler` replaced and stop a running watchdog
    (for a caller that goes on after the command, e.g. ``main([...])`` called from Python)."""
    for s, h in old.items():
        signal.signal(s, h)  # type: ignore[arg-type]
    if _started.is_set():
        _cancelled.set()
