"""Observer kernel P and the output-injection gains of the anti-collocated boundary observer.

Sensor at x = 0 (the actuator is at x = 1): y = u(0,t) in the Neumann case (theta1 = 1), y = u_x(0,t)
in the Dirichlet case (theta2 = 1) of (ctpe2). The observer error e = u - u^ is mapped onto the
target error system by e(x) = w~(x) - int_0^x P(x,y) w~(y) dy, where on 0 <= y <= x <= 1

  P_xx - P_yy = -((lambda(x) + nu)/eps) P,
  P(x,x) = P(0,0) + (1/(2 eps)) int_0^x (lambda(s) + nu) ds,
  P_x(1,y) + q P(1,y) = 0,

target: w~_t = eps w~_xx - nu w~, theta1 w~_x(0) = -theta2 w~(0), w~_x(1) + (q - P(1,1)) w~(1) = 0;
gains p1(x) = eps P_y(x,0), p10 = P(0,0) (Neumann) or p1(x) = -eps P(x,0) (Dirichlet).
The derivation is in docs/observer.md.

With Q(x',y') = P(1-y', 1-x') the problem is the controller kernel's shape (ctcke1)-(aamlper):
Q_x'x' - Q_y'y' = ((lambda(1-y') + nu)/eps) Q, Q(s,s) = P(1,1) - (1/(2 eps)) int_0^s (lambda(1-r) + nu) dr,
with a Robin edge Q_y'(x',0) = q Q(x',0) in place of theta1 K_y = -theta2 K.

Closed form (constant lambda, mu = (lambda + nu)/eps): extending Q to |y'| <= x', the data on the
second characteristic that makes S = Q_y' - q Q odd in y' (hence zero on y' = 0) solve a linear
ODE with constant coefficients; Riemann's formula for G_xi,eta = (mu/4) G then gives
Q = P(1,1) I0(z) - mu x' I1(z)/z + (1/2) sum_i c_i r_i^2 int_0^{x'-y'} I0(sqrt(mu (x'+y') (x'-y'-s))) e^{r_i s/2} ds,
z = sqrt(mu (x'^2 - y'^2)), r_{1,2} = -q +- sqrt(q^2 + mu); the one smooth integral by Gauss-Legendre.
Numerical (lambda(x)): the diamond scheme of :func:`pbetc_core.kernels._goursat` on the triangle
itself, the Robin edge through a ghost point (second order).
"""
from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from dataclasses import dataclass, fields

import numpy as np

from .kernels import bessel_ratio
from .model import Plant
from .validation import ParameterError, require

__all__ = ["ObserverGains", "observer_gains", "closed_form_observer_gains", "numerical_observer_gains",
           "default_corner", "corner_p11", "CORNERS", "target_decay_rate", "OBSERVER_KERNEL_METHODS"]

OBSERVER_KERNEL_METHODS = ("auto", "closed-form", "numerical")

_GAUSS_NODES = 48
"""Gauss-Legendre nodes of the one integral in the closed form (its integrand is entire in s)."""


@dataclass(frozen=True)
class ObserverGains:
    """The observer kernel P on the grid and the gains it gives.

    ``P[i, k] = P(x_i, y_k)`` for k <= i (zero above the diagonal); ``p1`` the domain gain on the grid,
    ``p10`` the boundary gain P(0,0) of the Neumann case (0 in the Dirichlet case, where it does not
    enter), ``p11`` = P(1,1), ``robin`` = q - P(1,1) the target's coefficient at x = 1, ``decay_rate``
    the target's slowest eigenvalue (:func:`target_decay_rate`).
    """

    x: np.ndarray
    P: np.ndarray
    p1: np.ndarray
    p10: float
    p11: float
    rate: float
    robin: float
    decay_rate: float
    method: str


def default_corner(plant: Plant, rate: float) -> float:
    """P(1,1) of the design: Neumann P(0,0) = 0 (no boundary injection, so the estimated target system
    keeps the boundary conditions of (tup)-(tup3)); Dirichlet P(1,1) = 0 (the target keeps q at x = 1)."""
    return corner_p11(plant, rate, "auto")


CORNERS = ("auto", "P00", "P11")
"""``observer.corner``: which corner of the kernel is zero. P00: P(0,0) = 0, no Neumann boundary injection;
P11: P(1,1) = 0, the target keeps q at x = 1 (a faster observer, with the boundary gain p10 in the Neumann
case); auto: P00 for Neumann, P11 for Dirichlet (:func:`default_corner`)."""


