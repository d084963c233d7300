"""Where cells run: in this process, on a local process pool (default), or on a Dask distributed cluster.

Every executor hands each finished row to the client's ``on_result`` (which writes it), in
completion order, and keeps only a bounded window of cells in flight. A worker that dies
loses only the cells it was running: the pool is rebuilt (local) or the scheduler
reschedules them (Dask); a cell whose worker dies on every attempt is recorded as an
``error`` row (recomputed by the next ``--resume``). Workers run single-threaded BLAS,
as Dask's nanny sets it: measured here, one cell is faster on one OpenBLAS thread than
on two, and two workers then use both cores without oversubscription.
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Iterator, Protocol

from ..validation import ParameterError
from .extras import require_module
from .run import CellTask, failed_row, run_cell

__all__ = ["Executor", "InlineExecutor", "LocalPoolExecutor", "DaskExecutor", "MAX_ATTEMPTS", "WORKER_ENV",
           "default_workers"]

MAX_ATTEMPTS = 3
"""Attempts of a cell whose worker dies under it (the local pool; Dask's own limit is allowed-failures)."""

WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""Set (unless already set) for worker processes: one BLAS thread each, as Dask's nanny does."""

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


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """WORKER_ENV in os.environ while workers are spawned (they inherit it), restored afterwards."""
    added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class InlineExecutor:
    """Cells one after another in this process (``--workers 0``; for debugging and small runs)."""

    description = "inline (this process)"

    def run(self, tasks: list[CellTask], on_result: OnResult) -> None:
        for task in tasks:
            on_result(run_cell(task))


def _ignore_sigint() -> None:
    """Pool worker initializer: Ctrl-C goes to the client, which stops the workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalPoolExecutor:
    """A process pool on this machine (spawned workers, so nothing of the client's state is forked)."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ParameterError(f"--workers must be >= 1 for a process pool, got {workers}")
        self.workers = workers
        self.description = f"local process pool, {workers} worker{'s' if workers > 1 else ''}"

    def run(self, tasks: list[CellTask], on_result: OnResult) -> None:
        pending = deque(tasks)
        window = 2 * self.workers
        context = multiprocessing.get_context("spawn")
        with _worker_environment():
            while pending:
                pool = ProcessPoolExecutor(self.workers, mp_context=context, initializer=_ignore_sigint)
                running: dict[Future[dict[str, Any]], CellTask] = {}
                try:
                    broken = False
                    while (pending or running) and not broken:
                        while pending and len(running) < window:
                            task = pending.popleft()
                            running[pool.submit(run_cell, task)] = task
                        done, _ = wait(running, return_when=FIRST_COMPLETED)
                        for future in done:
                            if isinstance(future.exception(), BrokenProcessPool):
                                broken = True  # a worker died: every cell in flight is lost, retried below
                                continue
                            on_result(future.result())
                            running.pop(future)
                    for future, task in running.items():  # the cells the dead worker(s) took with them
                        if future.done() and not future.exception():
                            on_result(future.result())
                        elif task.attempt < MAX_ATTEMPTS:
                            pending.appendleft(task.retry())
                        else:
                            on_result(failed_row(task, f"a worker process died while running this cell, "
                                                       f"{task.attempt} times"))
                    pool.shutdown(wait=True)
                except BaseException:
                    _stop(pool)
                    raise


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool at once (interrupt or error in the client): cancel queued cells, end the workers."""
    processes = list(getattr(pool, "_processes", {}).values())  # no public handle before Python 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.terminate()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)


class DaskExecutor:
    """Cells as tasks of a Dask distributed cluster: ``scheduler`` (``tcp://host:8786``) or a LocalCluster here.

    Workers need only pbetc installed; results come back to this client, which writes them.
    A worker that dies takes only its running cell, which the scheduler reschedules.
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
                address = stack.enter_context(distributed.LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                    dashboard_address=None, silence_logs=logging.ERROR))
            try:
                client = stack.enter_context(distributed.Client(address, timeout="20s"))
            except (OSError, TimeoutError) as exc:
                raise ParameterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
            self.description += f" ({sum(client.nthreads().values())} threads)"
            self._run(distributed, client, tasks, on_result)

    @staticmethod
    def _run(distributed: Any, client: Any, tasks: list[CellTask], on_result: OnResult) -> None:
        pending = deque(tasks)
        flying: dict[str, CellTask] = {}
        window = max(4, 2 * sum(client.nthreads().values()))
        results = distributed.as_completed()

        def submit() -> None:
            task = pending.popleft()
            key = f"pbetc-cell-{task.key}-{task.run_id}"
            flying[key] = task
            results.add(client.submit(run_cell, task, key=key, pure=False))

        while pending and len(flying) < window:
            submit()
        for future in results:
            task = flying.pop(future.key)
            try:
                row = future.result()
            except distributed.KilledWorker as exc:
                row = failed_row(task, f"every worker that ran this cell died ({exc})")
            except Exception as exc:  # the cluster, not the cell (run_cell never raises): stop, keep what finished
                raise ParameterError(f"the Dask cluster lost cell {task.index} ({type(exc).__name__}: {exc}); "
                                     "finished cells are stored, --resume continues") from None
            future.release()
            on_result(row)
            if pending:
                submit()
