"""The ROS loop on the network lab's hosts under faults: the fault matrix and the delay margin of
``scripts/bench_network.py --matrix`` and ``--margin`` (its docstring says what each measures), and their
tables. Each cell is ``pbetc_ros.orchestration.run_graph`` with ``LoopOptions(network=...)`` in a fresh lab.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import sys
import time
from pathlib import Path
from typing import Any, Iterator

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from netlab import NetworkSpec  # noqa: E402


# The loop's fault matrix: each cell one seed, real-time factor 1, horizon 60 s, for
# each strategy; faults on both directions of the loop's pair (plant <-> controller).
def _both(keys: str) -> list[str]:
    return [f"plant>controller:{keys}", f"controller>plant:{keys}"]


FAULTS: list[tuple[str, str, list[str]]] = [  # (key for --cells, label, --link specs)
    ("ideal", "ideal", []),
    ("loss1", "loss 1%", _both("loss=1%")),
    ("loss5", "loss 5%", _both("loss=5%")),
    ("loss20", "loss 20%", _both("loss=20%")),
    ("burst", "bursty loss, mean burst 50 ms", _both("burst=5%/50ms")),
    ("delay5", "delay 5 ms +- 2", _both("delay=5ms~2ms")),
    ("delay20", "delay 20 ms +- 5", _both("delay=20ms~5ms")),
    ("delay50", "delay 50 ms +- 20", _both("delay=50ms~20ms")),
    ("outage", "2 s outage of the input link", ["controller>plant:outage={start}s+2s"]),
    # not in the matrix's list: its 20 s window holds no event of p-cetc / p-petc in the paper's example
    # (events near 0, 5.3, 15.5, 25.6 s), so this row puts the same outage over the event at 5.3 s
    ("outage_event", "2 s outage of the input link over an event", ["controller>plant:outage=5s+2s"]),
]
STRATEGIES: list[tuple[str, str, float, float]] = [  # (key, label, c, sensor period)
    ("p-cetc", "p-cetc c=1 (sensor period 1 ms)", 1.0, 0.001),
    ("p-petc", "p-petc c=1 (h = 10 ms)", 1.0, 0.01),
    ("p-stc", "p-stc c=0.01", 0.01, 0.001),
]


def outage_start(horizon: float) -> float:
    """20 s into the run, or a third of a shorter horizon."""
    return 20.0 if horizon >= 30.0 else round(horizon / 3.0, 3)


@contextlib.contextmanager
def cell_lock(path: str | None) -> Iterator[float]:
    """An exclusive flock on ``path`` (the shared heavy-run lock) for one cell; yields the seconds waited.
    No path: no lock (the caller holds one for the whole run, or nobody shares the machine)."""
    if not path:
        yield 0.0
        return
    t0 = time.monotonic()
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield time.monotonic() - t0
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def run_cell(fault: tuple[str, str, list[str]], strategy: tuple[str, str, float, float], horizon: float,
             seed: int, out: Path, keep_bags: bool = False, robust: bool = False,
             lock: str | None = None) -> dict[str, Any]:
    """One cell: the loop in a fresh lab with this fault, recorded, summarised; a failure is a row
    with ``error`` (the matrix goes on). ``robust``: the max{0, W} variant (mgwd) of the strategy.
    ``lock``: hold an exclusive flock on this file for the cell (see :func:`cell_lock`)."""
    with cell_lock(lock) as waited:
        row = _run_cell(fault, strategy, horizon, seed, out, keep_bags, robust)
    row["lock_wait_s"] = waited
    return row


def _run_cell(fault: tuple[str, str, list[str]], strategy: tuple[str, str, float, float], horizon: float,
              seed: int, out: Path, keep_bags: bool, robust: bool) -> dict[str, Any]:
    import shutil

    from pbetc_core.output import write_json
    from pbetc_ros import PAPER_EXAMPLE_YAML
    from pbetc_ros.orchestration import LoopOptions, run_graph
    from pbetc_ros.report.summary import summarize

    key, label, links = fault
    skey, slabel, c, period = strategy
    specs = [text.format(start=outage_start(horizon)) for text in links]
    row: dict[str, Any] = {"fault": key, "fault_label": label, "strategy": skey, "strategy_label": slabel,
                           "robust": robust, "links": specs, "seed": seed, "horizon_s": horizon,
                           "load1_start": os.getloadavg()[0]}
    t0 = time.monotonic()
    try:
        run = run_graph(out, str(PAPER_EXAMPLE_YAML),
                        LoopOptions(skey, horizon, 1.0, c=c, sensor_period=period,
                                    network=NetworkSpec.parse(specs, seed=seed), record=True,
                                    extra={"trigger.robust": True} if robust else {}))
        summary = summarize(run, horizon)
        write_json(out / "summary.json", summary)
    except (RuntimeError, TimeoutError, OSError) as e:
        row.update(error=str(e).splitlines()[0], wall_s=time.monotonic() - t0, load1_end=os.getloadavg()[0])
        return row
    finally:
        if not keep_bags:
            shutil.rmtree(out / "bag", ignore_errors=True)
    loop, net = summary["loop_network"], summary["network"]
    mon = run.get("monitor") or {}
    d = loop["input_delivery_wall_s"]
    pc, cp = net["links"]["plant>controller"], net["links"]["controller>plant"]
    row.update({
        "updates": (run.get("trigger") or {}).get("updates"), "updates_recorded": summary["updates"],
        "crashed": sorted(summary["crashed"]),
        "lost_trigger": loop["lost_samples_trigger"], "lost_monitor": loop["lost_samples_monitor"],
        "inputs_sent": loop["inputs_sent"], "inputs_received": loop["inputs_received"],
        "inputs_delivered": loop["inputs_delivered"],
        "inputs_applied": loop["inputs_applied"],
        "delay_p50_ms": _ms(d["p50"]), "delay_p99_ms": _ms(d["p99"]), "delay_max_ms": _ms(d["max"]),
        "actuation_p50_ms": _ms(loop["actuation_delay_sim_s"]["p50"]),
        "actuation_max_ms": _ms(loop["actuation_delay_sim_s"]["max"]),
        "open_loop_s": loop["open_loop_s"], "open_loop_longest_s": loop["open_loop_longest_s"],
        "barrier_monitor": loop["barrier_respected_monitor"], "barrier_bag": loop["barrier_respected_bag"],
        "worst_ratio": loop["worst_V_over_barrier"], "worst_t": loop["worst_V_over_barrier_t"],
        "dropped_pc": pc["dropped"]["datagrams"], "offered_pc": pc["offered"]["datagrams"],
        "dropped_cp": cp["dropped"]["datagrams"], "offered_cp": cp["offered"]["datagrams"],
        "sensor_link_Bps": pc["total_bytes_per_s"], "actuation_link_Bps": cp["total_bytes_per_s"],
        "sensor_link_dps": pc["datagrams_per_s"],
        "loop_datagrams_per_s": sum(v["datagrams_per_s"] or 0 for v in net["links"].values()),
        "switch_cpu_per_s": net["switch_cpu_per_s"],
        # what the nodes did about the network
        "stale": loop["inputs_stale"], "repeated": loop["inputs_repeated"], "resends": loop["resends"],
        "acknowledged": loop["acknowledged"],
        "ack_delay_p50_ms": _ms(mon.get("actuation_delay_p50_s")),
        "ack_delay_p99_ms": _ms(mon.get("actuation_delay_p99_s")),
        "ack_delay_max_ms": _ms(mon.get("actuation_delay_max_s")),
        "m_nonpositive": mon.get("m_nonpositive"), "state_barrier_violations": mon.get("state_barrier_violations"),
        "barrier_violations_monitor": loop["barrier_violations_monitor"],
        "worst_ratio_monitor": loop["worst_V_over_barrier_monitor"],
        "gaps_trigger": loop["gaps_trigger"], "longest_gap_trigger_s": loop["longest_gap_trigger_s"],
        "wall_s": time.monotonic() - t0, "load1_end": os.getloadavg()[0],
    })
    return row


def barrier_held(row: dict[str, Any]) -> bool | None:
    """The barrier held over the horizon: the monitor's verdict and the bag's offline check both true
    (None if the cell failed or either verdict is missing)."""
    if row.get("error"):
        return None
    m, b = row.get("barrier_monitor"), row.get("barrier_bag")
    if m is None or b is None:
        return None
    return bool(m) and bool(b)


def _ms(v: float | None) -> float | None:
    return None if v is None else 1e3 * v


def run_fault_matrix(horizon: float = 60.0, seed: int = 1, cells: list[str] | None = None,
                     strategies: list[str] | None = None, out: Path | None = None,
                     keep_bags: bool = False, robust: bool = True, lock: str | None = None,
                     rows: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """The loop under each cell of ``FAULTS`` x ``STRATEGIES`` (or the chosen subset), printing each row;
    with ``robust``, each faulty cell runs again with the robust variant (its row has ``robust: True``).
    ``rows``: append to this list as cells finish (a caller interrupted by SIGINT keeps the finished ones)."""
    import tempfile

    faults = [f for f in FAULTS if not cells or f[0] in cells]
    strats = [s for s in STRATEGIES if not strategies or s[0] in strategies]
    unknown = (sorted(set(cells or []) - {f[0] for f in FAULTS})
               + sorted(set(strategies or []) - {s[0] for s in STRATEGIES}))
    if unknown:
        raise SystemExit(f"bench_network: unknown cell or strategy {unknown}; cells: {[f[0] for f in FAULTS]}, "
                         f"strategies: {[s[0] for s in STRATEGIES]}")
    base = out or Path(tempfile.mkdtemp(prefix="pbetc-matrix-"))
    plan = [(fault, strat, False) for fault in faults for strat in strats]
    if robust:  # the robust run right after its plain one, so a partial run has both halves of a cell
        plan = [c for fault in faults for strat in strats
                for c in [(fault, strat, False)] + ([(fault, strat, True)] if fault[0] != "ideal" else [])]
    rows = [] if rows is None else rows
    t0 = time.monotonic()
    for n, (fault, strat, rob) in enumerate(plan, 1):
        name = f"{strat[0]}{' robust' if rob else ''}"
        print(f"  cell {n}/{len(plan)} {fault[1]} x {name} starting (elapsed {(time.monotonic() - t0) / 60:.1f} min)",
              flush=True)
        row = run_cell(fault, strat, horizon, seed, base / f"{fault[0]}-{strat[0]}{'-robust' if rob else ''}",
                       keep_bags, rob, lock)
        rows.append(row)
        elapsed = time.monotonic() - t0
        eta = elapsed / n * (len(plan) - n)
        print(f"  [{n:2d}/{len(plan)}] {fault[1]:30s} x {name:13s}: {matrix_line(row)}  "
              f"({row['wall_s']:.0f} s, lock wait {row['lock_wait_s']:.0f} s, load1 {row['load1_start']:.2f}->"
              f"{fmt(row.get('load1_end'), '.2f')}; elapsed {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min)",
              flush=True)
    return rows


def fmt(v: Any, spec: str) -> str:
    if v is None or isinstance(v, bool):
        return "n/a" if v is None else str(v)
    return format(v, spec)


def matrix_line(r: dict[str, Any]) -> str:
    if r.get("error"):
        return f"ERROR {r['error']}"
    return (f"updates {r['updates']}, lost {r['lost_trigger']}/{r['lost_monitor']}, inputs delivered "
            f"{r['inputs_delivered']}/{r['inputs_sent']} (applied {r['inputs_applied']}), delay p50/p99/max "
            f"{fmt(r['delay_p50_ms'], '.1f')}/"
            f"{fmt(r['delay_p99_ms'], '.1f')}/{fmt(r['delay_max_ms'], '.1f')} ms, open loop "
            f"{fmt(r['open_loop_s'], '.3f')} s, barrier {r['barrier_monitor']}/{r['barrier_bag']}, worst V/barrier "
            f"{fmt(r['worst_ratio'], '.4f')}; stale {r['stale']}, resends {r['resends']}, actuation p50/p99 "
            f"{fmt(r['ack_delay_p50_ms'], '.1f')}/{fmt(r['ack_delay_p99_ms'], '.1f')} ms, m<=0 {r['m_nonpositive']}, "
            f"state>barrier {r['state_barrier_violations']}"
            + (f", CRASHED {r['crashed']}" if r.get("crashed") else ""))


def matrix_table(rows: list[dict[str, Any]]) -> str:
    """The matrix as a Markdown table (what docs/benchmarks.md shows): one line per fault x strategy, the robust
    variant's barrier outcome (monitor / bag, worst V/barrier, updates) in the last column."""
    head = ("| fault | strategy | updates | samples lost (trigger / monitor) | inputs delivered / sent (applied) | "
            "input delay p50 / p99 / max [ms] | open loop [s] (longest) | barrier respected (monitor / bag) | "
            "worst V/barrier (at t [s]) | stale | resends | actuation p50 / p99 [ms] | m <= 0 | "
            "robust max{0,W}: barrier (monitor / bag), worst, updates | load1 |")
    lines = [head, "|" + " --- |" * 15]
    robust = {(r["fault"], r["strategy"]): r for r in rows if r.get("robust")}
    for r in rows:
        if r.get("robust"):
            continue
        rb = robust.get((r["fault"], r["strategy"]))
        if rb is None:
            rcol = "not run"
        elif rb.get("error"):
            rcol = f"ERROR: {rb['error']}"
        else:
            rcol = (f"{rb['barrier_monitor']} / {rb['barrier_bag']}, {fmt(rb['worst_ratio'], '.4f')}, "
                    f"{rb['updates']}" + (f" (crashed: {', '.join(rb['crashed'])})" if rb.get("crashed") else ""))
        load = f"{r['load1_start']:.2f}" + (f" / {rb['load1_start']:.2f}" if rb else "")
        if r.get("error"):
            lines.append(f"| {r['fault_label']} | {r['strategy']} | ERROR: {r['error']} |" + " |" * 10
                         + f" {rcol} | {load} |")
            continue
        crashed = f" (crashed: {', '.join(r['crashed'])})" if r.get("crashed") else ""
        lines.append(
            f"| {r['fault_label']} | {r['strategy']}{crashed} | {r['updates']} | {r['lost_trigger']} / "
            f"{r['lost_monitor']} | {r['inputs_delivered']} / {r['inputs_sent']} ({r['inputs_applied']}) | "
            f"{fmt(r['delay_p50_ms'], '.1f')} / "
            f"{fmt(r['delay_p99_ms'], '.1f')} / {fmt(r['delay_max_ms'], '.1f')} | {fmt(r['open_loop_s'], '.3f')} "
            f"({fmt(r['open_loop_longest_s'], '.3f')}) | {r['barrier_monitor']} / {r['barrier_bag']} | "
            f"{fmt(r['worst_ratio'], '.4f')} ({fmt(r['worst_t'], '.2f')}) | {r['stale']} | {r['resends']} | "
            f"{fmt(r['ack_delay_p50_ms'], '.1f')} / {fmt(r['ack_delay_p99_ms'], '.1f')} | {r['m_nonpositive']} | "
            f"{rcol} | {load} |")
    return "\n".join(lines)