def corner_p11(plant: Plant, rate: float, corner: str = "auto") -> float:
    """P(1,1) for ``corner`` (one of :data:`CORNERS`): the diagonal condition P(1,1) - P(0,0) =
    (int lambda + nu)/(2 eps) fixes the other corner."""
    if corner not in CORNERS:
        raise ParameterError(f"observer.corner must be one of {', '.join(CORNERS)}, got {corner!r}")
    if corner == "auto":
        corner = "P00" if plant.theta1 else "P11"
    return float(plant.grid.integrate(plant.lam) + rate) / (2 * plant.eps) if corner == "P00" else 0.0


def target_decay_rate(theta1: int, eps: float, robin: float, rate: float) -> float:
    """Slowest decay rate of w_t = eps w_xx - nu w, theta1 w_x(0) = -theta2 w(0), w_x(1) + r w(1) = 0.

    Neumann at 0: modes cos(s x), s tan s = r (r > 0), rate nu + eps s^2; r < 0: cosh(s x),
    s tanh s = -r, rate nu - eps s^2. Dirichlet at 0: sin(s x), s cos s + r sin s = 0 (s in (0, pi),
    r > -1), rate nu + eps s^2; r < -1: sinh(s x), s cosh s + r sinh s = 0, rate nu - eps s^2.
    Negative: the target (and the observer) is unstable.
    """
    from scipy.optimize import brentq  # here: scipy.optimize costs every node ~1 s of start-up

    r = float(robin)
    if theta1:
        if r == 0:
            return float(rate)
        if r > 0:
            s = brentq(lambda s: s * math.sin(s) - r * math.cos(s), 0.0, math.pi / 2)
            return rate + eps * s * s
        s = brentq(lambda s: s * math.tanh(s) + r, 0.0, abs(r) + 1.0)
        return rate - eps * s * s
    if r > -1:
        s = brentq(lambda s: s * math.cos(s) + r * math.sin(s), 1e-12, math.pi - 1e-12)
        return rate + eps * s * s
    if r == -1:
        return float(rate)
    s = brentq(lambda s: s * math.cosh(s) + r * math.sinh(s), 1e-12, abs(r) + 1.0)
    return rate - eps * s * s


# -- closed form (constant lambda) ------------------------------------------------------------------


def _reflection_constants(mu: float, q: float, p11: float) -> tuple[np.ndarray, np.ndarray]:
    """r_i and c_i of the reflected data h(s) = -mu s/2 + p11 - 2q + sum_i c_i r_i e^{r_i s} on y' = -x'.

    J = int h solves J'' + 2q J' - mu J = mu^2 s^2/4 + (q - p11) mu s - mu/2, J(0) = 0, J'(0) = p11;
    the particular part is -mu s^2/4 + (p11 - 2q) s + 2q (p11 - 2q)/mu.
    """
    root = math.sqrt(q * q + mu)
    r = np.array([-q + root, -q - root])
    const = 2 * q * (p11 - 2 * q) / mu
    c = np.linalg.solve(np.array([[1.0, 1.0], [r[0], r[1]]]), np.array([-const, 2 * q]))
    return r, c


