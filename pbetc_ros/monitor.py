"""``monitor`` node: recomputes V, W and the update count from the profile and input streams.

Uses the same pbetc_core code as the trigger (ProfileFunctionals and
PerformanceTracker with the one m-integration rule), with the events taken from
``/pbetc/boundary_input``. A profile sample is processed once the trigger's
status shows it has handled that sample and every input up to it has arrived,
so inputs and samples pair up whatever order DDS delivers the two topics in.
Cross-checks V and W against the trigger's status, WARNs when V exceeds the
barrier (for every variant: the robust one tolerates W < 0 in its trigger, but whether
V stayed below the barrier is still the truth to report), logs (rate-limited) and
publishes its own status on /diagnostics.
"""
from __future__ import annotations

import math
import sys
from collections import deque
from typing import Any

import numpy as np

import msg_schemas as ms
from pbetc_core.lyapunov import PerformanceTracker, ProfileFunctionals, Samples
from pbetc_core.simulate import dwell_statistics

from .common import profile_publishers, run_node
from .node import PbetcNode, ProfileStream
from .summaries import MonitorSummary
from .telemetry import TelemetryPublisher, telemetry_rate


class MonitorNode(PbetcNode):
    def __init__(self) -> None:
        super().__init__("monitor")
        self.trigger_status = "pbetc/" + self.param("loop.trigger_name", "trigger",
                                                    "node name of the trigger to follow")
        self.log_period = self.param("loop.log_period", 2.0, "wall seconds between console lines")
        scenario = self.scenario()
        self.design = scenario.design
        self.period = scenario.sensor_period
        self.functionals = ProfileFunctionals(self.design)
        self.tracker = PerformanceTracker(self.design, scenario.c, scenario.strategy.robust)
        self.state = self.tracker.state
        self.pending: deque[Samples] = deque()
        self.inputs: dict[int, tuple[float, float]] = {}
        self.input_by_stamp: dict[int, float] = {}  # t_j in ns -> U_j
        self.inputs_complete = 0  # inputs 0..inputs_complete-1 have all arrived
        self.confirmed_t = -math.inf
        self.trigger_reported: dict[float, tuple[float, float]] = {}
        self.processed = 0
        self.max_rel_V = self.max_rel_W = 0.0
        self.max_input_diff = 0.0
        self.compared = 0
        self.barrier_violations = 0
        self.V = self.W = float("nan")
        self.input_checker = ms.StreamChecker()
        self.warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.stream = ProfileStream(self.design.plant.grid.nodes, self.period, self.warn)
        self.info = ms.RateLimitedWarner(lambda text: self.get_logger().info(text), self.log_period)
        self.create_subscription(ms.PROFILE.msg_class(), ms.PROFILE.name, self.on_profile, ms.PROFILE.qos_profile())
        self.create_subscription(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name, self.on_input,
                                 ms.BOUNDARY_INPUT.qos_profile())
        self.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, self.on_status,
                                 ms.DIAGNOSTICS.qos_profile())
        # plottable telemetry (pbetc_ros/telemetry.py)
        rate = telemetry_rate(self.param("telemetry.rate", 20.0, "Hz of simulation time of the pbetc/telemetry/* "
                                         "topics (0: off; at most half the sensor rate)"), self.period)
        self.telemetry = TelemetryPublisher(self, rate, self.design.plant.grid.x)

    @staticmethod
    def _key(t: float) -> int:
        return int(round(t * 1e9))

    def on_profile(self, msg: Any) -> None:
        got = self.stream.accept(msg)
        if got is None:
            return
        t, u = got
        self.cpu.mark()
        self.pending.append(self.functionals(t, u))
        self.telemetry.on_profile(t, u)
        self.drain()

    def on_input(self, msg: Any) -> None:
        got = self.input_checker.accept(ms.decode_boundary_input, msg)
        if got is None:
            self.warn(f"rejected boundary input: {self.input_checker.last_error}")
            return
        t_j, U, j = got
        self.inputs[j] = (t_j, U)
        self.input_by_stamp[self._key(t_j)] = U
        while self.inputs_complete in self.inputs:
            self.inputs_complete += 1
        self.drain()

    def on_status(self, msg: Any) -> None:
        status = ms.decode_status(msg).get(self.trigger_status)
        if status is None:
            return
        v = status["values"]
        t = float(v.get("t", -1.0))
        if t < 0:
            return
        if self.inputs_complete >= int(v.get("updates", 0)):  # every input up to that status has arrived
            self.confirmed_t = max(self.confirmed_t, t)
        self.trigger_reported[self._key(t)] = (float(v["V"]), float(v["W"]))
        self.telemetry.on_trigger_status(v)
        self.drain()

    def drain(self) -> None:
        """Process every buffered sample whose events are known (see the module docstring)."""
        st = self.state
        while self.pending and self.pending[0].t[0] <= self.confirmed_t + 1e-12:
            s = self.pending.popleft()
            t = float(s.t[0])
            key = self._key(t)
            sent = self.input_by_stamp.get(key)
            self.V, self.W, _ = self.tracker.observe(s, sent is not None)
            if sent is not None:
                self.max_input_diff = max(self.max_input_diff, abs(sent - st.U))
            self.processed += 1
            self.telemetry.on_sample(t, self.V, self.W, self.tracker)
            if self.tracker.barrier_violated():
                self.barrier_violations += 1
                self.warn(f"V = {self.V:.6g} exceeds the barrier {float(st.barrier(t)):.6g} at t = {t:.4f} s")
            reported = self.trigger_reported.pop(key, None)
            if len(self.trigger_reported) > 256:  # statuses for samples that never arrived
                self.trigger_reported = {k: v for k, v in self.trigger_reported.items() if k > key}
            if reported is not None:
                Vt, Wt = reported
                scale = max(abs(self.V), 1e-300)
                self.max_rel_V = max(self.max_rel_V, abs(Vt - self.V) / scale)
                self.max_rel_W = max(self.max_rel_W, abs(Wt - self.W) / scale)
                self.compared += 1
            self.info(f"t={t:.3f} s V={self.V:.6g} W={self.W:.6g} updates={len(self.tracker.event_times)}")

    def counters(self) -> MonitorSummary:
        times = np.asarray(self.tracker.event_times)
        return {
            "node": "monitor", "cpu_s": self.cpu.seconds(), "processed": self.processed, "pending": len(self.pending),
            "lost_samples": self.stream.lost, "rejected": self.stream.rejected + self.input_checker.rejected,
            "updates": len(self.tracker.event_times), "boundary_input_received": len(self.inputs),
            "V": self.V if self.processed else None, "W": self.W if self.processed else None,
            "t": float(self.state.t) if self.processed else -1.0,
            **dwell_statistics(times),
            "barrier_violations": self.barrier_violations, "barrier_respected": self.barrier_violations == 0,
            "crosscheck_compared": self.compared, "crosscheck_max_rel_V": self.max_rel_V,
            "crosscheck_max_rel_W": self.max_rel_W, "max_input_difference": self.max_input_diff,
            "profile_publishers": profile_publishers(self),
            "telemetry_rate_hz": self.telemetry.rate, "telemetry_sent": dict(self.telemetry.sent),
            "event_times": times.tolist(),
        }

    def status(self, c: Any) -> tuple[int, str, float]:
        level = ms.LEVEL_WARN if (self.barrier_violations or self.stream.lost) else ms.LEVEL_OK
        return level, "barrier violated" if self.barrier_violations else "ok", max(c["t"], 0.0)


def main(args: list[str] | None = None) -> int:
    return run_node(MonitorNode, "monitor", args)


if __name__ == "__main__":
    sys.exit(main())
