"""What the network and the loop did in a run on the network lab (``pbetc demo --hosts``): per link
counters, delays and bytes/s by what they carry, and per loop the inputs' delivery, the actuation
delay, lost samples, open-loop time and the barrier.

The loop's figures (actuation delay, open loop, barrier) are the accounting's
(:class:`pbetc_core.accounting.LoopAccounting`): recomputed from the bag when there is one, else the
monitor's, which ran the same class live.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping
from typing import IO, Any

import msg_schemas as ms
from netlab.stats import DROP_CAUSES
from pbetc_core.accounting import OPEN_LOOP_DEFINITION, quantiles

from ..bag import BagError, decode, read_messages
from .text import na

__all__ = ["CATEGORIES", "LOOP_CATEGORIES", "category", "link_bytes", "network_summary", "loop_network_metrics",
           "print_network_summary"]

_TOPIC_CATEGORY = {ms.PROFILE.name: "profile", ms.MEASUREMENT.name: "measurement", ms.BOUNDARY_INPUT.name: "inputs",
                   ms.APPLIED_INPUT.name: "acks", ms.PROGRESS.name: "progress", ms.DIAGNOSTICS.name: "status",
                   ms.CLOCK.name: "clock"}

CATEGORIES = ("profile", "measurement", "inputs", "acks", "progress", "status", "telemetry", "clock", "ros_graph",
              "discovery", "reliability", "headers", "fastdds_statistics", "other")
"""What the bytes on a link carry, grouped from :mod:`netlab.rtps` classes (see ``category``)."""

_SHORT = {"profile": "profile", "measurement": "measured", "inputs": "inputs", "acks": "acks",
          "progress": "progress", "status": "status", "telemetry": "telemetry",
          "clock": "clock", "ros_graph": "ROS graph", "discovery": "discovery", "reliability": "HB/ACK",
          "headers": "headers", "fastdds_statistics": "FDDS stat", "other": "other"}


def category(cls: str) -> str:
    """The CATEGORIES entry of a netlab.rtps class: DATA of a pbetc topic by topic, other ROS topics
    (``ros_discovery_info``, rosout, parameter events) as ``ros_graph``, HEARTBEAT/ACKNACK/GAP of user
    topics as ``reliability``, builtin-entity traffic as ``discovery``, IP/UDP/RTPS headers as
    ``headers``, Fast DDS statistics submessages, and the rest."""
    if cls.startswith("data:"):
        name = cls[5:]
        topic = ms.topic_of("/" + name[3:]) if name.startswith("rt/") else None
        if topic is not None:
            return "telemetry" if topic in ms.TELEMETRY_TOPICS else _TOPIC_CATEGORY.get(topic.name, "ros_graph")
        return "other" if name == "?" else "ros_graph"
    if cls.startswith("reliability:"):
        return "reliability"
    return {"discovery": "discovery", "ip_udp": "headers", "rtps_header": "headers",
            "vendor": "fastdds_statistics"}.get(cls, "other")


LOOP_CATEGORIES = ("profile", "measurement", "inputs", "acks", "progress")
"""The topics whose message count the loop's simulated time sets (per sample, reading, event or step); the other
traffic (statuses, discovery, the ROS graph, heartbeats of idle writers) follows wall-clock timers."""

_OVERHEAD = ("ip_udp", "rtps_header", "vendor")  # per IP packet / RTPS message, whatever the message carries


def link_bytes(net: Mapping[str, Any], a: str = "plant", b: str = "controller") -> dict[str, Any]:
    """Every datagram of both directions between hosts ``a`` and ``b`` while the clock ran (the ``start`` and
    ``end`` counter snapshots of a lab run), split by what drives it.

    ``loop``: DATA and reliability submessages of the LOOP_CATEGORIES topics plus, per DATA submessage, the
    direction's mean per-datagram overhead (IP/UDP and RTPS headers, Fast DDS statistics): set by the
    simulated time, exact under lockstep. ``wall``: the rest (statuses, discovery, graph, other heartbeats and
    their headers): set by wall-clock timers. ``real_time_bytes_per_s`` = loop / simulated s + wall / wall s,
    the rate of the same loop run at real time whatever pace this run had (for a real-time run at factor 1
    it is the measured rate, ``bytes_per_sim_s``)."""
    start, end, at = net.get("start"), net.get("end"), net.get("sim_time_at") or {}
    if not start or not end or "start" not in at or "end" not in at:
        raise ValueError("the run has no counter snapshots at the clock's start and the horizon")
    wall_s = float(end["uptime_s"]) - float(start["uptime_s"])
    sim_s = float(at["end"]) - float(at["start"])
    if not (sim_s > 0 and wall_s > 0):
        raise ValueError(f"the run's rate window is empty (t = {float(at['start']):g} to {float(at['end']):g} s, "
                         f"{wall_s:.3g} wall s): its counters at the clock's start were read only at the horizon")
    out: dict[str, Any] = {"hosts": [a, b], "sim_s": sim_s, "wall_s": wall_s, "directions": {}}
    for name in (f"{a}>{b}", f"{b}>{a}"):
        x, y = start["links"][name], end["links"][name]
        cx, cy = x["rtps"]["classes"], y["rtps"]["classes"]

        def delta(cls: str, key: str = "bytes", cx: Mapping[str, Any] = cx, cy: Mapping[str, Any] = cy) -> int:
            return int(cy.get(cls, {}).get(key, 0)) - int(cx.get(cls, {}).get(key, 0))

        total = int(y["offered"]["bytes"]) - int(x["offered"]["bytes"])
        datagrams = int(y["offered"]["datagrams"]) - int(x["offered"]["datagrams"])
        per_datagram = sum(delta(c) for c in _OVERHEAD) / datagrams if datagrams else 0.0
        by = {cat: 0 for cat in CATEGORIES}
        loop_by: dict[str, float] = {cat: 0.0 for cat in LOOP_CATEGORIES}
        for c in cy:
            by[category(c)] += delta(c)
            topic = category("data:" + c.split(":", 1)[1]) if c.startswith("reliability:") else category(c)
            if topic in LOOP_CATEGORIES:
                loop_by[topic] += delta(c) + (delta(c, "submessages") * per_datagram if c.startswith("data:") else 0)
        loop = sum(loop_by.values())
        out["directions"][name] = {"bytes": total, "datagrams": datagrams, "loop_bytes": loop,
                                   "loop_by_category": loop_by, "overhead_per_datagram": per_datagram,
                                   "wall_bytes": total - loop, "by_category": by}
    d = out["directions"].values()
    out["bytes"] = sum(v["bytes"] for v in d)
    out["loop_bytes"] = sum(v["loop_bytes"] for v in d)
    out["loop_bytes_by_category"] = {cat: sum(v["loop_by_category"][cat] for v in d) for cat in LOOP_CATEGORIES}
    out["wall_bytes"] = out["bytes"] - out["loop_bytes"]
    out["bytes_per_sim_s"] = out["bytes"] / sim_s
    out["loop_bytes_per_sim_s"] = out["loop_bytes"] / sim_s
    out["wall_bytes_per_wall_s"] = out["wall_bytes"] / wall_s
    out["real_time_bytes_per_s"] = out["loop_bytes_per_sim_s"] + out["wall_bytes_per_wall_s"]
    return out


def _by_category(link: Mapping[str, Any]) -> dict[str, int]:
    out = {c: 0 for c in CATEGORIES}
    for cls, v in link.get("rtps", {}).get("classes", {}).items():
        out[category(cls)] += int(v["bytes"])
    return out


def _link_rates(start: Mapping[str, Any] | None, end: Mapping[str, Any] | None, name: str) -> dict[str, Any]:
    if not start or not end:
        return {"window_s": None, "bytes_per_s": {c: None for c in CATEGORIES}, "total_bytes_per_s": None,
                "datagrams_per_s": None}
    window = float(end["uptime_s"]) - float(start["uptime_s"])
    a, b = start["links"][name], end["links"][name]
    ca, cb = _by_category(a), _by_category(b)

    def rate(x: float) -> float:
        return x / window if window > 0 else math.nan

    return {"window_s": window, "bytes_per_s": {c: rate(cb[c] - ca[c]) for c in CATEGORIES},
            "total_bytes_per_s": rate(b["offered"]["bytes"] - a["offered"]["bytes"]),
            "datagrams_per_s": rate(b["offered"]["datagrams"] - a["offered"]["datagrams"])}


def _link(link: Mapping[str, Any]) -> dict[str, Any]:
    dropped = {c: int(link["dropped"][c]["datagrams"]) for c in DROP_CAUSES}
    delay = link["delay_s"]
    return {
        "offered": {k: int(link["offered"][k]) for k in ("datagrams", "bytes", "fragments")},
        "dropped": {"datagrams": sum(dropped.values()),
                    "bytes": sum(int(link["dropped"][c]["bytes"]) for c in DROP_CAUSES),
                    "by_cause": {c: n for c, n in dropped.items() if n}},
        "delivered": {k: int(link["delivered"][k]) for k in ("datagrams", "bytes", "fragments")},
        "delay_p50_s": delay.get("p50"), "delay_p99_s": delay.get("p99"), "delay_max_s": delay.get("max"),
        "classes": {cls: int(v["bytes"]) for cls, v in link.get("rtps", {}).get("classes", {}).items()},
    }


def network_summary(net: Mapping[str, Any]) -> dict[str, Any]:
    """Per link and direction (the final counters): datagrams and bytes offered / dropped (by cause) /
    delivered, applied delay p50/p99, and bytes/s by CATEGORIES over the loop's run (clock start to
    horizon); plus the spec, hosts, time zero and the switch's CPU."""
    final = net.get("final") or net.get("end") or {}
    start, end = net.get("start"), net.get("end")
    links = {name: {**_link(link), **_link_rates(start, end, name)} for name, link in final.get("links", {}).items()}
    window = float(end["uptime_s"]) - float(start["uptime_s"]) if start and end else None
    return {"spec": net.get("spec"), "links_spec": net.get("links"), "hosts": net.get("hosts"),
            "placement": net.get("placement"), "real_time_factor": net.get("real_time_factor"),
            "time_zero": net.get("time_zero"), "time_zero_source": net.get("time_zero_source"),
            "switch_cpu_s": final.get("cpu_s"), "switch_uptime_s": final.get("uptime_s"),
            "switch_cpu_per_s": (float(end["cpu_s"]) - float(start["cpu_s"])) / window
            if start and end and window else None,
            "unroutable": final.get("hosts"), "links": links}


