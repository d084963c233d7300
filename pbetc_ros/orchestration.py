"""One closed loop as a process graph: start the nodes, wait on their statuses, stop them, tear down.

:class:`ClosedLoop` runs plant, trigger and monitor (and a recorder, a viz node) as separate processes
over DDS on a private domain (:class:`pbetc_ros.launch.Graph`), or, with ``LoopOptions.network``, each
on its emulated host of the network lab (:class:`pbetc_ros.lab.LabLoop`). It learns what the nodes do
from a :class:`Watcher`: the latest ``/diagnostics`` status per node, to wait on events instead of
sleeping (:class:`StatusWatcher` here; in the lab, whose DDS this process cannot join,
:class:`pbetc_ros.lab.RelayWatcher`). Teardown runs on every exit path, in this order: the nodes,
the watcher, the lab, and what Fast DDS left in /dev/shm.

A node that crashed is not waited for (only the plant's death aborts the run); it shows as crashed in
:func:`pbetc_ros.report.summarize`.
"""
from __future__ import annotations

import functools
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any, Protocol, TypedDict

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

import msg_schemas as ms
from msg_schemas.auth import generate_key
from netlab import NetworkSpec
from pbetc_core.config import load_config
from pbetc_core.validation import ParameterError

from .authentication import new_run_id
from .lab import LabLoop, placement_for
from .launch import Graph, NodeProcess, private_domain_id, raise_if_exited, signals_deferred
from .summaries import (
    MonitorSummary,
    NodeOutcome,
    PlantSummary,
    RecorderSummary,
    Status,
    StatusValues,
    TriggerSummary,
    VizSummary,
    decode_statuses,
    number,
    status_key,
)

__all__ = ["Watcher", "StatusWatcher", "LoopOptions", "LoopHooks", "ClosedLoop", "RunResult", "run_graph",
           "live_fields"]


class Watcher(Protocol):
    """The latest /diagnostics status per status name (``pbetc/plant``, ...), and a bounded wait on them."""

    latest: dict[str, Status]
    pid: int  # the process of its DDS participant (this one, or the lab's relay)

    def values(self, name: str) -> StatusValues:
        """The latest status values of ``name`` (empty before the first)."""
        ...

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str,
             nodes: Sequence[NodeProcess] = ()) -> None:
        """Until ``predicate()``; RuntimeError (with its log's tail) if a node in ``nodes`` exits first,
        TimeoutError naming ``what`` after ``timeout`` seconds."""
        ...

    def close(self) -> None: ...


class StatusWatcher:
    """:class:`Watcher` on this process's own DDS participant (a small rclpy node on ``domain_id``)."""

    def __init__(self, domain_id: int) -> None:
        self.pid = os.getpid()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("pbetc_demo", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.latest: dict[str, Status] = {}
        self.node.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, self._on_status,
                                      ms.DIAGNOSTICS.qos_profile())

    def _on_status(self, msg: object) -> None:
        self.latest.update(decode_statuses(msg))

    def values(self, name: str) -> StatusValues:
        status = self.latest.get(name)
        return dict(status["values"]) if status is not None else {}

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str,
             nodes: Sequence[NodeProcess] = ()) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            raise_if_exited(nodes, what)
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


@dataclass(frozen=True)
class LoopOptions:
    """What one run is: the trigger, the horizon and pace, the domain, what else runs beside the loop.

    ``pacing``: ``lockstep`` (the plant advances only as far as its peers have processed, inputs act
    ``lockstep_lag`` samples after their event; ``real_time_factor`` a cap, 0 none) or ``realtime``
    (:mod:`pbetc_ros.pacing`).
    ``extra``: more node parameters (``loop.*``, ``trigger.*``); ``record``: a recorder writes every topic to
    ``<out>/bag`` (started first, stopped last); ``viz``: the parameters of a viz node (Foxglove server,
    :mod:`pbetc_ros.viz`); ``network``: every node on its emulated host of the network lab with these
    impairments (raises ``netlab.LabUnavailable`` before anything starts where no lab can run);
    ``placement``: node kind -> lab host, on top of the placement of the loop's feedback
    (:func:`pbetc_ros.lab.placement_for`).
    ``authenticate``: a new key in ``<out>`` and a new run id for this run, given to every node
    (:mod:`pbetc_ros.authentication`; a ``loop.key_file`` in ``extra`` is used instead).
    """

    strategy: str
    horizon: float
    real_time_factor: float
    c: float | None = None
    sensor_period: float | None = None
    pacing: str = "realtime"
    lockstep_lag: int = 0
    domain_id: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    record: bool = False
    compression: str = "zstd"
    profile_every: int = 1
    viz: Mapping[str, Any] | None = None
    network: NetworkSpec | None = None
    placement: Mapping[str, str] | None = None
    authenticate: bool = True

    def node_params(self) -> dict[str, Any]:
        params: dict[str, Any] = {"trigger.strategy": self.strategy, "loop.horizon": float(self.horizon),
                                  "loop.real_time_factor": float(self.real_time_factor), "loop.pacing": self.pacing,
                                  "loop.lockstep_lag": int(self.lockstep_lag)}
        if self.c is not None:
            params["trigger.c"] = float(self.c)
        if self.sensor_period:
            params["loop.sensor_period"] = float(self.sensor_period)
        return {**params, **self.extra}