def margin_bisect(held_at: Any, hi: float, steps: int, lo: float = 0.0) -> dict[str, Any]:
    """Bisection for the largest x in [lo, hi] where ``held_at(x)`` is True, assuming it holds below some
    threshold and fails above it; ``steps`` midpoints are tried, the ends never. ``held_at`` returns
    True / False, or None (the run failed: treated as not held, and counted). Returns the bracket
    (``held_ms`` = largest x seen holding or None, ``failed_ms`` = smallest x seen failing or None), the
    resolution and the tried points in order."""
    if not (hi > lo) or steps < 1:
        raise ValueError(f"margin bisection needs hi > lo and steps >= 1 (got lo={lo}, hi={hi}, steps={steps})")
    a, b = lo, hi
    held: float | None = None
    failed: float | None = None
    tried: list[tuple[float, bool | None]] = []
    for _ in range(steps):
        x = (a + b) / 2
        ok = held_at(x)
        tried.append((x, ok))
        if ok:
            a, held = x, x
        else:
            b, failed = x, x
    return {"held_ms": held, "failed_ms": failed, "resolution_ms": (hi - lo) / 2 ** steps, "tried": tried,
            "bracket_ms": [lo, hi]}


def run_margin(horizon: float, seed: int, strategies: list[str] | None, max_ms: float, steps: int,
               out: Path | None, keep_bags: bool, lock: str | None, rows: list[dict[str, Any]] | None = None,
               results: list[dict[str, Any]] | None = None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The delay margin per strategy (scripts/bench_network.py's docstring, 5.); returns (every cell's row, one
    result per strategy), appending to ``rows`` / ``results`` if given (kept by a caller interrupted by SIGINT)."""
    import tempfile

    strats = [s for s in STRATEGIES if not strategies or s[0] in strategies]
    unknown = sorted(set(strategies or []) - {s[0] for s in STRATEGIES})
    if unknown:
        raise SystemExit(f"bench_network: unknown strategy {unknown}; strategies: {[s[0] for s in STRATEGIES]}")
    base = out or Path(tempfile.mkdtemp(prefix="pbetc-margin-"))
    rows = [] if rows is None else rows
    results = [] if results is None else results
    total = len(strats) * steps
    t0 = time.monotonic()
    for strat in strats:
        def held_at(x_ms: float, strat: tuple[str, str, float, float] = strat) -> bool | None:
            n = len(rows) + 1
            spec = f"controller>plant:delay={x_ms:g}ms"
            fault = (f"delay{x_ms:g}ms", f"input link delay {x_ms:g} ms", [spec])
            print(f"  cell {n}/{total} {strat[0]} at {x_ms:g} ms starting (elapsed "
                  f"{(time.monotonic() - t0) / 60:.1f} min)", flush=True)
            row = run_cell(fault, strat, horizon, seed, base / f"{strat[0]}-{x_ms:g}ms", keep_bags, False, lock)
            row.update(margin_delay_ms=x_ms, held=barrier_held(row))
            rows.append(row)
            print(f"  [{n:2d}/{total}] {strat[0]:6s} input delay {x_ms:7.3f} ms: held {row['held']}; "
                  f"{matrix_line(row)}  ({row['wall_s']:.0f} s, lock wait {row['lock_wait_s']:.0f} s, load1 "
                  f"{row['load1_start']:.2f}->{fmt(row.get('load1_end'), '.2f')}; elapsed "
                  f"{(time.monotonic() - t0) / 60:.1f} min)", flush=True)
            return row["held"]

        res = margin_bisect(held_at, max_ms, steps)
        res.update(strategy=strat[0], strategy_label=strat[1],
                   errors=sum(1 for r in rows if r["strategy"] == strat[0] and r.get("error")))
        results.append(res)
    return rows, results


def design_tau() -> float:
    """The minimal dwell time tau (mdt) of the paper example's design, in seconds."""
    from pbetc_core.config import load_config
    from pbetc_ros import PAPER_EXAMPLE_YAML

    return float(load_config(PAPER_EXAMPLE_YAML).design().tau)


def margin_table(results: list[dict[str, Any]], tau_s: float, horizon: float, max_ms: float, steps: int) -> str:
    tau_ms = 1e3 * tau_s
    lines = ["Delay margin: largest fixed controller>plant delay (no jitter, rtf 1: wall = simulation time) at which",
             f"the barrier held over {horizon:g} s (monitor and bag), bisection on [0, {max_ms:g}] ms, {steps} steps "
             f"(resolution {max_ms / 2 ** steps:g} ms); dwell-time bound tau (mdt) = {tau_ms:.3f} ms",
             "| strategy | margin: held at [ms] | failed at [ms] | margin / tau | tried (ms: held) |",
             "| --- | --- | --- | --- | --- |"]
    for r in results:
        held, failed = r["held_ms"], r["failed_ms"]
        held_s = "none tried held" if held is None else f"{held:g}"
        failed_s = f"none up to {max_ms:g} (top untested)" if failed is None else f"{failed:g}"
        ratio = "n/a" if held is None else f"{held / tau_ms:.2f}"
        tried = ", ".join(f"{x:g}: {ok}" for x, ok in r["tried"])
        err = f" ({r['errors']} failed runs, counted as not held)" if r.get("errors") else ""
        lines.append(f"| {r['strategy']} | {held_s} | {failed_s} | {ratio} | {tried}{err} |")
    return "\n".join(lines)


def need_vs_ceiling(rows: list[dict[str, Any]], ceil: list[dict[str, Any]]) -> str:
    ok = [r for r in ceil if not r["lost"]]
    top = max(ok, key=lambda r: r["rate_offered"]) if ok else None
    lines = ["", "The lab's ceiling next to the loop's need (1760-byte datagrams = one profile, 2 IP fragments):"]
    if top:
        lines.append(f"  ceiling: {top['rate_offered']} datagrams/s at zero loss ({top['fragments_per_s']} "
                     f"fragments/s), switch CPU {top['switch_cpu_per_wall_s']:.2f} s/s")
    for r in rows:
        if r.get("fault") == "ideal" and not r.get("error"):
            lines.append(f"  need, {r['strategy']} ideal cell (measured): {r['loop_datagrams_per_s']:.0f} "
                         f"datagrams/s on all links ({r['sensor_link_dps']:.0f}/s on plant>controller, "
                         f"{r['sensor_link_Bps'] / 1e6:.2f} MB/s), switch CPU {r['switch_cpu_per_s']:.2f} s/s")
    return "\n".join(lines)
