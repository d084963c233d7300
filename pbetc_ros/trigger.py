"""``trigger`` node: runs a pbetc_core trigger on the profile stream, publishes inputs only at events.

Every accepted profile sample goes to the same trigger object the simulator uses, wrapped in
:class:`pbetc_core.actuation.ActuatedTrigger`: an event publishes U_j on ``pbetc/boundary_input``
(stamp t_j, event index j, this process's epoch), and the update counts as acting only once the
plant acknowledges it on ``pbetc/applied_input``; meanwhile m and Gamma use the input the plant
holds, no second event is decided, and the input is resent every ``loop.resend_timeout`` wall
seconds until it is acknowledged. Gaps in the sample stream follow the per-family rules of
:mod:`pbetc_core.actuation` (covered by the bound (ineq), or one forced update). Malformed samples
are rejected, counted and never produce an input.

Every start of the process is a new epoch: U_0 from the newest sample when it starts its loop, and a
fresh performance barrier (asf) from the V where U_0 acted (the plant's acknowledgement says where;
:mod:`pbetc_core.actuation`); the input the plant already holds, from a previous
trigger, is learned from the latched acknowledgement first, and the samples that arrived while it
waited for that are history: U_0 from the oldest of them would act only when it reaches the plant,
seconds of simulation later at a high real-time factor, while the plant drifted on the old input.
A plant that falls silent for ``loop.silence_timeout`` wall seconds makes
the status STALE; a plant whose time starts again from the beginning (it was restarted) restarts the
loop (a new barrier, j continuing in the same epoch). An acknowledgement from a newer epoch means
another trigger has replaced this one: it stops deciding and says so.
"""
from __future__ import annotations

import sys
import time
from typing import Any, TypedDict

import numpy as np

import msg_schemas as ms
from pbetc_core.actuation import ActuatedTrigger, Decision, GapStats
from pbetc_core.lyapunov import ProfileFunctionals
from pbetc_core.simulate import dwell_statistics

from .common import feedback_parameter, profile_publishers, require_positive, run_node
from .node import PbetcNode, ProfileStream
from .pacing import next_decision
from .summaries import SendRecord, TriggerSummary


class _Settled(TypedDict):
    t: float
    V: float | None
    W: float | None
    m: float | None
    barrier: float | None


