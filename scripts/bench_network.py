#!/usr/bin/env python3
"""The network lab's own limits, next to what the loop needs.

1. Ceiling: datagrams/s the lab forwards at zero loss, for 200-byte and 1760-byte datagrams
   (1760 bytes = one 201-double DDS profile = two IP fragments at MTU 1500), on an ideal link.
   A ladder of offered rates, each step a fresh lab and a 2 s paced UDP flow plant -> controller
   (`netlab.probe`, kernel sockets in the namespaces); a step loses if any datagram is missing,
   and the loss is located: before the switch (sender's TUN queue), in the switch, or at the
   receiver (socket buffer). Also the switch's CPU seconds per wall second at that rate and its
   own forwarding latency (p50/p99 of the applied delay with nothing configured).
2. Delay accuracy: configured delay (mean~jitter, normal truncated at 0) vs measured one-way
   delay (payload timestamps, CLOCK_MONOTONIC) p50/p99, 3000 datagrams at 1000/s each; and per
   datagram, measured minus the delay the seeded model drew for it (replayed offline from the
   same seed), which is the emulator's own error.
3. The loop's need: a CETC loop at a 1 ms sensor period at real-time factor 1 sends ~1000
   profiles/s to each of two subscribers (trigger, monitor): ~2000 datagrams/s = ~4000 IP
   fragments/s of 1760 bytes, plus DDS acks and heartbeats.
4. The fault matrix of the loop (``--matrix``): the ROS loop on the lab's hosts (plant |
   controller: trigger | monitor: monitor + recorder, ``pbetc_ros.orchestration.run_graph`` with
   ``LoopOptions(network=...)``) at
   real-time factor 1 under each fault of ``FAULTS`` (in ``scripts/loop_faults.py``, impairing both
   directions of the plant <-> controller pair, the loop's sensor and actuation links; the outage only the
   actuation link) x ``STRATEGIES``, each cell from one seed (``--seed``, the same for every cell, so the
   strategies meet the same burst timelines and the same per-datagram draws), horizon ``--horizon`` (60 s). Columns:
   updates, samples lost (trigger / monitor), inputs applied / sent, input delivery delay p50 / p99 /
   max (trigger send -> plant arrival, wall = simulation time at rtf 1), open-loop time, barrier
   respected (monitor, bag) and the worst V/barrier with its time (offline, from the bag). Next to it
   the lab's ceiling for 1760-byte datagrams and the loop's measured need (p-cetc, ideal cell).
   ``--cells`` / ``--strategies`` pick a subset. Long: 70-100 s per cell (30 cells: ~40 min).
   Resilience columns: stale inputs the plant ignored, the trigger's resends, the monitor's
   per-update actuation delay p50 / p99 (decision t_j -> acknowledged application, simulation time),
   samples with m <= 0 (R3 of Theorem exv fails there) and with the state's part of V above the
   barrier, and, in every faulty cell, the barrier outcome of the robust max{0, W} variant (mgwd),
   (ggld) (``trigger.robust: true``, same strategy, same seed; ``--no-robust`` skips it, halving the
   run). ``--lock FILE`` takes an exclusive flock on FILE around each cell (not the whole run), so
   other users of the machine interleave between cells; each row shows the 1-minute load average at
   the cell's start and end.
5. The delay margin (``--margin``): per strategy, the largest fixed input-link delay
   (``controller>plant:delay=X``, no jitter, nothing else impaired) at which the barrier held over the
   horizon (the monitor's ``barrier_respected`` and the bag's offline check both true), by bisection
   on X in [0, ``--margin-max-ms``] with ``--margin-steps`` midpoints (resolution max / 2^steps); next
   to the dwell-time bound tau (mdt) of the design. The bracket's ends are not run: a bracket that
   never saw a failure says so, and so does one that never saw the barrier hold.

Everything runs at real time on this machine; 3 processes (sender, switch, receiver) share its
cores with whatever else runs, so numbers are this machine's, at this load (printed).
Run as root under the shared lock:  flock /tmp/pbetc-heavy.lock python scripts/bench_network.py
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from loop_faults import (  # noqa: E402
    FAULTS,
    cell_lock,
    design_tau,
    fmt,
    margin_table,
    matrix_table,
    need_vs_ceiling,
    run_fault_matrix,
    run_margin,
)

from netlab import Lab, LabUnavailable, NetworkSpec  # noqa: E402
from netlab.impair import DelayModel, LinkImpairment  # noqa: E402
from netlab.probe import Receiver, Sender, quantile  # noqa: E402
from netlab.spec import parse_link  # noqa: E402

HOSTS = ["plant", "controller", "monitor"]
RATES = (2000, 5000, 10000, 20000, 40000, 80000)
SIZES = (200, 1760)
STEP_S = 2.0
DELAYS = ("5ms~2ms", "20ms~5ms", "50ms~20ms", "0ms")
LOOP_NEED = {"datagrams_per_s": 2000, "fragments_per_s": 4000, "size": 1760}

def ceiling_1760() -> list[dict[str, Any]]:
    """The ceiling ladder for 1760-byte datagrams only, up to the first lossy step."""
    rows = []
    for rate in RATES:
        row = ceiling_step(rate, 1760)
        rows.append(row)
        print(f"  ceiling 1760 B {rate:6d}/s: lost {row['lost']}, switch CPU {row['switch_cpu_per_wall_s']:.2f} s/s",
              flush=True)
        if row["lost"]:
            break
    return rows


def tun_tx_dropped(lab: Lab, host: str) -> int:
    """Packets the host's TUN device dropped on send (its queue full: the switch fell behind)."""
    from pyroute2 import IPRoute  # type: ignore[import-untyped]

    with IPRoute(netns=lab.netns(host)) as ipr:
        link = ipr.get_links(ifname="lab0")[0]
        stats = link.get("IFLA_STATS64") or link.get("IFLA_STATS")
        return int(stats["tx_dropped"]) if stats else 0


