"""The closed loop across emulated hosts (issue 8): plant, trigger, monitor and recorder on separate
network namespaces of a :class:`netlab.Lab`, DDS over the lab's impaired links only, and what the
network and the loop did.

Hosts and placement (``PLACEMENT``): ``plant`` on host ``plant``, ``trigger`` on ``controller``,
``monitor`` and ``recorder`` on ``monitor`` (as is the status relay, below). Each host has one lab
address (198.18.0.1, .2, .3) and no route out of the lab.

DDS in the lab (``dds_environment``): ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (no shared memory, which
processes on one machine would otherwise use and which no impairment would touch),
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_STATIC_PEERS`` = the other hosts' lab
addresses. With that range rmw_fastrtps clears the multicast discovery locators and announces the
participant by unicast to 127.0.0.1 (the participants of one host) and to each static peer, so no
multicast is sent or needed (the switch's multicast counters stay 0, tested).

Watching the loop: the demo process lives in the root namespace and cannot join the lab's DDS, so
a ``pbetc_ros.relay`` process runs on host ``monitor`` and prints every /diagnostics status as a JSON
line; :class:`RelayWatcher` reads them and has :class:`pbetc_ros.demo.StatusWatcher`'s interface
(``values``, ``wait``, ``close``), so ``run_graph`` waits on the same events in both cases. The
relay also reports the first /clock arrivals: the plant's t = 0 is ``wall - t_clock / rtf``, set as
the lab's time zero at once (simulation-time outages and burst timelines are laid out from it).

Teardown: :class:`LabLoop` owns the :class:`netlab.Lab`, which removes namespaces, links, the
switch and every process in the hosts on every exit path (end, exception, SIGINT/SIGTERM/SIGHUP of
the demo, a node that fails to start). No /dev/shm files are created (UDPv4 only).
"""
from __future__ import annotations

import gc
import json
import math
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import yaml

import msg_schemas as ms
from netlab import NetworkSpec, SpecError
from netlab.hosts import Lab
from netlab.stats import DROP_CAUSES

__all__ = ["LAB_HOSTS", "PLACEMENT", "LabLoop", "RelayWatcher", "dds_environment", "network_from_config",
           "network_summary", "loop_network_metrics", "print_network_summary", "require_lab", "CATEGORIES",
           "OPEN_LOOP_DEFINITION"]

LAB_HOSTS = ("plant", "controller", "monitor")
PLACEMENT = {"plant": "plant", "trigger": "controller", "monitor": "monitor", "recorder": "monitor",
             "relay": "monitor"}
"""Host of each node kind; kinds not listed (e.g. a visualisation node) run on ``monitor``."""

CATEGORIES = ("profile", "inputs", "acks", "status", "telemetry", "clock", "ros_graph", "discovery", "reliability",
              "headers", "fastdds_statistics", "other")
"""What the bytes on a link carry, grouped from :mod:`netlab.rtps` classes (see ``category``)."""

OPEN_LOOP_DEFINITION = ("simulation time during which the plant acted on an input older than the trigger's latest "
                        "decision: from each event t_j until the plant applies input j or a newer one (the union of "
                        "these intervals; an input never applied counts until the end of the run)")


def category(cls: str) -> str:
    """The CATEGORIES entry of a netlab.rtps class: DATA of a pbetc topic by topic, other ROS topics
    (``ros_discovery_info``, rosout, parameter events) as ``ros_graph``, HEARTBEAT/ACKNACK/GAP of user
    topics as ``reliability``, builtin-entity traffic as ``discovery``, IP/UDP/RTPS headers as
    ``headers``, Fast DDS statistics submessages, and the rest."""
    if cls.startswith("data:"):
        name = cls[5:]
        topic = ms.topic_of("/" + name[3:]) if name.startswith("rt/") else None
        if topic is ms.PROFILE:
            return "profile"
        if topic is ms.BOUNDARY_INPUT:
            return "inputs"
        if topic is ms.APPLIED_INPUT:
            return "acks"
        if topic is ms.DIAGNOSTICS:
            return "status"
        if topic is ms.CLOCK:
            return "clock"
        if topic in ms.TELEMETRY_TOPICS:
            return "telemetry"
        return "other" if name == "?" else "ros_graph"
    if cls.startswith("reliability:"):
        return "reliability"
    return {"discovery": "discovery", "ip_udp": "headers", "rtps_header": "headers",
            "vendor": "fastdds_statistics"}.get(cls, "other")


