#!/usr/bin/env python3
"""Where the time of Table 1 (21 cells of 500 s, blocks engine) goes, and what compiling a part of it would buy.

The warm table runs ``--repeat`` times in one process with timers around its parts (exclusive times):

- ``evaluate``: the closed forms of the blocks (``BlockPlant.evaluate`` and ``evaluate_many``, the state
  chain of guessed events ``blocks_chain.chain``);
- ``integrate``: m by the integration rule (``PerformanceState._advance``) less its recurrence;
- ``recurrence``: the first-order recurrence ``lyapunov.first_order`` (LAPACK ``dgttrs``) wherever it runs
  (the integration of m, the state chain's modes);
- ``decide``: the trigger's own work on a block (``EventTrigger.process`` less ``integrate``);
- ``record``: traces and invariant checks (the simulator's recorder);
- ``engine``: the rest (the engine's loop, guesses, design and set-up of each cell).

The untimed table alternates with the timed one (in turn first and last). For each part it prints its
share of the timed table and the untimed table's time without that share: no compiled version of one
part can bring the table below that bound (the timers' own cost is in the shares, so the bounds lean low).

With ``numba`` importable (not a pbetc dependency: ``pip install numba`` into the venv to measure it),
the recurrence is also run as a compiled loop in the same order of operations, alternating with the
LAPACK one so both see the same load: the events must be the same in every cell (bit for bit). The
table's median time is reported for both, with the median of the runs' differences (flagged when it
exceeds what the recurrence itself took: the machine's speed drifted). The steadier figure: every
recurrence of one table, captured and replayed call by call through both, in turn (fastest of ``--repeat``
replays; the results must be equal bit for bit). Reported too: what ``import numba``
and loading the kernel from numba's on-disk cache cost a fresh process (``--repeat`` times, median), the
price every CLI call, sweep worker and node would pay.

Last line: ``parts table_s=<median> timed_s=<median with the timers> evaluate_s=... integrate_s=...
recurrence_s=... decide_s=... record_s=... engine_s=... best_bound_s=<the table without its largest part>
[numba_table_s=... numba_saves_s=... recurrence_lapack_s=... recurrence_numba_s=...
numba_start_s=...] differing_cells=<n> goal table_s<1: met|MISSED``.
"""
from __future__ import annotations

import argparse
import functools
import importlib
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from collections import defaultdict
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pbetc_core import blocks, blocks_chain, blocks_engine, load_config, lyapunov, triggers  # noqa: E402
from pbetc_core.paper import TABLE1_C  # noqa: E402
from pbetc_core.report import run_cell  # noqa: E402

GOAL_S = 1.0
KERNEL = '''
import numba
import numpy as np


@numba.njit(cache=True)
def uniform(E, x, y0):
    """y_j = E y_{j-1} + x_j from y_{-1} = y0, in place: the operations of pbetc_core.lyapunov.first_order."""
    x[0] += E * y0
    for j in range(1, x.size):
        x[j] += E * x[j - 1]
    return x


@numba.njit(cache=True)
def varying(E, x, y0):
    x[0] += E[0] * y0
    for j in range(1, x.size):
        x[j] += E[j] * x[j - 1]
    return x
'''


class Timers:
    """Exclusive time per part: a part's timer stops while a nested part runs."""

    def __init__(self) -> None:
        self.total: dict[str, float] = defaultdict(float)
        self._stack: list[list[Any]] = []

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            now = time.perf_counter()
            if self._stack:
                outer = self._stack[-1]
                self.total[outer[0]] += now - outer[1]
            self._stack.append([part, now])
            try:
                return fn(*args, **kwargs)
            finally:
                end = time.perf_counter()
                self.total[part] += end - self._stack.pop()[1]
                if self._stack:
                    self._stack[-1][1] = end
        return timed


def parts() -> list[tuple[Any, str, str]]:
    """(owner, attribute, part) of every timed function (module or class attributes: every caller sees them)."""
    found: list[tuple[Any, str, str]] = [
        (blocks.BlockPlant, "evaluate", "evaluate"), (blocks.BlockPlant, "evaluate_many", "evaluate"),
        (blocks_engine, "chain_of", "evaluate"), (lyapunov.PerformanceState, "_advance", "integrate"),
        (lyapunov, "first_order", "recurrence"), (blocks_chain, "first_order", "recurrence")]
    family = [triggers.EventTrigger]
    for cls in family:
        family += cls.__subclasses__()
        if "process" in vars(cls):
            found.append((cls, "process", "decide"))
    recorder = importlib.import_module("pbetc_core.simulate")._Recorder  # the package exports simulate()
    return found + [(recorder, "block", "record"), (recorder, "flush", "record")]


@contextmanager
def patched(replacements: list[tuple[Any, str, Any]]) -> Iterator[None]:
    """Set each owner's attribute to its replacement inside the block."""
    old = [(owner, name, vars(owner)[name]) for owner, name, _ in replacements]
    try:
        for owner, name, new in replacements:
            setattr(owner, name, new)
        yield
    finally:
        for owner, name, fn in old:
            setattr(owner, name, fn)


