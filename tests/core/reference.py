"""The independent reference of tests/core/test_reference.py (its docstring says what it computes and why
its tolerances are error bounds): closed-loop runs by pbetc, m by ``solve_ivp`` of (ggl) from the sampled
functionals, and ||w||^2, U_j and d by direct quadrature of splines. Nothing in the reference computation calls
PerformanceState, PerformanceTracker, ProfileFunctionals or the trapezoid helpers of Grid (the disturbed run
feeds its trigger with ProfileFunctionals, as the loop does)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.differentiate import derivative
from scipy.integrate import solve_ivp, trapezoid
from scipy.interpolate import CubicSpline

from pbetc_core import Scenario, Strategy, make_trigger, simulate
from pbetc_core.design import TriggerDesign
from pbetc_core.kernels import bessel_kernel
from pbetc_core.lyapunov import ProfileFunctionals
from pbetc_core.model import PlantModel
from tests.helpers import VARYING_DT, paper_design, varying_design, varying_u0

RTOL, ATOL = 1e-12, 1e-14
"""solve_ivp tolerances; their accumulated effect is part of every m tolerance."""
EPS = np.finfo(float).eps


def rounding_bound(nodes: int) -> float:
    """Relative rounding bound of a grid sum: gamma_n ~ n eps/2 per dot product (Higham),
    a few sums (w, then ||w||^2) in each of two implementations."""
    return 4 * nodes * EPS


# -- the closed loop (pbetc) -------------------------------------------------------------


@dataclass
class Run:
    """Sampled profiles, input history and pbetc's values at every sample (before any update)."""

    design: TriggerDesign
    c: float
    robust: bool
    t: np.ndarray
    u: np.ndarray        # (samples, nodes)
    events: np.ndarray   # sample indices of the updates, events[0] = 0
    inputs: np.ndarray   # U_j, held from sample events[j]
    m: np.ndarray
    W: np.ndarray
    V: np.ndarray
    d2: np.ndarray
    gamma: np.ndarray    # Gamma (mgw)/(mgwd) as pbetc evaluated it

    @property
    def dt(self) -> float:
        return float(self.t[1] - self.t[0])

    def intervals(self):
        """(j, a, b): samples a..b are taken under U_j (b is the next event or the last sample)."""
        ends = list(self.events[1:]) + [len(self.t) - 1]
        return [(j, int(a), int(b)) for j, (a, b) in enumerate(zip(self.events, ends, strict=True)) if b > a]

    def held(self) -> np.ndarray:
        """Index j of the input each sample was taken under (0 at t = 0)."""
        n = np.arange(len(self.t))
        return np.maximum(np.searchsorted(self.events, n, side="left") - 1, 0)


def _restep(design, dt, u0, events, inputs, n):
    """The profiles of the plain engine: implicit Euler with the input history (zero-order hold)."""
    model = PlantModel(design.plant, dt)
    u = np.array(u0, dtype=float)
    if design.plant.theta2:
        u[0] = 0.0
    out = np.empty((n + 1, len(u)))
    out[0] = u
    held = np.searchsorted(events, np.arange(n), side="right") - 1
    for k in range(n):
        u = model.step(u, inputs[held[k]])
        out[k + 1] = u
    return out


def simulated_run(design, u0, strategy, c, horizon, dt) -> Run:
    """``simulate`` (plain engine, a trace row at every sample), profiles re-stepped from its inputs."""
    scenario = Scenario(design, u0, Strategy.parse(strategy), c, dt, dt)
    res = simulate(scenario, horizon=horizon, engine="plain", trace_dt=dt)
    n = int(round(horizon / dt))
    t = np.arange(n + 1) * dt
    tr = res.traces
    np.testing.assert_allclose(tr["t"], t, rtol=0, atol=1e-9)
    events = np.rint(res.event_times / dt).astype(int)
    u = _restep(design, dt, u0, events, res.inputs, n)
    return Run(design, c, False, t, u, events, res.inputs, tr["m"], tr["W"], tr["V"], tr["d2"], tr["gamma"])