def dds_environment(addresses: Mapping[str, str], host: str, env: Mapping[str, str]) -> dict[str, str]:
    """``env`` with DDS confined to the lab: UDPv4 only, unicast discovery of the other hosts."""
    out = dict(env)
    out["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    out["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    out["ROS_STATIC_PEERS"] = ";".join(a for h, a in addresses.items() if h != host)
    out.pop("ROS_LOCALHOST_ONLY", None)
    return out


def network_from_config(params_file: str | Path | None) -> NetworkSpec | None:
    """The ``network:`` mapping beside ``plant:``/``trigger:`` in a ROS parameter file (None if absent);
    a bad one raises ``SpecError`` naming the problem."""
    if params_file is None:
        return None
    try:
        doc = yaml.safe_load(Path(params_file).read_text())
    except (OSError, yaml.YAMLError):
        return None  # the config loader reports unreadable files with its own message
    found: Any = None
    if isinstance(doc, dict):
        for body in doc.values():
            params = body.get("ros__parameters") if isinstance(body, dict) else None
            if isinstance(params, dict) and "network" in params:
                found = params["network"]
    if found is None:
        return None
    try:
        return NetworkSpec.from_dict(found, hosts=LAB_HOSTS)
    except SpecError as exc:
        raise SpecError(f"config {params_file}: network: {exc}") from None


class RelayWatcher:
    """:class:`pbetc_ros.demo.StatusWatcher`'s role for a loop in the lab, fed by a ``pbetc_ros.relay``
    process's JSON lines (read by a thread; ``wait`` blocks on a condition, not on sleeps)."""

    def __init__(self, proc: subprocess.Popen[str], on_clock: Callable[[float, float], None] | None = None,
                 ready_timeout: float = 30.0) -> None:
        self.proc = proc
        self.latest: dict[str, dict[str, Any]] = {}
        self.arrival: dict[str, float] = {}  # wall time of the latest status per name
        self.clock: list[tuple[float, float]] = []  # (wall at arrival, clock stamp)
        self.on_clock = on_clock
        self.ready = False
        self.lines = 0
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, name="pbetc-relay-reader", daemon=True)
        self._thread.start()
        with self._cond:
            if not self._cond.wait_for(lambda: self.ready or self.proc.poll() is not None, ready_timeout):
                raise TimeoutError(f"the status relay did not start within {ready_timeout:g} s")
        if not self.ready:
            raise RuntimeError(f"the status relay exited with code {self.proc.poll()} at start")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                doc = json.loads(line)
            except ValueError:
                continue
            first_clock = None
            with self._cond:
                self.lines += 1
                if doc.get("ready"):
                    self.ready = True
                statuses = doc.get("statuses")
                if isinstance(statuses, dict):
                    self.latest.update(statuses)
                    for name in statuses:
                        self.arrival[name] = float(doc["wall"])
                if "clock" in doc:
                    self.clock.append((float(doc["wall"]), float(doc["clock"])))
                    if len(self.clock) == 1:
                        first_clock = self.clock[0]
                self._cond.notify_all()
            if first_clock is not None and self.on_clock is not None:
                self.on_clock(*first_clock)
        with self._cond:
            self._cond.notify_all()

    def values(self, name: str) -> dict[str, Any]:
        with self._cond:
            return dict(self.latest.get(name, {}).get("values", {}))

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str, nodes: Sequence[Any] = ()) -> None:
        """Block until ``predicate()``; RuntimeError (with the log's tail) if a node in ``nodes`` or the relay
        exits first, TimeoutError after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while not predicate():
            for n in nodes:
                if not n.alive():
                    raise RuntimeError(f"{n.name} exited with code {n.proc.returncode} while waiting for {what}; "
                                       f"its log:\n{n.output()[-4000:]}")
            if self.proc.poll() is not None:
                raise RuntimeError(f"the status relay exited with code {self.proc.returncode} while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            with self._cond:
                seen = self.lines
                self._cond.wait_for(lambda: self.lines != seen, min(left, 0.2))

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                if self.proc.stdin is not None:
                    self.proc.stdin.close()  # the relay exits when its stdin closes
            except OSError:
                pass
            self.proc.terminate()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._thread.join(5.0)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


class LabLoop:
    """The lab a loop runs in: starts it, places nodes on hosts (:class:`pbetc_ros.launch.Placement`),
    runs the status relay, sets the time zero, snapshots the switch counters at the clock start and at
    the horizon, and tears everything down in :meth:`close`. ``start`` raises ``netlab.LabUnavailable``
    (one line: no root, no namespaces, no TUN) or ``netlab.LabError``."""

    def __init__(self, network: NetworkSpec, out: Path, real_time_factor: float) -> None:
        self.network, self.out, self.rtf = network, Path(out), float(real_time_factor)
        self.out.mkdir(parents=True, exist_ok=True)
        self.lab = Lab(list(LAB_HOSTS), network, rtf=self.rtf, stats_path=self.out / "network_stats.json")
        self.time_zero: float | None = None
        self.time_zero_source: str | None = None
        self._zero_lock = threading.Lock()
        self.snapshots: dict[str, dict[str, Any]] = {}
        self._relay_log: IO[str] | None = None
        self.watcher_: RelayWatcher | None = None

    def start(self) -> LabLoop:
        self.lab.start()
        return self

    # -- Placement -------------------------------------------------------------------------
    def host_of(self, kind: str) -> str:
        return PLACEMENT.get(kind, "monitor")

    def node_env(self, kind: str, env: dict[str, str]) -> dict[str, str]:
        return dds_environment(self.lab.addresses(), self.host_of(kind), env)

    def node_argv(self, kind: str, argv: list[str]) -> list[str]:
        return self.lab.command(self.host_of(kind), argv)

    def recorder_params(self) -> dict[str, str]:
        """The recorder keeps the spec, seed, hosts and real-time factor in the bag (custom data
        ``pbetc/network``); single-quoted so the ``-p name:=value`` YAML reads it as one string."""
        doc = {**self.network.to_dict(), "links": [s.format() for s in self.network.links],
               "hosts": self.lab.addresses(), "real_time_factor": self.rtf}
        return {"record.network": "'" + json.dumps(doc) + "'"}

    # -- watching --------------------------------------------------------------------------
    def watcher(self, env: dict[str, str]) -> RelayWatcher:
        """Start the relay on its host and return the watcher reading it."""
        self._relay_log = open(self.out / "relay.log", "w")
        proc = self.lab.popen(self.host_of("relay"), [sys.executable, "-m", "pbetc_ros.relay"],
                              env=self.node_env("relay", env), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=self._relay_log, text=True, start_new_session=True)
        try:
            self.watcher_ = RelayWatcher(proc, on_clock=self._on_first_clock)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
        return self.watcher_

    def _on_first_clock(self, wall: float, stamp: float) -> None:
        self._set_time_zero(wall - stamp / self.rtf, "clock")

    def _set_time_zero(self, at: float, source: str) -> None:
        """Once only (the relay's reader thread and the main thread may both get here): setting it
        again would lay the burst timelines out anew."""
        with self._zero_lock:
            if self.time_zero is not None:
                return
            try:
                self.lab.set_time_zero(at=at, rtf=self.rtf)
            except Exception:  # the lab is closing (a signal); nothing to lay out any more
                return
            self.time_zero, self.time_zero_source = at, source

    def clock_started(self) -> None:
        """The plant's clock runs: make sure the time zero is set (from /clock; else the plant's status:
        its ``clock_started_wall``, or arrival wall time - sim_time / rtf, an upper bound), and snapshot
        the counters."""
        w = self.watcher_
        if self.time_zero is None and w is not None:
            with w._cond:
                w._cond.wait_for(lambda: bool(w.clock), 2.0)
            if w.clock:
                self._on_first_clock(*w.clock[0])
            else:
                plant = w.values("pbetc/plant")
                if isinstance(plant.get("clock_started_wall"), float):
                    self._set_time_zero(plant["clock_started_wall"], "plant status (clock_started_wall)")
                else:
                    sim = float(plant.get("sim_time", 0.0))
                    arrived = w.arrival.get("pbetc/plant", time.time())
                    self._set_time_zero(arrived - sim / self.rtf, "status")
        self.snapshots["start"] = self.lab.stats()

    def loop_finished(self) -> None:
        """The plant reached the horizon: snapshot the counters (the end of the rate window)."""
        self.snapshots["end"] = self.lab.stats()

    def close(self) -> dict[str, Any] | None:
        """Tear the lab down (idempotent); the final counters."""
        try:
            return self.lab.close()
        finally:
            if self._relay_log is not None:
                self._relay_log.close()

    def result(self) -> dict[str, Any]:
        """What ``run_graph`` returns under ``network``: spec, hosts, time zero, the counter snapshots."""
        w = self.watcher_
        return {"spec": self.network.to_dict(), "links": [s.format() for s in self.network.links],
                "hosts": self.lab.addresses(), "placement": {k: self.host_of(k) for k in PLACEMENT},
                "real_time_factor": self.rtf, "time_zero": self.time_zero, "time_zero_source": self.time_zero_source,
                "clock_arrivals": [list(c) for c in (w.clock if w else [])],
                "start": self.snapshots.get("start"), "end": self.snapshots.get("end"),
                "final": self.lab.final_stats, "lab_id": self.lab.lab_id}


# -- what the network and the loop did -------------------------------------------------------------

def _quantiles(values: Sequence[float]) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "p50": None, "p99": None, "max": None}
    import numpy as np

    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def _link_rates(start: Mapping[str, Any] | None, end: Mapping[str, Any] | None, name: str) -> dict[str, Any]:
    if not start or not end:
        return {"window_s": None, "bytes_per_s": {c: None for c in CATEGORIES}, "total_bytes_per_s": None,
                "datagrams_per_s": None}
    window = float(end["uptime_s"]) - float(start["uptime_s"])
    a, b = start["links"][name], end["links"][name]

    def by_category(link: Mapping[str, Any]) -> dict[str, int]:
        out = {c: 0 for c in CATEGORIES}
        for cls, v in link.get("rtps", {}).get("classes", {}).items():
            out[category(cls)] += int(v["bytes"])
        return out

    ca, cb = by_category(a), by_category(b)
    rate = (lambda x: x / window) if window > 0 else (lambda x: math.nan)
    return {"window_s": window, "bytes_per_s": {c: rate(cb[c] - ca[c]) for c in CATEGORIES},
            "total_bytes_per_s": rate(b["offered"]["bytes"] - a["offered"]["bytes"]),
            "datagrams_per_s": rate(b["offered"]["datagrams"] - a["offered"]["datagrams"])}


def network_summary(net: Mapping[str, Any]) -> dict[str, Any]:
    """Per link and direction (the final counters): datagrams and bytes offered / dropped (by cause) /
    delivered, applied delay p50/p99, and bytes/s by CATEGORIES over the loop's run (clock start to
    horizon); plus the spec, hosts, time zero and the switch's CPU."""
    final = net.get("final") or net.get("end") or {}
    links: dict[str, Any] = {}
    for name, link in final.get("links", {}).items():
        dropped = {c: int(link["dropped"][c]["datagrams"]) for c in DROP_CAUSES}
        delay = link["delay_s"]
        links[name] = {
            "offered": {k: int(link["offered"][k]) for k in ("datagrams", "bytes", "fragments")},
            "dropped": {"datagrams": sum(dropped.values()),
                        "bytes": sum(int(link["dropped"][c]["bytes"]) for c in DROP_CAUSES),
                        "by_cause": {c: n for c, n in dropped.items() if n}},
            "delivered": {k: int(link["delivered"][k]) for k in ("datagrams", "bytes", "fragments")},
            "delay_p50_s": delay.get("p50"), "delay_p99_s": delay.get("p99"), "delay_max_s": delay.get("max"),
            **_link_rates(net.get("start"), net.get("end"), name),
            "classes": {cls: int(v["bytes"]) for cls, v in link.get("rtps", {}).get("classes", {}).items()},
        }
    start, end = net.get("start"), net.get("end")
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
    if trig.get("sends"):
        out: dict[tuple[int, int], float] = {}
        for s in trig["sends"]:
            key = (int(s["epoch"]), int(s["j"]))
            out[key] = min(out.get(key, math.inf), float(s["sent_wall"]))
        return out, "trigger"
    bag = run.get("bag")
    if not bag or run.get("recorder") is None:
        return {}, None
    from .bag import BagError, decode, read_messages

    out = {}
    try:
        for msg in read_messages(bag, topics=[ms.BOUNDARY_INPUT.resolved()]):
            inp = ms.decode_boundary_input(decode(msg))
            out[inp.key] = min(out.get(inp.key, math.inf), msg.publish_time_ns / 1e9)
    except (BagError, ms.DecodeError):
        return {}, None
    return out, "bag (source timestamps of the recorded inputs)"


