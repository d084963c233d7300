"""Exact inter-event blocks: the default engine of :func:`pbetc_core.simulate.simulate`.

Between events the input U is held and the implicit-Euler plant is linear and
time-invariant. In the eigenbasis of the symmetrised FD operator
(:class:`~pbetc_core.model.ModalPlant`) the state n samples into a block is
z_n = U f + r^n (z_0 - U f), with f the modal rest state per unit input. So
int k u (etcla) and u(1) are sums of exponentials in n, and ||u||^2 and
||w||^2 (w = u - int K u, (ctbtd)) are quadratic forms in r^n (z_0 - U f).
A block is evaluated for many samples at once with a few array operations,
the trigger scans it with its own formulas (m by its linear filter, the
integration rule of :mod:`pbetc_core.lyapunov`), and the engine jumps to
the first event.

Cost. Right after an event the input step excites every mode, and the
quadratic forms would cost (modes)^2 per sample until the fast modes have
died out. So the deviation at the start of a block is split as
z_0 - U f = a + s f, s = U_old - U: ``a`` is the previous block's deviation
decayed over that block (few modes left) and s f is the step, whose
contributions over the first ``head`` samples do not depend on the state
and are tabulated once per run. A block's head then costs
(modes of a)^2 per sample; after the head the whole deviation has few modes.
Modes whose contribution is below rounding (1e-18 of the state's size) are
dropped, as in the ``modal`` engine.
"""
from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from typing import Callable

import numpy as np

from .lyapunov import ProfileFunctionals, Samples
from .model import PlantModel
from .triggers import EventTrigger

__all__ = ["BlockPlant", "run_blocks"]

ROUNDING = 1e-18
"""Modes contributing less than this, relative to the state's size, are dropped."""


def _quadratic(R: np.ndarray, M: np.ndarray | None = None) -> np.ndarray:
    """Row-wise R_n . R_n, or R_n^T M R_n."""
    return np.einsum("ij,ij->i", R if M is None else R @ M, R)


