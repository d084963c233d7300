#!/usr/bin/env python3
"""Highest real-time factor at which the DDS loop runs the paper example with zero lost samples.

For each configuration (CETC at a 1 ms sensor period, PETC at 10 ms) the loop
is run at increasing real-time factors; each run reports lost samples,
actuation delay p50/p99 (simulation time), CPU per node (as a share of one
core over the run) and messages/s per topic (wall clock). Goals on the
2-core reference machine: CETC at >= 2, PETC at >= 20.

The viz row (``--viz``, or ``--viz-only``): each loop at its lossless real-time factor (the ladder's, or
CETC 3 / PETC 20 as measured for docs/benchmarks.md) without and with the viz node (Foxglove server) serving one
connected client subscribed to every channel, alternating, ``--viz-repeats`` times each: lost samples,
actuation delay p50/p99 and the viz node's CPU share. Goal: no loss, delay p99 within 10%.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pbetc_ros import PAPER_EXAMPLE_YAML  # noqa: E402
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph  # noqa: E402
from pbetc_ros.report.summary import summarize  # noqa: E402
from tests.ros.foxglove_client import FoxgloveClient  # noqa: E402  (a Foxglove ws-protocol client)

LADDERS = {
    "cetc": dict(strategy="p-cetc", period=0.001, horizon=20.0, rtfs=(0.25, 0.5, 1, 2, 3, 4, 6, 8)),
    "petc": dict(strategy="p-petc", period=0.01, horizon=200.0, rtfs=(2, 5, 10, 20, 30, 40, 60, 80)),
}
"""Each ladder starts below real time, so that a machine that loses samples at factor 1 still has a lossless
factor for the viz row to compare at (the goals are factors, so they are unchanged)."""


def measure(name: str, spec: dict, out: Path) -> list[dict]:
    rows = []
    for rtf in spec["rtfs"]:
        run = run_graph(out / f"{name}_rtf{rtf}", str(PAPER_EXAMPLE_YAML),
                        LoopOptions(spec["strategy"], spec["horizon"], float(rtf), c=1.0, sensor_period=spec["period"]))
        s = summarize(run, spec["horizon"])
        wall = max(run["wall_s"], 1e-9)
        cpu = {n: round(run[n].get("cpu_s", float("nan")) / wall, 3) for n in ("plant", "trigger", "monitor")}
        row = {"config": name, "real_time_factor": rtf, "lost_samples": s["lost_samples"],
               "delay_p50_ms": 1e3 * (s["actuation_delay_p50_s"] or 0),
               "delay_p99_ms": 1e3 * (s["actuation_delay_p99_s"] or 0),
               "cpu_share": cpu, "wall_s": round(wall, 2),
               "msgs_per_s": {topic: round(n / wall, 3) if n is not None else None
                              for topic, n in s["messages"].items()},
               "updates": s["updates"], "exit_codes": s["exit_codes"]}
        rows.append(row)
        print(f"{name} rtf={rtf:>3}: lost={row['lost_samples']:5d} delay p50={row['delay_p50_ms']:.2f} ms "
              f"p99={row['delay_p99_ms']:.2f} ms cpu={cpu} profile={row['msgs_per_s']['/pbetc/profile']}/s", flush=True)
        if s["lost_samples"]:
            break
    return rows


VIZ_RTF = {"cetc": 3, "petc": 20}
"""The lossless real-time factors of the loop benchmark in docs/benchmarks.md."""


def run_viz_pair(name: str, spec: dict, rtf: float, out: Path, viz: bool) -> dict:
    """One loop run at ``rtf``; with ``viz``, a viz node and one client subscribed to every channel."""
    client = FoxgloveClient()

    def connect(values: dict) -> None:
        client.start(f"ws://127.0.0.1:{values['port']}")
        if not client.subscribed.wait(30):
            raise RuntimeError(f"the benchmark client did not subscribe: {client.error!r}")

    run = run_graph(out, str(PAPER_EXAMPLE_YAML),
                    LoopOptions(spec["strategy"], spec["horizon"], float(rtf), c=1.0, sensor_period=spec["period"],
                                viz={"viz.port": 0} if viz else None),
                    LoopHooks(on_viz_ready=connect if viz else None))
    client.stop()
    s = summarize(run, spec["horizon"])
    wall = max(run["wall_s"], 1e-9)
    row = {"config": name, "real_time_factor": rtf, "viz": viz, "lost_samples": s["lost_samples"],
           "delay_p50_ms": 1e3 * (s["actuation_delay_p50_s"] or 0),
           "delay_p99_ms": 1e3 * (s["actuation_delay_p99_s"] or 0),
           "updates": s["updates"], "wall_s": round(wall, 2),
           "cpu_share": {n: round(run[n]["cpu_s"] / wall, 3) for n in ("plant", "trigger", "monitor")
                         + (("viz",) if viz else ()) if run.get(n)}}
    if viz:
        row["client_messages"] = {t: len(v) for t, v in client.messages.items()}
        row["viz_forwarded"] = run["viz"]["forwarded"] if run.get("viz") else None
    print(f"{name} rtf={rtf:>3} viz={'yes' if viz else 'no '}: lost={row['lost_samples']} "
          f"delay p50={row['delay_p50_ms']:.2f} ms p99={row['delay_p99_ms']:.2f} ms cpu={row['cpu_share']}"
          + (f" client msgs={sum(row['client_messages'].values())}" if viz else ""), flush=True)
    return row


def measure_viz(name: str, spec: dict, rtf: float, out: Path, repeats: int) -> dict:
    """Alternating runs without and with the viz node; medians of delay p50/p99, total loss."""
    rows = []
    for i in range(repeats):
        for viz in (False, True):
            rows.append(run_viz_pair(name, spec, rtf, out / f"{name}_viz{int(viz)}_{i}", viz))

    def med(key: str, viz: bool) -> float:
        return float(statistics.median(r[key] for r in rows if r["viz"] is viz))

    summary = {"config": name, "real_time_factor": rtf, "rows": rows,
               "lost_without": sum(r["lost_samples"] or 0 for r in rows if not r["viz"]),
               "lost_with": sum(r["lost_samples"] or 0 for r in rows if r["viz"]),
               "delay_p50_ms": {"without": med("delay_p50_ms", False), "with": med("delay_p50_ms", True)},
               "delay_p99_ms": {"without": med("delay_p99_ms", False), "with": med("delay_p99_ms", True)},
               "viz_cpu_share": float(statistics.median(r["cpu_share"].get("viz", 0.0) for r in rows if r["viz"]))}
    p99 = summary["delay_p99_ms"]
    summary["delay_p99_change"] = (p99["with"] - p99["without"]) / p99["without"] if p99["without"] else None
    return summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--only", choices=sorted(LADDERS))
    ap.add_argument("--viz", action="store_true", help="also the viz row (with and without the Foxglove server)")
    ap.add_argument("--viz-only", action="store_true", help="only the viz row, at CETC 3 / PETC 20")
    ap.add_argument("--viz-repeats", type=int, default=2, metavar="N", help="runs of each variant (default 2)")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="pbetc-bench-ros-"))
    results = {}
    for name, spec in LADDERS.items():
        if args.only and name != args.only or args.viz_only:
            continue
        rows = measure(name, spec, out)
        ok = [r["real_time_factor"] for r in rows if r["lost_samples"] == 0]
        results[name] = {"rows": rows, "max_lossless_rtf": max(ok) if ok else 0}
    for name, r in results.items():
        print(f"{name}: highest real-time factor with zero lost samples = {r['max_lossless_rtf']} "
              f"(tested {[row['real_time_factor'] for row in r['rows']]})")
    if args.viz or args.viz_only:
        for name, spec in LADDERS.items():
            if args.only and name != args.only:
                continue
            rtf = results.get(name, {}).get("max_lossless_rtf") or VIZ_RTF[name]
            v = measure_viz(name, spec, rtf, out, args.viz_repeats)
            results.setdefault(name, {})["viz"] = v
            change = v["delay_p99_change"]
            print(f"{name} at rtf {rtf}: lost without/with viz = {v['lost_without']}/{v['lost_with']}; delay p50 "
                  f"{v['delay_p50_ms']['without']:.2f} -> {v['delay_p50_ms']['with']:.2f} ms, p99 "
                  f"{v['delay_p99_ms']['without']:.2f} -> {v['delay_p99_ms']['with']:.2f} ms "
                  f"({'n/a' if change is None else f'{change:+.1%}'}); viz CPU share {v['viz_cpu_share']:.3f}",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    goals = [viz_goal(name, r["viz"]) for name, r in results.items() if "viz" in r]
    if goals:
        print("goal viz (no sample lost with the viz node and a client where none is lost without): "
              + "; ".join(goals))
    return 0


def viz_goal(name: str, v: dict) -> str:
    """met / MISSED at the factor where the loop lost nothing without the viz node; not shown if it lost some."""
    head = f"{name} at rtf {v['real_time_factor']:g}: lost {v['lost_without']} without, {v['lost_with']} with"
    if v["lost_without"]:
        return head + ": not shown (the loop loses samples without the viz node)"
    return head + (": met" if v["lost_with"] == 0 else ": MISSED")


if __name__ == "__main__":
    sys.exit(main())
