"""Sweeps: a design's chunks flown in this process or on a Dask cluster, one row per run.

A chunk (``sitl.batch.design.Chunk``) is one vectorised ``run_batch`` call; its rows (the
run's design values, seed and per-follower metrics) go to a :class:`~sitl.batch.sweep_store.
SweepStore`, which streams them to Parquet parts and resumes an interrupted sweep.

* In this process (the default): chunks one after another, the kernel on every core
  (numba's threads over the runs of a chunk), as fast as one ``formation sim --runs N``.
* On Dask (``workers`` or ``scheduler``): one task per chunk on a ``LocalCluster`` of
  single-threaded worker processes (loopback, no dashboard), or on the cluster at
  ``scheduler``; each task runs the kernel on one thread, so W workers fly W chunks at
  once. The client collects the rows and writes the file: workers need no shared disk.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from sitl.batch.design import Chunk, Design, MissingExtraError
from sitl.batch.metrics import METRIC_KEYS, check_thresholds, follower_metrics
from sitl.batch.run import run_batch
from sitl.scenario import Scenario

ChunkRows = dict[str, list[Any]]
"""Column name -> one value per run of a chunk."""
INT_METRICS = {"triggers"}
TICK_S = 0.5
"""How often a Dask sweep's client wakes without a finished chunk (to write what waits)."""
_KERNEL_LOCK = threading.Lock()
"""The threads of one worker process take turns at the kernel (numba's pool is per process)."""


def metric_column(vehicle_id: int, metric: str) -> str:
    return f"v{vehicle_id}.{metric}"


def metric_columns(followers: int) -> list[str]:
    """The per-follower metric columns of a row (vehicle ids 2..N+1)."""
    return [metric_column(i + 2, m) for i in range(followers) for m in METRIC_KEYS]


def fly_chunk(
    chunk: Chunk, scenario: Scenario, values: dict[str, Any], kernel_threads: int | None = None
) -> ChunkRows:
    """The rows of one chunk: ``run_batch(scenario, runs=chunk.runs, seed=chunk.seed)``,
    its randomised runs 1..K (or the nominal run 0 of a one-run point); the kernel on
    ``kernel_threads`` threads (None: numba's default)."""
    with _KERNEL_LOCK, _numba_threads(kernel_threads):
        result = run_batch(scenario, runs=chunk.runs, seed=chunk.seed, record=False)
    runs = list(result.sweep_runs) or [0]
    rows: ChunkRows = {"point": [], "chunk": [], "run": [], "seed": []}
    rows.update({key: [] for key in values})
    rows["claims_missed"] = []
    for run in runs:
        rows["point"].append(chunk.point)
        rows["chunk"].append(chunk.index)
        rows["run"].append(run)
        rows["seed"].append(chunk.seed)
        for key, value in values.items():
            rows[key].append(value)
        rows["claims_missed"].append(len(check_thresholds(result, run)))
        for follower in follower_metrics(result, run):
            for metric in METRIC_KEYS:
                rows.setdefault(metric_column(follower["id"], metric), []).append(follower[metric])
    return rows


@contextlib.contextmanager
def _numba_threads(threads: int | None) -> Iterator[None]:
    if threads is None:
        yield
        return
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def warm_kernels(scenario: Scenario) -> None:
    """Compile (or load) the kernels here, once, so that the local workers load them from
    numba's disk cache instead of all compiling at the same time: one step of two runs."""
    run_batch(dataclasses.replace(scenario, duration_s=scenario.control_dt_s), runs=2, record=False)


def fly_here(design: Design, chunks: Iterable[Chunk]) -> Iterator[tuple[Chunk, ChunkRows]]:
    """The chunks in this process, in order, the kernel on every core."""
    for chunk in chunks:
        yield chunk, fly_chunk(chunk, design.scenarios[chunk.point], design.values[chunk.point])


@contextlib.contextmanager
def dask_client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A Dask client: of the cluster at ``scheduler``, or of a new ``LocalCluster`` of
    ``workers`` single-threaded processes on loopback without a dashboard."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise MissingExtraError("dask.distributed", "a distributed sweep") from None
    if scheduler is not None:
        with Client(scheduler, timeout=30) as client:
            yield client
        return
    with (
        LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.CRITICAL,  # (a task's error reaches the client)
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def fly_on_dask(
    client: Any, design: Design, chunks: Iterable[Chunk]
) -> Iterator[tuple[Chunk, ChunkRows] | None]:
    """The chunks as Dask tasks (one kernel thread each), yielded as they finish; None
    every :data:`TICK_S` without one (the store writes what waits)."""
    from distributed import TimeoutError as WaitTimeoutError  # (asyncio's before 3.11)
    from distributed import wait

    futures = {}
    for chunk in chunks:
        future = client.submit(
            fly_chunk,
            chunk,
            design.scenarios[chunk.point],
            design.values[chunk.point],
            1,
            key=f"chunk-{design.identity[:12]}-{chunk.index}",
            pure=False,
        )
        futures[future] = chunk
    pending = set(futures)
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=TICK_S, return_when="FIRST_COMPLETED")
            except WaitTimeoutError:
                yield None
                continue
            for future in done:
                yield futures[future], future.result()
    finally:
        for future in futures:
            future.cancel()


def run_sweep(
    design: Design,
    store: Any,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> None:
    """Fly the chunks ``store`` has not got (in this process, or on Dask when ``workers``
    or ``scheduler`` is given) and stream their rows into it; ``progress(runs)`` after
    each chunk. Interrupted (Ctrl-C), the rows so far are kept: the same call resumes."""
    pending = [c for c in design.chunks if c.index not in store.done]
    try:
        if workers is None and scheduler is None:
            _collect(fly_here(design, pending), store, progress)
        else:
            if pending and workers is not None:  # (a cluster's own workers compile apart)
                warm_kernels(design.scenarios[pending[0].point])
            with dask_client(workers, scheduler) as client:
                _collect(fly_on_dask(client, design, pending), store, progress)
    finally:
        store.flush()


def _collect(
    results: Iterator[tuple[Chunk, ChunkRows] | None],
    store: Any,
    progress: Callable[[int], None] | None,
) -> None:
    for result in results:
        if result is None:
            store.tick()
            continue
        chunk, rows = result
        store.add(chunk, rows)
        if progress is not None:
            progress(chunk.runs)