def run_table(cfg: Any, cells: list[tuple[str, float]], horizon: float) -> tuple[dict[Any, Any], float]:
    t0 = time.perf_counter()
    runs = {cell: run_cell(cfg, *cell, horizon=horizon, engine="blocks") for cell in cells}
    return runs, time.perf_counter() - t0


def load_kernel(directory: Path) -> Any:
    """The compiled recurrence (numba's cache in ``directory``), or None without numba."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return None
    (directory / "pbetc_bench_kernel.py").write_text(textwrap.dedent(KERNEL))
    sys.path.insert(0, str(directory))
    import pbetc_bench_kernel as kernel  # type: ignore[import-not-found]

    return kernel


def compiled_first_order(kernel: Any) -> Callable[..., np.ndarray]:
    def first_order(E: Any, x: np.ndarray, y0: float) -> np.ndarray:
        if np.ndim(E) == 0:
            return kernel.uniform(float(E), x, float(y0))  # type: ignore[no-any-return]
        return kernel.varying(np.ascontiguousarray(E, dtype=float), x, float(y0))  # type: ignore[no-any-return]
    return first_order


def start_cost(directory: Path, repeat: int) -> float:
    """Median seconds a fresh interpreter spends on ``import numba`` and loading the cached kernel (and running it
    once on three samples), over one that imports numpy alone."""
    load = ("import time; t = time.perf_counter(); import numpy as np; import pbetc_bench_kernel as k; "
            "k.uniform(0.5, np.ones(3), 0.0); k.varying(np.ones(3), np.ones(3), 0.0); "
            "print(time.perf_counter() - t)")
    base = "import time; t = time.perf_counter(); import numpy as np; print(time.perf_counter() - t)"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(directory), os.environ.get("PYTHONPATH", "")]))
    costs = []
    for _ in range(repeat):
        with_kernel = float(subprocess.run([sys.executable, "-c", load], env=env, check=True, capture_output=True,
                                           text=True).stdout)
        numpy_only = float(subprocess.run([sys.executable, "-c", base], env=env, check=True, capture_output=True,
                                          text=True).stdout)
        costs.append(with_kernel - numpy_only)
    return statistics.median(costs)


def recurrence_calls(cfg: Any, cells: list[tuple[str, float]], horizon: float) -> list[tuple[Any, np.ndarray, float]]:
    """The arguments of every recurrence the table solves (copies, taken before the call overwrites them)."""
    calls: list[tuple[Any, np.ndarray, float]] = []
    original = lyapunov.first_order

    def capture(E: Any, x: np.ndarray, y0: float) -> np.ndarray:
        calls.append((E if np.ndim(E) == 0 else np.array(E), x.copy(), y0))
        return original(E, x, y0)

    with patched([(lyapunov, "first_order", capture), (blocks_chain, "first_order", capture)]):
        run_table(cfg, cells, horizon)
    return calls


def replay(calls: list[tuple[Any, np.ndarray, float]], compiled: Callable[..., np.ndarray]) -> tuple[float, float, int]:
    """Seconds the LAPACK and the compiled recurrence take over ``calls``, call by call in turn (both see the same
    load), and how many calls gave a different result (bit for bit)."""
    lapack_s = compiled_s = 0.0
    differ = 0
    for E, x, y0 in calls:
        a, b = x.copy(), x.copy()
        t0 = time.perf_counter()
        ya = lyapunov.first_order(E, a, y0)
        t1 = time.perf_counter()
        yb = compiled(E, b, y0)
        t2 = time.perf_counter()
        lapack_s += t1 - t0
        compiled_s += t2 - t1
        differ += not np.array_equal(ya, yb)
    return lapack_s, compiled_s, differ


def same_events(a: dict[Any, Any], b: dict[Any, Any]) -> list[Any]:
    return [cell for cell in a if not (np.array_equal(a[cell].event_times, b[cell].event_times)
                                       and np.array_equal(a[cell].inputs, b[cell].inputs))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=float, default=500.0)
    ap.add_argument("--repeat", type=int, default=5, help="table runs (default 5, each way with numba); medians")
    ap.add_argument("--no-numba", action="store_true", help="skip the compiled recurrence even if numba is there")
    args = ap.parse_args()
    warnings.simplefilter("ignore")  # the paper example's printed B and eta: one DesignWarning per cell
    cfg = load_config(None)
    cells = [(f, c) for f in ("cetc", "petc", "stc") for c in TABLE1_C]
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} before the runs, {os.cpu_count()} CPUs")
    with tempfile.TemporaryDirectory(prefix="pbetc-numba-") as tmp:
        kernel = None if args.no_numba else load_kernel(Path(tmp))
        if kernel is None and not args.no_numba:
            print("numba is not importable: the compiled recurrence is skipped (pip install numba to measure it)")
        compiled = compiled_first_order(kernel) if kernel is not None else None
        reference, _ = run_table(cfg, cells, args.horizon)  # warm-up: the block plants' tables, numba's compile
        if compiled is not None:
            with patched([(lyapunov, "first_order", compiled), (blocks_chain, "first_order", compiled)]):
                run_table(cfg, cells, args.horizon)
        timers = Timers()
        timed = [(owner, name, timers.wrap(part, vars(owner)[name])) for owner, name, part in parts()]
        swap = [(lyapunov, "first_order", compiled), (blocks_chain, "first_order", compiled)] if compiled else []
        plain_s: list[float] = []
        tables: list[float] = []
        numba_s: list[float] = []
        shares: list[dict[str, float]] = []
        differ: set[Any] = set()
        for rep in range(args.repeat):  # the variants alternate, in turn first and last, so that all see the same load
            timings: dict[str, float] = {}
            for variant in (["plain", "timed", "numba"] if rep % 2 == 0 else ["numba", "timed", "plain"]):
                if variant == "numba" and not swap:
                    continue
                with patched({"plain": [], "timed": timed, "numba": swap}[variant]):
                    timers.total.clear()
                    runs, timings[variant] = run_table(cfg, cells, args.horizon)
                if variant == "timed":
                    shares.append(dict(timers.total))
                differ.update(same_events(runs, reference))
            plain_s.append(timings["plain"])
            tables.append(timings["timed"])
            line = f"run {rep + 1}/{args.repeat}: {timings['plain']:.3f} s, with the timers {timings['timed']:.3f} s"
            if "numba" in timings:
                numba_s.append(timings["numba"])
                line += f", with the compiled recurrence {timings['numba']:.3f} s"
            print(line, flush=True)
        numba_start = start_cost(Path(tmp), args.repeat) if compiled is not None else None
        replayed = None
        if compiled is not None:
            calls = recurrence_calls(cfg, cells, args.horizon)
            replayed = min((replay(calls, compiled) for _ in range(args.repeat)), key=lambda r: r[0])
            del calls

    table_s, timed_s = statistics.median(plain_s), statistics.median(tables)
    names = ["evaluate", "integrate", "recurrence", "decide", "record"]
    med = {k: statistics.median(p.get(k, 0.0) for p in shares) for k in names}
    med["engine"] = timed_s - sum(med.values())
    share = {k: v / timed_s for k, v in med.items()}
    print(f"table: median {table_s:.3f} s over {args.repeat} runs, {timed_s:.3f} s with the timers; the parts of the "
          f"timed runs (timers included) and the table without each, at the untimed table's time:")
    for k in [*names, "engine"]:
        print(f"  {k:10s} {med[k]:6.3f} s ({100 * share[k]:4.1f} %): without it the table would take "
              f"{table_s * (1 - share[k]):.3f} s")
    largest = max(share, key=lambda k: share[k])
    bound = table_s * (1 - share[largest])
    line = (f"parts table_s={table_s:.3f} timed_s={timed_s:.3f} "
            + " ".join(f"{k}_s={med[k]:.3f}" for k in [*names, "engine"]) + f" best_bound_s={bound:.3f}")
    if numba_s:
        saved = statistics.median(p - n for p, n in zip(plain_s, numba_s, strict=True))  # run by run
        n = statistics.median(numba_s)
        print(f"compiled recurrence: table {n:.3f} s against {table_s:.3f} s (medians of {args.repeat}, alternating); "
              f"it saves {saved:.3f} s a table (median of the runs' differences); a fresh process pays "
              f"{numba_start:.3f} s to import numba and load the kernel")
        if saved > med["recurrence"]:
            print(f"  (more than the recurrence's own {med['recurrence']:.3f} s: the machine's speed drifted)")
        assert replayed is not None
        lapack_s, compiled_s, calls_differ = replayed
        print(f"the table's recurrences replayed call by call, LAPACK and compiled in turn (fastest of {args.repeat}): "
              f"{lapack_s:.3f} s against {compiled_s:.3f} s, a saving of {lapack_s - compiled_s:.3f} s; "
              f"{calls_differ} call(s) with a different result")
        differ.update(["recurrence"] if calls_differ else [])
        line += (f" numba_table_s={n:.3f} numba_saves_s={saved:.3f} recurrence_lapack_s={lapack_s:.3f} "
                 f"recurrence_numba_s={compiled_s:.3f} numba_start_s={numba_start:.3f}")
    if differ:
        print(f"DIFFERENT EVENTS in {sorted(differ)}")
    verdict = ("met" if table_s < GOAL_S else "MISSED") if args.horizon == 500 else "n/a (the goal is at 500 s)"
    line += f" differing_cells={len(differ)} goal table_s<{GOAL_S:g}: {verdict}"
    print(line)
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
