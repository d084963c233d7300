"""Deterministic closed-loop simulation of the plant under one event trigger.

Three engines give the same events (tested, and compared in scripts/bench_core.py):
``plain`` steps the tridiagonal implicit-Euler solve sample by sample (the reference; the trigger
sees its samples a block at a time);
``modal`` propagates the same recursion exactly in its eigenbasis between
events, a block of samples at once, dropping modes whose contribution is below
rounding; ``blocks`` (default, :mod:`pbetc_core.blocks_engine`) evaluates whole
inter-event blocks from closed forms with the input step's part tabulated.
The trigger objects are the same in all three.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, TypedDict

import numpy as np

from .blocks_engine import run_blocks
from .engines import DEFAULT_ENGINE, ENGINES
from .lyapunov import ProfileFunctionals, Samples
from .model import PlantModel
from .scenario import Scenario
from .triggers import BlockResult, EventTrigger
from .validation import ParameterError

__all__ = ["SimulationResult", "simulate", "INVARIANTS", "dwell_statistics", "ENGINES", "DEFAULT_ENGINE"]


INVARIANTS = {
    "m_positive": "m(t) > 0 (Lemma 1, R3)",
    "gamma_nonpositive": "Gamma(t) <= 0 between events, at every sample the trigger sees",
    "barrier": "V(t) <= e^{-b* t} V0 (asrt), (hhf)",
    "dwell": "t_{j+1} - t_j >= tau (mdt) (h for PETC)",
}


class DwellStatistics(TypedDict):
    avg_dwell_s: float
    min_dwell_s: float
    max_dwell_s: float


def dwell_statistics(event_times: Any) -> DwellStatistics:
    """avg/min/max of the inter-event intervals (avg = mean interval, as Table 1); NaN below two events."""
    dw = np.diff(np.asarray(event_times, dtype=float))
    if not dw.size:
        return {"avg_dwell_s": math.nan, "min_dwell_s": math.nan, "max_dwell_s": math.nan}
    return {"avg_dwell_s": float(dw.mean()), "min_dwell_s": float(dw.min()), "max_dwell_s": float(dw.max())}


@dataclass
class SimulationResult:
    strategy: str
    c: float
    robust: bool
    horizon_s: float
    dt: float
    sensor_period: float
    event_times: np.ndarray
    inputs: np.ndarray
    traces: dict[str, np.ndarray] = field(repr=False)
    invariant_violations: list[dict[str, Any]] = field(default_factory=list)
    invariant_violation_counts: dict[str, int] = field(default_factory=dict)
    engine: str = DEFAULT_ENGINE
    wall_s: float = 0.0

    @property
    def updates(self) -> int:
        """Number of control updates including the one at t = 0."""
        return int(len(self.event_times))

    @property
    def dwell_times(self) -> np.ndarray:
        return np.diff(self.event_times)

    @property
    def avg_dwell_s(self) -> float:
        """Mean of the inter-event intervals (nan with fewer than two events)."""
        return dwell_statistics(self.event_times)["avg_dwell_s"]

    @property
    def min_dwell_s(self) -> float:
        return dwell_statistics(self.event_times)["min_dwell_s"]

    @property
    def barrier_respected(self) -> bool:
        return self.invariant_violation_counts.get("barrier", 0) == 0

    def summary(self) -> dict[str, Any]:
        return {
            "strategy": self.strategy, "c": self.c, "robust": self.robust, "horizon_s": self.horizon_s,
            "dt": self.dt, "sensor_period": self.sensor_period, "engine": self.engine,
            "updates": self.updates, "avg_dwell_s": self.avg_dwell_s, "min_dwell_s": self.min_dwell_s,
            "barrier_respected": self.barrier_respected,
            "invariant_violations": self.invariant_violations,
            "invariant_violation_counts": self.invariant_violation_counts,
        }

    def as_dict(self) -> dict[str, Any]:
        out = self.summary()
        out["event_times"] = self.event_times.tolist()
        out["inputs"] = self.inputs.tolist()
        out["dwell_times"] = self.dwell_times.tolist()
        return out


class _Recorder:
    """Decimated traces and the invariant checks, fed block by block.

    Blocks are buffered and checked together (every sample, vectorised) when the
    buffer is full and at :meth:`flush`; counts are numbers of violating samples.
    """

    MAX_LISTED = 20
    FLUSH_SAMPLES = 1 << 16
    FLUSH_BLOCKS = 512

    def __init__(self, trigger: EventTrigger, every: int, tolerance_dwell: float) -> None:
        self.trigger, self.every, self.tol_dwell = trigger, every, tolerance_dwell
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "norm_u", "V", "W", "m", "d2", "gamma",
                                                                   "barrier")}
        self.violations: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {}
        self.seen = 0
        self._pending: list[tuple[np.ndarray, ...]] = []
        self._pending_samples = 0
        self._dwell_checked = 1  # events[i] - events[i-1] checked for i below this

    def _violations(self, name: str, t: np.ndarray, values: np.ndarray,
                    bad: np.ndarray) -> list[tuple[float, str, float]]:
        if not bad.size:
            return []
        self.counts[name] = self.counts.get(name, 0) + int(bad.size)
        first = bad[: self.MAX_LISTED]
        return [(float(t[i]), name, float(values[i])) for i in first]

    def block(self, s: Samples, res: BlockResult, event_index_in_block: int | None = None) -> None:
        """Record the ``res.consumed`` samples of ``s`` the trigger consumed, with its events
        (``res.events``, else one at ``event_index_in_block``)."""
        k = res.consumed
        if res.events is not None:
            local = np.asarray(res.events, dtype=int)
        else:
            local = np.array([] if event_index_in_block is None else [event_index_in_block], dtype=int)
        block = (s.t[:k], s.nu2[:k], s.nw2[:k], res.m, res.W, res.d, res.gamma, local)
        if k >= self.FLUSH_SAMPLES // 16:  # large enough to check on its own
            self.flush()
            self._check([block])
            return
        self._pending.append(block)
        self._pending_samples += k
        if self._pending_samples >= self.FLUSH_SAMPLES or len(self._pending) >= self.FLUSH_BLOCKS:
            self.flush()

    def flush(self) -> None:
        """Check and trace the buffered blocks: m > 0, Gamma <= 0, V <= barrier at every sample, dwell >= bound."""
        if self._pending:
            blocks, self._pending, self._pending_samples = self._pending, [], 0
            self._check(blocks)
        self._check_dwell()

    def _check(self, blocks: list[tuple[np.ndarray, ...]]) -> None:
        tr, st = self.trigger, self.trigger.state
        if len(blocks) == 1:
            t, nu2, nw2, m, W, d, gamma, events = blocks[0]
        else:
            t, nu2, nw2, m, W, d, gamma = (np.concatenate([b[i] for b in blocks]) for i in range(7))
            offsets = np.cumsum([0] + [len(b[0]) for b in blocks[:-1]])
            events = np.concatenate([b[7] + o for b, o in zip(blocks, offsets, strict=True)])
        cetc = tr.family == "cetc"  # CETC's event sample is where Gamma crossed: not a violation
        if not self._held(t, m, W, gamma, events if cetc else None):
            scale = st.barrier(t)
            found = self._violations("m_positive", t, m, np.flatnonzero(~(m > 0)))
            above = gamma > 1e-9 * scale
            if cetc:
                above[events] = False
            found += self._violations("gamma_nonpositive", t, gamma, np.flatnonzero(above))
            if not tr.robust:
                found += self._violations("barrier", t, W, np.flatnonzero(st.above_barrier(t, W)))
            self._list(found)
        # the trace: every ``every``-th sample counted from the run's start, and every event
        pick = np.arange((-self.seen) % self.every, len(t), self.every)
        if len(events):
            pick = np.union1d(pick, events)
        self.seen += len(t)
        tp, mp = t[pick], m[pick]
        picked = {"t": tp, "norm_u": np.sqrt(nu2[pick]), "V": st.lyapunov(nw2[pick], mp), "W": W[pick],
                  "m": mp, "d2": d[pick] ** 2, "gamma": gamma[pick], "barrier": st.barrier(tp)}
        for key, values in picked.items():
            self.rows[key].append(values)

    def _held(self, t: np.ndarray, m: np.ndarray, W: np.ndarray, gamma: np.ndarray,
              exempt: np.ndarray | None) -> bool:
        """True if no sample can violate an invariant, from bounds over the buffer (a few reductions):
        m > 0 at its smallest; Gamma (outside ``exempt``) at its largest and W at its smallest against
        the barrier at its smallest (e^{-b* t} V0 is monotone in t: at one end). False: check sample by sample."""
        if not len(t):
            return True
        st = self.trigger.state
        low = min(float(st.barrier(t[0])), float(st.barrier(t[-1]))) * (1 - 1e-12)
        if not m.min() > 0:
            return False
        if exempt is not None and len(exempt):
            keep = np.ones(len(gamma), bool)
            keep[exempt] = False
            top = float(np.max(gamma, where=keep, initial=-np.inf))
        else:
            top = float(gamma.max())
        if not top <= 1e-9 * low:
            return False
        return bool(self.trigger.robust or W.min() >= -st.BARRIER_RTOL * low)

    def _check_dwell(self) -> None:
        tr = self.trigger
        times = np.array([e[0] for e in tr.events[self._dwell_checked - 1:]])
        if times.size >= 2:
            dwell = np.diff(times)
            bad = np.flatnonzero(dwell < tr.min_dwell_bound - self.tol_dwell)
            self._list(self._violations("dwell", times[1:], dwell, bad))
            self._dwell_checked = len(tr.events)

    def _list(self, found: list[tuple[float, str, float]]) -> None:
        for t, name, value in sorted(found, key=lambda v: v[0])[: self.MAX_LISTED - len(self.violations)]:
            self.violations.append({"invariant": name, "condition": INVARIANTS[name], "t": t, "value": value})

    def traces(self) -> dict[str, np.ndarray]:
        self.flush()
        return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in self.rows.items()}


def simulate(
    scenario: Scenario,
    *,
    horizon: float = 500.0,
    engine: str = DEFAULT_ENGINE,
    trace_dt: float = 0.05,
    progress: Callable[[float], None] | None = None,
) -> SimulationResult:
    """Run the closed loop (ctpe1)-(ctpe3) with (etcla) under the scenario's trigger for ``horizon`` s.

    The trigger sees a profile sample every ``scenario.sensor_period`` (a multiple
    of dt); events happen only at those samples.
    """
    n_samples = scenario.samples_within(horizon)
    if engine not in _ENGINES:
        raise ParameterError(f"unknown engine {engine!r}; choose one of {', '.join(_ENGINES)}")
    design, period, u0 = scenario.design, scenario.sensor_period, scenario.u0
    model = PlantModel(design.plant, scenario.dt)
    trigger = scenario.make_trigger()
    F = ProfileFunctionals(design)
    rec = _Recorder(trigger, max(1, int(round(trace_dt / period))), tolerance_dwell=period * (1 + 1e-9))
    t_wall = time.perf_counter()
    s0 = F(0.0, u0)
    trigger.start(s0)
    rec.block(s0, _first_result(trigger), 0)
    _ENGINES[engine](model, F, trigger, rec, u0, n_samples, scenario.stride, period, progress)
    rec.flush()
    times = np.array([e[0] for e in trigger.events])
    inputs = np.array([e[1] for e in trigger.events])
    return SimulationResult(trigger.strategy.name, trigger.c, trigger.robust, float(horizon), scenario.dt,
                            period, times, inputs, rec.traces(), rec.violations, rec.counts, engine,
                            time.perf_counter() - t_wall)


def _first_result(trigger: EventTrigger) -> BlockResult:
    """The t = 0 sample as a block result (the update there, before anything is integrated)."""
    st = trigger.state
    d = np.zeros(1)
    m = np.array([st.m])
    W = np.array([st.W])
    return BlockResult(1, True, d, m, W, st.gamma_continuous(d, m, W))


ProgressCallback = Callable[[float], None] | None


def _run_plain(model: PlantModel, F: ProfileFunctionals, trigger: EventTrigger, rec: _Recorder, u0: np.ndarray,
               n_samples: int, stride: int, period: float, progress: ProgressCallback) -> None:
    """The tridiagonal solve stepped sample by sample under the held input; the trigger sees the samples a
    block at a time (as in the modal engine), and after an event the stepping restarts from the event
    sample under the new input (the samples computed past it are dropped)."""
    u = np.array(u0, dtype=float)
    n = 0
    block = 32
    while n < n_samples:
        U = trigger.U
        L = min(block, n_samples - n)
        known = trigger.next_event_time()
        if known is not None and math.isfinite(known):  # self-triggered: straight to the scheduled sample
            L = int(min(max(1, math.ceil(known / period - 1e-9) - n), n_samples - n))
        profiles = np.empty((L, u.size))
        for i in range(L):
            for _ in range(stride):
                u = model.step(u, U)
            profiles[i] = u
        s = F((n + np.arange(1, L + 1)) * period, profiles)
        res = trigger.process(s)
        k = res.consumed
        rec.block(s, res, k - 1 if res.event else None)
        u = profiles[k - 1].copy()
        n += k
        block = 32 if res.event else min(2 * block, 4096)
        if progress:
            progress(n / n_samples)


_MODAL_FIRST_SEGMENT = 16
"""The modal engine's first segment after a block's start: shorter ones would save a few kept modes at the
cost of a dozen array operations each (the self-triggered cells' blocks are often this short)."""


def _run_modal(model: PlantModel, F: ProfileFunctionals, trigger: EventTrigger, rec: _Recorder, u0: np.ndarray,
               n_samples: int, stride: int, period: float, progress: ProgressCallback) -> None:
    mp = model.modal()
    P = mp.from_modal  # u[first:] = P z
    first = mp.first
    kz = F.k_weights[first:] @ P  # int k u
    psi = P[-1]  # u(1)
    sqw = np.sqrt(F.grid.weights)
    Cw = (sqw[:, None] * F.transform[:, first:]) @ P  # ||w||^2 = |Cw z|^2
    G = Cw.T @ Cw  # so that ||w||^2 = z^T G z, cheap on few kept modes
    z = mp.encode(np.asarray(u0, dtype=float))
    n = 0
    block = 32
    rounding = 1e-18
    while n < n_samples:
        U = trigger.U
        zs = mp.fixed_per_input * U
        e = z - zs
        kz_zs, psi_zs, Gzs = kz @ zs, psi @ zs, G @ zs
        zGz = zs @ Gzs
        L = min(block, n_samples - n)
        known = trigger.next_event_time()
        if known is not None and math.isfinite(known):  # self-triggered: straight to the scheduled sample
            L = int(min(max(1, math.ceil(known / period - 1e-9) - n), n_samples - n))
        steps = stride * np.arange(1, L + 1)
        scale = np.linalg.norm(zs) + np.linalg.norm(e) + 1e-300
        parts: list[list[np.ndarray]] = [[], [], [], []]
        lo = 0
        while lo < L:  # geometric segments: fast modes die out, later segments keep fewer
            hi = min(L, max(2 * lo, lo + _MODAL_FIRST_SEGMENT))
            seg = steps[lo:hi]
            size = np.abs(e) * np.exp(mp.log_r * seg[0])
            significant = np.flatnonzero(size > rounding * scale)
            r = significant[-1] + 1 if significant.size else 1
            R = np.exp(np.outer(seg, mp.log_r[:r])) * e[:r]  # z - z* on the kept modes
            parts[0].append(kz_zs + R @ kz[:r])
            parts[1].append(psi_zs + R @ psi[:r])
            parts[2].append(zs @ zs + 2 * (R @ zs[:r]) + np.einsum("ij,ij->i", R, R))
            parts[3].append(zGz + 2 * (R @ Gzs[:r]) + np.einsum("ij,ij->i", R @ G[:r, :r], R))
            lo = hi
        ku, u1, nu2, nw2 = (np.concatenate(p) for p in parts)
        t = (n + np.arange(1, L + 1)) * period
        s = Samples(t, ku, u1, nu2, nw2)
        res = trigger.process(s)
        k = res.consumed
        rec.block(s, res, k - 1 if res.event else None)
        z = zs + np.exp(mp.log_r * steps[k - 1]) * e
        n += k
        block = 32 if res.event else min(2 * block, 4096)
        if progress:
            progress(n / n_samples)


_ENGINES: dict[str, Callable[..., None]] = {"blocks": run_blocks, "modal": _run_modal, "plain": _run_plain}
"""The engines by name (:data:`ENGINES`); all give the same events (tests/core/test_fast_engine.py,
tests/core/test_simulate.py, scripts/bench_core.py)."""
