"""The per-line work in chunks on an executor (serial, processes or Dask): the residual series'
noise characterisation of :func:`tlsnoise.noise.characterize.characterize`.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ..errors import TlsnoiseError
from ..extraction.residuals import CHANNELS, LineSeries
from ..noise.characterize import Characterization, characterize


def _characterize_chunk(
    args: tuple[dict[str, list[np.ndarray]], float | None, dict[str, Any]],
) -> Characterization:
    series, f_laser, kw = args
    return characterize(series, f_laser, **kw)


CHUNK_SERIES_MAX = 25_000  # series per chunk: many short lines still make several chunks


def line_chunks(lengths: np.ndarray, chunk_lines: int | None, chunk_samples: int) -> list[tuple[int, int]]:
    """``(start, stop)`` of consecutive chunks of series: ``chunk_lines`` series each when given, else
    as many series as fill about ``chunk_samples`` samples, at most :data:`CHUNK_SERIES_MAX`
    (batches large enough to amortise the
    per-batch work, small enough to bound memory)."""
    n = int(lengths.size)
    if chunk_lines is not None:
        if chunk_lines < 1:
            raise TlsnoiseError(f"chunk_lines must be >= 1, got {chunk_lines}", field="chunk_lines")
        return [(a, min(n, a + chunk_lines)) for a in range(0, n, chunk_lines)]
    if chunk_samples < 1:
        raise TlsnoiseError(f"chunk_samples must be >= 1, got {chunk_samples}", field="chunk_samples")
    out = []
    a = 0
    cum = np.cumsum(lengths)
    while a < n:
        base = cum[a - 1] if a else 0
        b = int(np.searchsorted(cum, base + chunk_samples, side="right"))
        b = min(max(b, a + 1), a + CHUNK_SERIES_MAX)
        out.append((a, min(b, n)))
        a = b
    return out


AUTO_PROCESSES_SAMPLES = 2_000_000


AUTO_PROCESSES_SERIES = 20_000  # many short series: the per-series work pays for a pool too


def resolve_executor(executor: str, n_samples: int, scheduler: str | None = None, n_series: int = 0) -> str:
    """``"auto"``: Dask when a ``scheduler`` is named; else local processes when there are several
    CPUs and more than :data:`AUTO_PROCESSES_SAMPLES` samples or :data:`AUTO_PROCESSES_SERIES`
    series (where a pool pays off), else serial.
    A ``scheduler`` with another executor is an error."""
    from .executors import EXECUTORS

    if executor not in EXECUTORS:
        raise TlsnoiseError(f"executor must be one of {EXECUTORS}, got {executor!r}", field="executor")
    if scheduler and executor not in ("auto", "dask"):
        raise TlsnoiseError(
            f"a Dask scheduler address needs --executor dask (got {executor!r})", field="scheduler"
        )
    if executor != "auto":
        return executor
    if scheduler:
        return "dask"
    cpus = os.cpu_count() or 1
    big = n_samples > AUTO_PROCESSES_SAMPLES or n_series > AUTO_PROCESSES_SERIES
    return "processes" if cpus > 1 and big else "serial"


def characterize_lines(
    series: LineSeries,
    f_laser: float | None,
    executor: str = "auto",
    scheduler: str | None = None,
    chunk_lines: int | None = None,
    chunk_samples: int = 1_000_000,
    **kw: Any,
) -> Characterization:
    """Noise characterisation of every line, in chunks (:func:`line_chunks`), on an executor.

    The numbers do not depend on the executor or the chunks (every estimator treats each series on
    its own; see :func:`tlsnoise.noise.estimators.batching.bucket_width`).  One exception, in the last
    bits only: a series with missing samples is evaluated through stored weights or by FFT depending
    on how many gapped series its chunk holds (:class:`~tlsnoise.noise.estimators.batching.GapBudget`);
    every executor uses the same chunks, so they agree bit for bit.
    """
    from .executors import concat_results, run_chunks

    data = {c: series.channel(c) for c in CHANNELS}
    executor = resolve_executor(executor, int(series.lengths.sum()), scheduler, len(series.segments))
    if executor != "serial":
        kw.setdefault("threads", 1)  # one thread per worker: the workers are the parallelism
    from ..progress import reporter

    bounds = line_chunks(series.lengths, chunk_lines, chunk_samples)
    reporter().start("noise", total=len(bounds), unit="chunks")
    if len(bounds) == 1 and executor != "dask":  # a named Dask cluster is used even for one chunk
        out = characterize(data, f_laser, **kw)
        reporter().advance(1)
        return out
    chunks = [({c: v[a:b] for c, v in data.items()}, f_laser, kw) for a, b in bounds]
    parts = run_chunks(_characterize_chunk, chunks, executor, scheduler)
    return concat_results(parts)