def open_loop(event_times: Sequence[float], epoch: int | None, records: Sequence[Mapping[str, Any]],
              end_t: float) -> dict[str, Any]:
    """Open-loop time (OPEN_LOOP_DEFINITION) from the trigger's event times (event j at event_times[j]
    in ``epoch``) and the plant's input records."""
    applied = sorted(((int(r["epoch"]), int(r["j"])), float(r["applied_t"])) for r in records
                     if r.get("outcome") == "applied" and r.get("applied_t") is not None)
    intervals = []
    for j, t_j in enumerate(event_times):
        key = (epoch if epoch is not None else 0, j)
        closed = next((t for k, t in applied if k >= key), None)
        intervals.append((float(t_j), end_t if closed is None else max(float(t_j), closed), closed is None))
    total, longest, longest_at, cur = 0.0, 0.0, None, None
    for a, b, _ in sorted(intervals):
        if cur is None or a > cur[1]:
            if cur is not None:
                total += cur[1] - cur[0]
                if cur[1] - cur[0] > longest:
                    longest, longest_at = cur[1] - cur[0], cur[0]
            cur = [a, b]
        else:
            cur[1] = max(cur[1], b)
    if cur is not None:
        total += cur[1] - cur[0]
        if cur[1] - cur[0] > longest:
            longest, longest_at = cur[1] - cur[0], cur[0]
    if longest == 0.0 and intervals:
        longest_at = intervals[0][0]
    return {"open_loop_s": total, "open_loop_longest_s": longest, "open_loop_longest_from_t": longest_at,
            "inputs_never_applied": sum(1 for *_, never in intervals if never)}