def _riemann(mu: float, q: float, p11: float, xp: np.ndarray, yp: np.ndarray,
             derivative: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Q (and with ``derivative`` Q_x') at (x', y'), 0 <= y' <= x', by Riemann's formula.

    With xi = x'+y', eta = x'-y', E_i = int_0^eta I0(sqrt(mu xi (eta-s))) e^{r_i s/2} ds and
    F(w) = I1(sqrt w)/sqrt w: Q = p11 I0(sqrt(mu xi eta)) - mu x' F(mu xi eta) + (1/2) sum c_i r_i^2 E_i,
    dE_i/dxi = (mu/2) int (eta-s) F(mu xi (eta-s)) e^{r_i s/2} ds,
    dE_i/deta = e^{r_i eta/2} + (mu xi/2) int F(mu xi (eta-s)) e^{r_i s/2} ds, and d/dx' = d/dxi + d/deta.
    """
    from scipy.special import i0  # here: scipy.special costs every node ~0.5 s of start-up

    xp, yp = np.broadcast_arrays(np.asarray(xp, dtype=float), np.asarray(yp, dtype=float))
    xi, eta = xp + yp, xp - yp
    r, c = _reflection_constants(mu, q, p11)
    z2 = mu * xi * eta
    F0 = bessel_ratio(z2)
    Q = p11 * i0(np.sqrt(z2)) - mu * xp * F0
    g, w = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    s = eta[..., None] / 2 * (g + 1)
    ws = eta[..., None] / 2 * w
    arg = mu * xi[..., None] * (eta[..., None] - s)
    I0 = i0(np.sqrt(arg))
    F = bessel_ratio(arg) if derivative else None
    Qx = p11 * mu * xp * F0 - mu * F0 - 2 * mu**2 * xp**2 * bessel_ratio(z2, 1) if derivative else None
    for ci, ri in zip(c, r, strict=True):
        ex = np.exp(ri * s / 2)
        Q = Q + 0.5 * ci * ri**2 * np.sum(ws * I0 * ex, axis=-1)
        if F is not None and Qx is not None:
            dxi = mu / 2 * np.sum(ws * (eta[..., None] - s) * F * ex, axis=-1)
            deta = np.exp(ri * eta / 2) + mu * xi / 2 * np.sum(ws * F * ex, axis=-1)
            Qx = Qx + 0.5 * ci * ri**2 * (dxi + deta)
    return Q, Qx


def closed_form_observer_gains(plant: Plant, rate: float, p11: float | None = None) -> ObserverGains:
    """P and the gains for constant lambda (Riemann's formula with the Robin reflection)."""
    if not plant.lam_is_constant:
        raise ParameterError("closed-form observer kernel needs a constant lambda")
    p11 = default_corner(plant, rate) if p11 is None else float(p11)
    mu = (float(plant.lam[0]) + rate) / plant.eps
    x = plant.grid.x
    X, Y = np.meshgrid(x, x, indexing="ij")
    lower = Y <= X + 1e-15
    Q, _ = _riemann(mu, plant.q, p11, 1 - Y[lower], 1 - X[lower])
    P = np.zeros_like(X)
    P[lower] = Q
    edge, edge_x = _riemann(mu, plant.q, p11, np.ones_like(x), 1 - x, derivative=True)  # Q(1, 1-x) = P(x, 0)
    assert edge_x is not None
    p1 = -plant.eps * edge_x if plant.theta1 else -plant.eps * edge  # eps P_y(x,0) = -eps Q_x'(1,1-x)
    return _gains(plant, rate, p11, P, p1, "closed-form")


# -- numerical (lambda(x)) ---------------------------------------------------------------------------


def _robin_goursat(plant: Plant, rate: float, p11: float, refine: int) -> tuple[np.ndarray, np.ndarray]:
    """Q on the characteristic lattice of the triangle 0 <= y' <= x' <= 1, step D = dx/(2 refine).

    Level n is x' = n D with points y' = j D, j = n mod 2, ..., n (step 2). The diamond N = E + W - S +
    D^2 f (N + E + W + S)/4 (f at the diamond's centre) as in :func:`pbetc_core.kernels._goursat`;
    the diagonal from the data; on odd levels the ghost j = -1 from the Robin edge at the midpoint,
    (Q_1 - Q_-1)/(2D) = q (Q_1 + Q_-1)/2. Two levels past x' = 1 give Q_x'(1, .) by central
    differences (the extrapolated diagonal there is never used by them); the corner by
    d/ds Q(s,s) = Q_x' + Q_y'. Returns P on the grid and Q_x'(1, 1 - x_i).
    """
    n_nodes = plant.grid.nodes
    D = plant.grid.dx / (2 * refine)
    top = 2 * refine * (n_nodes - 1)  # x' = 1
    eps, q = plant.eps, plant.q
    s_f = np.arange(top + 1) * D
    lam_rev = np.interp(1.0 - s_f, plant.grid.x, plant.lam)  # lambda(1 - s)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (lam_rev[1:] + lam_rev[:-1]) * D)])
    diag = p11 - (cum + rate * s_f) / (2 * eps)
    slope = (diag[-1] - diag[-2]) / D

    def diag_at(m: int) -> float:
        return float(diag[m]) if m <= top else float(diag[-1] + slope * (m - top) * D)

    ghost = (1 - q * D) / (1 + q * D)
    levels = [np.array([diag_at(0)])]
    for n in range(top + 2):
        Ln, m = levels[n], n + 1
        new = np.empty(m // 2 + 1)
        new[-1] = diag_at(m)
        if m % 2 == 0:
            k = np.arange(m // 2)  # j = 0, 2, ..., m - 2
            east = Ln[k]
            west = np.concatenate([[Ln[0] * ghost], Ln[k[1:] - 1]])
            j = 2 * k
        else:
            k = np.arange((m - 1) // 2)  # j = 1, 3, ..., m - 2
            east, west = Ln[k + 1], Ln[k]
            j = 2 * k + 1
        if k.size:
            south = levels[n - 1][k]
            f = (np.interp(1.0 - j * D, plant.grid.x, plant.lam) + rate) / eps * D * D / 4
            new[:-1] = (east + west - south + f * (east + west + south)) / (1 - f)
        levels.append(new)
    P = np.zeros((n_nodes, n_nodes))
    idx = refine * (n_nodes - 1 - np.arange(n_nodes))  # index of j = 2 refine (N-1-i) in an even level
    for k_col in range(n_nodes):
        level = levels[2 * refine * (n_nodes - 1 - k_col)]
        rows = np.arange(k_col, n_nodes)
        P[rows, k_col] = level[idx[rows]]
    last, above, below = levels[top], levels[top + 2], levels[top - 2]
    Qx = np.empty(n_nodes)
    inner = idx[1:]  # j <= top - 2
    Qx[1:] = (above[inner] - below[inner]) / (4 * D)
    Qy_corner = (3 * last[-1] - 4 * last[-2] + last[-3]) / (4 * D)
    Qx[0] = -(plant.lam[0] + rate) / (2 * eps) - Qy_corner
    return P, Qx


def numerical_observer_gains(plant: Plant, rate: float, p11: float | None = None, refine: int = 2) -> ObserverGains:
    """P and the gains for any lambda(x) >= 0 (second order in dx/refine)."""
    p11 = default_corner(plant, rate) if p11 is None else float(p11)
    P, Qx = _robin_goursat(plant, rate, p11, refine)
    p1 = -plant.eps * Qx if plant.theta1 else -plant.eps * P[:, 0]
    return _gains(plant, rate, p11, P, p1, "numerical")


def _gains(plant: Plant, rate: float, p11: float, P: np.ndarray, p1: np.ndarray, method: str) -> ObserverGains:
    robin = plant.q - p11
    # P(0,0) from the diagonal condition, with the integral of default_corner (exactly 0 for that corner)
    p10 = p11 - float(plant.grid.integrate(plant.lam) + rate) / (2 * plant.eps) if plant.theta1 else 0.0
    return ObserverGains(plant.grid.x, np.tril(P), p1, p10, p11, float(rate), robin,
                         target_decay_rate(plant.theta1, plant.eps, robin, rate), method)


_CACHE: "OrderedDict[bytes, ObserverGains]" = OrderedDict()
_CACHE_SIZE = 8


def observer_gains(plant: Plant, rate: float, method: str = "auto", p11: float | None = None) -> ObserverGains:
    """The gains for design rate ``rate`` = nu >= 0: closed form for constant lambda, numerical otherwise.

    ``p11`` = P(1,1) (default :func:`default_corner`). Computed once per (plant, nu, P(1,1), method)
    and shared read-only, as :func:`pbetc_core.kernels.kernels_for`.
    """
    require(rate is not None and math.isfinite(rate) and rate >= 0, "observer: rate nu >= 0", rate=rate)
    if method not in OBSERVER_KERNEL_METHODS:
        raise ParameterError(f"unknown observer kernel method {method!r}; choose one of "
                             f"{', '.join(OBSERVER_KERNEL_METHODS)}")
    corner = default_corner(plant, rate) if p11 is None else float(p11)
    resolved = "closed-form" if method == "closed-form" or (method == "auto" and plant.lam_is_constant) \
        else "numerical"
    h = hashlib.sha1(resolved.encode())
    h.update(np.array([plant.eps, plant.q, plant.theta1, plant.grid.nodes, rate, corner], dtype=float).tobytes())
    h.update(np.ascontiguousarray(plant.lam, dtype=float).tobytes())
    key = h.digest()
    cached = _CACHE.get(key)
    if cached is not None:
        _CACHE.move_to_end(key)
        return cached
    gains = closed_form_observer_gains(plant, rate, corner) if resolved == "closed-form" \
        else numerical_observer_gains(plant, rate, corner)
    if not (np.all(np.isfinite(gains.P)) and np.all(np.isfinite(gains.p1))):
        raise ParameterError(f"observer kernel: P or p1 is not finite on the grid ((lambda_max + nu)/eps = "
                             f"{(plant.lam_max + rate) / plant.eps:.3g} is too large for float64); reduce nu")
    for f in fields(gains):
        value = getattr(gains, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    _CACHE[key] = gains
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return gains
