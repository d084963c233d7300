"""The closed loop across emulated hosts: plant, trigger, monitor and recorder on separate network
namespaces of a :class:`netlab.Lab`, DDS over the lab's impaired links only (what the network and
the loop did over them: :mod:`pbetc_ros.report.network`).

Hosts and placement (:func:`placement_for`): by the loop's feedback, overridable per node kind.
State feedback (``PLACEMENT``): ``plant`` on host ``plant``, ``trigger`` on ``controller``, ``monitor``
and ``recorder`` on ``monitor`` (as is the status relay, below): the trigger needs the profile, so the
profile crosses plant -> controller whatever else is placed where. Output feedback
(``OUTPUT_PLACEMENT``): monitor and recorder on host ``plant``, where the logger of a rod with one
thermocouple sits, so the profile (the ground truth) leaves no host and the plant <-> controller link
carries only the measurement, the inputs and acknowledgements, the nodes' statuses and (lockstep) their
progress; the relay stays on ``monitor`` (it reads only statuses and /clock, and on host ``plant`` it
would add one more copy of the trigger's status to that link). Each host has one lab address
(198.18.0.1, .2, .3) and no route out of the lab.

DDS in the lab (``dds_environment``): ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_STATIC_PEERS`` = the other hosts' lab
addresses. With that range rmw_fastrtps clears the multicast discovery locators and announces the
participant by unicast to 127.0.0.1 (the participants of one host) and to each static peer, so no
multicast is sent or needed (the switch's multicast counters stay 0, tested). It also keeps Fast DDS's
shared-memory transport, whatever FASTDDS_BUILTIN_TRANSPORTS or an XML profile says (rmw_fastrtps 8.4,
measured: each participant's segment and port files in /dev/shm, none with the SUBNET range). Fast DDS
uses it only between participants with the same host id, a hash of the interface addresses: the nodes
of one lab host, never across an emulated link (the lab's outage and loss tests would fail otherwise).
Each lab host has its own /dev/shm (a private tmpfs, :class:`netlab.Lab`), freed with its last process.

Watching the loop: the demo process lives in the root namespace and cannot join the lab's DDS, so
a ``pbetc_ros.relay`` process runs on host ``monitor`` and prints every /diagnostics status as a JSON
line; :class:`RelayWatcher` reads them and is a :class:`pbetc_ros.orchestration.Watcher`, so
:class:`pbetc_ros.orchestration.ClosedLoop` waits on the same events in both cases. The
relay also reports the first /clock arrivals: the plant's t = 0 is ``wall - t_clock / rtf``, set as
the lab's time zero at once (simulation-time outages and burst timelines are laid out from it).

Teardown: :class:`LabLoop` owns the :class:`netlab.Lab`, which removes namespaces, links, the
switch and every process in the hosts on every exit path (end, exception, SIGINT/SIGTERM/SIGHUP of
the demo, a node that fails to start); nothing of the lab's DDS reaches the machine's /dev/shm.
"""
from __future__ import annotations

import gc
import json
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any, cast

import yaml

from netlab import NetworkSpec, SpecError
from pbetc_core.validation import ParameterError

from .launch import NodeProcess, raise_if_exited
from .summaries import Status, StatusValues, number

__all__ = ["LAB_HOSTS", "OUTPUT_PLACEMENT", "PLACEMENT", "LabLoop", "RelayWatcher", "dds_environment",
           "network_from_config", "parse_placement", "placement_for", "require_lab"]

LAB_HOSTS = ("plant", "controller", "monitor")
PLACEMENT = {"plant": "plant", "trigger": "controller", "monitor": "monitor", "recorder": "monitor",
             "relay": "monitor"}
"""Host of each node kind under state feedback; kinds not listed (e.g. a visualisation node) run on ``monitor``."""
OUTPUT_PLACEMENT = {**PLACEMENT, "monitor": "plant", "recorder": "plant"}
"""Host of each node kind under output feedback: the profile's readers beside the plant (module docstring)."""


def placement_for(feedback: str = "state", overrides: Mapping[str, str] | None = None) -> dict[str, str]:
    """The host of each node kind for a loop with ``trigger.feedback`` = ``feedback``, with ``overrides``
    (kind -> host) on top; ParameterError naming an unknown kind or host."""
    base = {"state": PLACEMENT, "output": OUTPUT_PLACEMENT}.get(feedback)
    if base is None:
        raise ParameterError(f"trigger.feedback must be state or output for a lab placement, got {feedback!r}")
    out = dict(base)
    for kind, host in (overrides or {}).items():
        if kind not in PLACEMENT:
            raise ParameterError(f"placement: unknown node kind {kind!r} (known: {', '.join(PLACEMENT)})")
        if host not in LAB_HOSTS:
            raise ParameterError(f"placement: {kind} on unknown host {host!r} (hosts: {', '.join(LAB_HOSTS)})")
        out[kind] = host
    return out