def disturbed_robust_run(design, u0, c, horizon, dt, amplitude) -> Run:
    """Robust P-CETC (mgwd) with a smooth distributed disturbance amplitude cos(pi x/2) sin^2(pi (t-1))
    on 1 < t < 2 s, large enough to push V above the barrier (W < 0) and back: stepped here, since
    ``simulate`` has no disturbance input. ProfileFunctionals only feeds the trigger."""
    x = design.plant.grid.x
    model, F = PlantModel(design.plant, dt), ProfileFunctionals(design)
    trig = make_trigger("p-cetc", design, c, robust=True)
    n = int(round(horizon / dt))
    t = np.arange(n + 1) * dt
    u = np.array(u0, dtype=float)
    out = np.empty((n + 1, len(u)))
    out[0] = u
    s = F(0.0, u)
    trig.start(s)
    st = trig.state
    m, W, V, d2 = [st.m], [st.W], [float(st.lyapunov(s.nw2[0], st.m))], [0.0]
    gamma = [float(st.gamma_continuous(0.0, st.m, st.W))]
    shape = amplitude * np.cos(np.pi * x / 2)
    for k in range(1, n + 1):
        phi = np.sin(np.pi * (t[k] - 1.0)) ** 2 if 1.0 < t[k] < 2.0 else 0.0
        u = model.step(u, trig.U) + dt * phi * shape
        out[k] = u
        s = F(t[k], u)
        r = trig.process(s)
        for trace, value in ((m, r.m), (W, r.W), (d2, r.d**2), (gamma, r.gamma)):
            trace.append(float(value[0]))
        V.append(float(st.lyapunov(s.nw2[0], r.m[0])))
    events = np.rint(np.array([e[0] for e in trig.events]) / dt).astype(int)
    inputs = np.array([e[1] for e in trig.events])
    return Run(design, c, True, t, out, events, inputs, *(np.array(v) for v in (m, W, V, d2, gamma)))


# -- reference 1: m by solve_ivp, pbetc's spatial rule written independently ----------------


def trapezoid_functionals(x, K, k, u):
    """Columns int k u, u(1), ||u||^2, ||w||^2 (trapezoid, scipy) and int |k u| (for rounding)."""
    n = len(x)
    rows = np.zeros((n, n))
    for i in range(1, n):  # weights of the (i+1)-point trapezoid rule on [0, x_i]
        rows[i, : i + 1] = trapezoid(np.eye(i + 1), x[: i + 1], axis=1)
    w = u - u @ (np.tril(K) * rows).T  # (ctbtd)
    cols = [trapezoid(u * k, x, axis=1), u[:, -1], trapezoid(u * u, x, axis=1), trapezoid(w * w, x, axis=1)]
    return np.column_stack(cols), trapezoid(np.abs(u * k), x, axis=1)


@dataclass
class TimeReference:
    m: np.ndarray
    W: np.ndarray
    V: np.ndarray
    d: np.ndarray
    tol_m: np.ndarray        # bound on |m_pbetc - m| at each sample
    tol_round: np.ndarray    # rounding allowance of B/2 ||w||^2 and the barrier
    tol_d: np.ndarray
    crossings: int           # robust: steps on which the branch of max{0, W} may differ