@dataclass(frozen=True)
class LoopHooks:
    """Callbacks of a run: ``progress(fraction)`` and ``live(fraction, live_fields(...))`` while waiting for the
    horizon, ``after_start(graph)`` once the plant's clock runs (fault studies), ``on_viz_ready(values)`` once
    the viz node listens."""

    progress: Callable[[float], None] | None = None
    live: Callable[[float, dict[str, str | float]], None] | None = None
    after_start: Callable[[Graph], None] | None = None
    on_viz_ready: Callable[[StatusValues], None] | None = None


class RunResult(TypedDict, total=False):
    """What :meth:`ClosedLoop.run` returns: each node's summary by name (None if it wrote none), its outcome,
    the exit codes, the wall time from clock start to caught up, and with a recording or the lab, where."""

    codes: dict[str, int]
    wall_s: float | None
    domain_id: int
    outcomes: dict[str, NodeOutcome]
    plant: PlantSummary | None
    trigger: TriggerSummary | None
    monitor: MonitorSummary | None
    recorder: RecorderSummary | None
    viz: VizSummary | None
    bag: str
    network: dict[str, Any]
    key_file: str  # the run's key (authenticated runs)


def run_key(out: Path) -> tuple[Path, str]:
    """A new key file in ``out`` (``loop.key``, or ``loop-<run id>.key`` if that exists) and a new run id."""
    run_id = new_run_id()
    path = out / "loop.key"
    if path.exists():
        path = out / f"loop-{run_id}.key"
    generate_key(path)
    return path, run_id