def _send_walls(run: Mapping[str, Any]) -> tuple[dict[tuple[int, int], float], str | None]:
    """(epoch, j) -> wall time of the first send: from the trigger's summary (``sends``) if it has them,
    else from the recorded inputs' DDS source timestamps in the bag."""
    trig = run.get("trigger") or {}
    out: dict[tuple[int, int], float] = {}
    if trig.get("sends"):
        for s in trig["sends"]:
            key = (int(s["epoch"]), int(s["j"]))
            out[key] = min(out.get(key, math.inf), float(s["sent_wall"]))
        return out, "trigger"
    bag = run.get("bag")
    if not bag or run.get("recorder") is None:
        return {}, None
    try:
        for msg in read_messages(bag, topics=[ms.BOUNDARY_INPUT.resolved()]):
            inp = ms.decode_boundary_input(decode(msg))
            out[inp.key] = min(out.get(inp.key, math.inf), msg.publish_time_ns / 1e9)
    except (BagError, ms.DecodeError):
        return {}, None
    return out, "bag (source timestamps of the recorded inputs)"


def _delivery(run: Mapping[str, Any], rtf: float) -> dict[str, Any]:
    """Inputs sent / received / applied and their delivery delay (trigger send -> plant arrival)."""
    p, t = run.get("plant") or {}, run.get("trigger") or {}
    first: dict[tuple[int, int], Mapping[str, Any]] = {}
    for r in p.get("inputs") or []:
        first.setdefault((int(r["epoch"]), int(r["j"])), r)
    sends, source = _send_walls(run)
    wall = [float(r["received_wall"]) - sends[k] for k, r in first.items() if k in sends]
    return {
        "inputs_sent": t.get("boundary_input_sent"), "inputs_received": p.get("boundary_input_received"),
        "inputs_delivered": len(first) if p else None,  # distinct (epoch, j) that reached the plant
        "inputs_applied": p.get("boundary_input_applied"), "inputs_stale": p.get("boundary_input_stale"),
        "inputs_repeated": p.get("boundary_input_repeated"), "inputs_missed": p.get("boundary_input_missed"),
        "resends": t.get("resends"), "acknowledged": t.get("acknowledged"),
        "input_delivery_source": source,
        "input_delivery_wall_s": quantiles(wall),
        "input_delivery_sim_s": quantiles(w * rtf for w in wall),
        "inputs_without_send_time": sum(1 for k in first if k not in sends) if source else None,
    }


