"""``plant`` node: simulates the PDE with pbetc_core and publishes the sampled profile.

Publishes ``pbetc/profile`` every sensor period and ``/clock`` (simulation time; unless
``loop.publish_clock`` is false) every ``loop.clock_period``, paced by ``loop.real_time_factor``. Applies a
boundary input from its arrival (zero-order hold) only if it is newer than the
one it holds (a newer trigger epoch, or a larger event index j in the same epoch);
older ones (reordered by the network, or from a trigger that has been replaced)
are counted as stale and ignored, a repeat of the held one (a resend) is
acknowledged again. Every applied input is acknowledged on ``pbetc/applied_input``
(stamp = the simulation time it took effect), latched like the input itself, so the
trigger and the monitor know which input is acting. The actuation delay is the
application time minus the sample time t_j the input was computed from. The
clock does not start until every peer in ``loop.wait_for`` reports that it
sees the profile publisher, so no sample is lost at start.

With ``loop.pacing: lockstep`` the clock is not the wall clock: the plant steps past a sample only
when its peers' reports on ``pbetc/progress`` allow it (:mod:`pbetc_ros.pacing`), and applies an
input exactly ``loop.lockstep_lag`` samples after the sample it was decided at (when it arrives
earlier it is queued). ``loop.real_time_factor`` is then a cap.

Every sample's frame_id says which input the plant held over the step that produced it and, in
lockstep, how far the trigger's decisions were final (:mod:`msg_schemas.frames`), so a monitor or a
bag reader pairs samples with applications and decisions from the samples themselves.
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter
from typing import Any, cast

import numpy as np
from rclpy.executors import Executor

import msg_schemas as ms
from pbetc_core.accounting import quantiles
from pbetc_core.model import PlantModel

from .common import ready_peers, require_positive, run_node, wait_until
from .node import PbetcNode
from .pacing import LockstepGate
from .sensor import MeasurementPublisher
from .summaries import InputRecord, PlantSummary


class PlantNode(PbetcNode):
    SUMMARY_KEYS = ("sim_time", "profile_messages_sent", "boundary_input_received", "boundary_input_applied",
                    "stalls", "cpu_s")

    def __init__(self) -> None:
        super().__init__("plant")
        self._declare_plant_parameters()
        scenario = self.scenario()
        self.model = PlantModel(scenario.design.plant, scenario.dt)
        self.u = np.array(scenario.u0)
        self.nodes = scenario.design.plant.grid.nodes
        self.period = scenario.sensor_period
        self.stride = scenario.stride
        self.clock_every = max(1, int(round(self.loop["clock_period"] / self.period)))
        self.clock_sent = 0
        horizon = self.loop["horizon"]
        self.last_index = int(math.floor(horizon / self.period + 1e-9)) if horizon > 0 else None
        self.U = 0.0
        # holding the zero input since t = 0, as (epoch 0, j 0): older than any trigger's input; acknowledged
        # (latched) at start, so a trigger or monitor knows what the plant holds before its first decision
        self.held = ms.BoundaryInput(0.0, 0.0, 0, 0)
        self._applied_t = 0.0  # simulation time at which the held input took effect
        self.clock_started_wall: float | None = None  # time.time() when the peers had matched
        self.n = -1
        self.done = False
        self.inputs_received = self.inputs_stale = self.inputs_repeated = 0
        self.missed_inputs = 0
        self.delays: list[float] = []
        self.input_times: list[float] = []
        self.input_log: list[InputRecord] = []
        self.peer_statuses: dict[str, dict[str, Any]] = {}
        self.peer_names = {self.peer_status(p) for p in self.peers}
        self.gate = LockstepGate.for_peers(self.period, self.peers, lag=self.loop["lockstep_lag"],
                                           window=self.loop["lockstep_window"]) if self.lockstep else None
        self.progress_rejected: Counter[str] = Counter()
        self.queued: list[ms.BoundaryInput] = []  # lockstep: inputs that act at a later sample
        self.blocked_s: dict[str, float] = {}  # lockstep: wall seconds each peer held the clock
        self._blocked: tuple[str, float] | None = None  # (peer, since) while one holds the clock
        self._next_wall = 0.0  # lockstep with a cap: the earliest wall time of the next step
        self.wall_s: float | None = None  # wall seconds from the clock's start to the horizon
        self.checker = ms.StreamChecker()
        self.warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.profile_pub = self.create_publisher(ms.PROFILE.msg_class(), ms.PROFILE.name,
                                                  self.profile_topic.qos_profile())
        self.clock_pub = self.create_publisher(ms.CLOCK.msg_class(), ms.CLOCK.name, ms.CLOCK.qos_profile()) \
            if self.publish_clock else None
        self.applied_pub = self.create_publisher(ms.APPLIED_INPUT.msg_class(), ms.APPLIED_INPUT.name,
                                                 ms.APPLIED_INPUT.qos_profile())
        self.create_subscription(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name, self.on_input,
                                 ms.BOUNDARY_INPUT.qos_profile())
        self.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, self.on_status,
                                 ms.DIAGNOSTICS.qos_profile())
        if self.lockstep:
            self.create_subscription(ms.PROGRESS.msg_class(), ms.PROGRESS.name, self.on_progress,
                                     ms.PROGRESS.qos_profile())
        self.acknowledge(0.0, self.held)
        self._profile_msg = ms.PROFILE.msg_class()()
        self._clock_msg = ms.CLOCK.msg_class()()
        self.profile_bytes = 0

    sensor: MeasurementPublisher | None = None  # output feedback: the boundary sensor (made in start)

    def _declare_plant_parameters(self) -> None:
        """The plant's own parameters (the loop's are in :data:`pbetc_ros.common.LOOP_DEFAULTS`)."""
        self.exit_at_horizon = bool(self.param(
            "loop.exit_at_horizon", False,
            "exit once the horizon is reached (default: idle until stopped, so late inputs are still counted)"))
        self.publish_clock = bool(self.param(
            "loop.publish_clock", True, "publish simulation time on /clock (global); with several loops on one "
            "domain, true on exactly one plant, so that a node using sim time sees one clock"))
        self.peers = list(self.param("loop.wait_for", ["trigger"],
                                     "nodes that must see the profile before the clock starts"))
        self.stall_threshold = float(self.param(
            "loop.stall_threshold", 0.5, "wall seconds between clock ticks beyond which the plant counts as stalled "
            "and pauses its simulation instead of catching up"))
        self.stalls = 0
        self.last_tick = 0.0
        self.input_wait = float(self.param(
            "loop.input_wait", 10.0, "wall seconds the clock waits at t = 0 for the trigger's first input before "
            "it starts open loop, with a warning"))
        require_positive(("loop.input_wait", self.input_wait))
        self.input_missing = False
        self.wait_for_input = bool(self.param(
            "loop.wait_for_input", True, "hold the clock at t = 0 until a trigger's first input has arrived, so U_0 "
            "acts from t = 0 as in the paper (false: start at once, holding U = 0)"))

    def disturbance(self, t: float, u: np.ndarray) -> np.ndarray:
        """Hook for disturbance studies: returns the profile to continue from (none by default)."""
        return u

    def on_status(self, msg: object) -> None:
        self.peer_statuses.update({k: v for k, v in ms.decode_status(msg).items() if k in self.peer_names})

    def peers_ready(self) -> bool:
        """Every peer sees the profile; monitor and recorder have also matched the input writer once a
        trigger is in the graph, the recorder the telemetry writer once a monitor is (decided on the peers'
        latest statuses)."""
        trigger_seen = self.count_publishers(ms.BOUNDARY_INPUT.name) > 0
        telemetry_seen = self.count_publishers(ms.TELEMETRY_LYAPUNOV.name) > 0
        return ready_peers(self.peer_statuses, self.peer_names, inputs=trigger_seen,
                           telemetry=telemetry_seen) >= self.peer_names

    def peers_seen(self, profile_readers: int) -> str:
        """What the start has seen of its peers: for the timeout's message, so that it says which one is missing."""
        parts = [f"{self.profile_pub.get_subscription_count()} of {profile_readers} profile readers",
                 f"{self.count_publishers(ms.BOUNDARY_INPUT.name)} input writers"]
        for name in sorted(self.peer_names):
            status = self.peer_statuses.get(name)
            if status is None:
                parts.append(f"{name}: no status")
            else:
                values = status["values"]
                parts.append(f"{name}: " + ", ".join(f"{k}={values[k]}" for k in (
                    "profile_publishers", "sensor_publishers", "input_publishers", "telemetry_publishers")
                    if k in values))
        return "; ".join(parts)

    def trigger_has_decided(self) -> bool:
        """Whether a trigger among the peers reports updates already (so it has a latched input)."""
        return any(s["values"].get("node") == "trigger" and s["values"].get("updates", 0) >= 1
                   for s in self.peer_statuses.values())

    def start(self, executor: Executor) -> None:
        timeout = self.loop["match_timeout"]
        if self.feedback == "output":
            self.sensor = MeasurementPublisher.for_plant(self)
        profile_readers = len(self.peers) - (self.sensor is not None and "trigger" in self.peers)
        wait_until(executor, lambda: self.profile_pub.get_subscription_count() >= profile_readers
                   and (self.sensor is None or self.sensor.matched(len(self.peers))) and self.peers_ready(), timeout,
                   f"subscriptions of {', '.join(self.peers)} to {ms.PROFILE.name}"
                   f"{' (output feedback: the trigger to ' + ms.MEASUREMENT.name + ')' if self.sensor else ''} (and "
                   f"of a monitor or recorder to the trigger's {ms.BOUNDARY_INPUT.name})",
                   lambda: self.peers_seen(profile_readers))
        if self.held.epoch == 0 and self.trigger_has_decided():
            # a restarted plant: the trigger's latched input is the one acting; take it before the first sample,
            # on which the trigger starts a new loop, so that it is not overtaken by that loop's U_0
            try:
                wait_until(executor, lambda: self.held.epoch > 0, self.input_wait, "the trigger's latched input")
            except TimeoutError as exc:
                self.get_logger().warning(f"{exc}: starting without it")
        self.publish_sample()  # t = 0: the sample the trigger computes U_0 from (etcla)
        if self.wait_for_input and self.held.epoch == 0 and not self.lockstep:
            # the paper's loop has U_0 acting from t = 0: the clock waits for it (a plant that runs open loop
            # until U_0 arrives starts with d = -U_0, which drains m through -rho d^2 (ggl))
            try:
                wait_until(executor, lambda: self.held.epoch > 0, self.input_wait, "the trigger's first input")
            except TimeoutError as exc:  # a trigger that hears no sample (a dead sensor link) decides nothing
                self.input_missing = True
                self.get_logger().warning(f"{exc}: starting the clock holding U = {self.U:.6g} (open loop)")
        rtf = self.loop["real_time_factor"]
        pacing = (f"lockstep (lag {self.gate.lag} samples, window {self.gate.window}), real-time factor at most "
                  f"{rtf:g}" if self.gate is not None and rtf > 0 else "lockstep (lag "
                  f"{self.gate.lag} samples, window {self.gate.window}), uncapped" if self.gate is not None
                  else f"real-time factor {rtf:g}")
        self.get_logger().info(
            f"peers {', '.join(self.peers)} matched, holding U = {self.U:.6g}; starting the clock: sensor period "
            f"{self.period:g} s, {pacing}, horizon {self.loop['horizon'] or 'unbounded'} s")
        self.wall0 = self.last_tick = self._next_wall = time.monotonic()
        self.clock_started_wall = time.time()
        # publish every due sample each tick; ticks no faster than 1 kHz keep executor overhead bounded. Lockstep
        # steps on the peers' reports: its timer is the real-time cap's, or a slow safety net when uncapped
        self.create_timer(max(self.period / rtf, 0.001) if rtf > 0 else 0.02,
                          self.advance if self.lockstep else self.tick)

    def tick(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        if now - self.last_tick > self.stall_threshold and self.n >= 0:
            # the process was stopped (SIGSTOP, a debugger) or starved: its simulated physics stood still too, so
            # the clock goes on from where it stopped instead of racing through the backlog (which would turn
            # a wall-clock network delay into a long simulated one, and the gap into a burst)
            self.wall0 += now - self.last_tick
            self.stalls += 1
            self.get_logger().warning(f"the clock stalled for {now - self.last_tick:.2f} s wall: simulation paused, "
                                      "not caught up")
        self.last_tick = now
        due = int((now - self.wall0) * self.loop["real_time_factor"] / self.period + 1e-9)
        for _ in range(min(due - self.n, 200)):
            if self.at_horizon():
                return
            self.step()

    def at_horizon(self) -> bool:
        """Stop the clock at the horizon (once); True there."""
        if self.last_index is None or self.n < self.last_index:
            return False
        if not self.done:
            self.done = True
            self.wall_s = time.monotonic() - self.wall0
            if self.gate is not None:
                self.apply_queued()
            self.get_logger().info(f"horizon reached: {self.n + 1} profile samples sent")
            self.publish_status()
            self.finished = self.exit_at_horizon
        return True

    def step(self) -> None:
        """One sensor period of the plant on the held input, then the sample."""
        for _ in range(self.stride):
            self.u = self.model.step(self.u, self.U)
        self.publish_sample()

    # -- lockstep -------------------------------------------------------------------------
    def on_progress(self, msg: Any) -> None:
        if not self.verified(ms.PROGRESS, msg):
            return
        try:
            report = ms.decode_progress(msg)
        except ms.DecodeError as err:
            self.progress_rejected[err.reason] += 1
            self.warn(f"rejected progress report: {err}")
            return
        if not self.auth.epoch_ok(self.resolved(ms.PROGRESS), report.epoch):
            return
        assert self.gate is not None
        if self.gate.report(report) and self.clock_started_wall is not None:
            self.advance()

    def newest_input(self) -> tuple[int, int]:
        """(epoch, j) of the newest input held or queued."""
        return self.queued[-1].key if self.queued else self.held.key

    def advance(self, budget: int = 100) -> None:
        """Lockstep: step while the gate and the real-time cap allow (at most ``budget`` steps per call, so the
        executor still takes the reports in between)."""
        gate = self.gate
        if gate is None or self.done or self.clock_started_wall is None:
            return
        rtf = self.loop["real_time_factor"]
        for _ in range(budget):
            self.apply_queued()
            if self.at_horizon():
                return
            now = time.monotonic()
            blocker = gate.blocker(self.n, self.newest_input())
            if blocker is not None:
                self._hold(blocker, now)
                return
            self._release(now)
            if rtf > 0:
                if now < self._next_wall:
                    return
                # never faster than the cap; after a wait, catch up at most 50 ms of the schedule
                self._next_wall = max(self._next_wall, now - 0.05) + self.period / rtf
            self.step()

    def _hold(self, peer: str, now: float) -> None:
        if self._blocked is None or self._blocked[0] != peer:
            self._release(now)
            self._blocked = (peer, now)
        elif now - self._blocked[1] > self.loop["lockstep_timeout"]:
            assert self.gate is not None
            self.gate.drop(peer)
            self.get_logger().error(
                f"lockstep: {peer} reported no progress for {now - self._blocked[1]:.1f} s: left out from now on "
                f"(the loop is no longer in lockstep with it)")
            self._release(now)

    def _release(self, now: float) -> None:
        if self._blocked is not None:
            peer, since = self._blocked
            self.blocked_s[peer] = self.blocked_s.get(peer, 0.0) + now - since
            self._blocked = None

    def apply_queued(self) -> None:
        """Apply the queued inputs whose sample has come (lockstep)."""
        assert self.gate is not None
        while self.queued and self.gate.due(self.queued[0].t, self.queued[0].j) <= self.n:
            self.apply(self.queued.pop(0))

    def publish_sample(self) -> None:
        self.cpu.mark()
        self.n += 1
        t = self.n * self.period
        self.u = self.disturbance(t, self.u)
        final = self.gate.final() if self.gate is not None else None
        fields = ms.format_profile_fields(self.held.key, None if final is None else (int(round(final[0] * 1e9)),
                                                                                       final[1]))
        msg = ms.encode_profile(t, self.u, self._profile_msg, fields)
        self.profile_pub.publish(self.signed(ms.PROFILE, msg))
        self.profile_bytes += len(msg.data)
        if self.sensor is not None:
            self.sensor.publish(self.n, t, self.u, self.held.key, self._applied_t)
        if self.clock_pub is not None and self.n % self.clock_every == 0:
            self._clock_msg.clock = msg.header.stamp
            self.clock_pub.publish(self._clock_msg)
            self.clock_sent += 1

    @property
    def sim_time(self) -> float:
        return max(self.n, 0) * self.period

    def on_input(self, msg: object) -> None:
        if not self.verified(ms.BOUNDARY_INPUT, msg):
            return
        try:
            got = ms.decode_boundary_input(msg)
        except ms.DecodeError as err:
            self.checker.reject(err)
            self.warn(f"rejected boundary input: {err}")
            return
        if not self.auth.epoch_ok(self.resolved(ms.BOUNDARY_INPUT), got.epoch):
            return
        self.inputs_received += 1
        record: InputRecord = {"epoch": got.epoch, "j": got.j, "t_j": got.t, "U": got.U,
                               "received_wall": time.time(), "applied_t": None, "outcome": "applied"}
        held = self.held
        if got.key == held.key:
            self.inputs_repeated += 1  # a resend: the first acknowledgement may have been lost
            record["outcome"] = "repeat"
            self.acknowledge(self._applied_t, got)
        elif got.key < held.key:
            self.inputs_stale += 1
            record["outcome"] = "stale"
            self.warn(f"ignored a stale boundary input (epoch {got.epoch}, j {got.j}): holding "
                      f"(epoch {held.epoch}, j {held.j})")
        elif self.gate is not None and self.queued and got.key <= self.queued[-1].key:
            self.inputs_repeated += 1  # a resend of an input queued for a later sample
            record["outcome"] = "repeat"
        elif self.gate is not None and self.gate.due(got.t, got.j) > self.n:
            self.queued.append(got)
            record["outcome"] = "queued"
        self.input_log.append(record)
        if record["outcome"] == "applied":
            self.apply(got)
        if self.gate is not None:
            self.advance()

    def apply(self, got: ms.BoundaryInput) -> None:
        """The input acts from the current sample on; acknowledged (latched)."""
        held = self.held
        if got.epoch == held.epoch:
            self.missed_inputs += max(0, got.j - held.j - 1)
        self.held, self.U, self._applied_t = got, got.U, self.sim_time
        record = next((r for r in reversed(self.input_log) if (r["epoch"], r["j"]) == got.key
                       and r["outcome"] in ("applied", "queued")), None)
        if record is not None:
            record["applied_t"], record["outcome"] = self._applied_t, "applied"
        self.delays.append(self._applied_t - got.t)
        self.input_times.append(got.t)
        self.acknowledge(self._applied_t, got)

    def acknowledge(self, applied_t: float, inp: ms.BoundaryInput) -> None:
        """Publish which input acts since when (latched, so late joiners learn it at once)."""
        self.applied_pub.publish(self.signed(ms.APPLIED_INPUT, ms.encode_boundary_input(applied_t, inp.U, inp.j,
                                                                                        inp.epoch)))

    def counters(self) -> PlantSummary:
        delay = quantiles(self.delays)
        out: PlantSummary = {
            "node": "plant", "cpu_s": self.cpu.seconds(), "sensor_period": self.period,
            "real_time_factor": self.loop["real_time_factor"], "horizon_s": self.loop["horizon"],
            "profile_messages_sent": self.n + 1, "profile_bytes_sent": self.profile_bytes,
            "clock_messages_sent": self.clock_sent, "boundary_input_received": self.inputs_received,
            "boundary_input_applied": len(self.delays), "boundary_input_stale": self.inputs_stale,
            "boundary_input_repeated": self.inputs_repeated,
            "boundary_input_missed": self.missed_inputs, "boundary_input_rejected": dict(self.checker.counts),
            "held_epoch": self.held.epoch, "held_j": self.held.j, "held_U": self.U, "held_since_t": self._applied_t,
            "actuation_delay_p50_s": delay["p50"], "actuation_delay_p99_s": delay["p99"],
            "actuation_delay_max_s": delay["max"], "finished": self.done, "sim_time": self.sim_time,
            "input_times": list(self.input_times), "inputs": list(self.input_log),
            "clock_started_wall": self.clock_started_wall, "stalls": self.stalls,
            "started_without_input": self.input_missing,
            "pacing": self.loop["pacing"], "lockstep_lag": self.gate.lag if self.gate is not None else None,
            "wall_s": self.wall_s,
            "reached_real_time_factor": (self.sim_time / self.wall_s) if self.wall_s else None,
            "blocked_s": dict(self.blocked_s), "dropped_peers": sorted(self.gate.dropped) if self.gate else [],
            "progress_rejected": dict(self.progress_rejected), **self.auth.summary(),
        }
        if self.sensor is not None:  # output feedback: what the boundary sensor sent
            extra = cast(dict[str, Any], out)
            extra["measurement_period"], extra["measurement_messages_sent"] = self.sensor.period, self.sensor.sent
        return out

    def status(self, c: Any) -> tuple[int, str, float]:
        level = ms.LEVEL_WARN if self.checker.rejected else ms.LEVEL_OK
        if self.gate is not None and self.gate.dropped:
            return ms.LEVEL_ERROR, f"lockstep: left out {', '.join(sorted(self.gate.dropped))} (no report within " \
                f"{self.loop['lockstep_timeout']:g} s)", self.sim_time
        if self._blocked is not None and not self.done and time.monotonic() - self._blocked[1] > 1.0:
            return ms.LEVEL_WARN, f"lockstep: waiting for {self._blocked[0]} for " \
                f"{time.monotonic() - self._blocked[1]:.1f} s", self.sim_time
        return level, "finished" if self.done else ("running" if self.n >= 0 else "waiting for peers"), self.sim_time


def main(args: list[str] | None = None) -> int:
    return run_node(PlantNode, "plant", args)


if __name__ == "__main__":
    sys.exit(main())
