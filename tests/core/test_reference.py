"""V, W, m, d and U of pbetc against a computation that is not the code under test.

Nothing in the reference calls PerformanceState, PerformanceTracker, ProfileFunctionals or the
trapezoid helpers of Grid. A closed loop run by pbetc gives the sampled profiles u(x_i, t_n) and
the input history (t_j, U_j); from these alone the test recomputes

* m by ``scipy.integrate.solve_ivp`` (DOP853, rtol 1e-12) of
  dm/dt = -eta m - rho d^2 + beta1 ||u||^2 + beta2 u(1)^2 + c W          (ggl)
  (c max{0, W} for the robust variant, (ggld)), with d = U_j - int k u (dt), W = e^{-b* t} V0 - V
  (aacbnmh), V = B/2 ||w||^2 + m (abx), V0 = V(0) (asf), restarted at every event. Between samples
  the functionals int k u, u(1), ||u||^2, ||w||^2 are cubic splines in time on each inter-event
  interval; pbetc instead interpolates the whole forcing g linearly (lyapunov.py). The spatial rule
  here is pbetc's (trapezoid, written with scipy.integrate.trapezoid) on purpose, so that this
  comparison isolates the time rule;
* ||w||^2 with w = u - int_0^x K(x,y) u(y) dy (ctbtd), and U_j = int k u(t_j) (etcla), by direct
  quadrature: exact integrals (4-point Gauss-Legendre per grid interval) of cubic splines of u and w,
  with K from the closed form ``bessel_kernel`` for the paper example and a row-wise spline of pbetc's
  numerical K for a spatially varying lambda(x) (the solver is tested by the inversion identity), and
  k from the closed form by numerical differentiation (ase1), or a spline of pbetc's k.

Tolerances are error bounds of the two rules evaluated on the data, not factors:

* time: the forcing of both integrations agrees at the samples; between them pbetc's linear
  interpolant of the reference forcing g (C^2, from the splines) errs by at most D^2/8 max|g''|
  on a step D, and the linear part is exact in both, so the difference obeys
  e_{n+1} <= e^{-a D} e_n + D^3/8 max_[t_n, t_n+1] |g''| with a = eta + c (robust: a = eta, and on
  a step where the sign of W is not the same for both the branch term adds c D max|W|), plus the
  solver's accumulated local error (nfev (rtol |m| + atol)) and float rounding of the sums;
* space: the composite trapezoid rule on [a, b] errs by at most (b - a) dx^2/12 max|f''| (f the
  spline integrand); for ||w||^2 the inner Volterra integrals err by delta_i <= x_i dx^2/12 max|g_i''|
  and add trap(delta (2|w| + delta)).

Measured differences are printed (pytest -s); each comparison is also shown to fail for a wrong
rho, for c W in place of c max{0, W}, and for a kernel solved with lambda(x) in place of lambda(y).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from pbetc_core.kernels import _goursat, bessel_kernel
from tests.core.reference import (
    DirectQuadrature,
    Run,
    free_runs,
    integrate_m,
    max_rel,
    paper_quadrature,
    rounding_bound,
    run_of,
    spline_quadrature,
    time_reference,
    worst_ratio,
)

pytestmark = pytest.mark.slow  # the independent reference (solve_ivp, quad): make test-fast leaves it out


@pytest.fixture(scope="module", autouse=True)
def _free_the_runs():
    """The runs hold every profile (about 100 MB); keep them for this module only."""
    yield
    free_runs()


TIME_CASES = ["paper-p-cetc", "paper-p-petc", "varying-p-cetc", "paper-p-cetc-robust-disturbed"]
SPACE_CASES = ["paper-p-cetc", "paper-p-petc", "varying-p-cetc"]


# -- tests -------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", TIME_CASES)
def test_m_W_V_and_d_match_solve_ivp_of_the_sampled_functionals(case):
    """pbetc's m, W, V, d at every sample against (ggl)/(ggld) integrated by solve_ivp."""
    run = run_of(case)
    F, abs_ku, ref = time_reference(case)
    assert len(run.events) >= 3, f"{case}: only {len(run.events)} updates; the case should cover several"
    # the input history is the one of the sampled profiles: U_j = int k u(t_j) (etcla), same rule
    U_ref = F[run.events, 0]
    bound = rounding_bound(run.u.shape[1]) * abs_ku[run.events]
    assert np.all(np.abs(run.inputs - U_ref) <= bound), (run.inputs, U_ref)
    tol_W = ref.tol_m + ref.tol_round
    ratios = {"m": worst_ratio(run.m - ref.m, ref.tol_m), "W": worst_ratio(run.W - ref.W, tol_W),
              "V": worst_ratio(run.V - ref.V, tol_W)}
    d_err = np.abs(np.sqrt(run.d2) - np.abs(ref.d))
    ratios["d"] = worst_ratio(d_err, ref.tol_d + 1e-300)
    print(f"\n{case}: {len(run.events)} updates; max rel diff m {max_rel(run.m - ref.m, ref.m):.2e}, "
          f"W {max_rel(run.W - ref.W, ref.W):.2e}, V {max_rel(run.V - ref.V, ref.V):.2e}, "
          f"max |dm| {np.abs(run.m - ref.m).max():.3e} (tol {ref.tol_m.max():.3e}); "
          f"max |diff|/tol: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()))
    assert max(ratios.values()) <= 1.0, ratios


@pytest.mark.parametrize("case", TIME_CASES)
def test_events_are_where_the_reference_trigger_fires(case):
    """Gamma (mgw)/(mgwd) from the reference d, m, W matches pbetc's, and the updates are where it says:
    CETC at the first sample with Gamma > 0, PETC at t = n h with Gamma~ > 0 (tildeGqwrefa)."""
    run = run_of(case)
    _, _, ref = time_reference(case)
    p, c = run.design, run.c
    weight = np.maximum(ref.W, 0.0) if run.robust else ref.W
    tol_d2 = ref.tol_d * (2 * np.abs(ref.d) + ref.tol_d)
    tol_W = ref.tol_m + ref.tol_round
    gamma = ref.d**2 - p.gamma * ref.m - (c / p.rho) * weight
    tol = tol_d2 + p.gamma * ref.tol_m + (c / p.rho) * tol_W
    assert worst_ratio(run.gamma - gamma, tol) <= 1.0
    event = np.zeros(len(run.t), bool)
    event[run.events[1:]] = True
    if "petc" in case:
        h = p.h
        check = np.abs(run.t / h - np.rint(run.t / h)) < 1e-6
        tilde = ((p.a + p.gamma * p.rho) * np.exp(p.a * h) * ref.d**2 - p.gamma * p.rho * ref.d**2
                 - p.gamma * p.a * ref.m - (p.a * c / p.rho) * np.exp(-c * h) * weight)
        tol = (((p.a + p.gamma * p.rho) * np.exp(p.a * h) + p.gamma * p.rho) * tol_d2 + p.gamma * p.a * ref.tol_m
               + (p.a * c / p.rho) * np.exp(-c * h) * tol_W)
        assert np.all(check[event])
        fires, decided = tilde > tol, np.abs(tilde) > tol
        assert np.array_equal((fires & check)[decided], event[decided])
    else:
        fires, decided = gamma > tol, np.abs(gamma) > tol
        assert np.array_equal(fires[decided], event[decided])
    # CETC updates sit just past a zero of Gamma, often within the tolerance: those are not decided
    print(f"\n{case}: sign of Gamma decided at {decided.mean():.2%} of the samples, "
          f"at {decided[event].sum()} of {event.sum()} updates after t = 0")
    assert decided.mean() > 0.99


def test_robust_case_crosses_the_barrier_and_needs_the_max():
    """(ggld): the disturbance drives W below 0 and back, so the max{0, W} branch matters; integrating
    (ggl) (c W) instead must fail the same tolerance."""
    case = "paper-p-cetc-robust-disturbed"
    run = run_of(case)
    F, abs_ku, ref = time_reference(case)
    negative = ref.W < 0
    flips = np.flatnonzero(np.diff(negative.astype(int)))
    assert flips.size >= 2, f"W should go below the barrier and back, sign changes at {run.t[flips + 1]}"
    assert 1 <= ref.crossings <= 4 * flips.size
    wrong = integrate_m(run, F, abs_ku, robust=False)
    worst = worst_ratio(run.m - wrong.m, ref.tol_m)
    print(f"\nW < 0 on {negative.mean():.0%} of the samples, {flips.size} sign changes, {ref.crossings} mixed-branch "
          f"steps; reference with c W instead of c max(0, W): max |dm|/tol {worst:.3g}")
    assert worst > 1e3


def test_a_wrong_rho_fails_the_m_comparison():
    """The tolerance is tight enough to see rho off by 1e-4 (rho d^2 in (ggl))."""
    run = run_of("paper-p-cetc")
    F, abs_ku, ref = time_reference("paper-p-cetc")
    wrong = integrate_m(run, F, abs_ku, rho=run.design.rho * (1 + 1e-4))
    worst = worst_ratio(run.m - wrong.m, ref.tol_m)
    print(f"\nrho (1 + 1e-4): max |dm|/tol {worst:.3g}")
    assert worst > 10


def _checked_samples(run: Run, every_s: float = 0.25) -> np.ndarray:
    stride = int(round(every_s / run.dt))
    return np.unique(np.concatenate([np.arange(0, len(run.t), stride), run.events, run.events[1:] - 1,
                                     [len(run.t) - 1]]))


def _quadrature(case: str, K=None) -> DirectQuadrature:
    run = run_of(case)
    return paper_quadrature(run.design) if case.startswith("paper") and K is None else spline_quadrature(run.design, K)


def _space_ratios(case: str, quad: DirectQuadrature):
    run = run_of(case)
    _, _, ref = time_reference(case)
    p = run.design
    idx = _checked_samples(run)
    u = run.u[idx]
    nw2, ku = quad.nw2(u), quad.ku(u)
    b_ku, b_nw2 = quad.bounds(u)
    t = run.t[idx]
    # V and W with ||w||^2 by quadrature and m from the time reference
    V = 0.5 * p.B * nw2 + ref.m[idx]
    W = (0.5 * p.B * nw2[0] + p.m0) * np.exp(-p.b_star * t) - V
    tol_V = 0.5 * p.B * b_nw2 + ref.tol_m[idx] + ref.tol_round[idx]
    tol_W = tol_V + 0.5 * p.B * b_nw2[0] * np.exp(-p.b_star * t)
    # U_j at the events (etcla) and d = U_j - int k u (dt) at every checked sample
    pos = np.searchsorted(idx, run.events)
    U = ku[pos]
    held = run.held()[idx]
    d = (U[held] - ku)[1:]  # idx[0] is t = 0, where d = 0 by definition
    tol_d = (b_ku[pos][held] + b_ku)[1:]
    out = {"V": (run.V[idx] - V, V, tol_V), "W": (run.W[idx] - W, W, tol_W),
           "U": (run.inputs - U, U, b_ku[pos]), "d": (np.sqrt(run.d2[idx[1:]]) - np.abs(d), d, tol_d),
           # the rule alone: B/2 ||w||^2 by scipy's trapezoid (time reference) against the quadrature
           "nw2": (ref.V[idx] - ref.m[idx] - 0.5 * p.B * nw2, 0.5 * p.B * nw2, 0.5 * p.B * b_nw2)}
    return {k: (worst_ratio(diff, tol), max_rel(diff, r)) for k, (diff, r, tol) in out.items()}


@pytest.mark.parametrize("case", SPACE_CASES)
def test_V_W_U_and_d_match_direct_quadrature(case):
    """pbetc's trapezoid V (abx), W (aacbnmh), U_j (etcla) and d (dt) against spline quadrature with
    the kernels K (ctbtd) and k (ase1), within the trapezoid rule's error bound."""
    res = _space_ratios(case, _quadrature(case))
    print(f"\n{case}: max rel diff " + ", ".join(f"{k} {r:.2e}" for k, (_, r) in res.items())
          + "; max |diff|/tol " + ", ".join(f"{k} {w:.3f}" for k, (w, _) in res.items()))
    assert max(w for w, _ in res.values()) <= 1.0, res


def test_a_kernel_solved_with_lambda_x_fails_the_V_comparison():
    """(ctcke1) has lambda(y); the same Goursat solver with lambda(x) gives a K that V must reject."""
    run = run_of("varying-p-cetc")
    plant = run.design.plant
    lam = lambda xx: np.interp(xx, plant.grid.x, plant.lam)  # noqa: E731
    K_wrong, _ = _goursat(plant, lambda xc, yc: lam(np.full_like(yc, xc)) / plant.eps, 2)
    res = _space_ratios("varying-p-cetc", _quadrature("varying-p-cetc", np.tril(K_wrong)))
    print(f"\nK with lambda(x): max |diff|/tol V {res['V'][0]:.2f} (rel {res['V'][1]:.2e}), W {res['W'][0]:.2f}")
    assert res["V"][0] > 1, res


def test_quadrature_matrices_equal_scipy_quad_on_the_same_splines():
    """The matrix form of the direct quadrature is exact for the splines: spot check with scipy's quad."""
    from scipy.integrate import quad

    run = run_of("paper-p-cetc")
    quad_ref = _quadrature("paper-p-cetc")
    x, u = run.design.plant.grid.x, run.u[200]
    p = run.design.plant
    lb = float(p.lam[0]) / p.eps
    su = CubicSpline(x, u)
    w = quad_ref.w(u[None])[0]
    for i in (1, 57, 200):
        inner, _ = quad(lambda y, i=i: bessel_kernel(lb, p.theta1, x[i], y) * su(y), 0.0, x[i], points=x[1:i],
                        limit=400, epsabs=1e-14, epsrel=1e-13)
        assert abs(u[i] - inner - w[i]) <= 1e-12 * np.abs(u).max(), i
    sw = CubicSpline(x, w)
    nw2, _ = quad(lambda y: sw(y) ** 2, 0.0, 1.0, points=x[1:-1], limit=400, epsabs=1e-15, epsrel=1e-13)
    assert abs(nw2 - quad_ref.nw2(u[None])[0]) <= 1e-12 * nw2
    k_nodes = quad_ref.kd[0][np.searchsorted(quad_ref.ys, x)]
    ku, _ = quad(lambda y: CubicSpline(x, k_nodes)(y) * su(y), 0.0, 1.0, points=x[1:-1], limit=400)
    assert abs(ku - quad_ref.ku(u[None])[0]) <= 1e-8 * abs(ku)