def ceiling_step(rate: int, size: int) -> dict[str, Any]:
    count = int(rate * STEP_S)
    with Lab(HOSTS) as lab:
        rx = Receiver(lab, "controller", 9000).start()
        try:
            cpu0 = lab.stats()["cpu_s"]
            sent = Sender(lab, "plant", (lab.address("controller"), 9000), count, rate, size).start().wait()
            stats = lab.drain()
            cpu1 = stats["cpu_s"]  # over the sender's start-up too, where the switch idles
            link = stats["links"]["plant>controller"]
            got = rx.stop(link["delivered"]["udp"])
        finally:
            rx.__exit__()
        tun_drops = tun_tx_dropped(lab, "plant")
    received = len(got.seq)
    return {"size": size, "rate_offered": rate, "rate_sent": round(sent["rate"]), "sent": sent["sent"],
            "received": received, "lost": count - received,
            "lost_before_switch": count - link["offered"]["udp"], "tun_tx_dropped": tun_drops,
            "lost_in_switch": link["offered"]["udp"] - link["delivered"]["udp"],
            "lost_at_receiver": link["delivered"]["udp"] - received,
            "rcvbuf_errors": got.summary["kernel"].get("Udp.RcvbufErrors", 0),
            "fragments_per_s": round(link["offered"]["fragments"] / max(sent["t1_ns"] - sent["t0_ns"], 1) * 1e9),
            "switch_cpu_per_wall_s": round((cpu1 - cpu0) / ((sent["t1_ns"] - sent["t0_ns"]) / 1e9), 3),
            "switch_latency_p50_ms": 1e3 * (link["delay_s"]["p50"] or 0.0),
            "switch_latency_p99_ms": 1e3 * (link["delay_s"]["p99"] or 0.0)}


