#!/usr/bin/env python3
"""Highest real-time factor at which the DDS loop runs the paper example with zero lost samples.

For each configuration (CETC at a 1 ms sensor period, PETC at 10 ms) the loop
is run at increasing real-time factors; each run reports lost samples,
actuation delay p50/p99 (simulation time), CPU per node (as a share of one
core over the run) and messages/s per topic (wall clock). Goals on the
2-core reference machine: CETC at >= 2, PETC at >= 20.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pbetc_ros import PAPER_EXAMPLE_YAML  # noqa: E402
from pbetc_ros.demo import run_graph, summarize  # noqa: E402

LADDERS = {
    "cetc": dict(strategy="p-cetc", period=0.001, horizon=20.0, rtfs=(1, 2, 3, 4, 6, 8)),
    "petc": dict(strategy="p-petc", period=0.01, horizon=200.0, rtfs=(10, 20, 30, 40, 60, 80)),
}


def measure(name: str, spec: dict, out: Path) -> list[dict]:
    rows = []
    for rtf in spec["rtfs"]:
        run = run_graph(out / f"{name}_rtf{rtf}", str(PAPER_EXAMPLE_YAML), strategy=spec["strategy"], c=1.0,
                        horizon=spec["horizon"], real_time_factor=float(rtf), sensor_period=spec["period"])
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--only", choices=sorted(LADDERS))
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="pbetc-bench-ros-"))
    results = {}
    for name, spec in LADDERS.items():
        if args.only and name != args.only:
            continue
        rows = measure(name, spec, out)
        ok = [r["real_time_factor"] for r in rows if r["lost_samples"] == 0]
        results[name] = {"rows": rows, "max_lossless_rtf": max(ok) if ok else 0}
    for name, r in results.items():
        print(f"{name}: highest real-time factor with zero lost samples = {r['max_lossless_rtf']} "
              f"(tested {[row['real_time_factor'] for row in r['rows']]})")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
