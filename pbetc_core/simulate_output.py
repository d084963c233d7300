"""Deterministic closed-loop simulation with output feedback: plant, boundary sensor, observer, trigger.

The plant runs as in :func:`pbetc_core.simulate.simulate`; every measurement period the controller
(:class:`pbetc_core.output_feedback.OutputFeedbackController`) takes y = u(0) (Neumann) or u_x(0)
(Dirichlet), updates its estimate and lets the trigger decide on it; events happen only at measurement
instants, and U_j = int k u^ (etcla) on the estimate. Two engines give the same events (tested):

``plain`` steps plant and observer with the tridiagonal implicit-Euler solve and feeds the controller
one measurement at a time (the reference, and what the ROS trigger node does);
``modal`` runs the same recursions in the plant's eigenbasis (:class:`pbetc_core.model.ModalPlant`):
the error e = u - u^ does not depend on U, so its output error is computed once for the horizon, and
between events the estimate z^_{k+1} = r^s z^_k + (sum_l r^l) dt (beta U + b y~_k) is evaluated a block
ahead and handed to the trigger at once (``blocks``, the state-feedback default, has no output path and
runs ``modal``; the result names the engine that ran).

The result carries the estimated and the true norms, the observer error, the events and the checks:
at every sample m > 0, Gamma <= 0, V^ <= barrier (e^{-b* t} V^0 + chi), dwell >= bound; the true
V = B/2 ||w||^2 + m against the same barrier at the trace samples (measured, not guaranteed).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .model import PlantModel
from .output_feedback import OutputFeedbackController, OutputSamples
from .output_scenario import OutputScenario
from .simulate import ENGINES, dwell_statistics
from .triggers import BlockResult
from .validation import ParameterError

__all__ = ["OutputSimulationResult", "simulate_output", "OUTPUT_ENGINES", "OUTPUT_INVARIANTS"]

OUTPUT_ENGINES = ("modal", "plain")
"""Engines with an output-feedback path; ``blocks`` falls back to ``modal``."""

OUTPUT_INVARIANTS = {
    "m_positive": "m(t) > 0 (Lemma 1, R3)",
    "gamma_nonpositive": "Gamma(t) <= 0 between events, at every sample the trigger sees",
    "barrier": "V^(t) <= e^{-b* t} V^0 + chi(t) (the output-feedback barrier)",
    "dwell": "t_{j+1} - t_j >= tau (mdt) (h for PETC)",
}

Truth = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(indices into a block) -> (||u||^2, ||w||^2) of the true state there."""


