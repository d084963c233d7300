"""The per-sample verdicts of the loop's accounting, one definition each (:mod:`pbetc_core.accounting.loop`).

:class:`Verdicts` judges every processed sample and keeps the counts; a rewind (a late epoch start)
restores a copy of it as a whole.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..lyapunov import PerformanceState, Samples

__all__ = ["Verdicts", "WORST_TIE", "beyond_worst", "later_worst"]

WORST_TIE = 1e-12
"""Ratios this close (relative) to the worst one are the same worst: the first sample that reached it is kept.
V / barrier is 1 at every start of a barrier (V0 = V there), so the worst is often a tie that rounding alone
would break, differently in two computations of one run (the monitor's blocks and the bag's)."""


def beyond_worst(ratio: float, worst: float) -> bool:
    """Whether ``ratio`` exceeds ``worst`` by more than WORST_TIE (a tie keeps the earlier worst)."""
    return ratio > (worst * (1 + WORST_TIE) if worst > 0 else worst)


def later_worst(ratio: np.ndarray, t: np.ndarray, worst: float) -> tuple[float, float] | None:
    """(ratio, t) of the first sample of a batch that reaches the batch's largest ratio (to WORST_TIE), if that
    is :func:`beyond_worst`; None otherwise."""
    if not len(ratio):
        return None
    best = float(np.max(ratio))
    if not beyond_worst(best, worst):
        return None
    first = int(np.argmax(ratio >= (best * (1 - WORST_TIE) if best > 0 else best)))
    return float(ratio[first]), float(t[first])

_RECENT_SAMPLES = 4096
"""Processed samples kept for the trigger's statuses that arrive after the monitor computed their sample."""


@dataclass
class Verdicts:
    """What the processed samples showed, and the barriers judged ((epoch, t) of each start or seed)."""

    processed: int = 0
    skipped: int = 0  # samples before any barrier could start
    m_nonpositive: int = 0
    state_violations: int = 0
    violations: int = 0
    by_epoch: dict[int, int] = field(default_factory=dict)
    worst: float = 0.0
    worst_t: float | None = None
    compared: int = 0
    max_rel_V: float = 0.0
    max_rel_W: float = 0.0
    seeded: bool = False
    reanchors: int = 0  # barriers started again after a late update (pbetc_core.actuation, recovery)
    epoch_starts: list[tuple[int | None, float]] = field(default_factory=list)
    recent: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # (t ns, V, W) batches

    def copy(self) -> Verdicts:
        return replace(self, by_epoch=dict(self.by_epoch), epoch_starts=list(self.epoch_starts),
                       recent=list(self.recent))

    def judge(self, st: PerformanceState, s: Samples, V: np.ndarray, W: np.ndarray, m: np.ndarray,
              epoch: int | None, slack: np.ndarray | None = None) -> np.ndarray:
        """Count the verdicts at the samples ``s`` with V, W, m computed there; returns the barrier there.
        ``slack``: what V may exceed the barrier by beyond rounding (output feedback: the time rule's, one period
        of the injection power, as :func:`pbetc_core.simulate_output.simulate_output` checks)."""
        t = np.asarray(s.t, dtype=float)
        barrier = np.asarray(st.barrier_at(s), dtype=float)
        self.processed += len(t)
        self.m_nonpositive += int(np.count_nonzero(~(m > 0)))  # Lemma 1, R3 fails there
        # the state's part of V against the barrier: B/2 ||w||^2 <= V <= e^{-b* t} V0 when m > 0 (R4); with m <= 0
        # V may sit below the barrier while the state does not, so this is the check that keeps its meaning
        self.state_violations += int(np.count_nonzero(
            0.5 * st.p.B * np.asarray(s.nw2) - barrier > st.BARRIER_RTOL * np.abs(barrier)))
        above = (st.above_barrier(t, W) if slack is None
                 else np.asarray(W) < -(st.BARRIER_RTOL * np.abs(barrier) + slack))
        violated = int(np.count_nonzero(above))  # V above the barrier (asrt), every variant
        if violated:
            self.violations += violated
            if epoch is not None:
                self.by_epoch[epoch] = self.by_epoch.get(epoch, 0) + violated
        found = later_worst(np.where(t > 0, V / barrier, -np.inf), t, self.worst)
        if found is not None:
            self.worst, self.worst_t = found
        return barrier

    def crosscheck_batch(self, t: np.ndarray, V: np.ndarray, W: np.ndarray,
                         reported: dict[int, tuple[float, float]]) -> None:
        """Compare the trigger's statuses waiting for the samples at ``t`` (popped from ``reported``, keyed by
        ns), and keep the samples for statuses that arrive after them."""
        ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
        if reported:
            for i, key in enumerate(ns.tolist()):
                got = reported.pop(key, None)
                if got is not None:
                    self.crosscheck(float(V[i]), float(W[i]), got)
        self.recent.append((ns, np.asarray(V, dtype=float), np.asarray(W, dtype=float)))
        while len(self.recent) > 1 and sum(len(b[0]) for b in self.recent[1:]) >= _RECENT_SAMPLES:
            del self.recent[0]

    def crosscheck_late(self, key: int, reported: tuple[float, float]) -> None:
        """A status for a sample already processed (key in ns): against what was computed there, if kept."""
        for ns, V, W in reversed(self.recent):
            i = int(np.searchsorted(ns, key))
            if i < len(ns) and ns[i] == key:
                self.crosscheck(float(V[i]), float(W[i]), reported)
                return

    def crosscheck(self, V: float, W: float, reported: tuple[float, float]) -> None:
        """The trigger's (V, W) at a sample against ours, relative to V."""
        scale = max(abs(V), 1e-300)
        self.max_rel_V = max(self.max_rel_V, abs(reported[0] - V) / scale)
        self.max_rel_W = max(self.max_rel_W, abs(reported[1] - W) / scale)
        self.compared += 1
