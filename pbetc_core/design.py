"""Event-trigger parameters of Section 3.2.1 and the R-CETC preliminaries, with their conditions.

Every derived quantity cites its equation; every condition is reported with
its margin so that a violated one says by how much.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from .kernels import Kernels, kernels_for
from .model import Plant
from .validation import ParameterError, require

__all__ = ["require_assumption1", "Condition", "TriggerDesign", "design_triggers", "DesignWarning", "ROUNDING_TOLERANCE"]

ROUNDING_TOLERANCE = 0.01
"""Relative violation treated as rounding of printed values (warned, not refused)."""


class DesignWarning(UserWarning):
    """A design condition misses by less than :data:`ROUNDING_TOLERANCE`."""


@dataclass(frozen=True)
class Condition:
    """One condition: ``ok`` iff ``margin`` > 0 (or >= 0 where the paper allows equality).

    ``relative`` is the violation relative to the bound (0 when satisfied).
    """

    name: str
    statement: str
    ok: bool
    margin: float
    relative: float = 0.0

    def as_dict(self) -> dict:
        return {"ok": self.ok, "margin": self.margin, "relative_violation": self.relative,
                "statement": self.statement}


@dataclass(frozen=True)
class TriggerDesign:
    """All event-trigger parameters for one plant; see the cited equations."""

    plant: Plant
    kernels: Kernels = field(repr=False)
    gamma: float
    sigma: float
    kappa: float
    B: float
    eta: float
    m0: float
    h: float
    alpha1: float      # (al1)
    alpha2: float      # (al2)
    beta1: float       # (betas)
    beta2: float       # (betas)
    rho1: float        # (aaappo)
    rho: float         # (hhjknbv)
    a: float           # (hhnm)
    tau: float         # (mdt)
    L_tilde: float     # (tildel)
    K_tilde: float     # below (MMm)
    L1_norm2: float    # int_0^1 L^2(1,y) dy, in (Bs), (aaaae)
    b: float           # (aaaae)
    b_star: float      # (BBB)
    M: float           # (MMm)
    k_norm: float      # ||k||, in (aasder)
    H_coefficient: float  # H(t) = H_coefficient ||u[t]||^2, (aasder)
    B_min: float       # smallest B satisfying (Bs) for this kappa
    chosen: dict = field(default_factory=dict)
    conditions: dict = field(default_factory=dict)

    @property
    def wp(self) -> float:
        return self.plant.wp

    def as_dict(self) -> dict:
        keys = ["alpha1", "alpha2", "beta1", "beta2", "rho1", "a", "tau", "rho", "b", "b_star",
                "eta", "B", "kappa", "gamma", "sigma", "L_tilde", "K_tilde", "M", "m0", "h",
                "k_norm", "H_coefficient", "B_min", "L1_norm2"]
        out = {k: float(getattr(self, k)) for k in keys}
        out["wp"] = float(self.wp)
        out["two_b_over_B"] = 2 * self.b / self.B
        out["kernels"] = self.kernels.method
        out["chosen"] = dict(self.chosen)
        out["conditions"] = {name: c.as_dict() for name, c in self.conditions.items()}
        return out


def require_assumption1(plant: Plant) -> float:
    """Assumption 1: q > lambda_max/(2 eps) + theta1/2; returns the margin."""
    margin = plant.assumption1_margin()
    require(margin > 0, "Assumption 1: q > lambda_max/(2 eps) + theta1/2",
            q=plant.q, bound=plant.lam_max / (2 * plant.eps) + plant.theta1 / 2)
    return margin


def _positive(name: str, value) -> float:
    require(value is not None and np.isfinite(value) and value > 0, f"trigger: {name} > 0", **{name: value})
    return float(value)


def design_triggers(
    plant: Plant,
    *,
    gamma: float = 1.0,
    sigma: float = 0.9,
    kappa: float | None = None,
    B: float | None = None,
    eta: float | None = None,
    m0: float = 1e-4,
    h: float = 0.01,
    strategy: str = "p-cetc",
    c: float = 1.0,
    allow_violations: bool = False,
    kernels: Kernels | None = None,
) -> TriggerDesign:
    """Compute the parameters of Section 3.2.1 and check the conditions that ``strategy`` needs.

    ``B``/``kappa`` omitted: kappa = 5 and B = 1.01 B_min so that (Bs) holds.
    ``eta`` omitted: eta = 2b/B, the largest value (qptya) allows.
    A condition missed by less than 1% (the paper's own printed B and eta) is
    a :class:`DesignWarning`; a larger miss raises :class:`ParameterError`
    unless ``allow_violations``.
    """
    family = strategy.split("-")[-1] if "-" in strategy else strategy
    require(family in ("cetc", "petc", "stc"), "trigger: strategy in {r,p}-{cetc,petc,stc}", strategy=strategy)
    a1 = require_assumption1(plant)
    require(sigma is not None and np.isfinite(sigma) and 0 < sigma < 1, "trigger: sigma in (0, 1) (mdt), (betas)", sigma=sigma)
    gamma = _positive("gamma", gamma)
    m0 = _positive("m0", m0)
    require(c is not None and np.isfinite(c) and c >= 0, "trigger: c >= 0 (mgw); c = 0 is the regular trigger", c=c)
    chosen = {}
    if kappa is None:
        kappa = 5.0
        chosen["kappa"] = kappa
    kappa = _positive("kappa", kappa)

    K = kernels if kernels is not None else kernels_for(plant)
    g = plant.grid
    eps, q, lam = plant.eps, plant.q, plant.lam
    k, k1, dk1 = K.k, K.k1, K.dk1
    alpha1 = 3 * float(g.integrate((eps * K.d2k + eps * k1 * k + lam * k) ** 2))  # (al1)
    alpha2 = 3 * (eps * q * k1 + eps * dk1) ** 2  # (al2)
    beta1 = alpha1 / (gamma * (1 - sigma))  # (betas)
    beta2 = alpha2 / (gamma * (1 - sigma))
    rho1 = 3 * eps**2 * k1**2  # (aaappo)
    L_tilde = 1 + math.sqrt(float(g.integrate(np.sum(g.volterra(K.L) * K.L, axis=1))))  # (tildel)
    K_tilde = 1 + math.sqrt(float(g.integrate(np.sum(g.volterra(K.K) * K.K, axis=1))))
    L1 = float(g.norm2(K.L[-1]))
    k_norm = math.sqrt(float(g.norm2(k)))

    slope = eps * min(plant.wp - plant.theta1 / 2, 0.5) - eps / (2 * kappa)  # (Bs) coefficient of B
    offset = 2 * beta1 * L_tilde**2 + 2 * beta2 + 4 * beta2 * L1
    require(slope > 0, "(Bs): kappa > 1/(2 min{wp - theta1/2, 1/2}) so that some B satisfies (Bs)",
            kappa=kappa, bound=1 / (2 * min(plant.wp - plant.theta1 / 2, 0.5)))
    B_min = offset / slope
    if B is None:
        B = 1.01 * B_min
        chosen["B"] = B
    B = _positive("B", B)
    bs_margin = B * slope - offset
    b = eps * B / 4 - beta1 * L_tilde**2 - 2 * beta2 * L1  # (aaaae)
    if eta is None:
        require(b > 0, "(aaaae): b > 0 (follows from (Bs)); give eta explicitly or a larger B", b=b)
        eta = 2 * b / B
        chosen["eta"] = eta
    eta = _positive("eta", eta)
    h = _positive("h", h)
    b_star = min(2 * b / B, eta)  # (BBB)
    rho = eps * kappa * B / 2  # (hhjknbv)
    a = 1 + rho1 + eta  # (hhnm)
    tau = math.log(1 + sigma * a / ((1 - sigma) * (a + gamma * rho))) / a  # (mdt)
    M = math.sqrt(2 * L_tilde**2 / B * max(B * K_tilde**2 / 2, 1.0))  # (MMm)
    lam_max = plant.lam_max
    H_coefficient = (2 * k_norm**2 * (2 + eps**2 * k_norm**2 / lam_max**2)) if lam_max > 0 else math.inf  # (aasder)

    conditions: dict[str, Condition] = {}

    def add(name, statement, margin, bound, strict=True):
        ok = margin > 0 if strict else margin >= 0
        rel = 0.0 if ok else abs(margin) / abs(bound) if bound else math.inf
        conditions[name] = Condition(name, statement, bool(ok), float(margin), float(rel))

    add("assumption1", "q > lambda_max/(2 eps) + theta1/2", a1, plant.lam_max / (2 * eps) + plant.theta1 / 2)
    add("Bs", "B (eps min{wp - theta1/2, 1/2} - eps/(2 kappa)) - 2 beta1 L~^2 - 2 beta2 - 4 beta2 int L^2(1,y) > 0",
        bs_margin, offset)
    add("b_positive", "b = eps B/4 - beta1 L~^2 - 2 beta2 int L^2(1,y) > 0 (aaaae)", b, beta1 * L_tilde**2 + 2 * beta2 * L1)
    performance = strategy.startswith("p-") and c > 0
    if family in ("petc", "stc") and performance:
        add("qptya", "eta <= 2b/B for P-PETC and P-STC", 2 * b / B - eta, 2 * b / B, strict=False)
    if family == "petc":
        add("hjgfs", "0 < h <= tau for PETC", tau - h, tau, strict=False)
    if family == "stc":
        add("stc_lambda_max", "lambda_max > 0 for the self-trigger (aacbnm), (aasder)", lam_max, 1.0)

    design = TriggerDesign(
        plant, K, gamma, float(sigma), kappa, B, eta, m0, h, alpha1, alpha2, beta1, beta2, rho1, rho,
        a, tau, L_tilde, K_tilde, L1, b, b_star, M, k_norm, H_coefficient, B_min, chosen, conditions)
    for cond in conditions.values():
        if cond.ok:
            continue
        text = (f"design condition ({cond.name}) {cond.statement} misses by {cond.relative:.3%} "
                f"(margin {cond.margin:.6g})")
        if cond.name in ("assumption1", "stc_lambda_max"):
            raise ParameterError(f"violated: {text}")
        if cond.relative < ROUNDING_TOLERANCE:
            warnings.warn(text + "; within the rounding of printed values, running anyway", DesignWarning, stacklevel=2)
        elif allow_violations:
            warnings.warn(text + "; running because violations are allowed", DesignWarning, stacklevel=2)
        else:
            raise ParameterError(f"violated: {text}; fix the parameter or pass --allow-design-violations")
    return design
