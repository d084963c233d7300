"""Output feedback: the design, the trigger on the estimate, the two engines and the closed loop.

* the output-feedback design's numbers against their definitions (the 4-term split, vartheta by an
  independent quadrature, B_min scaling by 4/3) and its refusals (collocated sensing, PETC with a
  measurement period above tau);
* m and chi of the trigger on the estimate against ``scipy.integrate.solve_ivp`` on smooth synthetic
  samples (the forcing with beta3 y~^2 and the raised barrier);
* the plain and the modal engine: the same events and inputs;
* the closed loop on the paper's example: every strategy converges, the invariants hold where they are
  proven, and without the injection terms the barrier is violated (negative control).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp, trapezoid

from pbetc_core import ParameterError, Plant, load_config
from pbetc_core.config import ConfigError
from pbetc_core.design import design_triggers
from pbetc_core.lyapunov import PerformanceState
from pbetc_core.model import PlantModel
from pbetc_core.observer_kernels import observer_gains
from pbetc_core.output_design import design_output_feedback
from pbetc_core.output_feedback import (
    InjectionBarrier,
    OutputPerformanceState,
    OutputPerformanceTracker,
    OutputSamples,
)
from pbetc_core.output_scenario import output_scenario
from pbetc_core.simulate_output import simulate_output
from tests.helpers import VARYING, VARYING_DT


def output_config(strategy="p-cetc", c=1.0, robust=False, **observer):
    values = {"trigger.strategy": strategy, "trigger.c": c, "trigger.robust": robust, "trigger.feedback": "output",
              "observer.rate": 0.2}
    values.update({f"observer.{k}": v for k, v in observer.items()})
    return load_config(None).override(**values)


def test_the_design_splits_d_dot_into_four_terms_and_adds_the_output_error():
    plant = Plant.from_spec(0.1, "0.25", 2.0, 1, 0, 201)
    sf = design_triggers(plant)
    out = design_output_feedback(plant, rate=0.2, split=4.0)
    t = out.trigger
    assert t.alpha1 == pytest.approx(4 / 3 * sf.alpha1, rel=1e-12) and t.alpha2 == pytest.approx(4 / 3 * sf.alpha2)
    assert t.rho1 == pytest.approx(4 / 3 * sf.rho1, rel=1e-12)
    assert t.B_min == pytest.approx(4 / 3 * sf.B_min, rel=1e-12)  # (Bs) is linear in beta1, beta2
    gains = observer_gains(plant, 0.2)
    vartheta = trapezoid(sf.kernels.k * gains.p1, plant.grid.x)  # p10 = 0 here
    assert out.vartheta == pytest.approx(vartheta, rel=1e-12)
    assert out.alpha3 == pytest.approx(4 * vartheta**2) and out.beta3 == pytest.approx(out.alpha3 / (1 * 0.1))
    assert t.tau < sf.tau  # a larger B (rho) and rho1
    assert t.conditions["observer_stable"].ok and t.conditions["observer_stable"].margin == gains.decay_rate
    assert "measured, not guaranteed" in out.guarantees["true_V"]


def test_a_smaller_split_trades_beta3_for_tau_and_admits_petc_at_10_ms():
    plant = Plant.from_spec(0.1, "0.25", 2.0, 1, 0, 201)
    sf = design_triggers(plant)
    equal, lean = (design_output_feedback(plant, rate=0.2, split=s) for s in (4.0, 3.2))
    assert lean.trigger.alpha1 == pytest.approx(3.2 / 3 * sf.alpha1, rel=1e-12)
    assert lean.alpha3 == pytest.approx(16 * lean.vartheta**2) and lean.beta3 == pytest.approx(4 * equal.beta3)
    assert equal.trigger.tau < 0.01 <= lean.trigger.tau
    osc = output_scenario(output_config("p-petc", split=3.2, measurement_period=0.01))
    assert osc.design.trigger.h == pytest.approx(0.01) and osc.measurement_period == 0.01
    with pytest.raises(ParameterError, match="observer.split > 3"):
        output_scenario(output_config(split=3.0))


def test_petc_h_is_designed_from_the_measurement_period_and_refused_above_tau():
    d = output_scenario(output_config("p-petc", split=4.0)).design
    assert d.trigger.h == pytest.approx(math.floor(d.trigger.tau / 1e-3) * 1e-3) and d.trigger.chosen["h"]
    assert d.trigger.h == pytest.approx(0.008)
    with pytest.raises(ParameterError, match="hjgfs"):
        output_scenario(output_config("p-petc", split=4.0, measurement_period=0.01))
    with pytest.raises(ParameterError, match="hjgfs"):  # h given: the paper's 10 ms is above tau = 8 ms here
        output_scenario(output_config("p-petc", split=4.0, h=0.01))


def test_bad_output_feedback_parameters_are_refused_by_name():
    with pytest.raises(ParameterError, match="collocated is not implemented"):
        output_scenario(output_config(sensing="collocated"))
    with pytest.raises(ParameterError, match="observer.sensing"):
        output_scenario(output_config(sensing="x1"))
    with pytest.raises(ConfigError, match="trigger.feedback"):
        _ = load_config(None).override(**{"trigger.feedback": "both"}).feedback
    with pytest.raises(ParameterError, match="multiple of plant.dt"):
        output_scenario(output_config(measurement_period=0.0015))
    with pytest.raises(ParameterError, match="rate nu >= 0"):
        output_scenario(output_config(rate=-0.1))
    with pytest.raises(ParameterError, match="observer_stable"):  # the Neumann target's Robin coefficient < 0
        output_scenario(output_config(rate=1.0))
    with pytest.raises(ParameterError, match="observer.corner must be one of auto, P00, P11"):
        output_scenario(output_config(corner="P01"))


def test_the_p11_corner_is_a_faster_observer_whose_closed_loop_is_only_measured():
    """observer.corner P11 on the paper's (Neumann) plant: P(1,1) = 0, the boundary gain p10 = P(0,0) =
    -(int lambda + nu)/(2 eps), the target keeps q and decays at nu + eps s^2 (s tan s = q) even where
    P00 is refused; the design says that its closed loop is measured, not proven. Default and P00 are one."""
    default = output_scenario(output_config()).design
    assert output_scenario(output_config(corner="P00")).design.gains is default.gains
    assert default.gains.p10 == pytest.approx(0.0, abs=1e-12) and default.guarantees["closed_loop"].startswith("proven")
    fast = output_scenario(output_config(rate=1.0, corner="P11")).design
    plant = fast.plant
    assert fast.gains.p11 == 0.0
    assert fast.gains.p10 == pytest.approx(-(plant.grid.integrate(plant.lam) + 1.0) / (2 * plant.eps), rel=1e-12)
    s = 0.0  # s tan s = q by bisection, independent of target_decay_rate's bracket
    lo, hi = 0.0, math.pi / 2 - 1e-12
    for _ in range(200):
        s = (lo + hi) / 2
        lo, hi = (s, hi) if s * math.tan(s) < plant.q else (lo, s)
    assert fast.gains.decay_rate == pytest.approx(1.0 + plant.eps * s * s, rel=1e-9)
    assert fast.guarantees["closed_loop"].startswith("measured, not guaranteed") and "w^(0)" in \
        fast.guarantees["closed_loop"]
    assert fast.guarantees["barrier"].startswith("proven") and fast.guarantees["trigger"].startswith("proven")


def test_m_and_chi_of_the_estimate_trigger_match_solve_ivp_on_smooth_samples():
    """Synthetic smooth functionals; the trigger's rule against DOP853 (no event: U held at ku(0))."""
    d = output_scenario(output_config(c=0.7)).design
    p = d.trigger
    state = OutputPerformanceState(d, c=0.7)
    inj = InjectionBarrier(d)
    D, n = 1e-3, 2000
    t = np.arange(n + 1) * D

    def f(tt):  # ku, u1, nu2, nw2, y~, <phi, w^>, w^(0)
        tt = np.asarray(tt)
        return (0.3 * np.sin(tt) + 0.1, 0.2 * np.cos(2 * tt), 0.05 + 0.01 * np.sin(tt) ** 2,
                0.04 + 0.01 * np.cos(tt) ** 2, 0.01 * np.exp(-tt) * np.cos(3 * tt), 0.02 * np.sin(tt), 0.0 * tt)

    ku, u1, nu2, nw2, y, phw, w0 = f(t)
    pi = inj.power(phw, w0, y)
    inj.start(0.0, float(pi[0]))
    chi = np.concatenate([[0.0], inj.extend(t[1:], pi[1:])])
    s = OutputSamples(t, ku, u1, nu2, nw2, y, chi)
    state.start(s[0])
    _, m, W, _ = state.advance(s[1:])
    U, V0 = float(ku[0]), state.V0

    def rhs(tt, z):
        k, a, b, c2, yy, ph, _ = f(tt)
        mm, ch = z
        pi_t = p.B * yy * ph + d.beta3 * yy**2
        Wt = V0 * np.exp(-p.b_star * tt) + ch - 0.5 * p.B * c2 - mm
        return [-p.eta * mm - p.rho * (U - k) ** 2 + p.beta1 * b + p.beta2 * a**2 + d.beta3 * yy**2 + 0.7 * Wt,
                -p.b_star * ch + pi_t]

    sol = solve_ivp(rhs, (0, t[-1]), [p.m0, 0.0], method="DOP853", t_eval=t, rtol=1e-12, atol=1e-15,
                    dense_output=True)
    m_ref, chi_ref = sol.y
    W_ref = V0 * np.exp(-p.b_star * t) + chi_ref - 0.5 * p.B * nw2 - m_ref
    # error bound of the rule (exact linear part, forcing linear between samples): T D^2/8 max |g''|,
    # with g'' of each forcing by finite differences on a grid ten times finer
    fine = np.linspace(0, t[-1], 10 * n + 1)
    k_, a_, b_, c_, y_, ph_, _ = f(fine)
    chi_f = sol.sol(fine)[1]
    g_chi = p.B * y_ * ph_ + d.beta3 * y_**2
    g_m = (-p.rho * (U - k_) ** 2 + p.beta1 * b_ + p.beta2 * a_**2 + d.beta3 * y_**2
           + 0.7 * (V0 * np.exp(-p.b_star * fine) + chi_f - 0.5 * p.B * c_))
    h = fine[1] - fine[0]

    def bound(g):
        return t[-1] * D**2 / 8 * np.abs(np.diff(g, 2) / h**2).max() + 1e-13

    print("max |m - m_ref|", np.abs(m - m_ref[1:]).max(), "bound", bound(g_m), "|chi - chi_ref|",
          np.abs(chi - chi_ref).max(), "bound", bound(g_chi))
    assert np.abs(chi - chi_ref).max() <= bound(g_chi)
    assert np.abs(m - m_ref[1:]).max() <= bound(g_m) + 0.7 * t[-1] * bound(g_chi)  # chi enters g of m
    np.testing.assert_allclose(W, W_ref[1:], atol=2 * (bound(g_m) + bound(g_chi)) * (1 + 0.7 * t[-1]))
    # and the forcing really carries the two injection terms: without them the same comparison fails
    bare = PerformanceState(p, c=0.7)
    bare.start(s[0])
    _, m_bare, _, _ = bare.advance(s[1:])
    assert np.abs(m_bare - m_ref[1:]).max() > 100 * bound(g_m)