def loop_network_metrics(run: Mapping[str, Any], bag_analysis: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Per loop: inputs sent / received / applied, input delivery delay (trigger send -> plant arrival) in
    wall and simulation time, the actuation delay, samples lost per node, open-loop time, and the barrier
    (the monitor's verdict; the worst V/barrier ratio and its time from the bag's offline analysis)."""
    p, t, m = run.get("plant") or {}, run.get("trigger") or {}, run.get("monitor") or {}
    net = run.get("network") or {}
    rtf = float(net.get("real_time_factor") or p.get("real_time_factor") or 1.0)
    records: list[dict[str, Any]] = list(p.get("inputs") or [])
    sends, source = _send_walls(run)
    first: dict[tuple[int, int], dict[str, Any]] = {}
    for r in records:
        first.setdefault((int(r["epoch"]), int(r["j"])), r)
    wall = [float(r["received_wall"]) - sends[k] for k, r in first.items() if k in sends]
    epochs = sorted({k[0] for k in first})
    epoch = t.get("epoch", epochs[-1] if epochs else None)
    actuation = [float(r["applied_t"]) - float(r["t_j"]) for r in records
                 if r.get("outcome") == "applied" and r.get("applied_t") is not None]
    end_t = float(p.get("sim_time") or p.get("horizon_s") or 0.0)
    out: dict[str, Any] = {
        "real_time_factor": rtf,
        "inputs_sent": t.get("boundary_input_sent"), "inputs_received": p.get("boundary_input_received"),
        "inputs_delivered": len(first) if p else None,  # distinct (epoch, j) that reached the plant
        "inputs_applied": p.get("boundary_input_applied"), "inputs_stale": p.get("boundary_input_stale"),
        "inputs_repeated": p.get("boundary_input_repeated"), "inputs_missed": p.get("boundary_input_missed"),
        "resends": t.get("resends"), "acknowledged": t.get("acknowledged"),
        "input_delivery_source": source,
        "input_delivery_wall_s": _quantiles(wall),
        "input_delivery_sim_s": _quantiles([w * rtf for w in wall]),
        "inputs_without_send_time": sum(1 for k in first if k not in sends) if source else None,
        "actuation_delay_sim_s": _quantiles(actuation),
        "lost_samples_trigger": t.get("lost_samples"), "lost_samples_monitor": m.get("lost_samples"),
        "gaps_trigger": t.get("gaps"), "longest_gap_trigger_s": t.get("longest_gap_s"),
        "gaps_monitor": m.get("gaps"), "longest_gap_monitor_s": m.get("longest_gap_s"),
        "barrier_respected_monitor": m.get("barrier_respected"),
        "barrier_violations_monitor": m.get("barrier_violations"),
        "worst_V_over_barrier_monitor": m.get("worst_V_over_barrier"),
        "worst_V_over_barrier_monitor_t": m.get("worst_V_over_barrier_t"),
        "open_loop_monitor_s": m.get("open_loop_s"),
        "barrier_respected_bag": None, "worst_V_over_barrier": None, "worst_V_over_barrier_t": None,
        "open_loop_definition": OPEN_LOOP_DEFINITION,
    }
    if t.get("event_times") is not None and p:
        out.update(open_loop(t["event_times"], epoch, records, end_t))
    else:
        out.update({"open_loop_s": None, "open_loop_longest_s": None, "open_loop_longest_from_t": None,
                    "inputs_never_applied": None})
    if bag_analysis is not None:
        out["barrier_respected_bag"] = bag_analysis.get("barrier_respected")
        out["worst_V_over_barrier"] = bag_analysis.get("max_V_over_barrier")
        out["worst_V_over_barrier_t"] = bag_analysis.get("max_V_over_barrier_t")
    return out


# -- printing ----------------------------------------------------------------------------------

def _f(v: Any, fmt: str, scale: float = 1.0) -> str:
    if isinstance(v, bool) or v is None or not isinstance(v, (int, float)) or not math.isfinite(v):
        width = fmt.split(".")[0]
        return format("n/a", ">" + width if width.isdigit() else "")
    return format(v * scale, fmt)


def print_network_summary(summary: Mapping[str, Any], stream: IO[str] = sys.stdout) -> None:
    """The network part of the demo summary: per link counts and delay, bytes/s by what they carry, and
    the loop's network figures."""
    net, loop = summary.get("network") or {}, summary.get("loop_network") or {}
    w = stream.write
    hosts = ", ".join(f"{h} {a}" for h, a in (net.get("hosts") or {}).items())
    spec = net.get("spec") or {}
    links = "; ".join(net.get("links_spec") or []) or "all ideal"
    w(f"  network: lab hosts {hosts}; seed {spec.get('seed')}; links {links}; real-time factor "
      f"{_f(net.get('real_time_factor'), 'g')} (time zero from {net.get('time_zero_source')})\n")
    w(f"    {'link':20s} {'datagrams':>10s} {'dropped':>8s} {'delivered':>10s} {'bytes':>11s} {'fragments':>9s} "
      f"{'delay p50':>9s} {'p99 ms':>7s}  dropped by cause\n")
    for name, link in (net.get("links") or {}).items():
        causes = ", ".join(f"{c} {n}" for c, n in link["dropped"]["by_cause"].items()) or "-"
        w(f"    {name:20s} {link['offered']['datagrams']:10d} {link['dropped']['datagrams']:8d} "
          f"{link['delivered']['datagrams']:10d} {link['offered']['bytes']:11d} {link['offered']['fragments']:9d} "
          f"{_f(link['delay_p50_s'], '9.3f', 1e3)} {_f(link['delay_p99_s'], '7.3f', 1e3)}  {causes}\n")
    window = next((x.get("window_s") for x in (net.get("links") or {}).values()), None)
    w(f"    bytes per second while the clock ran ({_f(window, '.1f')} s wall), by what they carry:\n")
    short = {"profile": "profile", "inputs": "inputs", "acks": "acks", "status": "status", "telemetry": "telemetry",
             "clock": "clock",
             "ros_graph": "ROS graph", "discovery": "discovery", "reliability": "HB/ACK", "headers": "headers",
             "fastdds_statistics": "FDDS stat", "other": "other"}
    w(f"    {'link':20s} " + " ".join(f"{short[c]:>10s}" for c in CATEGORIES) + f" {'total':>10s}\n")
    for name, link in (net.get("links") or {}).items():
        rates = link["bytes_per_s"]
        w(f"    {name:20s} " + " ".join(f"{_f(rates[c], '10.0f')}" for c in CATEGORIES)
          + f" {_f(link['total_bytes_per_s'], '10.0f')}\n")
    if loop:
        d, s, a = loop["input_delivery_wall_s"], loop["input_delivery_sim_s"], loop["actuation_delay_sim_s"]
        w(f"  inputs over the network  sent {loop['inputs_sent']} (resends {loop['resends']}), delivered "
          f"{loop['inputs_delivered']} (received {loop['inputs_received']} messages), applied "
          f"{loop['inputs_applied']} (stale {loop['inputs_stale']}, repeated {loop['inputs_repeated']}, missed "
          f"{loop['inputs_missed']})\n")
        w(f"  input delivery           trigger send -> plant arrival: wall p50 {_f(d['p50'], '.3f', 1e3)} ms, p99 "
          f"{_f(d['p99'], '.3f', 1e3)} ms, max {_f(d['max'], '.3f', 1e3)} ms; simulation time p50 "
          f"{_f(s['p50'], '.3f', 1e3)} ms, p99 {_f(s['p99'], '.3f', 1e3)} ms, max {_f(s['max'], '.3f', 1e3)} ms "
          f"(n {d['n']}; send times from {loop['input_delivery_source']})\n")
        w(f"  actuation delay          sample t_j -> applied: p50 {_f(a['p50'], '.3f', 1e3)} ms, p99 "
          f"{_f(a['p99'], '.3f', 1e3)} ms, max {_f(a['max'], '.3f', 1e3)} ms (simulation time)\n")
        w(f"  samples lost             trigger {loop['lost_samples_trigger']}, "
          f"monitor {loop['lost_samples_monitor']}\n")
        w(f"  open loop                {_f(loop['open_loop_s'], '.4f')} s (longest "
          f"{_f(loop['open_loop_longest_s'], '.4f')} s from t = {_f(loop['open_loop_longest_from_t'], '.3f')} s; "
          f"inputs never applied {loop['inputs_never_applied']}): {OPEN_LOOP_DEFINITION}; the monitor's own "
          f"count (with time without a trigger): {_f(loop['open_loop_monitor_s'], '.4f')} s\n")
        w(f"  barrier                  monitor: respected {loop['barrier_respected_monitor']} "
          f"({loop['barrier_violations_monitor']} violations); bag: respected {loop['barrier_respected_bag']}, "
          f"worst V/barrier {_f(loop['worst_V_over_barrier'], '.4f')} at t = "
          f"{_f(loop['worst_V_over_barrier_t'], '.3f')} s (monitor: {_f(loop['worst_V_over_barrier_monitor'], '.4f')}"
          f" at t = {_f(loop['worst_V_over_barrier_monitor_t'], '.3f')} s)\n")


def require_lab() -> None:
    """Raise ``netlab.LabUnavailable`` (one line) if this process cannot run a lab (it creates and
    removes a probe namespace to be sure)."""
    from netlab import LabUnavailable
    from netlab.hosts import unavailable_reason

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)  # pyroute2's sockets of a failed probe
        reason = unavailable_reason(probe=True)
        gc.collect()
    if reason:
        raise LabUnavailable(reason)