class ClosedLoop:
    """One run of the loop (module docstring): :meth:`run` starts, waits and tears down."""

    START_TIMEOUT = 60.0  # wall seconds for discovery until the plant's clock runs
    CATCH_UP_TIMEOUT = 30.0  # wall seconds for trigger, monitor and recorder to process every sample

    def __init__(self, out: Path, params_file: str, options: LoopOptions, hooks: LoopHooks | None = None) -> None:
        self.out, self.params_file, self.options = Path(out), params_file, options
        self.hooks = hooks or LoopHooks()
        self.codes: dict[str, int] = {}

    def run(self, interrupts: Interrupts | None = None) -> RunResult:
        """Start, wait, tear down; with ``interrupts`` (no lab), signals after the run's end wait for its
        teardown."""
        o = self.options
        params = o.node_params()
        lab = LabLoop(o.network, self.out, o.real_time_factor,
                      placement_for(self._feedback(params), o.placement)) if o.network is not None else None
        if o.authenticate and not params.get("loop.key_file"):
            self.out.mkdir(parents=True, exist_ok=True)
            key, run_id = run_key(self.out)
            params.update({"loop.key_file": str(key.resolve()), "loop.run_id": run_id})
        graph = Graph(self.out, self.params_file, o.domain_id if o.domain_id is not None else private_domain_id(),
                      params, placement=lab)
        teardown = ExitStack()  # in reverse: nodes, watcher, lab, /dev/shm
        try:
            # the watcher (and the lab's relay) were the last users of the nodes' port files
            teardown.callback(graph.remove_stale_shm)
            if lab is not None:
                teardown.callback(lab.close)
                lab.start()
            watcher: Watcher = lab.watcher(graph.env) if lab is not None else StatusWatcher(graph.domain_id)
            teardown.callback(watcher.close)
            # the watcher's own port files (its lock file is opened by it alone) before it goes
            teardown.callback(graph.note_shm_users, {watcher.pid})
            teardown.callback(self._stop, graph)
            wall_s = self._run(graph, watcher, lab)
            if interrupts is not None:
                interrupts.closing()
        finally:
            if interrupts is not None:
                interrupts.closing()  # (after an error: a signal in the moment before this line ends it too)
            # a second Ctrl-C (or a SIGTERM after it) is taken once everything is stopped and removed: raised
            # inside the teardown it would leave the nodes running and their files behind
            with signals_deferred():
                teardown.close()
            if lab is not None:  # (a signal taken above has ended the run by now)
                lab.restore_signal_handlers()
        outcomes = {name: node.outcome() for name, node in graph.nodes.items()}
        result: RunResult = {"codes": self.codes, "wall_s": wall_s, "domain_id": graph.domain_id,
                             "outcomes": outcomes}
        result.update({name: o["summary"] for name, o in outcomes.items()})  # type: ignore[typeddict-item]
        if o.record:
            result["bag"] = str(self.out / "bag")
        if params.get("loop.key_file"):
            result["key_file"] = str(params["loop.key_file"])
        if lab is not None:
            result["network"] = lab.result()
        return result

    def _feedback(self, params: Mapping[str, Any]) -> str:
        """``trigger.feedback`` as the nodes will read it: the run's parameters, else the parameter file's."""
        if "trigger.feedback" in params:
            return str(params["trigger.feedback"])
        return load_config(self.params_file).feedback

    def _stop(self, graph: Graph) -> None:
        self.codes = graph.stop()

    def _start_nodes(self, graph: Graph, watcher: Watcher, lab: LabLoop | None) -> list[NodeProcess]:
        """viz (awaited until it listens), recorder, monitor, trigger, plant (waiting for its peers).

        The viz node goes first, so it is stopped last: it takes about 2 s to listen, and started between the
        recorder and the monitor it would put the trigger that far behind the recorder, whose match with the
        trigger's t = 0 input the start handshake does not cover."""
        o = self.options
        if o.viz is not None:
            self._start_viz(graph, watcher, dict(o.viz))
        nodes, peers = [], ["trigger", "monitor"]
        if o.record:
            recorder: dict[str, Any] = {"record.output": str(self.out / "bag"), "record.compression": o.compression,
                                        "record.profile_every": int(o.profile_every),
                                        **(lab.recorder_params() if lab is not None else {})}
            nodes.append(graph.start("recorder", **recorder))
            peers.append("recorder")
        nodes += [graph.start("monitor"), graph.start("trigger")]
        plant: dict[str, Any] = {"loop.wait_for": peers}
        nodes.append(graph.start("plant", **plant))
        return nodes

    def _start_viz(self, graph: Graph, watcher: Watcher, params: dict[str, Any]) -> None:
        """Start the viz node and wait until it listens; its named error (exit code 2) becomes a ParameterError."""
        node = graph.start("viz", **params)
        try:
            watcher.wait(lambda: number(watcher.values("pbetc/viz"), "port") > 0, self.START_TIMEOUT,
                         "the viz node to listen", (node,))
        except RuntimeError:
            errors = [line for line in node.output().splitlines() if line.startswith("viz: error:")]
            if node.proc.returncode == 2 and errors:
                raise ParameterError(errors[-1].removeprefix("viz: error: ")) from None
            raise
        if self.hooks.on_viz_ready is not None:
            self.hooks.on_viz_ready(watcher.values("pbetc/viz"))

    def _run(self, graph: Graph, watcher: Watcher, lab: LabLoop | None) -> float:
        """Start the nodes, wait for the horizon and for every node to catch up; the wall time it took."""
        nodes = self._start_nodes(graph, watcher, lab)
        plant = graph.nodes["plant"]
        watcher.wait(lambda: number(watcher.values("pbetc/plant"), "profile_messages_sent") > 0, self.START_TIMEOUT,
                     "the plant to start (discovery of trigger and monitor)", nodes)
        # every participant's /dev/shm files as the loop runs: a node that ends by itself before the stop leaves
        # a port segment behind when a peer still maps it as it exits, and the stop would not see its files
        graph.note_shm_users({n.proc.pid for n in graph.nodes.values() if n.alive()} | {watcher.pid})
        if lab is not None:
            lab.clock_started()
        if self.hooks.after_start is not None:
            self.hooks.after_start(graph)
        t0 = time.monotonic()
        first = (number(watcher.values("pbetc/plant"), "sim_time"), t0)
        self._wait_horizon(watcher, first, plant)
        if lab is not None:
            lab.loop_finished()
        sent = int(number(watcher.values("pbetc/plant"), "profile_messages_sent"))
        try:
            watcher.wait(lambda: _caught_up(graph, watcher, sent), self.CATCH_UP_TIMEOUT,
                         "the trigger and monitor to process every sample", (plant,))
        except TimeoutError as exc:
            print(f"pbetc demo: warning: {exc}", file=sys.stderr)
        return time.monotonic() - t0

    def _wait_horizon(self, watcher: Watcher, first: tuple[float, float], plant: NodeProcess) -> None:
        """Until the plant reaches the horizon: within three times its real-time duration (+ 60 s), or in lockstep,
        which runs as fast as its slowest node, for as long as the plant's clock keeps moving."""
        o = self.options
        if o.pacing != "lockstep":
            watcher.wait(lambda: self._finished(watcher, first), o.horizon / o.real_time_factor * 3 + 60.0,
                         "the plant to reach the horizon", (plant,))
            return
        def moved(t: float) -> bool:
            return self._finished(watcher, first) or number(watcher.values("pbetc/plant"), "sim_time") > t

        while not self._finished(watcher, first):
            t = number(watcher.values("pbetc/plant"), "sim_time")
            watcher.wait(functools.partial(moved, t), self.START_TIMEOUT,
                         f"the plant's clock to move on from t = {t:g} s (lockstep: the plant's log names the node "
                         "that holds it)", (plant,))

    def _finished(self, watcher: Watcher, first: tuple[float, float]) -> bool:
        v = watcher.values("pbetc/plant")
        fraction = min(1.0, number(v, "sim_time") / self.options.horizon)
        if self.hooks.progress:
            self.hooks.progress(fraction)
        if self.hooks.live:
            self.hooks.live(fraction, live_fields(watcher, self.options.horizon, first))
        return bool(v.get("finished"))


