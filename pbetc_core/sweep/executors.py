"""Where cells run: in this process, on a local process pool (default), or on a Dask distributed cluster.

Every executor hands each finished row to the client's ``on_result`` (which writes it), in
completion order, and keeps only a bounded window of cells in flight. A worker that dies
loses only the cells it was running: the pool is rebuilt (local, :mod:`.pool`) or the
scheduler reschedules them (Dask, where a task is a batch of cells of about a second); a
cell whose worker dies on every attempt is recorded as an ``error`` row (recomputed by the
next ``--resume``), and workers that die whatever they run stop the sweep with an
:class:`~pbetc_core.errors.ExecutorError`, the finished cells stored. Every cell runs BLAS
on one thread (:func:`pbetc_core.blas.one_blas_thread`, in :func:`.run.run_cell`): measured
here, one cell is faster on one OpenBLAS thread than on two, and two workers then use both
cores without oversubscription.
"""
from __future__ import annotations

import contextlib
import logging
import os
from collections import deque
from typing import Any, Callable, Iterator, Protocol

from ..errors import ExecutorError, ParameterError
from .extras import require_module
from .pool import MAX_ATTEMPTS, MAX_FUTILE_POOLS, WORKER_ENV, LocalPoolExecutor
from .run import CellTask, failed_row, run_cell, run_cells

__all__ = ["Executor", "InlineExecutor", "LocalPoolExecutor", "DaskExecutor", "MAX_ATTEMPTS", "MAX_FUTILE_POOLS",
           "WORKER_ENV", "TASK_SECONDS", "MAX_BATCH", "LOCAL_CLUSTER_CONFIG", "local_cluster", "batch_size",
           "default_workers"]

TASK_SECONDS = 1.0
"""Compute per Dask task: long enough that the scheduler's cost per task (tens of ms here) is a few
percent, short enough that a worker that dies loses about a second of work."""

MAX_BATCH = 256
"""Cells per Dask task at most (very cheap cells, e.g. invalid ones)."""

LOCAL_CLUSTER_CONFIG: dict[str, Any] = {
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.nanny.pre-spawn-environ": dict(WORKER_ENV),
}
"""Dask settings of the LocalCluster that ``--dask`` starts, measured on 150 cells of 500 s against the
local pool (``scripts/bench_sweep.py``, 2 workers):

- a cell holds the GIL in Python most of the time, and each server's 20 ms event-loop tick, the 10 ms
  statistical profiler and the 100 ms / 500 ms monitors take it from the cell (2 idle workers over 10 s:
  0.6 s of CPU per worker and 0.77 s in the client with Dask's defaults, 0.06 s and 0.12 s with these);
  0.75-0.77 of the pool's rate became 0.85-0.87;
- the workers' environment is the pool's (:data:`~.pool.WORKER_ENV`, one BLAS thread) without Dask's
  ``MALLOC_TRIM_THRESHOLD_=65536``: setting it turns off glibc's adaptive mmap threshold, so every array
  of the engine's larger temporaries is mapped and faulted in afresh; 0.96 of the pool's rate.

Workers of a cluster started by hand (``--scheduler``) keep their own settings: docs/sweeps.md gives the
same ones as environment variables."""

OnResult = Callable[[dict[str, Any]], None]