def integrate_m(run: Run, F: np.ndarray, abs_ku: np.ndarray, *, rho: float | None = None,
                robust: bool | None = None) -> TimeReference:
    """(ggl)/(ggld) by solve_ivp from the sampled functionals ``F`` and the input history of ``run``."""
    p, c = run.design, run.c
    robust = run.robust if robust is None else robust
    rho = p.rho if rho is None else rho
    B, eta, b1, b2, bs = p.B, p.eta, p.beta1, p.beta2, p.b_star
    t, D = run.t, run.dt
    V0 = 0.5 * B * F[0, 3] + p.m0  # (asf)
    rnd = rounding_bound(run.u.shape[1])
    m = np.empty(len(t))
    m[0] = p.m0
    tol = np.zeros(len(t))
    solver, solver_allowance = 0.0, np.zeros(len(t))
    crossings = 0
    decay = np.exp(-(eta if robust else eta + c) * D)
    for j, a, b in run.intervals():
        U, sl = run.inputs[j], slice(a, b + 1)
        spl = CubicSpline(t[sl], F[sl])

        def rhs(tt, y, spl=spl, U=U):
            ku, u1, nu2, nw2 = spl(tt)
            W = V0 * np.exp(-bs * tt) - 0.5 * B * nw2 - y[0]  # (aacbnmh), (abx)
            cw = c * max(W, 0.0) if robust else c * W  # (ggld) / (ggl)
            return [-eta * y[0] - rho * (U - ku) ** 2 + b1 * nu2 + b2 * u1 * u1 + cw]

        sol = solve_ivp(rhs, (t[a], t[b]), [m[a]], method="DOP853", t_eval=t[sl], rtol=RTOL, atol=ATOL)
        assert sol.success, sol.message
        m[sl] = sol.y[0]
        solver += sol.nfev * (RTOL * np.abs(m[sl]).max() + ATOL)
        # |g''| of the branch pbetc integrates on each step, at 6 points per step
        s = np.linspace(0.0, 1.0, 6)
        tt = (t[a:b, None] + D * s).ravel()
        f0, f1, f2 = spl(tt), spl(tt, 1), spl(tt, 2)
        d = U - f0[:, 0]
        g0pp = (-2 * rho * (f1[:, 0] ** 2 - d * f2[:, 0]) + b1 * f2[:, 2]
                + 2 * b2 * (f1[:, 1] ** 2 + f0[:, 1] * f2[:, 1]))
        g1pp = bs**2 * V0 * np.exp(-bs * tt) - 0.5 * B * f2[:, 3]
        c_eff = np.where(run.W[a:b] < 0, 0.0, c) if robust else np.full(b - a, c)
        gpp = np.abs(g0pp + np.repeat(c_eff, len(s)) * g1pp).reshape(b - a, len(s)).max(axis=1)
        W_ref = V0 * np.exp(-bs * t[sl]) - 0.5 * B * F[sl, 3] - m[sl]
        g_abs = (rho * (U - F[a:b, 0]) ** 2 + 2 * rho * np.abs(U - F[a:b, 0]) * abs_ku[a:b] + b1 * F[a:b, 2]
                 + b2 * F[a:b, 1] ** 2 + c * (V0 * np.exp(-bs * t[a:b]) + 0.5 * B * F[a:b, 3]))
        step = D**3 / 8 * gpp + D * rnd * g_abs
        if robust:
            signs = np.column_stack([W_ref[:-1] < 0, W_ref[1:] < 0, run.W[a:b] < 0])
            mixed = signs.any(axis=1) & ~signs.all(axis=1)
            crossings += int(mixed.sum())
            big = np.abs(np.column_stack([W_ref[:-1], W_ref[1:], run.W[a:b]])).max(axis=1)
            step = step + np.where(mixed, c * D * big, 0.0)
        for i in range(b - a):
            tol[a + i + 1] = decay * tol[a + i] + step[i]
        solver_allowance[a + 1: b + 1] = solver  # local errors summed, never decayed (conservative)
    V = 0.5 * B * F[:, 3] + m
    W = V0 * np.exp(-bs * t) - V
    held = run.held()
    d = run.inputs[held] - F[:, 0]
    d[0] = 0.0
    tol_round = rnd * (V0 * np.exp(-bs * t) + 0.5 * B * F[:, 3])
    tol_d = rnd * (np.abs(run.inputs[held]) + abs_ku)
    return TimeReference(m, W, V, d, tol + solver_allowance, tol_round, tol_d, crossings)


# -- reference 2: direct quadrature of cubic splines of the profiles -------------------------