def parse_placement(items: Sequence[str]) -> dict[str, str]:
    """``KIND=HOST`` texts (``pbetc demo --place``) as a mapping; ParameterError on a malformed one (the
    kinds and hosts are checked by :func:`placement_for`)."""
    out: dict[str, str] = {}
    for text in items:
        kind, sep, host = text.partition("=")
        if not sep or not kind.strip() or not host.strip():
            raise ParameterError(f"--place {text!r}: expected KIND=HOST, e.g. monitor=plant")
        out[kind.strip()] = host.strip()
    return out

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
    found: Any = None  # a YAML document's value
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
    """The :class:`pbetc_ros.orchestration.Watcher` of a loop in the lab, fed by a ``pbetc_ros.relay``
    process's JSON lines (read by a thread; ``wait`` blocks on a condition, not on sleeps)."""

    def __init__(self, proc: subprocess.Popen[str], on_clock: Callable[[float, float], None] | None = None,
                 ready_timeout: float = 30.0) -> None:
        self.proc = proc
        self.pid = proc.pid
        self.latest: dict[str, Status] = {}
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
                    self.latest.update(cast(dict[str, Status], statuses))  # the relay's decode_status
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

    def values(self, name: str) -> StatusValues:
        with self._cond:
            status = self.latest.get(name)
            return dict(status["values"]) if status is not None else {}

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str,
             nodes: Sequence[NodeProcess] = ()) -> None:
        """Block until ``predicate()``; RuntimeError (with the log's tail) if a node in ``nodes`` or the relay
        exits first, TimeoutError after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            with self._cond:
                seen = self.lines  # before the predicate: a line that arrives while it runs ends the wait below
            if predicate():
                return
            raise_if_exited(nodes, what)
            if self.proc.poll() is not None:
                raise RuntimeError(f"the status relay exited with code {self.proc.returncode} while waiting for {what}")
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            with self._cond:
                if self.lines == seen:
                    self._cond.wait(min(left, 0.2))

    def clock_arrivals(self, timeout: float) -> list[tuple[float, float]]:
        """The /clock arrivals so far, (wall, stamp), after waiting up to ``timeout`` s for the first."""
        with self._cond:
            self._cond.wait_for(lambda: bool(self.clock), timeout)
            return list(self.clock)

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

    def __init__(self, network: NetworkSpec, out: Path, real_time_factor: float,
                 placement: Mapping[str, str] | None = None) -> None:
        from netlab.hosts import Lab  # here: it imports pyroute2 (a second's import, for lab runs only)

        self.network, self.out, self.rtf = network, Path(out), float(real_time_factor)
        self.placement = dict(placement) if placement is not None else dict(PLACEMENT)
        self.sim_times: dict[str, float] = {}  # the plant's sim_time at the counter snapshots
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
        return self.placement.get(kind, "monitor")

    def node_env(self, kind: str, env: dict[str, str]) -> dict[str, str]:
        return dds_environment(self.lab.addresses(), self.host_of(kind), env)

    def node_argv(self, kind: str, argv: list[str]) -> list[str]:
        return self.lab.command(self.host_of(kind), argv)

    def recorder_params(self) -> dict[str, str]:
        """The recorder keeps the spec, seed, hosts and real-time factor in the bag (custom data
        ``pbetc/network``), as one JSON string (``pbetc_ros.launch`` quotes string parameters for rcl's YAML)."""
        doc = {**self.network.to_dict(), "links": [s.format() for s in self.network.links],
               "hosts": self.lab.addresses(), "placement": self.placement, "real_time_factor": self.rtf}
        return {"record.network": json.dumps(doc)}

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
        """The relay's first /clock arrival (its reader thread): the time zero, and the counters at the clock's
        start as soon as they can be read, with that message's stamp as their simulation time (a status may
        come a discovery later, by when a short lockstep run can be over)."""
        self._set_time_zero(wall - stamp / self.rtf, "clock")
        with self._zero_lock:
            if "start" in self.snapshots:
                return
            try:
                self._snapshot("start", sim_time=stamp)
            except Exception:  # the lab is closing (a signal): no rates to give any more
                pass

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
            clock = w.clock_arrivals(2.0)
            if clock:
                self._on_first_clock(*clock[0])
            else:
                plant = w.values("pbetc/plant")
                started = plant.get("clock_started_wall")
                if isinstance(started, float):
                    self._set_time_zero(started, "plant status (clock_started_wall)")
                else:
                    sim = number(plant, "sim_time")
                    arrived = w.arrival.get("pbetc/plant", time.time())
                    self._set_time_zero(arrived - sim / self.rtf, "status")
        with self._zero_lock:
            if "start" not in self.snapshots:  # (no /clock seen: the status's time)
                self._snapshot("start")

    def loop_finished(self) -> None:
        """The plant reached the horizon: snapshot the counters (the end of the rate window)."""
        self._snapshot("end")

    def _snapshot(self, name: str, sim_time: float | None = None) -> None:
        """The counters now, and the simulation time then (given, else the plant's as last reported), for per
        simulated second rates."""
        stats = self.lab.stats()
        if sim_time is None and self.watcher_ is not None:
            sim_time = number(self.watcher_.values("pbetc/plant"), "sim_time")
        if sim_time is not None:
            self.sim_times[name] = sim_time
        self.snapshots[name] = stats

    def restore_signal_handlers(self) -> None:
        """After a teardown under deferred signals: the handlers the lab found (netlab.hosts.Lab)."""
        self.lab.restore_signal_handlers()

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
                "hosts": self.lab.addresses(), "placement": dict(self.placement),
                "real_time_factor": self.rtf, "time_zero": self.time_zero, "time_zero_source": self.time_zero_source,
                "clock_arrivals": [list(c) for c in (w.clock if w else [])],
                "start": self.snapshots.get("start"), "end": self.snapshots.get("end"),
                "sim_time_at": dict(self.sim_times),
                "final": self.lab.final_stats, "lab_id": self.lab.lab_id}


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