def test_output_samples_keep_their_fields_when_indexed():
    s = OutputSamples(*(np.arange(5.0) + k for k in range(7)))
    for part in (s[1:3], s.window(1, 3), s[np.array([1, 2])]):
        assert isinstance(part, OutputSamples)
        np.testing.assert_array_equal(part.chi, [7.0, 8.0])
    assert s.at(2).innovation == 7.0


def test_a_tracker_recomputes_the_controllers_values_from_its_samples_and_events():
    """What a monitor does: the controller's samples and update instants give its m, W^, V^ back."""
    osc = output_scenario(output_config("p-cetc", c=0.5))
    model = PlantModel(osc.design.plant, osc.scenario.dt)
    ctrl = osc.controller(model)
    u = np.array(osc.scenario.u0)
    ctrl.start(ctrl.observer.output(u))
    rows, m, W, upd = [ctrl.last], [ctrl.trigger.state.m], [ctrl.trigger.state.W], [True]
    for n in range(1, 3001):
        u = model.step(u, ctrl.U)
        res = ctrl.step(ctrl.observer.output(u), n * osc.scenario.dt)
        rows.append(ctrl.last)
        m.append(float(res.m[0]))
        W.append(float(res.W[0]))
        upd.append(res.event)
    assert sum(upd) >= 3
    s = OutputSamples(*(np.concatenate([getattr(r, f) for r in rows]) for f in
                        ("t", "ku", "u1", "nu2", "nw2", "innovation", "chi")))
    V_t, W_t, m_t = OutputPerformanceTracker(osc.design, 0.5).observe_all(s, np.array(upd))
    # the same rule; a block through a linear filter against sample-by-sample steps: rounding
    np.testing.assert_allclose(m_t, m, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(W_t, W, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(V_t, 0.5 * osc.design.trigger.B * s.nw2 + np.array(m), rtol=1e-9)


@pytest.mark.parametrize("strategy, robust", [("p-cetc", False), ("r-petc", False), ("p-stc", False),
                                              ("p-cetc", True)])
def test_plain_and_modal_engines_give_the_same_events(strategy, robust):
    osc = output_scenario(output_config(strategy, robust=robust))
    a, b = (simulate_output(osc, horizon=4.0, engine=e) for e in ("plain", "modal"))
    print(f"{strategy}{' robust' if robust else ''}: {a.updates} updates, inputs differ by "
          f"{np.abs(a.inputs - b.inputs).max() / np.abs(a.inputs).max() if a.updates == b.updates else None}")
    assert a.updates == b.updates >= 3
    np.testing.assert_allclose(a.event_times, b.event_times, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=1e-8, atol=1e-12)
    for key in ("norm_u", "norm_e", "V_hat", "barrier"):
        np.testing.assert_allclose(a.traces[key], b.traces[key], rtol=1e-7)
    assert b.engine == "modal" and simulate_output(osc, horizon=0.5, engine="blocks").engine == "modal"


def test_plain_and_modal_engines_agree_on_a_lambda_of_x_dirichlet_loop():
    cfg = load_config(None).override(**{
        "plant.eps": VARYING["eps"], "plant.lambda": VARYING["lam"], "plant.q": VARYING["q"], "plant.theta1": 0,
        "plant.theta2": 1, "plant.dt": VARYING_DT, "plant.u0": "10*sin(pi*x)*x", "trigger.B": None,
        "trigger.eta": None, "trigger.c": 0.1, "trigger.feedback": "output", "observer.rate": 0.5})
    osc = output_scenario(cfg)
    a, b = (simulate_output(osc, horizon=3.0, engine=e) for e in ("plain", "modal"))
    assert a.updates == b.updates >= 3
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=1e-8, atol=1e-12)
    assert not a.invariant_violation_counts


FAMILIES = ["r-cetc", "p-cetc", "r-petc", "p-petc", "r-stc", "p-stc"]


@pytest.mark.parametrize("strategy", FAMILIES)
def test_every_strategy_converges_with_output_feedback(strategy):
    res = simulate_output(output_scenario(output_config(strategy)), horizon=60.0, engine="modal")
    tr = res.traces
    summary = res.summary()
    print(f"{strategy}: {res.updates} updates, min dwell {res.min_dwell_s:.4f} s, ||u(60)|| "
          f"{tr['norm_u'][-1]:.4g}, ||u - u^|| decays at {summary['observer_error']['decay_rate_fit']:.4f} "
          f"(target {res.target_decay_rate:.4f}), violations {res.invariant_violation_counts}")
    assert tr["norm_u"][-1] < 0.2 * tr["norm_u"][0]
    late = tr["t"] >= 30
    assert tr["norm_u"][late][-1] < tr["norm_u"][late][0]
    assert summary["observer_error"]["decay_rate_fit"] == pytest.approx(res.target_decay_rate, rel=0.01)
    assert summary["m_min"] > 0 and res.min_dwell_s >= res.measurement_period
    if "stc" not in strategy:  # proven for CETC and PETC (docs/observer.md); STC is measured
        assert not res.invariant_violation_counts


def test_with_the_p11_corner_the_loop_converges_the_error_decays_at_its_rate_and_the_barrier_holds():
    res = simulate_output(output_scenario(output_config("p-cetc", rate=2.0, corner="P11")), horizon=8.0,
                          engine="modal")
    summary = res.summary()
    tr = res.traces
    print(f"P11, nu = 2: {res.updates} updates, ||u(8)|| {tr['norm_u'][-1]:.4g}, ||u - u^|| decays at "
          f"{summary['observer_error']['decay_rate_fit']:.4f} (target {res.target_decay_rate:.4f})")
    assert summary["observer_P11"] == 0.0 and summary["observer_P00"] < 0
    assert summary["observer_error"]["decay_rate_fit"] == pytest.approx(res.target_decay_rate, rel=0.05)
    assert not res.invariant_violation_counts and summary["m_min"] > 0
    assert tr["norm_u"][-1] < 0.5 * tr["norm_u"][0]


def test_without_the_injection_terms_the_estimate_leaves_its_barrier(monkeypatch):
    """Negative control: the trigger on u^ with the state-feedback forcing (no beta3 y~^2, no chi) lets
    V^ rise above its barrier e^{-b* t} V^0; with them (the design) it never does."""
    osc = output_scenario(output_config("p-cetc"))
    designed = simulate_output(osc, horizon=2.0, engine="modal")
    assert not designed.invariant_violation_counts
    monkeypatch.setattr(OutputPerformanceState, "_forcing", lambda self, s, d2: PerformanceState._forcing(self, s, d2))
    monkeypatch.setattr(OutputPerformanceState, "_rest_forcing",
                        lambda self, s, i: PerformanceState._rest_forcing(self, s, i))
    bare = simulate_output(osc, horizon=0.2, engine="modal")
    print("without the injection terms:", bare.invariant_violation_counts, bare.invariant_violations[:1])
    assert bare.invariant_violation_counts.get("barrier", 0) > 0