class DirectQuadrature:
    """Exact integrals of cubic-spline interpolants of grid values (4-point Gauss-Legendre per interval).

    ``K_at(i, y)``: K(x_i, y) for 0 <= y < x_i; ``K_nodes``: K on the grid (lower triangle; its row
    splines give the y-derivatives in the error bound, O(dx^2) from the closed form's); ``k_at(y)`` and
    ``k_nodes`` -> (k, error bound of k) at y, at the grid.
    Every functional is linear in the nodal values, so each is a matrix built once.
    """

    def __init__(self, x, K_at, K_nodes, k_at, k_nodes):
        n, dx = len(x), float(x[1] - x[0])
        gx, gw = np.polynomial.legendre.leggauss(4)
        yq = ((x[:-1, None] + x[1:, None]) / 2 + dx / 2 * gx).ravel()
        wq = np.tile(dx / 2 * gw, n - 1)
        ys = np.sort(np.concatenate([yq, x]))  # where the bounds take their max
        basis = CubicSpline(x, np.eye(n))  # spline of nodal values, linear in them
        S = basis(yq)
        self.x, self.dx, self.ys = x, dx, ys
        self.Sd = [basis(ys, nu) for nu in range(3)]
        self.mass = S.T @ (wq[:, None] * S)  # ||f||^2 = f^T mass f
        kq, kq_err = k_at(yq)
        self.k_weights = S.T @ (wq * kq)  # (etcla)
        self.k_err_weights = np.abs(S).T @ (wq * kq_err)
        inner = np.zeros((n, len(yq)))
        for i in range(1, n):
            below = yq < x[i]
            inner[i, below] = K_at(i, yq[below]) * wq[below]
        self.volterra = inner @ S  # int_0^{x_i} K(x_i, y) u(y) dy
        self.Kd = np.zeros((3, n, len(ys)))
        for i in range(1, n):
            row, below = CubicSpline(x[: i + 1], K_nodes[i, : i + 1]), ys <= x[i]
            for nu in range(3):
                self.Kd[nu, i, below] = row(ys[below], nu)
        k_nodes, k_nodes_err = k_nodes
        # an error of k enters the exact integral and, through pbetc's nodal k, the trapezoid sum
        self.k_err_weights += trapezoid(np.eye(n), x, axis=1) * k_nodes_err
        kspl = CubicSpline(x, k_nodes)
        self.kd = [kspl(ys, nu) for nu in range(3)]

    def w(self, u):
        return u - u @ self.volterra.T  # (ctbtd)

    def nw2(self, u):
        w = self.w(u)
        return np.einsum("ij,jk,ik->i", w, self.mass, w)

    def ku(self, u):
        return u @ self.k_weights

    def bounds(self, u):
        """Bounds on |trapezoid - exact| of int k u and of ||w||^2, per profile."""
        h2 = self.dx**2 / 12
        su = [u @ S.T for S in self.Sd]
        w = self.w(u)
        sw = [w @ S.T for S in self.Sd]
        kd = self.kd
        f_k = kd[2] * su[0] + 2 * kd[1] * su[1] + kd[0] * su[2]  # (k u)''
        b_ku = h2 * np.abs(f_k).max(axis=1) + np.abs(u) @ self.k_err_weights
        outer = h2 * np.abs(2 * (sw[1] ** 2 + sw[0] * sw[2])).max(axis=1)  # (w^2)''
        b_nw2 = np.empty(len(u))
        for r in range(len(u)):
            g = self.Kd[2] * su[0][r] + 2 * self.Kd[1] * su[1][r] + self.Kd[0] * su[2][r]  # (K u)'' per row
            delta = self.x * h2 * np.abs(g).max(axis=1)
            b_nw2[r] = outer[r] + trapezoid(delta * (2 * np.abs(w[r]) + delta), self.x)
        return b_ku, b_nw2


