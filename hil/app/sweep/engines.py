"""Where a sweep's chunks run: this machine's cores (``local``) or a Dask cluster (``dask``).

Both cut the samples into the same chunks and run :func:`hil.app.sweep.job.run_chunk` on each; rows are
put back in chunk order, so the table does not depend on the engine, the number of workers or the order
in which chunks finish.

- ``local``: one worker runs in this process; more fork worker processes (``concurrent.futures``), which
  inherit the loaded numba kernels, so a worker starts in milliseconds.
- ``dask``: ``distributed.Client`` on ``--scheduler tcp://HOST:8786`` (a cluster started with
  ``dask scheduler`` / ``dask worker``), or on a ``distributed.LocalCluster`` on loopback started for the
  sweep (``--workers`` worker processes, one thread each).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from hil.app.sweep.job import SweepJob, run_chunk
from hil.errors import ConfigError

Rows = list[dict[str, Any]]
ENGINES = ("local", "dask")


def chunks(n_samples: int, size: int) -> list[range]:
    return [range(i, min(i + size, n_samples)) for i in range(0, n_samples, size)]


def chunk_size(n_samples: int, workers: int) -> int:
    """About eight chunks per worker (progress, balance), at most 50 samples each."""
    return max(1, min(50, -(-n_samples // (8 * max(1, workers)))))


def default_workers() -> int:
    return len(os.sched_getaffinity(0))


def run_local(job: SweepJob, parts: list[range], workers: int, advance: Callable[[int], None]) -> list[Rows]:
    if workers <= 1:
        out = []
        for part in parts:
            out.append(run_chunk(job, part))
            advance(len(part))
        return out
    results: dict[int, Rows] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork")) as pool:
        futures = {pool.submit(run_chunk, job, part): i for i, part in enumerate(parts)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            advance(len(parts[futures[fut]]))
    return [results[i] for i in range(len(parts))]


def run_dask(job: SweepJob, parts: list[range], workers: int, scheduler: str | None,
             advance: Callable[[int], None]) -> list[Rows]:
    try:
        from distributed import Client, LocalCluster, as_completed as dask_completed
    except ImportError:  # pragma: no cover - a dependency of the project
        raise ConfigError("--engine dask needs the 'distributed' package") from None
    with _client(Client, LocalCluster, scheduler, workers) as client:
        job_future = client.scatter(job, broadcast=True)
        futures = client.map(run_chunk, [job_future] * len(parts), [list(p) for p in parts], pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: dict[int, Rows] = {}
        for fut in dask_completed(futures):
            i = index[fut.key]
            results[i] = fut.result()
            advance(len(parts[i]))
    return [results[i] for i in range(len(parts))]


class _client:
    """A Client on the given scheduler, or on a LocalCluster (loopback) that lives as long as the sweep."""

    def __init__(self, client_cls: Any, cluster_cls: Any, scheduler: str | None, workers: int) -> None:
        self.args = (client_cls, cluster_cls, scheduler, workers)
        self.cluster = None
        self.client = None

    def __enter__(self) -> Any:
        client_cls, cluster_cls, scheduler, workers = self.args
        try:
            if scheduler:
                self.client = client_cls(scheduler, timeout="10s")
            else:
                self.cluster = cluster_cls(n_workers=workers, threads_per_worker=1, processes=True,
                                           host="127.0.0.1", dashboard_address=None)
                self.client = client_cls(self.cluster)
        except (OSError, TimeoutError) as exc:
            self.__exit__(None, None, None)
            raise ConfigError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        return self.client

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def run_chunks(job: SweepJob, n_samples: int, *, engine: str = "local", workers: int | None = None,
               scheduler: str | None = None,
               advance: Callable[[int], None] = lambda n: None) -> Iterator[dict]:
    """All rows of the sweep, in (sample, controller, gain set) order."""
    if engine not in ENGINES:
        raise ConfigError(f"--engine {engine!r}: one of {', '.join(ENGINES)}")
    if scheduler and engine != "dask":
        raise ConfigError("--scheduler needs --engine dask")
    w = workers or (default_workers() if engine == "local" else 2)
    parts = chunks(n_samples, chunk_size(n_samples, w))
    if engine == "local":
        out = run_local(job, parts, w, advance)
    else:
        out = run_dask(job, parts, w, scheduler, advance)
    for rows in out:
        yield from rows