def default_workers() -> int:
    """Every core this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class Executor(Protocol):
    description: str

    def run(self, tasks: list[CellTask], on_result: OnResult) -> None: ...


class InlineExecutor:
    """Cells one after another in this process (``--workers 0``; for debugging and small runs)."""

    description = "inline (this process)"

    def run(self, tasks: list[CellTask], on_result: OnResult) -> None:
        for task in tasks:
            on_result(run_cell(task))


class DaskExecutor:
    """Cells as tasks of a Dask distributed cluster: ``scheduler`` (``tcp://host:8786``) or a LocalCluster here.

    Workers need only pbetc installed; results come back to this client, which writes them.
    Cells go in batches of about :data:`TASK_SECONDS` of compute (:func:`batch_size`, from
    the cell cost measured so far), so the scheduler's per-task cost is amortised; a worker
    that dies takes only its running batch, which the scheduler reschedules.
    """

    def __init__(self, scheduler: str | None, workers: int) -> None:
        if scheduler is not None and "://" not in scheduler:
            raise ParameterError(f"--scheduler must be an address such as tcp://HOST:8786, got {scheduler!r}")
        self.scheduler, self.workers = scheduler, workers
        self.description = (f"Dask scheduler {scheduler}" if scheduler else
                            f"Dask LocalCluster, {workers} worker process{'es' if workers > 1 else ''}")

    def run(self, tasks: list[CellTask], on_result: OnResult) -> None:
        distributed = require_module("distributed", "pbetc sweep --dask / --scheduler")
        with contextlib.ExitStack() as stack:
            address: Any = self.scheduler
            if address is None:
                address = stack.enter_context(local_cluster(self.workers))
            try:
                client = stack.enter_context(distributed.Client(address, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise ParameterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
            self.description += f" ({sum(client.nthreads().values())} threads)"
            run = _DaskRun(distributed, client, tasks, on_result)
            try:
                run.run()
            finally:
                self.description += f", {run.batches} tasks for {len(tasks)} cells"


@contextlib.contextmanager
def local_cluster(workers: int) -> Iterator[Any]:
    """A Dask LocalCluster of ``workers`` single-threaded processes on 127.0.0.1, with
    :data:`LOCAL_CLUSTER_CONFIG` (its nannies pass the settings to the worker processes)."""
    dask = require_module("dask", "pbetc sweep --dask")
    distributed = require_module("distributed", "pbetc sweep --dask")
    with dask.config.set(LOCAL_CLUSTER_CONFIG), distributed.LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
            silence_logs=logging.ERROR) as cluster:
        yield cluster


def batch_size(cell_seconds: float | None, pending: int, threads: int) -> int:
    """Cells of the next Dask task: about :data:`TASK_SECONDS` of compute at the measured cost per cell
    (one cell while nothing is measured), and at most a quarter of a fair share of what is left, so
    that batches shrink towards the end of the sweep and no worker is left with a long tail."""
    if cell_seconds is None or pending <= 0:
        return 1
    by_cost = int(TASK_SECONDS / max(cell_seconds, 1e-6))
    by_balance = -(-pending // (4 * max(1, threads)))
    return max(1, min(by_cost, by_balance, MAX_BATCH))


class _DaskRun:
    """One sweep on a Dask client: a bounded window of batches in flight, rows handed over as batches finish."""

    def __init__(self, distributed: Any, client: Any, tasks: list[CellTask], on_result: OnResult) -> None:
        self.distributed, self.client, self.on_result = distributed, client, on_result
        self.pending = deque(tasks)
        self.flying: dict[str, list[CellTask]] = {}
        self.threads = max(1, sum(client.nthreads().values()))
        self.results = distributed.as_completed()
        self.cell_seconds: float | None = None  # running estimate of one cell's compute
        self.batches = 0

    def submit(self, batch: list[CellTask] | None = None) -> None:
        if batch is None:
            size = batch_size(self.cell_seconds, len(self.pending), self.threads)
            batch = [self.pending.popleft() for _ in range(min(size, len(self.pending)))]
        self.batches += 1
        key = f"pbetc-cells-{batch[0].run_id}-{self.batches}"
        self.flying[key] = batch
        self.results.add(self.client.submit(run_cells, batch, key=key, pure=False))

    def measure(self, rows: list[dict[str, Any]]) -> None:
        """Update the cost per cell from a finished batch (half old estimate, half this batch)."""
        spent = [float(r["cell_wall_s"]) for r in rows if isinstance(r.get("cell_wall_s"), (int, float))]
        if spent:
            mean = sum(spent) / len(spent)
            self.cell_seconds = mean if self.cell_seconds is None else 0.5 * (self.cell_seconds + mean)

    def run(self) -> None:
        window = max(4, 2 * self.threads)
        while self.pending and len(self.flying) < window:
            self.submit([self.pending.popleft()])  # single cells until the cost of one is measured
        for future in self.results:
            batch = self.flying.pop(future.key)
            try:
                rows = future.result()
            except self.distributed.KilledWorker as exc:
                if len(batch) > 1:  # isolate the cell that kills its workers: each of the batch on its own
                    future.release()
                    for task in batch:
                        self.submit([task])
                    continue
                rows = [failed_row(batch[0], f"every worker that ran this cell died ({exc})")]
            except Exception as exc:  # the cluster, not a cell (run_cell never raises): stop, keep what finished
                raise ExecutorError(f"the Dask cluster lost cells {', '.join(str(t.index) for t in batch)} "
                                     f"({type(exc).__name__}: {exc}); finished cells are stored, --resume "
                                     "continues") from None
            future.release()
            self.measure(rows)
            for row in rows:
                self.on_result(row)
            while self.pending and len(self.flying) < window:
                self.submit()