@dataclass
class OutputSimulationResult:
    strategy: str
    c: float
    robust: bool
    horizon_s: float
    dt: float
    measurement_period: float
    engine: str
    engine_requested: str
    event_times: np.ndarray
    inputs: np.ndarray
    traces: dict[str, np.ndarray] = field(repr=False)
    invariant_violations: list[dict[str, Any]] = field(default_factory=list)
    invariant_violation_counts: dict[str, int] = field(default_factory=dict)
    observer_rate: float = math.nan
    target_decay_rate: float = math.nan
    wall_s: float = 0.0
    observer_corners: tuple[float, float] = (math.nan, math.nan)  # P(0,0) = p10 and P(1,1) of the kernel

    @property
    def updates(self) -> int:
        return int(len(self.event_times))

    @property
    def dwell_times(self) -> np.ndarray:
        return np.diff(self.event_times)

    @property
    def avg_dwell_s(self) -> float:
        return dwell_statistics(self.event_times)["avg_dwell_s"]

    @property
    def min_dwell_s(self) -> float:
        return dwell_statistics(self.event_times)["min_dwell_s"]

    @property
    def barrier_respected(self) -> bool:
        return self.invariant_violation_counts.get("barrier", 0) == 0

    def error_decay(self, start_fraction: float = 1 / 3) -> dict[str, Any]:
        """||u - u^|| at start and end and its decay rate: the slope of a least-squares line through
        log ||e|| over the last ``1 - start_fraction`` of the run (where it is above 1e-250)."""
        t, e = self.traces["t"], self.traces["norm_e"]
        keep = (t >= start_fraction * self.horizon_s) & (e > 1e-250)
        rate = -float(np.polyfit(t[keep], np.log(e[keep]), 1)[0]) if keep.sum() >= 3 else math.nan
        return {"initial": float(e[0]), "final": float(e[-1]), "decay_rate_fit": rate,
                "fit_window_s": [float(start_fraction * self.horizon_s), self.horizon_s],
                "target_decay_rate": self.target_decay_rate}

    def true_v_check(self) -> dict[str, Any]:
        """The true state's V = B/2 ||w||^2 + m against the output-feedback barrier, at the trace samples."""
        tr = self.traces
        ratio = tr["V_true"] / tr["barrier"]
        above = ratio > 1
        last_above = float(tr["t"][above][-1]) if above.any() else None
        return {"fraction_of_trace_samples_above": float(above.mean()), "max_ratio_V_true_to_barrier":
                float(ratio.max()), "last_time_above_s": last_above,
                "max_ratio_V_hat_to_barrier": float((tr["V_hat"] / tr["barrier"]).max())}

    def summary(self) -> dict[str, Any]:
        tr = self.traces
        return {
            "feedback": "output", "strategy": self.strategy, "c": self.c, "robust": self.robust,
            "horizon_s": self.horizon_s, "dt": self.dt, "measurement_period": self.measurement_period,
            "engine": self.engine, "engine_requested": self.engine_requested,
            "updates": self.updates, "avg_dwell_s": self.avg_dwell_s, "min_dwell_s": self.min_dwell_s,
            "norm_u_final": float(tr["norm_u"][-1]), "norm_u_hat_final": float(tr["norm_u_hat"][-1]),
            "m_min": float(tr["m"].min()), "observer_rate": self.observer_rate,
            "observer_P00": self.observer_corners[0], "observer_P11": self.observer_corners[1],
            "observer_error": self.error_decay(), "barrier_respected": self.barrier_respected,
            "true_V_vs_barrier": self.true_v_check(),
            "invariant_violations": self.invariant_violations,
            "invariant_violation_counts": self.invariant_violation_counts, "wall_s": self.wall_s,
        }

    def as_dict(self) -> dict[str, Any]:
        out = self.summary()
        out["event_times"] = self.event_times.tolist()
        out["inputs"] = self.inputs.tolist()
        out["dwell_times"] = self.dwell_times.tolist()
        out["traces"] = {k: v.tolist() for k, v in self.traces.items()}
        return out


class _Recorder:
    """Decimated traces and the checks at every sample, fed block by block."""

    MAX_LISTED = 20
    KEYS = ("t", "norm_u", "norm_u_hat", "norm_e", "V_hat", "V_true", "barrier", "W_hat", "m", "d2", "gamma",
            "innovation")

    def __init__(self, controller: OutputFeedbackController, every: int, period: float) -> None:
        self.ctrl, self.every, self.period = controller, every, period
        self.tol_dwell = period * (1 + 1e-9)
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in self.KEYS}
        self.violations: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {}
        self.seen = 0
        self._dwell_checked = 1

    def picks(self, k: int) -> np.ndarray:
        """Indices of the next ``k`` samples that go into the traces (every ``every``-th)."""
        return np.arange((-self.seen) % self.every, k, self.every)

    def block(self, s: OutputSamples, res: BlockResult, pi: np.ndarray, norm_e2: np.ndarray, truth: Truth) -> None:
        """Check and trace the ``res.consumed`` samples of ``s`` (pi: the injection power there)."""
        k = res.consumed
        trig = self.ctrl.trigger
        st = trig.state
        t, m, W, d, gamma = s.t[:k], res.m, res.W, res.d, res.gamma
        events = np.asarray(res.events if res.events is not None else ([k - 1] if res.event else []), dtype=int)
        barrier = st.barrier(t) + s.chi[:k]
        self._check("m_positive", t, m, ~(m > 0))
        above = gamma > 1e-9 * barrier
        if trig.family == "cetc":
            above[events] = False
        self._check("gamma_nonpositive", t, gamma, above)
        if not trig.robust:
            # rounding, and the time rule: m and chi are integrated with different rates (eta + c, b*);
            # the mismatch is about c D^2/12 |pi| per step and stays below D |pi| (docs/observer.md)
            self._check("barrier", t, W, W < -(1e-9 * np.abs(barrier) + self.period * np.abs(pi[:k])))
        pick = self.picks(k)
        self.seen += k
        if not pick.size:
            return
        nu2_true, nw2_true = truth(pick)
        V_hat = st.lyapunov(s.nw2[pick], m[pick])
        picked = {"t": t[pick], "norm_u": np.sqrt(nu2_true), "norm_u_hat": np.sqrt(s.nu2[pick]),
                  "norm_e": np.sqrt(norm_e2[pick]), "V_hat": V_hat, "V_true": st.lyapunov(nw2_true, m[pick]),
                  "barrier": barrier[pick], "W_hat": W[pick], "m": m[pick], "d2": d[pick] ** 2,
                  "gamma": gamma[pick], "innovation": s.innovation[pick]}
        for key, values in picked.items():
            self.rows[key].append(np.asarray(values, dtype=float))

    def _check(self, name: str, t: np.ndarray, values: np.ndarray, bad_mask: np.ndarray) -> None:
        bad = np.flatnonzero(bad_mask)
        if not bad.size:
            return
        self.counts[name] = self.counts.get(name, 0) + int(bad.size)
        for i in bad[: max(0, self.MAX_LISTED - len(self.violations))]:
            self.violations.append({"invariant": name, "condition": OUTPUT_INVARIANTS[name], "t": float(t[i]),
                                    "value": float(values[i])})

    def finish(self) -> dict[str, np.ndarray]:
        trig = self.ctrl.trigger
        times = np.array([e[0] for e in trig.events])
        if times.size >= 2:
            dwell = np.diff(times)
            self._check("dwell", times[1:], dwell, dwell < trig.min_dwell_bound - self.tol_dwell)
        return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in self.rows.items()}


