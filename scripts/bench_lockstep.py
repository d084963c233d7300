#!/usr/bin/env python3
"""Lockstep pacing: the real-time factor it reaches, and whether every run equals the offline loop.

For each family (P-CETC at a 1 ms sensor period, P-PETC at 10 ms, P-STC at its coarsest period) the loop
runs uncapped in lockstep (``loop.pacing: lockstep``, real-time factor 0) with the monitor, then with monitor
and recorder, then with monitor, recorder and the viz node (no client), all in one run of this script. Each
row: the reached real-time factor (simulated seconds over the plant's wall seconds), the seconds the plant
waited per participant, and the mismatches with ``pbetc simulate`` (event times and inputs; goal 0); then each
node's CPU per sample and the factor that much CPU allows on this machine's cores (every node busy all the
time, nothing else running, no round trip; an estimate at the measured rate, as a node's timers and statuses
run by wall time: see ``cpu_bound``).
Goals on the 2-core reference machine: at least 5 for P-CETC at 1 ms and at least 50 for P-PETC at 10 ms with
monitor and recorder.

    python scripts/bench_lockstep.py [--families cetc petc stc] [--json FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from pbetc_core import load_config, simulate  # noqa: E402
from pbetc_ros import PAPER_EXAMPLE_YAML  # noqa: E402
from pbetc_ros.orchestration import LoopOptions, run_graph  # noqa: E402

FAMILIES = {
    "cetc": dict(strategy="p-cetc", period=0.001, horizon=10.0),
    "petc": dict(strategy="p-petc", period=0.01, horizon=200.0),
    "stc": dict(strategy="p-stc", period=None, horizon=20.0),  # its coarsest period is 1 ms: 20,001 samples
}
SETS = (("monitor", False, False), ("monitor+recorder", True, False), ("monitor+recorder+viz", True, True))


GOALS = {"cetc": 5.0, "petc": 50.0}
CORES = len(os.sched_getaffinity(0))


def cpu_bound(run: dict, period: float, samples: int) -> dict:
    """CPU milliseconds per sample of each node: its process's CPU from its first sample on (DDS threads, timers
    and statuses included, which run by wall time) over the samples; and the real-time factor that much CPU
    per sample allows on this machine's cores if nothing else ran and no node ever waited:
    CORES * period / (their sum per sample)."""
    per = {name: 1e3 * float(s["cpu_s"]) / max(samples, 1) for name, s in run.items()
           if isinstance(s, dict) and "cpu_s" in s}
    total = sum(per.values())
    return {"cpu_ms_per_sample": per, "cpu_bound_real_time_factor": CORES * period * 1e3 / total if total else 0.0}


def mismatches(trigger: dict, strategy: str, period: float | None, horizon: float) -> int:
    """Events or inputs that differ from the offline loop (0: the run is the paper's loop)."""
    cfg = load_config(PAPER_EXAMPLE_YAML).override(strategy=strategy, c=1.0)
    ref = simulate(cfg.scenario(sensor_period=period, coarse=True), horizon=horizon, engine="plain")
    got, want = np.array(trigger["event_times"]), np.array(ref.event_times)
    if len(got) != len(want):
        return abs(len(got) - len(want)) + int(np.sum(np.abs(got[:len(want)] - want[:len(got)]) > 1e-9))
    return int(np.sum(np.abs(got - want) > 1e-9) + np.sum(~np.isclose(trigger["inputs"], ref.inputs, rtol=1e-9)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", nargs="+", choices=sorted(FAMILIES), default=["cetc", "petc", "stc"])
    ap.add_argument("--json", metavar="FILE", help="write the rows as JSON")
    args = ap.parse_args()
    domain = 100 + os.getpid() % 50
    rows = []
    print(f"lockstep, uncapped; load average before: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory(prefix="pbetc-bench-lockstep-") as tmp:
        for fam in args.families:
            spec = FAMILIES[fam]
            for label, record, viz in SETS:
                run = run_graph(Path(tmp) / f"{fam}_{label}", str(PAPER_EXAMPLE_YAML),
                                LoopOptions(spec["strategy"], spec["horizon"], 0.0, c=1.0,
                                            sensor_period=spec["period"], pacing="lockstep", domain_id=domain,
                                            record=record, viz={"viz.port": 0} if viz else None))
                plant, trig = run["plant"], run["trigger"]
                row = {"family": fam, "participants": label, "horizon_s": spec["horizon"],
                       "sensor_period_s": trig["sensor_period"], "updates": trig["updates"],
                       "reached_real_time_factor": plant["reached_real_time_factor"], "wall_s": plant["wall_s"],
                       "blocked_s": plant["blocked_s"], "lost": trig["lost_samples"],
                       "mismatches": mismatches(trig, spec["strategy"], spec["period"], spec["horizon"]),
                       "codes": run["codes"], **cpu_bound(run, trig["sensor_period"], trig["samples"])}
                rows.append(row)
                blocked = ", ".join(f"{k} {v:.1f}" for k, v in row["blocked_s"].items())
                cpu = ", ".join(f"{k} {v:.2f}" for k, v in row["cpu_ms_per_sample"].items())
                print(f"{fam:5s} {label:22s} rtf {row['reached_real_time_factor']:7.2f}  wall {row['wall_s']:6.1f} s"
                      f"  updates {row['updates']:4d}  lost {row['lost']}  mismatches {row['mismatches']}"
                      f"  plant waited for: {blocked}", flush=True)
                print(f"      CPU ms per sample: {cpu}; {CORES} cores bound the factor to "
                      f"{row['cpu_bound_real_time_factor']:.2f}", flush=True)
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for fam, goal in GOALS.items():
        row = next((r for r in rows if r["family"] == fam and r["participants"] == "monitor+recorder"), None)
        if row is not None:
            met = "met" if row["reached_real_time_factor"] >= goal else "MISSED"
            print(f"goal {fam} rtf>={goal:g} with monitor and recorder: {met} (reached "
                  f"{row['reached_real_time_factor']:.2f}, CPU bound {row['cpu_bound_real_time_factor']:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0 if all(r["mismatches"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
