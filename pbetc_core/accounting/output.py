"""The loop's accounting with output feedback: the estimate recomputed from the readings and the inputs.

:class:`OutputAccounting` is :class:`pbetc_core.accounting.LoopAccounting` on the samples of an estimate
that it computes itself, with the trigger's arithmetic (:meth:`OutputFeedbackController.advance`) but from
its own copies of the streams: each reading y(t_k) with the input the plant says it held since when
(``held``, ``since`` of ``pbetc/measurement``), and the value U of every input (from ``pbetc/boundary_input``
or ``pbetc/applied_input``). A reading waits until the value of its input is known, so the result does not
depend on the arrival order. V^ = B/2 ||w^||^2 + m is judged against the output-feedback barrier
e^{-b* t} V^0 + chi (the verdicts of :mod:`pbetc_core.accounting.verdicts`) and cross-checked with the
trigger's status; the true state's V = B/2 ||w||^2 + m (from the profile, the plant's ground truth) is
judged against the same barrier at every reading whose profile sample is known: measured, not guaranteed
(docs/observer.md).
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from ..lyapunov import ProfileFunctionals, Samples
from ..output_feedback import OutputPerformanceTracker
from ..output_scenario import OutputScenario
from .loop import Key, LoopAccounting, _ns
from .records import Processed
from .verdicts import beyond_worst

__all__ = ["OutputAccounting"]

_KEEP_TRUTH = 100_000  # true ||w||^2 per profile sample, kept until the reading at its time is processed


class OutputAccounting(LoopAccounting):
    """The accounting of an output-feedback loop (module docstring); ``period``: the measurement period."""

    recovers = False  # as its controller (pbetc_core.output_actuation.OutputActuatedTrigger)

    def __init__(self, oscenario: OutputScenario) -> None:
        sc, design = oscenario.scenario, oscenario.design
        tracker = OutputPerformanceTracker(design, sc.c, sc.strategy.robust)
        super().__init__(design.trigger, sc.c, sc.strategy.robust, oscenario.measurement_period, tracker=tracker)
        self.oscenario = oscenario
        self.controller = oscenario.controller()
        self.truth_functionals = ProfileFunctionals(design.trigger)
        self.values: dict[Key, float] = {(0, 0): 0.0}  # U of every input, by (epoch, j); (0, 0): the plant's U = 0
        self._readings: deque[tuple[float, float, Key | None, float | None, bool]] = deque()
        self._truth: dict[int, float] = {}
        self._power: dict[int, float] = {}  # the injection power pi at each estimated reading, until judged
        self._estimate_input: tuple[float, float] | None = None
        self.readings = self.readings_waiting_max = 0
        self.truth_compared = self.truth_above = 0
        self.truth_worst = 0.0
        self.truth_worst_t: float | None = None

    # -- intake -------------------------------------------------------------------------------------
    def input_value(self, key: Key, U: float) -> None:
        """The value of input ``key`` (a decision or an acknowledgement carries it)."""
        self.values[key] = float(U)
        self._estimate()

    def acknowledgement(self, epoch: int, j: int, t_a: float, U: float) -> None:
        self.values[(epoch, j)] = float(U)
        super().acknowledgement(epoch, j, t_a, U)
        self._estimate()

    def reading(self, t: float, y: float, held: Key | None = None, since: float | None = None,
                lost_before: bool = False) -> None:
        """A reading y(t) (in time order), with the plant's word on the input it held since when."""
        self._readings.append((float(t), float(y), held, since, lost_before))
        self.readings_waiting_max = max(self.readings_waiting_max, len(self._readings))
        self._estimate()

    def waiting(self) -> int:
        """Readings received whose input's value is not known yet."""
        return len(self._readings)

    def truth(self, t: float, u: np.ndarray) -> None:
        """A profile sample (the plant's ground truth): its ||w||^2, for the true V at the reading at t."""
        self._truth[_ns(t)] = float(self.truth_functionals(t, u).nw2[0])
        if len(self._truth) > _KEEP_TRUTH:
            del self._truth[min(self._truth)]

    def restart(self) -> None:
        super().restart()
        self.controller = self.oscenario.controller()
        self._readings.clear()
        self._estimate_input = None

    def _estimate(self) -> None:
        """The estimate at every waiting reading whose input's value is known, in order."""
        ctrl = self.controller
        while self._readings:
            t, y, held, since, lost = self._readings[0]
            if held is not None and held not in self.values:
                return
            self._readings.popleft()
            self.readings += 1
            if self._estimate_input is None:
                s: Samples = ctrl.first_sample(y, t)
                self._estimate_input = (t, self.values[held] if held is not None else 0.0)
            else:
                before = self._estimate_input
                now = before if held is None or since is None else (since, self.values[held])
                s = ctrl.advance(y, t, [before, now], self.period if lost else None)
                self._estimate_input = now
            self._power[_ns(t)] = float(ctrl.pi[0])
            self.add_samples(s)

    # -- processing ---------------------------------------------------------------------------------
    def _slack(self, s: Samples) -> np.ndarray:
        """One period of |pi|: m and chi are integrated with different rates (docs/observer.md)."""
        return self.period * np.abs([self._power.get(_ns(float(t)), 0.0) for t in s.t])

    def _judge(self, s: Samples, V: np.ndarray, W: np.ndarray, m: np.ndarray, U: np.ndarray,
               got: list[tuple[Key, float] | None], start: str | None) -> Processed:
        p = super()._judge(s, V, W, m, U, got, start)
        for i, ti in enumerate(p.t):
            nw2 = self._truth.pop(_ns(float(ti)), None)
            if nw2 is None:
                continue
            ratio = float(self.state.lyapunov(nw2, p.m[i])) / float(p.barrier[i])
            self.truth_compared += 1
            self.truth_above += ratio > 1 + self.state.BARRIER_RTOL
            if beyond_worst(ratio, self.truth_worst):  # one reading: the batch rule of later_worst
                self.truth_worst, self.truth_worst_t = ratio, float(ti)
        last = _ns(float(p.t[-1]))
        for kept in (self._truth, self._power):  # profile samples between readings, readings judged
            for key in [k for k in kept if k < last]:
                del kept[key]
        return p

    def summary(self, end_t: float | None = None) -> Any:
        out = dict(super().summary(end_t))
        out.update({
            "feedback": "output", "readings": self.readings, "readings_waiting": self.waiting(),
            "true_V_compared": self.truth_compared, "true_V_above_barrier": self.truth_above,
            "worst_true_V_over_barrier": self.truth_worst if self.truth_compared else None,
            "worst_true_V_over_barrier_t": self.truth_worst_t,
            "observer_error_output": abs(self.controller.innovation) if math.isfinite(self.controller.t) else None,
        })
        return out