def simulate_output(
    oscenario: OutputScenario,
    *,
    horizon: float = 60.0,
    engine: str = "modal",
    trace_dt: float = 0.05,
    progress: Callable[[float], None] | None = None,
) -> OutputSimulationResult:
    """Run the output-feedback loop for ``horizon`` s (engine ``blocks`` runs ``modal``, see the module)."""
    if engine not in ENGINES:
        raise ParameterError(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    ran = "modal" if engine == "blocks" else engine
    sc = oscenario.scenario
    n_samples = sc.samples_within(horizon)
    period, stride = sc.sensor_period, sc.stride
    model = PlantModel(oscenario.design.plant, sc.dt)
    ctrl = oscenario.controller(model)
    rec = _Recorder(ctrl, max(1, int(round(trace_dt / period))), period)
    t_wall = time.perf_counter()
    u0 = np.array(sc.u0, dtype=float)
    ctrl.start(ctrl.observer.output(u0), 0.0)
    assert ctrl.last is not None
    first = _first_result(ctrl)
    F = ctrl.functionals.profile
    e0 = u0 - ctrl.u_hat

    def truth0(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s0 = F(0.0, u0)
        return s0.nu2[idx], s0.nw2[idx]

    rec.block(ctrl.last, first, ctrl.pi, np.atleast_1d(F.grid.norm2(e0)), truth0)
    (_run_modal if ran == "modal" else _run_plain)(oscenario, model, ctrl, rec, n_samples, stride, period, progress)
    traces = rec.finish()
    trig = ctrl.trigger
    g = oscenario.design.gains
    return OutputSimulationResult(trig.strategy.name, trig.c, trig.robust, float(horizon), sc.dt, period, ran, engine,
                                  np.array([e[0] for e in trig.events]), np.array([e[1] for e in trig.events]),
                                  traces, rec.violations, rec.counts, g.rate, g.decay_rate,
                                  time.perf_counter() - t_wall, (float(g.P[0, 0]), g.p11))


def _first_result(ctrl: OutputFeedbackController) -> BlockResult:
    st = ctrl.trigger.state
    d, m, W = np.zeros(1), np.array([st.m]), np.array([st.W])
    return BlockResult(1, True, d, m, W, st.gamma_continuous(d, m, W))


def _run_plain(osc: OutputScenario, model: PlantModel, ctrl: OutputFeedbackController, rec: _Recorder,
               n_samples: int, stride: int, period: float, progress: Callable[[float], None] | None) -> None:
    u = np.array(osc.scenario.u0, dtype=float)
    F = ctrl.functionals.profile
    report = max(1, n_samples // 200)
    for n in range(1, n_samples + 1):
        for _ in range(stride):
            u = model.step(u, ctrl.U)
        res = ctrl.step(ctrl.observer.output(u), n * period)
        assert ctrl.last is not None
        e2 = np.atleast_1d(F.grid.norm2(u - ctrl.u_hat))
        profile = u

        def truth(idx: np.ndarray, profile: np.ndarray = profile) -> tuple[np.ndarray, np.ndarray]:
            s = F(0.0, profile)
            return s.nu2[idx], s.nw2[idx]

        rec.block(ctrl.last, res, ctrl.pi, e2, truth)
        if progress and n % report == 0:
            progress(n / n_samples)


def _run_modal(osc: OutputScenario, model: PlantModel, ctrl: OutputFeedbackController, rec: _Recorder,
               n_samples: int, stride: int, period: float, progress: Callable[[float], None] | None) -> None:
    mp = model.modal()
    first, P = mp.first, mp.from_modal
    F = ctrl.functionals.profile
    sqw = np.sqrt(F.grid.weights)
    kz, psi = F.k_weights[first:] @ P, P[-1]
    Cw = (sqw[:, None] * F.transform[:, first:]) @ P
    phiz = ctrl.functionals.phi_weights[first:] @ P
    w0z = P[0] if first == 0 else np.zeros(P.shape[1])
    kappa = ctrl.observer.sensor[first:] @ P
    b_inj = mp.to_modal @ ctrl.observer.injection[first:]
    rho, sigma, power = np.ones_like(mp.r), np.zeros_like(mp.r), np.ones_like(mp.r)
    for _ in range(stride):  # s steps of z <- r (z + dt beta U + dt b y~) with U, y~ held
        power = power * mp.r
        sigma = sigma + power
    rho = power
    dt = model.dt
    sb, sbeta = sigma * dt * b_inj, sigma * dt * mp.beta
    # the error (independent of U): its output error and norm at every sample, its state at the trace samples
    eps_z = mp.encode(np.asarray(osc.scenario.u0, dtype=float) - ctrl.u_hat)
    innovation = np.empty(n_samples + 1)
    e2 = np.empty(n_samples + 1)
    traced = {}  # sample n goes into the traces iff n % every == 0 (the recorder's picks)
    for n in range(n_samples + 1):
        if n:
            eps_z = rho * eps_z - sb * innovation[n - 1]
        innovation[n] = kappa @ eps_z
        e2[n] = eps_z @ eps_z
        if n % rec.every == 0:
            traced[n] = eps_z
    zhat = mp.encode(ctrl.u_hat)
    injection, trig = ctrl.injection, ctrl.trigger
    n, block = 0, 32
    while n < n_samples:
        U = trig.U
        L = min(block, n_samples - n)
        known = trig.next_event_time()
        if known is not None and math.isfinite(known):
            L = int(min(max(1, math.ceil(known / period - 1e-9) - n), n_samples - n))
        Zh = np.empty((L, zhat.size))
        drive_U = sbeta * U
        z = zhat
        for i in range(L):
            z = rho * z + (drive_U + sb * innovation[n + i])
            Zh[i] = z
        t = (n + 1 + np.arange(L)) * period
        y = innovation[n + 1: n + 1 + L]
        Wz = Zh @ Cw.T
        nw2 = np.einsum("ij,ij->i", Wz, Wz)
        pi = injection.power(Zh @ phiz, Zh @ w0z, y)
        chi = injection.extend(t, pi)
        s = OutputSamples(t, Zh @ kz, Zh @ psi, np.einsum("ij,ij->i", Zh, Zh), nw2, y, chi)
        res = trig.process(s)
        k = res.consumed
        injection.commit(t, chi, pi, k - 1)
        base = n

        def truth(idx: np.ndarray, Zh: np.ndarray = Zh, base: int = base) -> tuple[np.ndarray, np.ndarray]:
            z_true = Zh[idx] + np.array([traced[base + 1 + i] for i in idx])
            wz = z_true @ Cw.T
            return np.einsum("ij,ij->i", z_true, z_true), np.einsum("ij,ij->i", wz, wz)

        rec.block(s, res, pi, e2[n + 1: n + 1 + k], truth)
        zhat = Zh[k - 1]
        n += k
        block = 32 if res.event else min(2 * block, 4096)
        if progress:
            progress(n / n_samples)
    ctrl.t = n_samples * period