class BlockPlant:
    """Closed forms of the sample functionals along a block with a held input.

    ``evaluate(U, a, s, lo, hi)`` gives int k u, u(1), ||u||^2 and ||w||^2 at
    samples lo..hi-1 (counted from the block's start, lo >= 1) of a block whose
    modal state at its start is U f + a + s f.
    """

    def __init__(self, model: PlantModel, functionals: ProfileFunctionals, stride: int = 1, head: int = 128):
        mp = model.modal()
        self.modal = mp
        P = mp.from_modal  # u[first:] = P z
        first = mp.first
        self.log_r = mp.log_r * stride  # per sample
        kz = functionals.k_weights[first:] @ P  # int k u
        psi = P[-1]  # u(1)
        Cw = (np.sqrt(functionals.grid.weights)[:, None] * functionals.transform[:, first:]) @ P
        G = Cw.T @ Cw  # ||w||^2 = z^T G z
        f = mp.fixed_per_input
        self.f, self.G, self.head = f, G, int(head)
        self.f_norm = float(np.linalg.norm(f))
        self.lin = np.column_stack([kz, psi, f, G @ f])  # int k u, u(1) and the cross terms with U f
        self.rest = self.lin.T @ f  # at z = f: int k u, u(1), ||u||^2, ||w||^2
        n = np.arange(self.head + 1)
        self.powers = np.exp(np.outer(n, self.log_r))  # r^n
        Fn = self.powers * f  # the step's deviation after n samples, r^n f
        self.step_Gf = Fn @ G  # G r^n f
        self.step_w = np.einsum("ij,ij->i", self.step_Gf, Fn)  # its ||w||^2 part
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False

    _cache: "OrderedDict[bytes, BlockPlant]" = OrderedDict()
    CACHE_SIZE = 4

    @classmethod
    def cached(cls, model: PlantModel, functionals: ProfileFunctionals, stride: int = 1,
               head: int = 128) -> "BlockPlant":
        """The block plant for this model, functionals and stride, reused across runs of the same plant.

        Keyed by a hash of everything it is computed from (the FD matrices, dt, the gain's
        quadrature weights and the transform (ctbtd)); read-only once built.
        """
        h = hashlib.sha1()
        for part in (model.lower, model.diag, model.upper, model.g, functionals.k_weights, functionals.transform,
                     functionals.grid.weights, np.array([model.dt, model.first, stride, head], dtype=float)):
            h.update(np.ascontiguousarray(part, dtype=float).tobytes())
        key = h.digest()
        plant = cls._cache.get(key)
        if plant is None:
            plant = cls(model, functionals, stride, head)
            cls._cache[key] = plant
            while len(cls._cache) > cls.CACHE_SIZE:
                cls._cache.popitem(last=False)
        else:
            cls._cache.move_to_end(key)
        return plant

    def encode(self, u: np.ndarray) -> np.ndarray:
        return self.modal.encode(np.asarray(u, dtype=float))

    @staticmethod
    def _kept(size: np.ndarray, floor: float) -> int:
        """Number of leading modes that hold every mode above ``floor``."""
        idx = np.flatnonzero(size > floor)
        return int(idx[-1]) + 1 if idx.size else 0

    def evaluate(self, U: float, a: np.ndarray, s: float, lo: int, hi: int) -> np.ndarray:
        """Rows int k u, u(1), ||u||^2, ||w||^2 at block samples lo <= n < hi (lo >= 1)."""
        e = a + s * self.f
        floor = ROUNDING * ((abs(U) + abs(s)) * self.f_norm + math.sqrt(float(a @ a)))
        lin = self.lin * np.array([1.0, 1.0, 2 * U, 2 * U])  # z_n = U f + R_n: 2 U f.R_n in ||u||^2, ||w||^2
        out = np.empty((4, hi - lo))
        at = 0
        if lo <= self.head:  # the step's part of ||w||^2 from the tables, the old part on its kept modes
            mid = min(hi, self.head + 1)
            R = self.powers[lo:mid] * e
            out[:, :mid - lo] = lin.T @ R.T
            out[2, :mid - lo] += _quadratic(R)
            r = self._kept(np.abs(a) * np.maximum(self.powers[lo], self.powers[mid - 1]), floor)
            Ra = self.powers[lo:mid, :r] * a[:r]  # r^n a
            out[3, :mid - lo] += (_quadratic(Ra, self.G[:r, :r]) + 2 * s * np.einsum("ij,ij->i", Ra, self.step_Gf[lo:mid, :r])
                                  + s * s * self.step_w[lo:mid])
            at, lo = mid - lo, mid
        while lo < hi:  # geometric segments [lo, 2 lo): later ones keep fewer modes
            end = min(hi, 2 * lo)
            size = np.abs(e) * np.exp(self.log_r * np.where(self.log_r > 0, end - 1, lo))  # largest over it
            r = max(1, self._kept(size, floor))
            R = np.exp(np.arange(lo, end)[:, None] * self.log_r[:r]) * e[:r]
            seg = out[:, at:at + end - lo]
            seg[:] = lin[:r].T @ R.T
            seg[2] += _quadratic(R)
            seg[3] += _quadratic(R, self.G[:r, :r])
            at, lo = at + end - lo, end
        out += (self.rest * np.array([U, U, U * U, U * U]))[:, None]
        return out

    def decay(self, e: np.ndarray, n: int) -> np.ndarray:
        """r^n e: a deviation after n samples."""
        return e * np.exp(self.log_r * n)


def run_blocks(model: PlantModel, F: ProfileFunctionals, trigger: EventTrigger, rec, u0: np.ndarray,
               n_samples: int, stride: int, period: float,
               progress: Callable[[float], None] | None = None, *, head: int = 128, max_chunk: int = 16384) -> None:
    """Run ``trigger`` from its first event (already taken at t = 0) to sample ``n_samples``.

    Each block (one held input) is evaluated in chunks: self-triggered cells
    straight to their scheduled sample, the others in growing chunks until the
    trigger reports an event; a robust trigger whose max{0, W} branch flips
    consumes only up to the flip, and the block continues from there.
    """
    bp = BlockPlant.cached(model, F, stride, head)
    U = trigger.U
    a, s = bp.encode(u0), -U  # before t = 0 the rest state is that of U = 0
    start, k = 0, 0  # global index of the block's start sample; samples of the block consumed
    guess = head
    while start + k < n_samples:
        left = n_samples - start
        known = trigger.next_event_time()
        if known is not None:
            hi = math.ceil(known / period - 1e-9) - start if math.isfinite(known) else left
        elif k < head:
            hi = max(guess, head)
        else:
            hi = k + min(max(k, head), max_chunk)
        hi = min(max(hi, k + 1), left)
        lo = k + 1
        ku, u1, nu2, nw2 = bp.evaluate(U, a, s, lo, hi + 1)
        samples = Samples((start + np.arange(lo, hi + 1)) * period, ku, u1, nu2, nw2)
        res = trigger.process(samples)
        rec.block(samples, res, res.consumed - 1 if res.event else None)
        k += res.consumed
        if res.event:
            a = bp.decay(a + s * bp.f, k)
            s, U = U - trigger.U, trigger.U
            guess = k + k // 4
            start, k = start + k, 0
            if progress:
                progress(start / n_samples)
    if progress:
        progress(1.0)
