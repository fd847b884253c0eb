"""Scratch folders in the system's temporary folder (``analyze --scene`` draws its picture there):
named with the process number, so that the ones a killed run (SIGKILL) leaves behind are recognised
and removed by the next run that makes one."""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
from pathlib import Path

from .transaction import STALE_AGE_S, _pid_alive

__all__ = ["remove_stale_scratch", "scratch_folder"]


def _pattern(prefix: str) -> re.Pattern[str]:
    return re.compile(rf"^{re.escape(prefix)}(?P<pid>\d+)-[A-Za-z0-9_]+$")


def remove_stale_scratch(prefix: str, parent: str | Path | None = None) -> list[Path]:
    """Remove the folders ``PREFIX<pid>-<token>`` in ``parent`` (the temporary folder) of processes
    that no longer run, or older than a day; returns those removed."""
    parent = Path(parent or tempfile.gettempdir())
    pat, now, removed = _pattern(prefix), time.time(), []
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return []
    for e in entries:
        m = pat.match(e.name)
        if m is None or not e.is_dir(follow_symlinks=False):
            continue
        try:
            mtime = e.stat(follow_symlinks=False).st_mtime
        except OSError:
            continue
        if _pid_alive(int(m["pid"]), since=mtime) and now - mtime <= STALE_AGE_S:
            continue
        shutil.rmtree(e.path, ignore_errors=True)
        if not os.path.lexists(e.path):
            removed.append(Path(e.path))
    return removed


def scratch_folder(prefix: str) -> tempfile.TemporaryDirectory:
    """A new :class:`tempfile.TemporaryDirectory` ``PREFIX<pid>-<token>``, the stale ones of
    :func:`remove_stale_scratch` removed first."""
    remove_stale_scratch(prefix)
    return tempfile.TemporaryDirectory(prefix=f"{prefix}{os.getpid()}-")