def paper_quadrature(design) -> DirectQuadrature:
    """K from the closed form (Bessel I1), k = wp K(1,y) + K_x(1,y) (ase1) with K_x by scipy.differentiate."""
    plant = design.plant
    x, lam = plant.grid.x, float(plant.lam[0])
    lb, wp = lam / plant.eps, plant.q - lam / (2 * plant.eps)  # (rt) for constant lambda

    def k_at(y):
        y = np.asarray(y, dtype=float)
        dK = derivative(lambda X, Y: bessel_kernel(lb, plant.theta1, X, Y), np.ones_like(y), args=(y,),
                        step_direction=1)  # one-sided: x >= 1 >= y stays in the kernel's domain
        assert np.all(dK.success), "scipy.differentiate did not converge for K_x(1, y)"
        return wp * bessel_kernel(lb, plant.theta1, 1.0, y) + dK.df, np.abs(dK.error)

    K_nodes = np.tril(bessel_kernel(lb, plant.theta1, x[:, None], x[None, :]))
    return DirectQuadrature(x, lambda i, y: bessel_kernel(lb, plant.theta1, x[i], y), K_nodes, k_at, k_at(x))


def spline_quadrature(design, K=None) -> DirectQuadrature:
    """K and k interpolated from pbetc's numerical kernels (``K`` replaces K, for the negative check)."""
    x = design.plant.grid.x
    K = design.kernels.K if K is None else K
    rows = {}

    def K_at(i, y):
        if i not in rows:
            rows[i] = CubicSpline(x[: i + 1], K[i, : i + 1])
        return rows[i](y)

    k = CubicSpline(x, design.kernels.k)
    return DirectQuadrature(x, K_at, K, lambda y: (k(y), np.zeros_like(y)), (design.kernels.k, np.zeros_like(x)))


# -- the cases ---------------------------------------------------------------------------------


def _paper_u0(design):
    x = design.plant.grid.x
    return 10 * x**2 * (x - 1) ** 2


def _build(case: str) -> Run:
    if case == "paper-p-cetc":  # events at 0, 5.3, 16.6 s
        d = paper_design("p-cetc", 1.0)
        return simulated_run(d, _paper_u0(d), "p-cetc", 1.0, 20.0, 0.001)
    if case == "paper-p-petc":
        d = paper_design("p-petc", 1.0)
        return simulated_run(d, _paper_u0(d), "p-petc", 1.0, 20.0, 0.001)
    if case == "varying-p-cetc":  # Dirichlet, lambda(x) = 0.5 + 0.25 sin(pi x); c = 0.1 for several events
        d = varying_design("p-cetc", 0.1)
        return simulated_run(d, varying_u0(d.plant), "p-cetc", 0.1, 5.0, VARYING_DT)
    if case == "paper-p-cetc-robust-disturbed":
        d = paper_design("p-cetc", 1.0)
        return disturbed_robust_run(d, _paper_u0(d), 1.0, 10.0, 0.001, amplitude=0.4)
    raise KeyError(case)


_RUNS: dict = {}


def run_of(case: str) -> Run:
    if case not in _RUNS:
        _RUNS[case] = _build(case)
    return _RUNS[case]


_TIME: dict = {}


def time_reference(case: str):
    """Functionals by the trapezoid rule (scipy) and m by solve_ivp, cached per case."""
    if case not in _TIME:
        run = run_of(case)
        kern = run.design.kernels
        F, abs_ku = trapezoid_functionals(run.design.plant.grid.x, kern.K, kern.k, run.u)
        _TIME[case] = (F, abs_ku, integrate_m(run, F, abs_ku))
    return _TIME[case]


def free_runs() -> None:
    """Drop the cached runs and references (they hold every profile, about 100 MB)."""
    _RUNS.clear()
    _TIME.clear()


def worst_ratio(diff, tol):
    """max |diff| / tol over the samples with tol > 0 (t > 0)."""
    diff, tol = np.abs(diff), np.asarray(tol)
    keep = tol > 0
    return float((diff[keep] / tol[keep]).max())


def max_rel(diff, ref):
    return float(np.abs(diff).max() / np.abs(ref).max())
