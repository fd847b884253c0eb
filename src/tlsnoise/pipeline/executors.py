"""Executors for the per-line analysis: serial, local processes, or a Dask cluster (README, Commands).

The noise characterisation of a line is a pure function of that line's residual series, and every
estimator works per series inside a batch (no coupling between series), so the lines can be cut into
chunks and characterised anywhere: the numbers are the same whichever executor runs them.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..signals import ignore_sigint

__all__ = ["EXECUTORS", "check_scheduler", "concat_results", "parse_scheduler", "run_chunks"]

EXECUTORS = ("auto", "serial", "processes", "dask")


def run_chunks(
    fn: Callable[[Any], Any],
    chunks: Sequence[Any],
    executor: str = "serial",
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[Any]:
    """``[fn(c) for c in chunks]`` on the chosen executor, results in chunk order.

    Parameters
    ----------
    executor
        ``"serial"``, ``"processes"`` (a local process pool) or ``"dask"`` (``dask.distributed``: the
        scheduler at ``scheduler``, e.g. ``tcp://host:8786``, or a new ``LocalCluster`` on loopback).
    workers
        Processes or Dask workers to start (default: the number of CPUs).
    """
    from ..progress import reporter

    rep = reporter()
    if executor == "serial":
        out = []
        for c in chunks:
            out.append(fn(c))
            rep.advance(1)
        return out
    n = workers or os.cpu_count() or 1
    if executor == "processes":
        # multiprocessing.Pool rather than concurrent.futures: on an interruption (Ctrl-C, or SIGTERM
        # turned into KeyboardInterrupt by the CLI) leaving the block terminates the workers at once
        # instead of waiting for their running chunks (see ignore_sigint)
        ctx = multiprocessing.get_context()
        forked = ctx.get_start_method() == "fork"
        token = object()
        if forked:  # the workers inherit the chunks: only their indices are sent (no pickling of data)
            _INHERITED[id(token)] = (fn, chunks)
        try:
            with ctx.Pool(min(n, max(1, len(chunks))), initializer=ignore_sigint) as pool:
                jobs = (
                    pool.imap(_inherited, [(id(token), i) for i in range(len(chunks))], chunksize=1)
                    if forked
                    else pool.imap(fn, chunks, chunksize=1)
                )
                out = []
                for r in jobs:  # in chunk order, as each is done
                    out.append(r)
                    rep.advance(1)
                return out
        finally:
            _INHERITED.pop(id(token), None)
    if executor == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - depends on the environment
            raise TlsnoiseError(
                "the dask executor needs: pip install 'tlsnoise[dask]'", field="executor"
            ) from None
        if scheduler:
            check_scheduler(scheduler)
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise TlsnoiseError(
                    f"cannot connect to the Dask scheduler at {scheduler} ({exc.__class__.__name__})",
                    field="scheduler",
                ) from None
            with client:
                return client.gather(client.map(fn, list(chunks), pure=False))
        with (
            LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
        ):
            return client.gather(client.map(fn, list(chunks), pure=False))
    raise TlsnoiseError(f"executor must be one of {EXECUTORS}, got {executor!r}", field="executor")


_INHERITED: dict[int, tuple[Callable[[Any], Any], Sequence[Any]]] = {}


def _inherited(job: tuple[int, int]) -> Any:
    """In a forked worker: the function and chunk its parent left in :data:`_INHERITED`."""
    key, i = job
    fn, chunks = _INHERITED[key]
    return fn(chunks[i])


SCHEDULER_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")


def parse_scheduler(address: str) -> tuple[str, str, int | None]:
    """``(url, host, port)`` of a Dask scheduler address ``tcp://HOST:PORT`` or ``HOST:PORT`` (tcp
    assumed); anything else is a :class:`TlsnoiseError`."""
    from urllib.parse import urlsplit

    url = address.strip() if "://" in address else f"tcp://{address.strip()}"
    try:
        u = urlsplit(url)
        host, port = u.hostname, u.port
    except ValueError:
        u, host, port = None, None, None
    if u is None or u.scheme not in SCHEDULER_SCHEMES or not host or (u.scheme != "inproc" and port is None):
        raise TlsnoiseError(
            f"expected a scheduler address like tcp://HOST:PORT, got {address!r}", field="scheduler"
        )
    return url, host, port


def check_scheduler(address: str, timeout: float = 5.0) -> None:
    """Raise a one-line error now, before any work, when no Dask scheduler answers at ``address``
    (``tcp://HOST:PORT``): a TCP connection is opened and closed."""
    import socket

    url, host, port = parse_scheduler(address)
    if url.startswith("inproc://"):
        return
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        why = exc.strerror or exc.__class__.__name__
        raise TlsnoiseError(f"no Dask scheduler answers at {address} ({why})", field="scheduler") from None


def concat_results(parts: Sequence[Any]) -> Any:
    """Concatenate per-chunk results (dataclasses of per-series arrays, dicts of them) along series."""
    first = parts[0]
    if isinstance(first, np.ndarray):
        return np.concatenate(parts, axis=0) if first.ndim else first
    if isinstance(first, dict):
        return {k: concat_results([p[k] for p in parts]) for k in first}
    if is_dataclass(first):
        vals = {}
        for f in fields(first):
            v = getattr(first, f.name)
            if isinstance(v, (np.ndarray, dict)) or is_dataclass(v):
                vals[f.name] = concat_results([getattr(p, f.name) for p in parts])
            else:
                vals[f.name] = v
        return type(first)(**vals)
    return first


_SIDE: dict[int, tuple[Callable[..., Any], tuple, dict]] = {}  # calls of a side job (read by the fork)


def _side_call(i: int) -> Any:
    fn, args, kw = _SIDE[i]
    return fn(*args, **kw)


class SideJob:
    """Calls run beside the caller's own work: in one forked process where there are several CPUs
    (true parallelism: NumPy's many short calls on a thread wait for the GIL), else on a thread.

    ``calls`` are ``(fn, args, kwargs)``; they run one after the other and :meth:`results` returns
    their results in order (an exception in a call is raised there).  The forked process inherits
    the arguments (nothing is pickled on the way in; results are pickled on the way back).
    """

    def __init__(
        self, calls: Sequence[tuple[Callable[..., Any], tuple, dict]], fork: bool | None = None
    ) -> None:
        self._pool: Any = None
        self._async: Any = None
        self._thread: Any = None
        self._futures: list[Any] = []
        if not calls:
            return  # nothing to run beside: no process forked
        if fork is None:
            fork = (
                "fork" in multiprocessing.get_all_start_methods()
                and not multiprocessing.current_process().daemon  # a pool worker cannot fork its own
                and (os.cpu_count() or 1) > 1
            )
        if fork:
            _SIDE.update(dict(enumerate(calls)))
            try:
                self._pool = multiprocessing.get_context("fork").Pool(
                    max(1, len(calls)), initializer=ignore_sigint
                )
                self._async = self._pool.map_async(_side_call, range(len(calls)), chunksize=1)
            finally:
                _SIDE.clear()
        else:
            from concurrent.futures import ThreadPoolExecutor

            self._thread = ThreadPoolExecutor(1)
            self._futures = [self._thread.submit(fn, *a, **kw) for fn, a, kw in calls]

    @property
    def forked(self) -> bool:
        """True when the calls run in a forked process (they take a CPU of their own)."""
        return self._pool is not None

    def results(self) -> list[Any]:
        """The calls' results, in order (waits for them)."""
        try:
            if self._async is not None:
                return list(self._async.get())
            return [f.result() for f in self._futures]
        finally:
            self.close()

    def close(self) -> None:
        """Stop the work (after :meth:`results`, or when the caller gives up)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
        if self._thread is not None:
            self._thread.shutdown(wait=False, cancel_futures=True)
            self._thread = None