def _accounting(run: Mapping[str, Any], bag: Mapping[str, Any] | None) -> tuple[Mapping[str, Any], str | None]:
    """The loop's accounting: the bag's recomputation if there is one, else the monitor's."""
    if bag is not None and bag.get("accounting"):
        return bag["accounting"], "bag"
    if run.get("monitor"):
        return run["monitor"], "monitor"
    return {}, None


def loop_network_metrics(run: Mapping[str, Any], bag_analysis: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Per loop: inputs sent / received / applied, input delivery delay in wall and simulation time, the
    actuation delay, samples lost per node, open-loop time, and the barrier as the monitor judged it and as
    the bag's recomputation does."""
    p, t, m = run.get("plant") or {}, run.get("trigger") or {}, run.get("monitor") or {}
    net = run.get("network") or {}
    rtf = float(net.get("real_time_factor") or p.get("real_time_factor") or 1.0)
    acc, source = _accounting(run, bag_analysis)
    delays = [r["delay_s"] for r in acc.get("actuation") or [] if r.get("delay_s") is not None]
    bag = bag_analysis or {}
    return {
        "real_time_factor": rtf, **_delivery(run, rtf),
        "actuation_delay_sim_s": quantiles(delays),
        "lost_samples_trigger": t.get("lost_samples"), "lost_samples_monitor": m.get("lost_samples"),
        "gaps_trigger": t.get("gaps"), "longest_gap_trigger_s": t.get("longest_gap_s"),
        "gaps_monitor": m.get("gaps"), "longest_gap_monitor_s": m.get("longest_gap_s"),
        "barrier_respected_monitor": m.get("barrier_respected"),
        "barrier_violations_monitor": m.get("barrier_violations"),
        "worst_V_over_barrier_monitor": m.get("worst_V_over_barrier"),
        "worst_V_over_barrier_monitor_t": m.get("worst_V_over_barrier_t"),
        "barrier_respected_bag": bag.get("barrier_respected"),
        "worst_V_over_barrier": bag.get("max_V_over_barrier"),
        "worst_V_over_barrier_t": bag.get("max_V_over_barrier_t"),
        "loop_source": source,
        **{k: acc.get(k) for k in ("open_loop_s", "open_loop_longest_s", "open_loop_longest_from_t",
                                   "inputs_never_applied")},
        "open_loop_definition": OPEN_LOOP_DEFINITION,
    }


def _print_links(net: Mapping[str, Any], w: Callable[[str], object]) -> None:
    w(f"    {'link':20s} {'datagrams':>10s} {'dropped':>8s} {'delivered':>10s} {'bytes':>11s} {'fragments':>9s} "
      f"{'delay p50':>9s} {'p99 ms':>7s}  dropped by cause\n")
    links = net.get("links") or {}
    for name, link in links.items():
        causes = ", ".join(f"{c} {n}" for c, n in link["dropped"]["by_cause"].items()) or "-"
        w(f"    {name:20s} {link['offered']['datagrams']:10d} {link['dropped']['datagrams']:8d} "
          f"{link['delivered']['datagrams']:10d} {link['offered']['bytes']:11d} {link['offered']['fragments']:9d} "
          f"{na(link['delay_p50_s'], '9.3f', 1e3)} {na(link['delay_p99_s'], '7.3f', 1e3)}  {causes}\n")
    window = next((x.get("window_s") for x in links.values()), None)
    w(f"    bytes per second while the clock ran ({na(window, '.1f')} s wall), by what they carry:\n")
    w(f"    {'link':20s} " + " ".join(f"{_SHORT[c]:>10s}" for c in CATEGORIES) + f" {'total':>10s}\n")
    for name, link in links.items():
        rates = link["bytes_per_s"]
        w(f"    {name:20s} " + " ".join(f"{na(rates[c], '10.0f')}" for c in CATEGORIES)
          + f" {na(link['total_bytes_per_s'], '10.0f')}\n")


def _print_loop(loop: Mapping[str, Any], w: Callable[[str], object]) -> None:
    d, s, a = loop["input_delivery_wall_s"], loop["input_delivery_sim_s"], loop["actuation_delay_sim_s"]

    def ms_(q: Mapping[str, Any], key: str) -> str:
        return na(q[key], ".3f", 1e3)

    w(f"  inputs over the network  sent {loop['inputs_sent']} (resends {loop['resends']}), delivered "
      f"{loop['inputs_delivered']} (received {loop['inputs_received']} messages), applied "
      f"{loop['inputs_applied']} (stale {loop['inputs_stale']}, repeated {loop['inputs_repeated']}, missed "
      f"{loop['inputs_missed']})\n")
    w(f"  input delivery           trigger send -> plant arrival: wall p50 {ms_(d, 'p50')} ms, p99 {ms_(d, 'p99')} "
      f"ms, max {ms_(d, 'max')} ms; simulation time p50 {ms_(s, 'p50')} ms, p99 {ms_(s, 'p99')} ms, max "
      f"{ms_(s, 'max')} ms (n {d['n']}; send times from {loop['input_delivery_source']})\n")
    w(f"  actuation delay          sample t_j -> applied: p50 {ms_(a, 'p50')} ms, p99 {ms_(a, 'p99')} ms, max "
      f"{ms_(a, 'max')} ms (simulation time)\n")
    w(f"  samples lost             trigger {loop['lost_samples_trigger']}, "
      f"monitor {loop['lost_samples_monitor']}\n")
    w(f"  open loop                {na(loop['open_loop_s'], '.4f')} s (longest {na(loop['open_loop_longest_s'], '.4f')}"
      f" s from t = {na(loop['open_loop_longest_from_t'], '.3f')} s; inputs never applied "
      f"{na(loop['inputs_never_applied'])}; from the {na(loop['loop_source'])}): {OPEN_LOOP_DEFINITION}\n")
    w(f"  barrier                  monitor: respected {loop['barrier_respected_monitor']} "
      f"({loop['barrier_violations_monitor']} violations); bag: respected {loop['barrier_respected_bag']}, "
      f"worst V/barrier {na(loop['worst_V_over_barrier'], '.4f')} at t = "
      f"{na(loop['worst_V_over_barrier_t'], '.3f')} s (monitor: {na(loop['worst_V_over_barrier_monitor'], '.4f')}"
      f" at t = {na(loop['worst_V_over_barrier_monitor_t'], '.3f')} s)\n")


def print_network_summary(summary: Mapping[str, Any], stream: IO[str] = sys.stdout) -> None:
    """The network part of the demo summary: per link counts and delay, bytes/s by what they carry, and
    the loop's network figures."""
    net, loop = summary.get("network") or {}, summary.get("loop_network") or {}
    w = stream.write
    hosts = ", ".join(f"{h} {a}" for h, a in (net.get("hosts") or {}).items())
    spec = net.get("spec") or {}
    links = "; ".join(net.get("links_spec") or []) or "all ideal"
    w(f"  network: lab hosts {hosts}; seed {spec.get('seed')}; links {links}; real-time factor "
      f"{na(net.get('real_time_factor'), 'g')} (time zero from {net.get('time_zero_source')})\n")
    placement = net.get("placement") or {}
    if placement:
        w("  placement: " + ", ".join(f"{kind} on {host}" for kind, host in placement.items()) + "\n")
    _print_links(net, w)
    if loop:
        _print_loop(loop, w)
