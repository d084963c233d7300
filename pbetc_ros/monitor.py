"""``monitor`` node: recomputes V, W and m from the profile stream and the inputs the plant applied.

The truth about the loop is the profile (what the plant did) and the plant's acknowledgements on
``pbetc/applied_input`` (which input acted, from when). This node feeds them, the decisions on
``pbetc/boundary_input`` and the plant's and trigger's statuses to one
:class:`pbetc_core.accounting.LoopAccounting`, which pairs them up whatever order DDS delivers
them in, integrates m with the applied inputs (the arithmetic of the trigger's
:class:`pbetc_core.actuation.ActuatedTrigger`), cross-checks the trigger's V and W, judges the
barrier per trigger epoch and counts actuation delays, outages and open-loop time (its module
docstring has the definitions; ``pbetc analyze`` applies the same class to a bag).

What is this node's own: the wall clock (no trigger status for ``loop.trigger_timeout`` seconds:
the trigger is lost, the plant silent for ``loop.silence_timeout`` makes the status STALE), the
console lines, the rate-limited warnings and the telemetry topics (:mod:`pbetc_ros.telemetry`).
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

import msg_schemas as ms
from pbetc_core.accounting import LoopAccounting, Processed
from pbetc_core.lyapunov import ProfileFunctionals

from .common import feedback_parameter, input_publishers, profile_publishers, require_positive, run_node
from .node import DEAF_AFTER_S, PbetcNode, ProfileStream
from .summaries import MonitorSummary, plant_confirmation, trigger_report
from .telemetry import TelemetryPublisher, telemetry_rate


class MonitorNode(PbetcNode):
    SUMMARY_KEYS = ("t", "updates", "barrier_violations", "lost_samples", "cpu_s")

    def __init__(self) -> None:
        super().__init__("monitor")
        self.trigger_name = str(self.param("loop.trigger_name", "trigger",
                                           "node name of the trigger to follow (same namespace)"))
        self.plant_name = str(self.param("loop.plant_name", "plant",
                                         "node name of the plant to follow (same namespace)"))
        self.trigger_status, self.plant_status = self.peer_status(self.trigger_name), self.peer_status(self.plant_name)
        self.log_period = self.param("loop.log_period", 2.0, "wall seconds between console lines")
        self.silence_timeout = float(self.param(
            "loop.silence_timeout", 1.0, "wall seconds without a profile sample before the plant counts as silent"))
        self.trigger_timeout = float(self.param(
            "loop.trigger_timeout", 2.0, "wall seconds without a trigger status before the trigger counts as gone"))
        require_positive(("loop.silence_timeout", self.silence_timeout), ("loop.trigger_timeout", self.trigger_timeout))
        scenario = self.scenario()
        self.design = scenario.design
        self.period = scenario.sensor_period
        self.functionals = ProfileFunctionals(self.design)
        self.acc = LoopAccounting(self.design, scenario.c, scenario.strategy.robust, self.period)
        self.trigger_seen_wall: float | None = None
        # time.monotonic() since which an input the plant acknowledged has not arrived here and no input has
        # arrived at all (None: every acknowledged input arrived, or inputs arrive)
        self._unheard_since: float | None = None
        self.rejected_inputs = 0
        self._late_starts = 0
        # one rate limit per condition, so one kind of warning never hides another (a lambda each: rclpy's logger
        # keys its severity by call site, and the warner's own call would be one site for every severity)
        self.warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.warn_m = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.warn_barrier = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.stream = ProfileStream(self.design.plant.grid.nodes, self.period, self.warn)
        self.info = ms.RateLimitedWarner(lambda text: self.get_logger().info(text), self.log_period)
        self.create_subscription(ms.PROFILE.msg_class(), ms.PROFILE.name, self.on_profile,
                                 self.profile_topic.qos_profile())
        # a deep reader history: the monitor needs every decision and every application, and a busy
        # monitor must not have one replaced in its queue by the next before it took it
        self.input_sub = self.create_subscription(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                                  self.on_input, ms.BOUNDARY_INPUT.qos_profile(depth=1000))
        self.create_subscription(ms.APPLIED_INPUT.msg_class(), ms.APPLIED_INPUT.name, self.on_applied,
                                 ms.APPLIED_INPUT.qos_profile(depth=1000))
        self.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, self.on_status,
                                 ms.DIAGNOSTICS.qos_profile())
        self._reported_t = -math.inf
        # samples are processed in batches (per-call costs), at the latest every 20 ms wall; in lockstep within
        # a quarter of the window the plant lets the monitor fall behind
        self.batch = max(1, min(25, int(self.loop["lockstep_window"]) // 4)) if self.lockstep else 25
        self.create_timer(0.02, self.drain)
        rate = telemetry_rate(self.param("telemetry.rate", 20.0, "Hz of simulation time of the pbetc/telemetry/* "
                                         "topics (0: off; at most half the sensor rate)"), self.period)
        self.telemetry = TelemetryPublisher(self, rate, self.design.plant.grid.x)

    # -- intake -----------------------------------------------------------------------------------
    def on_profile(self, msg: object) -> None:
        if not self.verified(ms.PROFILE, msg):
            return
        restarts = self.stream.restarts
        got = self.stream.accept(msg)
        if self.stream.restarts != restarts:  # a restarted plant: a new loop from its t = 0
            self.get_logger().warning("the plant's time started again from 0: it was restarted")
            self.acc.restart()
        if got is None:
            return
        t, u = got
        self.cpu.mark()
        self.acc.add_samples(self.functionals(t, u))
        self._confirmations(t, msg)
        self.telemetry.on_profile(t, u)
        if self.acc.pending() >= self.batch:
            self.drain()

    def _confirmations(self, t: float, msg: Any) -> None:
        """What the sample's frame says (:mod:`msg_schemas.frames`): the input held over its step (every earlier
        application is final) and, in lockstep, how far the trigger's decisions are final."""
        try:
            fields = ms.parse_profile_fields(ms.split_frame(msg.header.frame_id)[1])
        except ms.DecodeError as err:
            self.warn(f"profile sample at t = {t:.4f} s: {err}")
            return
        if fields.held is not None:
            self.acc.plant_status(t, fields.held)
        if fields.final is not None:
            self.trigger_seen_wall = time.monotonic()
            self.acc.trigger_progress(fields.final[0] / 1e9, fields.final[1])

    def _decode(self, topic: ms.Topic, msg: object) -> ms.BoundaryInput | None:
        if not self.verified(topic, msg):
            return None
        try:
            got = ms.decode_boundary_input(msg)
        except ms.DecodeError as err:
            self.rejected_inputs += 1
            self.warn(f"rejected boundary input or acknowledgement: {err}")
            return None
        return got if self.auth.epoch_ok(self.resolved(topic), got.epoch) else None

    def on_input(self, msg: object) -> None:
        self._unheard_since = None  # an input arrived (accepted or not): this reader hears the trigger
        got = self._decode(ms.BOUNDARY_INPUT, msg)
        if got is not None:
            self.acc.decision(got.epoch, got.j, got.t)
            self.drain()

    def on_applied(self, msg: object) -> None:
        got = self._decode(ms.APPLIED_INPUT, msg)
        if got is not None:
            # epoch 0: the plant's own hold before any trigger's input (an open-loop start), no input to hear
            if got.epoch > 0 and (got.epoch, got.j) not in self.acc.decisions and self._unheard_since is None:
                self._unheard_since = time.monotonic()
            self.acc.acknowledgement(got.epoch, got.j, got.t, got.U)
            self.drain()

    def on_status(self, msg: object) -> None:
        statuses = ms.decode_status(msg)
        plant = statuses.get(self.plant_status)
        confirmed = plant_confirmation(plant["values"]) if plant is not None else None
        if confirmed is not None:
            self.acc.plant_status(*confirmed)
        trig = statuses.get(self.trigger_status)
        if trig is not None:
            self.trigger_seen_wall = time.monotonic()
            self.acc.trigger_status(trigger_report(trig["values"]))
            self.telemetry.on_trigger_status(trig["values"])
        self.drain()

    # -- processing -------------------------------------------------------------------------------
    def _trigger_gone(self) -> bool:
        return self.trigger_seen_wall is not None and time.monotonic() - self.trigger_seen_wall > self.trigger_timeout

    def drain(self) -> None:
        """Process what the accounting can (module docstring); say so when the trigger is lost."""
        gone = self._trigger_gone()
        processed = self.acc.drain(trigger_lost=gone)
        if processed is not None:
            self._report(processed)
            self._report_progress()
        if gone and self.acc.trigger_lost():
            self.get_logger().warning(f"no status from the trigger for {self.trigger_timeout:g} s: open loop, the "
                                      f"plant holds U = {self.acc.held_U:.6g}")
        if self.acc.late_starts != self._late_starts:
            self._late_starts = self.acc.late_starts
            self.get_logger().warning("a new trigger's barrier start came after its sample was processed: its "
                                      "barrier is judged from the next sample on")

    def _report_progress(self) -> None:
        """Lockstep: the last sample processed, when caught up or a quarter of the plant's window further on."""
        t = self.acc.last_t
        if self.lockstep and t > self._reported_t and (
                not self.acc.pending() or t >= self._reported_t + self.loop["lockstep_window"] * self.period / 4):
            self._reported_t = t
            self.report_progress(t)

    def _report(self, p: Processed) -> None:
        """Console lines, warnings and telemetry for samples just processed."""
        for kind, t in p.starts:
            if kind == "seed":
                self.get_logger().info(f"joined a running loop: m and the barrier seeded from the trigger at "
                                       f"t = {t:.4f} s")
            elif kind == "reanchor":
                self.get_logger().info(f"an update acknowledged at t = {t:.4f} s found m <= 0 or V above the barrier: "
                                       "the barrier starts again there (pbetc_core.actuation, recovery)")
            elif self.acc.barriers > 1:
                self.get_logger().info(f"a new trigger (epoch {p.epoch}) starts a new barrier at t = {t:.4f} s")
        bad_m = np.flatnonzero(~(p.m > 0))
        if bad_m.size:  # Lemma 1, R3: with an actuation delay the -rho d^2 term can drain m
            i = int(bad_m[0])
            self.warn_m(f"m = {p.m[i]:.3g} <= 0 at t = {p.t[i]:.4f} s: V is not a Lyapunov function there (R3 fails)")
        above = np.flatnonzero(self.acc.state.above_barrier(p.t, p.W))
        if above.size:
            i = int(above[0])
            self.warn_barrier(f"V = {p.V[i]:.6g} exceeds the barrier {p.barrier[i]:.6g} at t = {p.t[i]:.4f} s")
        for i, t in enumerate(p.t):
            if self.telemetry.sample_due(float(t)):
                decided = [t_j for t_j in self.acc.decisions.values() if t_j <= t]
                self.telemetry.publish_sample(float(t), float(p.V[i]), float(p.barrier[i]), float(p.W[i]),
                                              float(p.U[i]), len(decided), max(decided, default=float(t)))
        self.info(f"t={p.t[-1]:.3f} s V={p.V[-1]:.6g} W={p.W[-1]:.6g} updates={len(self.acc.decisions)}")

    # -- reporting --------------------------------------------------------------------------------
    def counters(self) -> MonitorSummary:
        return {
            **self.acc.summary(),
            "node": "monitor", "cpu_s": self.cpu.seconds(),
            "lost_samples": self.stream.lost, "gaps": self.stream.gaps, "longest_gap_s": self.stream.longest_gap,
            "rejected": self.stream.rejected + self.rejected_inputs,
            "input_publishers": input_publishers(self.input_sub), "profile_publishers": profile_publishers(self),
            "telemetry_rate_hz": self.telemetry.rate, "telemetry_sent": dict(self.telemetry.sent),
            **self.auth.summary(),
        }

    def _deaf_to_inputs(self, c: Mapping[str, Any]) -> str | None:
        """The plant acknowledged an input that did not arrive here, no input has arrived since for DEAF_AFTER_S,
        and a trigger publishes pbetc/boundary_input: the text saying so (logged once), else None."""
        since = self._unheard_since
        if since is None or c["input_publishers"] < 1 or time.monotonic() - since < DEAF_AFTER_S:
            return None
        return self.warn_once("deaf to inputs", (
            f"the plant acknowledged an input that did not arrive here, and no input came from the trigger on "
            f"pbetc/boundary_input in the {DEAF_AFTER_S:g} s since: this reader may be deaf to it (started again "
            "after a crash, Fast DDS can do that: eProsima/Fast-DDS#5053, seen over UDPv4 too)"))

    def status(self, c: Mapping[str, Any]) -> tuple[int, str, float]:
        t = max(c["t"], 0.0)
        deaf = self.deaf(self.stream.samples, c["profile_publishers"])
        if deaf:
            return ms.LEVEL_WARN, deaf, t
        if self.stream.samples and self.stream.silent_for() > self.silence_timeout:
            return ms.LEVEL_STALE, f"no profile sample for {self.stream.silent_for():.1f} s (plant silent)", t
        if self._trigger_gone():
            return ms.LEVEL_WARN, "no trigger: open loop", t
        level = ms.LEVEL_WARN if (c["barrier_violations"] or self.stream.lost) else ms.LEVEL_OK
        text = "barrier violated" if c["barrier_violations"] else "ok"
        unheard = self._deaf_to_inputs(c)
        if unheard:
            return ms.LEVEL_WARN, unheard if text == "ok" else f"{text}; {unheard}", t
        return level, text, t


def make_monitor() -> MonitorNode:
    """The monitor node its parameters ask for: state feedback, or output feedback (:mod:`.output_monitor`)."""
    if feedback_parameter("monitor") == "output":
        from .output_monitor import OutputMonitorNode

        return OutputMonitorNode()
    return MonitorNode()


def main(args: list[str] | None = None) -> int:
    return run_node(make_monitor, "monitor", args)


if __name__ == "__main__":
    sys.exit(main())