def _caught_up(graph: Graph, watcher: Watcher, sent: int) -> bool:
    """Every live node has processed (or counted as lost) every sample the plant sent."""
    tv, mv = watcher.values("pbetc/trigger"), watcher.values("pbetc/monitor")
    trigger, monitor, recorder = (graph.nodes.get(k) for k in ("trigger", "monitor", "recorder"))
    seen = number(tv, "samples") + number(tv, "lost_samples") + number(tv, "rejected")
    readings = number(watcher.values("pbetc/plant"), "measurement_messages_sent")  # output feedback: what it reads
    done = trigger is None or not trigger.alive() or seen >= (readings if readings > 0 else sent)
    if monitor is not None and monitor.alive():
        done = done and number(mv, "processed") + number(mv, "lost_samples") >= number(tv, "samples")
    if recorder is not None and recorder.alive():
        rv = watcher.values("pbetc/recorder")
        done = done and number(rv, status_key("received", ms.PROFILE.resolved())) >= sent
    return done


def run_graph(out: Path, params_file: str, options: LoopOptions, hooks: LoopHooks | None = None) -> RunResult:
    """One closed loop over DDS (:class:`ClosedLoop`); see :class:`RunResult`. SIGINT, SIGTERM and SIGHUP of
    this process end the run (KeyboardInterrupt), so the nodes, which run in their own sessions, are stopped on
    that exit path too; see :class:`Interrupts`."""
    if options.network is not None:  # the lab handles its signals itself (netlab.hosts)
        return ClosedLoop(out, params_file, options, hooks).run()
    with Interrupts() as interrupts:
        return ClosedLoop(out, params_file, options, hooks).run(interrupts)


class Interrupts:
    """SIGINT, SIGTERM and SIGHUP while a run is up (main thread only). The first raises KeyboardInterrupt,
    which ends the run and begins its teardown; later ones, and any after :meth:`closing`, are kept until the
    block ends and then delivered to the handlers in place before: SIGTERM or SIGHUP first, so the process ends
    as that signal says (exit code -15 for the default), else SIGINT (KeyboardInterrupt). So no signal can
    cut the teardown short and leave the nodes running, not even one in the moment between the first and the
    teardown's own deferral (:func:`pbetc_ros.launch.signals_deferred`)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self) -> None:
        self.got: list[int] = []
        self._raised = False
        self._previous: dict[int, Any] = {}

    def closing(self) -> None:
        """The run is over: signals from now on wait for the end of the block."""
        self._raised = True

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.got.append(signum)
        if not self._raised:
            self._raised = True
            raise KeyboardInterrupt(f"signal {signum}")

    def __enter__(self) -> Interrupts:
        if threading.current_thread() is threading.main_thread():
            # None: a handler not set from Python (rclpy's own), which could not be put back: left alone
            self._previous = {sig: signal.signal(sig, self._handle) for sig in self.SIGNALS
                              if signal.getsignal(sig) is not None}
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self.got:
            os.kill(os.getpid(), next((s for s in self.got if s != signal.SIGINT), signal.SIGINT))


def live_fields(watcher: Watcher, horizon: float, first: tuple[float, float]) -> dict[str, str | float]:
    """The demo's live line: simulation time / horizon, real-time factor achieved since ``first`` =
    (simulation time, monotonic wall time), updates, V / barrier and lost samples, from the statuses."""
    p, tv = watcher.values("pbetc/plant"), watcher.values("pbetc/trigger")
    sim = number(p, "sim_time")
    elapsed = time.monotonic() - first[1]
    V, barrier = number(tv, "V", math.nan), number(tv, "barrier", math.nan)
    return {"t": f"{sim:.1f}/{horizon:g} s",
            "rtf": f"{(sim - first[0]) / elapsed:.2f}" if elapsed > 0.5 and sim > first[0] else "-",
            "updates": int(number(tv, "updates")),
            "V/barrier": f"{V / barrier:.3g}" if math.isfinite(V) and math.isfinite(barrier) and barrier else "-",
            "lost": int(number(tv, "lost_samples"))}