def ceiling() -> list[dict[str, Any]]:
    rows = []
    for size in SIZES:
        for rate in RATES:
            row = ceiling_step(rate, size)
            rows.append(row)
            print(f"  {size:5d} B {rate:6d}/s offered, {row['rate_sent']:6d}/s sent: lost {row['lost']:6d} "
                  f"(before switch {row['lost_before_switch']}, switch {row['lost_in_switch']}, "
                  f"receiver {row['lost_at_receiver']}); switch CPU {row['switch_cpu_per_wall_s']:.2f} s/s, "
                  f"latency p50 {row['switch_latency_p50_ms']:.3f} ms p99 {row['switch_latency_p99_ms']:.3f} ms",
                  flush=True)
            if row["lost"]:
                break
    return rows


def drawn_delays(spec: Any, seed: int, n: int) -> list[float]:
    """The delays the link's seeded model draws for its first n datagrams (what a perfect
    emulator applies; same seed and same datagram sequence as in the lab)."""
    imp = LinkImpairment(spec, seed, time_zero=0.0)
    return [imp.decide(0.0).deliver_at for _ in range(n)]


def delay_accuracy(n: int = 3000, seed: int = 1) -> list[dict[str, Any]]:
    rows = []
    for text in (f"plant>controller:delay={d}" for d in DELAYS):
        spec = parse_link(text)
        model = DelayModel(spec.delay, spec.jitter, spec.dist)
        with Lab(HOSTS, NetworkSpec(seed=seed, links=(spec,))) as lab:
            rx = Receiver(lab, "controller", 9000).start()
            try:
                Sender(lab, "plant", (lab.address("controller"), 9000), n, 1000).start().wait()
                link = lab.drain()["links"]["plant>controller"]
                got = rx.stop(link["delivered"]["udp"])
            finally:
                rx.__exit__()
        d = got.delays_s()
        drawn = drawn_delays(spec, seed, n)
        err = [m - drawn[s] for s, m in zip(got.seq, d, strict=True)]  # per datagram: measured - drawn
        row = {"configured": text.partition("=")[2], "n": len(d),
               "model_p50_ms": 1e3 * model.quantile(0.5), "model_p99_ms": 1e3 * model.quantile(0.99),
               "drawn_p50_ms": 1e3 * quantile(drawn, 0.5), "drawn_p99_ms": 1e3 * quantile(drawn, 0.99),
               "measured_p50_ms": 1e3 * quantile(d, 0.5), "measured_p99_ms": 1e3 * quantile(d, 0.99),
               "measured_max_ms": 1e3 * max(d),
               "error_p50_ms": 1e3 * quantile(err, 0.5), "error_p99_ms": 1e3 * quantile(err, 0.99),
               "error_max_ms": 1e3 * max(err), "error_min_ms": 1e3 * min(err)}
        rows.append(row)
        print(f"  delay {row['configured']:>10}: drawn p50 {row['drawn_p50_ms']:7.3f} p99 {row['drawn_p99_ms']:7.3f} ms"
              f" | measured p50 {row['measured_p50_ms']:7.3f} p99 {row['measured_p99_ms']:7.3f} ms"
              f" | error p50 {row['error_p50_ms']:.3f} p99 {row['error_p99_ms']:.3f} max {row['error_max_ms']:.3f} ms",
              flush=True)
    return rows


