"""``trigger`` node: runs a pbetc_core trigger on the profile stream, publishes inputs only at events.

Every accepted profile sample goes to the same trigger object the simulator
uses (one sample per ``process`` call); an event publishes U_j on
``/pbetc/boundary_input`` stamped with the sample time t_j. Malformed samples
are rejected, counted and never produce an input; gaps in the sample
sequence are counted as lost. Status (V, W, m, updates, dwell) goes to
``/diagnostics`` every ``loop.telemetry_period`` wall seconds.
"""
from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

import msg_schemas as ms
from pbetc_core.lyapunov import ProfileFunctionals
from pbetc_core.simulate import dwell_statistics

from .common import profile_publishers, run_node
from .node import PbetcNode, ProfileStream
from .summaries import TriggerSummary


class TriggerNode(PbetcNode):
    def __init__(self) -> None:
        super().__init__("trigger")
        scenario = self.scenario()
        self.design = scenario.design
        self.period = scenario.sensor_period
        self.functionals = ProfileFunctionals(self.design)
        self.trigger = scenario.make_trigger()
        self.started = False
        self.epoch = time.time_ns() // 1_000_000  # a new epoch for every start of a trigger (ms since 1970)
        self.inputs_sent = 0
        self.warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.stream = ProfileStream(self.design.plant.grid.nodes, self.period, self.warn)
        self.input_pub = self.create_publisher(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                               ms.BOUNDARY_INPUT.qos_profile())
        self.create_subscription(ms.PROFILE.msg_class(), ms.PROFILE.name, self.on_profile, ms.PROFILE.qos_profile())
        self.get_logger().info(
            f"{self.trigger.name} c={self.trigger.c:g}: tau={self.design.tau:.5g} s, b*={self.design.b_star:.5g}, "
            f"sensor period {self.period:g} s")

    def on_profile(self, msg: Any) -> None:
        got = self.stream.accept(msg)
        if got is None:
            return
        t, u = got
        self.cpu.mark()
        s = self.functionals(t, u)
        if not self.started:
            self.started = True
            self.publish_input(t, self.trigger.start(s))
        elif self.trigger.process(s).event:
            self.publish_input(t, self.trigger.U)

    def publish_input(self, t: float, U: float) -> None:
        self.input_pub.publish(ms.encode_boundary_input(t, U, self.trigger.updates - 1, self.epoch))
        self.inputs_sent += 1

    def counters(self) -> TriggerSummary:
        st = self.trigger.state
        times = np.array([e[0] for e in self.trigger.events])
        started = self.started
        return {
            "node": "trigger", "cpu_s": self.cpu.seconds(), "strategy": self.trigger.name, "c": self.trigger.c,
            "sensor_period": self.period, "profile_publishers": profile_publishers(self),
            "samples": self.stream.samples, "lost_samples": self.stream.lost,
            "first_sample_t": self.stream.first_t, "last_sample_t": self.stream.last_t,
            "rejected": self.stream.rejected, "rejected_by_reason": dict(self.stream.checker.counts),
            "updates": self.trigger.updates, "boundary_input_sent": self.inputs_sent,
            "t": st.t if started else -1.0,
            "V": float(st.barrier(st.t) - st.W) if started else None,
            "W": float(st.W) if started else None, "m": float(st.m) if started else None,
            "barrier": float(st.barrier(st.t)) if started else None,
            **dwell_statistics(times),
            "event_times": times.tolist(), "inputs": [e[1] for e in self.trigger.events],
        }

    def status(self, c: Any) -> tuple[int, str, float]:
        level = ms.LEVEL_WARN if (self.stream.lost or self.stream.rejected) else ms.LEVEL_OK
        return level, f"{c['updates']} updates" if self.started else "waiting for profile", max(c["t"], 0.0)


def main(args: list[str] | None = None) -> int:
    return run_node(TriggerNode, "trigger", args)


if __name__ == "__main__":
    sys.exit(main())
