"""The event triggers of Section 3 on the observer's estimate: parameters, conditions and what is proven.

The control law (ctcl) acts on the estimate, U_j = int k u^(t_j) (etcla); d(t) = U_j - int k u^(t)
(dt). The controller transform (ctbtd) of u^, w^ = u^ - int K u^, obeys the target system
(tup)-(tup3) plus the output injection (derived in docs/observer.md):

  w^_t = eps w^_xx + phi(x) y~,  phi = p1 - int_0^x K(x,y) p1(y) dy + theta1 eps K(x,0) p10,
  theta1 w^_x(0) = -theta2 w^(0) + theta1 p10 y~,  w^_x(1) = -wp w^(1) + d,

and d'(t) = -eps k(1) d - int (eps k'' + eps k(1) k + lambda k) u^ + eps (q k(1) + k'(1)) u^(1) - vartheta y~
with vartheta = <k, p1> - theta1 eps k(0) p10: four terms. Splitting (X + Y)^2 <= (1 + delta) X^2 +
(1 + 1/delta) Y^2 with the paper's X^2 <= 3 (...), (ghm) holds with the factor s = 3 (1 + delta) in
place of 3 in rho1 (aaappo), alpha1 (al1), alpha2 (al2) and a fourth, alpha3 = s/(s - 3) vartheta^2,
beta3 = alpha3/(gamma (1 - sigma)) as (betas). s = 4 is the equal split (a + b + c + e)^2 <= 4 (a^2 + b^2 +
c^2 + e^2); a smaller s keeps rho1, beta1, beta2, B, rho nearer the paper's and tau (mdt) larger, for a
larger beta3 (``observer.split``, default 3.2). m gets + beta3 y~^2 in (ggl), and with V^ = B/2 ||w^||^2 + m the paper's
estimate (auri) becomes dV^/dt <= -b* V^ + c W^ + pi(t),
pi = B y~ (<phi, w^> - theta1 eps p10 w^(0)) + beta3 y~^2, which the controller knows. The barrier
is raised by exactly that: barrier(t) = e^{-b* t} V^0 + chi(t), chi' = -b* chi + pi, chi(0) = 0
(:mod:`pbetc_core.output_feedback`), so W^ = barrier - V^ obeys W^' >= -(b* + c) W^ as in (aqur).

The default design uses P(0,0) = 0 in the Neumann case (:func:`pbetc_core.observer_kernels.default_corner`):
p10 = 0, no boundary injection, and the paper's (auri) applies to w^ as it stands. ``corner = "P11"`` sets
P(1,1) = 0 instead (a faster observer, decay nu + eps s^2 with s tan s = q); the barrier inequality still
holds (pi has the boundary term exactly), but the trace w^(0) in pi is not bounded by V^, so the closed
loop's convergence is then measured, not proven (``guarantees``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .design import Condition, TriggerDesign, design_triggers
from .kernels import Kernels
from .model import Plant
from .observer_kernels import ObserverGains, corner_p11, observer_gains
from .strategy import Family, Strategy
from .validation import ParameterError, require

__all__ = ["OutputFeedbackDesign", "design_output_feedback", "SENSING"]

SENSING = ("anti-collocated", "collocated")
"""Sensor placements: x = 0 (implemented) and x = 1 (refused with the reason, see :func:`design_output_feedback`)."""


@dataclass(frozen=True)
class OutputFeedbackDesign:
    """The output-feedback trigger parameters (``trigger``, with the output-injection split) and the observer's.

    ``trigger`` is a :class:`TriggerDesign` whose alpha1, alpha2, rho1, beta1, beta2, a, tau, b, b_star,
    B, eta carry the output-feedback values and whose conditions include the observer's; the trigger
    objects of :mod:`pbetc_core.triggers` run on it unchanged.
    """

    trigger: TriggerDesign
    gains: ObserverGains = field(repr=False)
    vartheta: float    # <k, p1> - theta1 eps k(0) p10: the output error's share of d'(t)
    alpha3: float      # s/(s - 3) vartheta^2 (s = split; 4 vartheta^2 for s = 4)
    beta3: float       # alpha3 / (gamma (1 - sigma))
    phi: np.ndarray = field(repr=False)  # injection profile of the estimated target system
    H_output: float = 0.0  # the output error's share of the self-trigger's H (see _self_trigger_bound)
    guarantees: dict[str, str] = field(default_factory=dict)

    @property
    def plant(self) -> Plant:
        return self.trigger.plant

    @property
    def strategy(self) -> Strategy:
        return self.trigger.strategy

    def check(self, allow_violations: bool = False) -> OutputFeedbackDesign:
        """:meth:`TriggerDesign.check` on the output-feedback conditions; returns ``self``."""
        self.trigger.check(allow_violations)
        return self

    def as_dict(self) -> dict[str, Any]:
        out = self.trigger.as_dict()
        g = self.gains
        out["feedback"] = "output"
        out["observer"] = {
            "rate": g.rate, "kernel": g.method, "P00": float(g.P[0, 0]), "P11": g.p11, "p10": g.p10,
            "target_robin": g.robin, "target_decay_rate": g.decay_rate,
            "p1_max_abs": float(np.max(np.abs(g.p1))), "p1_norm": float(math.sqrt(self.plant.grid.norm2(g.p1))),
            "phi_norm": float(math.sqrt(self.plant.grid.norm2(self.phi))),
            "vartheta": self.vartheta, "alpha3": self.alpha3, "beta3": self.beta3, "H_output": self.H_output,
            "split": self.trigger.rho1 / (self.plant.eps**2 * self.trigger.kernels.k1**2),
        }
        out["guarantees"] = dict(self.guarantees)
        return out


def _guarantees(strategy: Strategy, boundary_injection: bool = False) -> dict[str, str]:
    """What is proven and what is only measured, for this strategy and observer (docs/observer.md has the
    arguments); ``boundary_injection``: the Neumann gain p10 is not 0 (``observer.corner`` P11)."""
    proven = "proven (for the estimated system, whatever the output error): "
    out = {
        "observer": "proven: ||u - u^|| decays at the target error system's slowest rate with a continuous "
                    "measurement; with a sampled one (hold of the output error): measured, not guaranteed",
        "barrier": proven + "V^ = B/2 ||w^||^2 + m <= e^{-b* t} V^0 + chi(t), chi' = -b* chi + pi(t)",
        "closed_loop": "proven with a continuous measurement: the barrier's chi decays with the output error, "
                       "so u^ and u converge exponentially; with a sampled measurement: measured, not guaranteed",
        "true_V": "measured, not guaranteed: the true state's V = B/2 ||w||^2 + m against the same barrier",
    }
    if boundary_injection:
        out["closed_loop"] = ("measured, not guaranteed: with the boundary injection p10 = P(0,0) != 0 "
                              "(observer.corner P11) pi contains B y~ eps p10 w^(0), and the trace w^(0) is not "
                              "bounded by V^, so chi need not decay with the output error; the barrier inequality "
                              "and the observer's decay still hold")
    if strategy.family is Family.STC:
        out["trigger"] = ("measured, not guaranteed: the self-trigger's bound (bbv111d) on d^2 over the coming "
                          "interval needs the future output error, which the controller does not know; it uses "
                          "H = H_coefficient ||u^||^2 + H_output y~^2 with y~ frozen at its value at the event, "
                          "and tau when H = 0 (Gamma <= 0, m > 0 and the barrier are checked, not implied)")
    elif strategy.family is Family.PETC:
        out["trigger"] = proven + "Gamma <= 0 between checks by (ineq) with the output split, m > 0, dwell >= h"
    else:
        out["trigger"] = proven + "Gamma <= 0, m > 0 (Lemma 1), dwell >= tau (mdt) with the output split"
    return out


def _self_trigger_bound(plant: Plant, k_norm: float, p1: np.ndarray) -> float:
    """H_output: with the output error held at its value y~_j over the interval, (anx) for u^ becomes
    ||u^(t)||^2 <= e^{2 lambda_max (t - t_j)} ((1 + eps^2 ||k||^2/lambda_max^2) ||u^_j||^2 + C2 y~_j^2/lambda_max),
    C2 = ||p1||^2/(4 delta), where y~ <p1, u^> <= delta ||u^||^2 + C2 y~^2 and delta ||u^||^2 is the dissipation
    (ddsa) drops: delta = eps/4 (Neumann, with eps/2 of the u^(1)^2 term, available by Assumption 1) or 2 eps
    (Dirichlet). So d^2 <= e^{2 lambda_max (t - t_j)} (H_coefficient ||u^_j||^2 + H_output y~_j^2) (bbv111d),
    H_output = 2 ||k||^2 C2/lambda_max."""
    if plant.lam_max <= 0:
        return math.inf
    delta = plant.eps / 4 if plant.theta1 else 2 * plant.eps
    C2 = float(plant.grid.norm2(p1)) / (4 * delta)
    return 2 * k_norm**2 * C2 / plant.lam_max


def design_output_feedback(
    plant: Plant,
    *,
    rate: float = 0.0,
    split: float = 3.2,
    gamma: float = 1.0,
    sigma: float = 0.9,
    kappa: float | None = None,
    B: float | None = None,
    eta: float | None = None,
    m0: float = 1e-4,
    h: float | None = 0.01,
    measurement_period: float | None = None,
    strategy: Strategy | str = "p-cetc",
    c: float = 1.0,
    sensing: str = "anti-collocated",
    kernels: Kernels | None = None,
    gains: ObserverGains | None = None,
    corner: str = "auto",
) -> OutputFeedbackDesign:
    """The output-feedback design: :func:`design_triggers` with the factor ``split`` = s > 3 (see the module),
    the observer's gains for design rate ``rate`` = nu, and the condition that the target error system is
    stable.

    ``h`` None: the PETC check period is designed, the largest multiple of ``measurement_period`` that
    is <= tau (hjgfs) (a check needs a measurement). Collocated sensing (y = u(1)) is refused: its
    observer kernel lives on the upper triangle x <= y <= 1 (a second solver) and its injection enters
    w^ at x = 1, next to d, so (auri) no longer applies to w^ as it stands. ``corner``: which kernel corner
    is zero (:data:`pbetc_core.observer_kernels.CORNERS`; ignored when ``gains`` is given).
    """
    if sensing not in SENSING:
        raise ParameterError(f"observer.sensing must be one of {', '.join(SENSING)}, got {sensing!r}")
    if sensing == "collocated":
        raise ParameterError(
            "observer.sensing = collocated is not implemented: the collocated observer's kernel lives on "
            "x <= y <= 1 and its output injection enters the estimated target at x = 1 beside d(t), so the "
            "paper's Lyapunov estimate (auri) does not carry over to w^ unchanged; use anti-collocated "
            "(sensor at x = 0)")
    require(split is not None and math.isfinite(split) and split > 3, "observer.split > 3: the Young split "
            "3 (1 + delta) of d'(t)^2 with the output error's share (1 + 1/delta)", split=split)
    args: dict[str, Any] = dict(gamma=gamma, sigma=sigma, kappa=kappa, B=B, eta=eta, m0=m0, strategy=strategy,
                                c=c, kernels=kernels, split=split)
    family = (strategy if isinstance(strategy, Strategy) else Strategy.parse(strategy)).family
    if h is None and family is not Family.PETC:  # only PETC checks periodically; h is not used
        h = measurement_period if measurement_period is not None else 0.01
    if h is None:
        require(measurement_period is not None and math.isfinite(measurement_period) and measurement_period > 0,
                "observer: a designed h needs the measurement period", measurement_period=measurement_period)
        assert measurement_period is not None
        tau = design_triggers(plant, h=measurement_period, **args).tau
        n = math.floor(tau / measurement_period * (1 + 1e-9))
        require(n >= 1, "(hjgfs) with output feedback: a PETC check needs a measurement, so h is a multiple of the "
                "measurement period, and h <= tau; the measurement period exceeds tau", tau=tau,
                measurement_period=measurement_period)
        trig = design_triggers(plant, h=n * measurement_period, **args)
        trig = dataclasses.replace(trig, chosen={**trig.chosen, "h": trig.h})
    else:
        trig = design_triggers(plant, h=h, **args)
    g = gains if gains is not None else observer_gains(plant, rate, p11=corner_p11(plant, rate, corner))
    K, grid, eps = trig.kernels, plant.grid, plant.eps
    theta1 = plant.theta1
    vartheta = float(grid.integrate(K.k * g.p1)) - theta1 * eps * float(K.k[0]) * g.p10
    alpha3 = split / (split - 3) * vartheta**2
    beta3 = alpha3 / (trig.gamma * (1 - trig.sigma))
    phi = g.p1 - grid.volterra(K.K) @ g.p1 + theta1 * eps * K.K[:, 0] * g.p10
    phi.setflags(write=False)
    conditions = dict(trig.conditions)
    conditions["observer_stable"] = Condition(
        "observer_stable", "the target error system decays: nu + eps s1^2 > 0 (slowest mode, docs/observer.md)",
        bool(g.decay_rate > 0), float(g.decay_rate), 0.0 if g.decay_rate > 0 else math.inf)
    trig = dataclasses.replace(trig, conditions=conditions)
    return OutputFeedbackDesign(trig, g, vartheta, alpha3, beta3, phi, _self_trigger_bound(plant, trig.k_norm, g.p1),
                                _guarantees(trig.strategy, bool(theta1 and g.p10 != 0.0)))