def table(ceil: list[dict[str, Any]], delays: list[dict[str, Any]]) -> str:
    lines = ["", "Forwarding ceiling (ideal link, plant -> controller, 2 s per step)",
             f"{'size':>6} {'offered/s':>10} {'sent/s':>8} {'lost':>6} {'where':>22} {'frag/s':>7} "
             f"{'switch CPU s/s':>14} {'lat p50 ms':>10} {'lat p99 ms':>10}"]
    for r in ceil:
        where = f"{r['lost_before_switch']}/{r['lost_in_switch']}/{r['lost_at_receiver']}"
        lines.append(f"{r['size']:>6} {r['rate_offered']:>10} {r['rate_sent']:>8} {r['lost']:>6} {where:>22} "
                     f"{r['fragments_per_s']:>7} {r['switch_cpu_per_wall_s']:>14.2f} "
                     f"{r['switch_latency_p50_ms']:>10.3f} {r['switch_latency_p99_ms']:>10.3f}")
    lines.append("  (where = lost before the switch / in the switch / at the receiver; a datagram that lost one"
                 " fragment before the switch counts at the receiver, which cannot reassemble it)")
    for size in SIZES:
        ok = [r["rate_offered"] for r in ceil if r["size"] == size and not r["lost"]]
        top = max(ok) if ok else 0
        tested = max(r["rate_offered"] for r in ceil if r["size"] == size)
        lossy = any(r["size"] == size and r["lost"] for r in ceil)
        bound = "" if lossy else f" (no loss up to the ladder's top, {tested}/s)"
        lines.append(f"  highest zero-loss rate, {size} B: {top} datagrams/s{bound}")
        if size == LOOP_NEED["size"]:
            need = LOOP_NEED["datagrams_per_s"]
            lines.append(f"  loop need (p-cetc, 1 ms, rtf 1): ~{need} datagrams/s "
                         f"= ~{LOOP_NEED['fragments_per_s']} fragments/s -> headroom x{top / need:.1f}")
    lines += ["", "Delay accuracy (normal truncated at 0; 3000 datagrams at 1000/s; ms)",
              "  configured: quantile of the distribution; drawn: of the delays the seeded model drew for these",
              "  datagrams; measured: one-way, payload timestamps; error: measured - drawn, per datagram",
              f"{'configured':>11} {'cfg p50':>8} {'drawn p50':>9} {'meas p50':>9} {'cfg p99':>8} {'drawn p99':>9} "
              f"{'meas p99':>9} {'err p50':>8} {'err p99':>8} {'err max':>8}"]
    for r in delays:
        lines.append(f"{r['configured']:>11} {r['model_p50_ms']:>8.3f} {r['drawn_p50_ms']:>9.3f} "
                     f"{r['measured_p50_ms']:>9.3f} {r['model_p99_ms']:>8.3f} {r['drawn_p99_ms']:>9.3f} "
                     f"{r['measured_p99_ms']:>9.3f} "
                     f"{r['error_p50_ms']:>8.3f} {r['error_p99_ms']:>8.3f} {r['error_max_ms']:>8.3f}")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write all rows here")
    ap.add_argument("--matrix", action="store_true", help="run the loop's fault matrix instead (long: ~32 min)")
    ap.add_argument("--horizon", type=float, default=60.0, help="matrix: simulated seconds per cell (default 60)")
    ap.add_argument("--seed", type=int, default=1, help="matrix: the seed of every cell (default 1)")
    ap.add_argument("--cells", nargs="+", metavar="FAULT",
                    help=f"matrix: only these faults ({' '.join(f[0] for f in FAULTS)})")
    ap.add_argument("--strategies", nargs="+", metavar="S", help="matrix: only these (p-cetc p-petc p-stc)")
    ap.add_argument("--out", help="matrix: keep each cell's logs and summaries here")
    ap.add_argument("--keep-bags", action="store_true", help="matrix: keep each cell's bag (~100 MB per 1 kHz cell)")
    ap.add_argument("--robust", action=argparse.BooleanOptionalAction, default=True,
                    help="matrix: run each faulty cell again with the robust max{0, W} variant (default on)")
    ap.add_argument("--lock", metavar="FILE", help="matrix/margin: hold an exclusive flock on FILE around each cell "
                    "(e.g. /tmp/pbetc-heavy.lock), so other heavy runs interleave between cells")
    ap.add_argument("--margin", action="store_true", help="find each strategy's delay margin by bisection (long)")
    ap.add_argument("--margin-max-ms", type=float, default=200.0, help="margin: top of the bracket (default 200 ms)")
    ap.add_argument("--margin-steps", type=int, default=5, help="margin: bisection steps (default 5)")
    args = ap.parse_args()
    # "--cells ideal,loss5" and "--cells ideal loss5" both work
    args.cells = [c for a in args.cells for c in a.split(",") if c] if args.cells else None
    args.strategies = [c for a in args.strategies for c in a.split(",") if c] if args.strategies else None
    if args.horizon <= 0:
        ap.error(f"--horizon must be > 0 (got {args.horizon:g})")
    if args.margin_max_ms <= 0 or args.margin_steps < 1:
        ap.error(f"--margin-max-ms must be > 0 and --margin-steps >= 1 (got {args.margin_max_ms:g}, "
                 f"{args.margin_steps})")
    if args.matrix and args.margin:
        ap.error("--matrix and --margin are separate runs; give one")
    if args.margin:
        return margin_main(args)
    if args.matrix:
        return matrix_main(args)
    t0 = time.monotonic()
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    try:
        print("ceiling:", flush=True)
        ceil = ceiling()
        print("delay accuracy:", flush=True)
        delays = delay_accuracy()
    except LabUnavailable as e:
        print(f"bench_network: {e}", file=sys.stderr)
        return 1
    print(table(ceil, delays))
    print(f"\n(wall {time.monotonic() - t0:.0f} s; load average after: {os.getloadavg()[0]:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"ceiling": ceil, "delay": delays, "loop_need": LOOP_NEED}, indent=1))
    return 0


def matrix_main(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    print(f"fault matrix at real-time factor 1, horizon {args.horizon:g} s, seed {args.seed}; load average before: "
          f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    rows: list[dict[str, Any]] = []
    ceil: list[dict[str, Any]] = []
    interrupted = False
    try:
        run_fault_matrix(args.horizon, args.seed, args.cells, args.strategies,
                         Path(args.out) if args.out else None, args.keep_bags, args.robust, args.lock, rows)
        print("ceiling (1760-byte datagrams, ideal link):", flush=True)
        with cell_lock(args.lock):
            ceil = ceiling_1760()
    except LabUnavailable as e:
        print(f"bench_network: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # the running cell's lab has torn down; report what finished
        interrupted = True
        print(f"\ninterrupted: {len(rows)} cells finished; the table below has those only", flush=True)
    print()
    print(matrix_table(rows))
    print(need_vs_ceiling(rows, ceil))
    broke = [f"{r['fault_label']} x {r['strategy']}{' robust' if r.get('robust') else ''} (worst V/barrier "
             f"{fmt(r['worst_ratio'], '.4f')})" for r in rows
             if r.get("barrier_monitor") is False or r.get("barrier_bag") is False]
    print("\nbarrier broke in: " + ("; ".join(broke) if broke else "no cell"))
    print(f"\n(wall {(time.monotonic() - t0) / 60:.1f} min; load average after: {os.getloadavg()[0]:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"matrix": rows, "ceiling_1760": ceil, "horizon_s": args.horizon,
                                               "seed": args.seed, "interrupted": interrupted}, indent=1))
    return 130 if interrupted else 0


def margin_main(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    tau = design_tau()
    print(f"delay margin at real-time factor 1, horizon {args.horizon:g} s, seed {args.seed}, bracket [0, "
          f"{args.margin_max_ms:g}] ms, {args.margin_steps} steps; tau (mdt) = {1e3 * tau:.3f} ms; load average "
          f"before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    rows: list[dict[str, Any]] = []
    results: list[dict[str, Any]] = []
    interrupted = False
    try:
        run_margin(args.horizon, args.seed, args.strategies, args.margin_max_ms, args.margin_steps,
                   Path(args.out) if args.out else None, args.keep_bags, args.lock, rows, results)
    except LabUnavailable as e:
        print(f"bench_network: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # the running cell's lab has torn down; report the finished strategies
        interrupted = True
        print(f"\ninterrupted: {len(rows)} cells finished ({len(results)} strategies complete; the rows above "
              "bracket the others)", flush=True)
    print()
    print(margin_table(results, tau, args.horizon, args.margin_max_ms, args.margin_steps))
    print(f"\n(wall {(time.monotonic() - t0) / 60:.1f} min; load average after: {os.getloadavg()[0]:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps({"margin": results, "cells": rows, "tau_s": tau,
                                               "horizon_s": args.horizon, "seed": args.seed,
                                               "interrupted": interrupted}, indent=1))
    return 130 if interrupted else 0


if __name__ == "__main__":
    sys.exit(main())