class TriggerNode(PbetcNode):
    SUMMARY_KEYS = ("samples", "lost_samples", "rejected", "updates", "resends", "cpu_s")

    def __init__(self) -> None:
        super().__init__("trigger")
        self.resend_timeout = float(self.param(
            "loop.resend_timeout", 0.25, "wall seconds without an acknowledgement before an input is resent "
            "(default: 5x the round trip of the lab's 50 ms delay cell)"))
        self.silence_timeout = float(self.param(
            "loop.silence_timeout", 1.0, "wall seconds without a profile sample before the plant counts as silent"))
        self.ack_wait = float(self.param(
            "loop.ack_wait", 2.0, "wall seconds to wait for the plant's (latched) acknowledgement before the first "
            "decision; after it the trigger assumes the plant holds U = 0"))
        self.lag_warning = float(self.param(
            "loop.lag_warning", 0.25, "wall seconds behind the plant's publication beyond which the trigger warns"))
        require_positive(("loop.resend_timeout", self.resend_timeout), ("loop.silence_timeout", self.silence_timeout),
                         ("loop.ack_wait", self.ack_wait), ("loop.lag_warning", self.lag_warning))
        self.backlog_s = self.backlog_max_s = 0.0  # wall seconds behind the plant (_note_backlog)
        self._schedule0: float | None = None
        self.lag_warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 5.0)
        # the newest sample before the plant's acknowledgement was heard (the loop starts there), and how many came
        self.waiting: Any = None  # Samples (state feedback) or a reading (output feedback)
        self.waited = 0
        self.waited_before_loop = 0  # how many the latest loop's start was the newest of
        self.first_sample_wall: float | None = None
        self.scenario_ = scenario = self.scenario()
        self.design = scenario.design
        self.period = scenario.sensor_period
        self.functionals = ProfileFunctionals(self.design)
        self.epoch = time.time_ns() // 1_000_000  # a new epoch for every start of a trigger (ms since 1970)
        self.act: ActuatedTrigger | None = None
        self.j_offset = 0  # event indices already used in this epoch by loops before a plant restart
        self.plant_holds: ms.BoundaryInput | None = None  # the latest acknowledgement seen, any epoch
        self.superseded_by: int | None = None
        self.plant_restarts = 0
        self.resends = 0
        self.sends: list[SendRecord] = []
        self.last_send_wall = 0.0
        self.events_all: list[tuple[float, float]] = []  # (t_j, U_j) over every loop of this process
        self.warn = ms.RateLimitedWarner(lambda text: self.get_logger().warning(text), 2.0)
        self.stream = ProfileStream(self.design.plant.grid.nodes, self.period, self.warn)
        self.input_pub = self.create_publisher(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                               ms.BOUNDARY_INPUT.qos_profile())
        self.subscribe_samples()
        self.create_subscription(ms.APPLIED_INPUT.msg_class(), ms.APPLIED_INPUT.name, self.on_applied,
                                 ms.APPLIED_INPUT.qos_profile())
        self.create_timer(min(self.resend_timeout / 4, 0.05), self.check_resend)
        self.get_logger().info(
            f"{scenario.strategy} c={scenario.c:g}: tau={self.design.tau:.5g} s, b*={self.design.b_star:.5g}, "
            f"sensor period {self.period:g} s, epoch {self.epoch}")

    # -- samples --------------------------------------------------------------------------
    def subscribe_samples(self) -> None:
        """The stream the trigger decides on: the profile (output feedback: the measurement, output_trigger.py)."""
        self.create_subscription(ms.PROFILE.msg_class(), ms.PROFILE.name, self.on_profile,
                                 self.profile_topic.qos_profile())

    def on_profile(self, msg: object) -> None:
        if not self.verified(ms.PROFILE, msg):
            return
        got = self.accept(msg)
        if got is not None:
            t, u = got
            self.on_sample(self.functionals(t, u))

    def accept(self, msg: object) -> Any:
        """The decoded sample, or None (rejected, counted); a restarted plant restarts the loop."""
        restarts = self.stream.restarts
        got = self.stream.accept(msg)
        if self.stream.restarts != restarts:
            self.plant_restarts += 1
            self.get_logger().warning("the plant's time started again from 0: it was restarted; starting a new "
                                      "loop (new barrier, event indices continue)")
            self.j_offset += self.act.updates if self.act else 0
            self.act, self._schedule0 = None, None
        if got is not None:
            self._note_backlog(got[0])
            self.cpu.mark()
        return got

    def on_sample(self, s: Any) -> None:
        """One accepted sample: wait for the plant's acknowledgement, start the loop, or let the trigger decide."""
        if self.superseded_by is not None:
            return
        if self.act is None:
            self.waiting, self.waited = s, self.waited + 1
            if self.plant_holds is None:  # what does the plant hold? its latched acknowledgement will say
                self.first_sample_wall = self.first_sample_wall or time.monotonic()
                self._start_if_ack_overdue()
            else:
                self._start_loop()
            return
        self._step(s, self.stream.last_gap)
        self.publish_progress()

    def _note_backlog(self, t: float) -> None:
        """How far behind the plant's real-time schedule this trigger processes sample ``t``: wall seconds since
        the sample was due, t / rtf after the plant's clock started (estimated from the earliest arrival relative
        to that schedule), and that in samples. Behind is not gone: the status keeps coming (published from here
        when its timer is late) and says so, WARN beyond ``loop.lag_warning``. Real-time pacing only."""
        rtf = float(self.loop["real_time_factor"])
        if self.lockstep or not rtf > 0:
            return
        now = time.monotonic()
        offset = now - t / rtf
        self._schedule0 = offset if self._schedule0 is None else min(self._schedule0, offset)
        self.backlog_s = offset - self._schedule0
        self.backlog_max_s = max(self.backlog_max_s, self.backlog_s)
        if self.backlog_s > self.lag_warning:
            self.lag_warn(f"{self.backlog_text()}: this trigger works behind the plant (a busy machine?)")
        if now - self.status_wall > 2 * self.loop["telemetry_period"]:
            self.publish_status()  # the timer is starved by the backlog: the monitor must hear that we are alive

    def backlog_text(self) -> str:
        rtf = float(self.loop["real_time_factor"]) or 1.0
        return f"{self.backlog_s * rtf / self.period:.0f} samples ({self.backlog_s:.3f} s) behind"

    def _start_if_ack_overdue(self) -> None:
        """Start the loop assuming the plant holds U = 0 once ``loop.ack_wait`` has passed without its latched
        acknowledgement (samples may have stopped coming, so the resend timer checks this too)."""
        if self.act is not None or self.waiting is None or self.first_sample_wall is None \
                or time.monotonic() - self.first_sample_wall < self.ack_wait:
            return
        self.get_logger().warning(f"no acknowledgement from the plant within {self.ack_wait:g} s: "
                                  "assuming it holds U = 0")
        self._start_loop()

    def _start_loop(self) -> None:
        """A new barrier at the newest waiting sample, with the input the plant holds (module docstring)."""
        s, waited = self.waiting, self.waited
        assert s is not None
        self.waiting, self.waited, self.first_sample_wall = None, 0, None
        self.waited_before_loop = waited
        held = self.plant_holds.U if self.plant_holds is not None else 0.0
        self.act = ActuatedTrigger(self.scenario_.make_trigger(), held_U=held)
        if waited > 1:
            self.get_logger().info(f"starting the loop at t = {float(s.t[0]):.4f} s, the newest of {waited} "
                                   "samples received while waiting for the plant's acknowledgement")
        self.publish_input(self.act.start(s))
        self.publish_progress()  # also when started by the acknowledgement: the plant waits for this report

    def _step(self, s: Any, gap: float) -> None:
        assert self.act is not None
        decision = self.act.process(s, gap=gap)
        if decision is not None:
            self.publish_input(decision)

    def publish_progress(self) -> None:
        """Lockstep: the last sample processed, when the next decision can come, the newest decision. With a lag
        of L samples the plant may run L samples ahead, so a report every L/2 samples (and at every decision)
        keeps it going with fewer messages."""
        act = self.act
        if not self.lockstep or act is None or self.superseded_by is not None:
            return
        t = act.state.t
        last = self.sends[-1] if self.sends else None
        key = (last["epoch"], last["j"]) if last else (0, 0)
        previous = self._last_progress
        every = max(1, int(self.loop["lockstep_lag"]) // 2)
        if previous is not None and previous.key == key and round((t - previous.t) / self.period) < every:
            return
        self.report_progress(t, next_decision(act.trigger, t, self.period), key)

    # -- inputs ---------------------------------------------------------------------------
    def publish_input(self, d: Decision, resend: bool = False) -> None:
        j = self.j_offset + d.j
        msg = self.signed(ms.BOUNDARY_INPUT, ms.encode_boundary_input(d.t, d.U, j, self.epoch))
        now = time.time()  # before publish(): the message cannot have left earlier (a delay measured from here
        self.input_pub.publish(msg)  # is never shorter than the link's, however long publish() or a preemption takes)
        self.last_send_wall = now
        if resend:
            self.resends += 1
            self.sends[-1]["resends"] += 1
        else:
            self.events_all.append((d.t, d.U))
            self.sends.append({"epoch": self.epoch, "j": j, "t_j": d.t, "U": d.U, "sent_wall": now, "resends": 0,
                               "forced": d.forced, "acked_wall": None, "applied_t": None})

    def check_resend(self) -> None:
        """Resend the pending input after ``loop.resend_timeout``; start without the plant's
        acknowledgement once ``loop.ack_wait`` has passed."""
        self._start_if_ack_overdue()
        act = self.act
        if act is None or act.pending is None or self.superseded_by is not None:
            return
        if time.time() - self.last_send_wall >= self.resend_timeout:
            self.publish_input(act.pending, resend=True)

    def on_applied(self, msg: object) -> None:
        if not self.verified(ms.APPLIED_INPUT, msg):
            return
        try:
            ack = ms.decode_boundary_input(msg)
        except ms.DecodeError as err:
            self.warn(f"rejected acknowledgement: {err}")
            return
        if not self.auth.epoch_ok(self.resolved(ms.APPLIED_INPUT), ack.epoch):
            return  # a forged future epoch would make this trigger think it has been replaced
        if self.plant_holds is None or ack.key >= self.plant_holds.key:
            self.plant_holds = ack
        if self.act is None and self.waiting is not None:
            self._start_loop()
        if ack.epoch > self.epoch and self.superseded_by is None:
            self.superseded_by = ack.epoch
            self.get_logger().error(f"the plant holds an input of a newer trigger (epoch {ack.epoch}): this trigger "
                                    f"(epoch {self.epoch}) has been replaced and stops deciding")
            return
        if ack.epoch != self.epoch or self.act is None:
            return
        record = next((r for r in reversed(self.sends) if r["j"] == ack.j), None)
        if self.act.acknowledge(ack.j - self.j_offset, ack.t) and record is not None:
            record["acked_wall"], record["applied_t"] = time.time(), ack.t

    # -- reporting ------------------------------------------------------------------------
    def counters(self) -> TriggerSummary:
        act = self.act
        times = np.array([t for t, _ in self.events_all])
        gaps = act.gap_stats if act is not None else GapStats()
        return {
            "node": "trigger", "cpu_s": self.cpu.seconds(), "strategy": str(self.scenario_.strategy),
            "c": self.scenario_.c, "sensor_period": self.period, "epoch": self.epoch,
            "loop_start_t": act.start_t if act is not None else None,
            "barrier_start_t": act.barrier_start_t if act is not None else None,
            "waited_samples": self.waited_before_loop,
            "last_j": self.j_offset + act.updates - 1 if act is not None else None,
            "profile_publishers": profile_publishers(self),
            "samples": self.stream.samples, "lost_samples": self.stream.lost, "gaps": self.stream.gaps,
            "longest_gap_s": self.stream.longest_gap,
            "first_sample_t": self.stream.first_t, "last_sample_t": self.stream.last_t,
            "rejected": self.stream.rejected, "rejected_by_reason": dict(self.stream.checker.counts),
            "updates": len(self.events_all), "boundary_input_sent": len(self.sends), "resends": self.resends,
            "pending": int(act is not None and act.pending is not None),
            "acknowledged": sum(1 for r in self.sends if r["applied_t"] is not None),
            "forced_events": gaps.forced_events, "gaps_covered": gaps.covered, "late_updates": gaps.late_updates,
            "rewinds": act.rewinds if act is not None else 0,
            "plant_restarts": self.plant_restarts, "superseded_by": self.superseded_by,
            "plant_silent_s": self.stream.silent_for() if self.stream.samples else None,
            "backlog_s": self.backlog_s, "backlog_max_s": self.backlog_max_s,
            **self._settled(),
            **dwell_statistics(times),
            "event_times": times.tolist(), "inputs": [U for _, U in self.events_all], "sends": list(self.sends),
            **self.auth.summary(),
        }

    def _settled(self) -> _Settled:
        """t, V, W, m and the barrier at the last sample no acknowledgement can change any more (t = -1 before any,
        and while the loop's first input is in flight: where its barrier starts is not known yet; with a later
        update in flight, t is its sample and the values are not known)."""
        act = self.act
        settled = act.settled() if act is not None else None
        if settled is not None:
            t, V, W, m, barrier = settled
            return {"t": t, "V": V, "W": W, "m": m, "barrier": barrier}
        pending = act.pending if act is not None else None
        t = pending.t if pending is not None and act is not None and act.barrier_start_t is not None else -1.0
        return {"t": t, "V": None, "W": None, "m": None, "barrier": None}

    def status(self, c: Any) -> tuple[int, str, float]:
        if self.superseded_by is not None:
            return ms.LEVEL_ERROR, f"replaced by a newer trigger (epoch {self.superseded_by})", max(c["t"], 0.0)
        if self.stream.samples == 0:
            deaf = self.deaf(self.stream.samples, c["profile_publishers"])
            return ms.LEVEL_WARN, deaf or "waiting for profile (no plant?)", 0.0
        if self.stream.silent_for() > self.silence_timeout:
            return ms.LEVEL_STALE, f"no profile sample for {self.stream.silent_for():.1f} s (plant silent)", \
                max(c["t"], 0.0)
        behind = self.backlog_s > self.lag_warning and not self.lockstep
        level = ms.LEVEL_WARN if (self.stream.lost or self.stream.rejected or behind) else ms.LEVEL_OK
        text = f"{c['updates']} updates" + (", update in flight" if c["pending"] else "") + \
            (f", {self.backlog_text()}" if behind else "")
        return level, text, max(c["t"], 0.0)


def make_trigger() -> TriggerNode:
    """The trigger node its parameters ask for: state feedback, or output feedback (:mod:`.output_trigger`)."""
    if feedback_parameter("trigger") == "output":
        from .output_trigger import OutputTriggerNode

        return OutputTriggerNode()
    return TriggerNode()


def main(args: list[str] | None = None) -> int:
    return run_node(make_trigger, "trigger", args)


if __name__ == "__main__":
    sys.exit(main())
