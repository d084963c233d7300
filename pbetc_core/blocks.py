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
died out. So the deviation at a block's start is kept as b + s1 F_L1 + s f
(F_n = r^n f): the input steps s at the block's start and s1 L1 samples
earlier, whose contributions over the first ``head`` samples are tabulated
once per plant, and the older part b, decayed over at least two blocks, on
its few kept modes. Past the head only a few modes are left, and the four
rows on a segment are one product of a small coefficient matrix with a table
of r_i^j and (r_i r_k)^j. Modes whose contribution is below rounding (1e-18
of the state's size) are dropped, as in the ``modal`` engine.

Self-triggered cells know their next event: the engine guesses the ones after
it from the trigger's last interval and its growth, computes the exact state
chain for those guesses and evaluates up to ``max_ahead`` short blocks at once;
the trigger decides block by block (:meth:`EventTrigger.process` with ``ends``)
and consumption stops at the first wrong guess.
"""
from __future__ import annotations

import bisect
import hashlib
import itertools
import math
from collections import OrderedDict
from typing import Any, Callable

import numpy as np
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from .lyapunov import ProfileFunctionals, Samples
from .model import PlantModel
from .triggers import EventTrigger

__all__ = ["BlockPlant", "run_blocks"]

Block = tuple[int, float, np.ndarray, float, int, float]
"""(start sample, input U, older deviation b, earlier step s1, its age L1, step s): see :meth:`BlockPlant.evaluate`."""

ROUNDING = 1e-18
"""Modes contributing less than this, relative to the state's size, are dropped."""


class BlockPlant:
    """Closed forms of the sample functionals along a block with a held input.

    ``evaluate(U, b, s1, L1, s, lo, hi)`` gives int k u, u(1), ||u||^2 and ||w||^2
    at samples lo..hi-1 (counted from the block's start, lo >= 1) of a block whose
    modal state at its start is U f + b + s1 F_L1 + s f; ``evaluate_many`` does
    it for several blocks at once; ``next_block`` gives the block after an event.
    """

    def __init__(self, model: PlantModel, functionals: ProfileFunctionals, stride: int = 1,
                 head: int = 128) -> None:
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
        G = 0.5 * (G + G.T)
        self.f, self.G, self.head = f, G, int(head)
        self.f_norm = float(np.linalg.norm(f))
        self.lin = np.column_stack([kz, psi, f, G @ f])  # int k u, u(1) and the cross terms with U f
        self.rest = self.lin.T @ f  # at z = f: int k u, u(1), ||u||^2, ||w||^2
        n = np.arange(2 * self.head + 1)
        self.powers = np.exp(np.outer(n, self.log_r))  # r^n
        self.step = self.powers * f  # a unit input step's deviation after n samples, F_n = r^n f
        GF = self.step @ G
        # [n] = (int k, u(1), <f, .>, <G f, .>) of F_n, ||F_n||^2, F_n^T G F_n
        self.step_scalars = np.column_stack([self.step @ self.lin, np.einsum("ij,ij->i", self.step, self.step),
                                             np.einsum("ij,ij->i", GF, self.step)])
        # [n, p] = F_n . F_p, F_n^T G F_p for n <= head: two steps, p - n samples apart
        first = self.step[: self.head + 1]
        self.step_pairs = np.stack([first @ self.step.T, GF[: self.head + 1] @ self.step.T], axis=2)
        self.step_rest = np.column_stack([self.step_scalars, np.ones(len(n))])  # and the rest state's 1
        self.growing = bool(np.any(self.log_r > 0))
        self.step_cross = GF * self.powers  # [n, k] = (G F_n)_k r_k^n: G F_n . r^n b = step_cross[n] @ b
        self.step_all = np.column_stack([self.step_scalars, self.step_cross])
        # pairs k <= i of the first modes, ordered by i (those of m modes come first): (r_i r_k)^n for n <= head
        M = min(self.HEAD_PAIR_MODES, len(f))
        i, k = np.tril_indices(M)
        self.pair_i, self.pair_k = i, k
        self.pair_weight = np.where(i == k, 1.0, 2.0) * G[i, k]  # z^T G z = sum over pairs of weight z_i z_k
        self.pair_powers = np.exp(np.outer(np.arange(self.head + 1), self.log_r[i] + self.log_r[k]))
        self._long_tables(G)
        self.kz = np.ascontiguousarray(self.lin[:, 0])
        self._rest_k = float(self.rest[0])
        self._step_k: list[float] = self.long_scalars[:, 0].tolist()
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False

    def _long_tables(self, G: np.ndarray) -> None:
        """The step F_n's functionals, ||F_n||^2, F_n^T G F_n (``long_scalars``) and (G F_n)_k r_k^n for
        the first TAIL_MODES modes (``long_cross``) for n < long_end = head + 1 + TAIL_LENGTH: the tail
        keeps the last input step apart from the older deviation, whose few modes it evaluates.
        Rows n <= 2 head are those of the head's tables; later ones use the modes of F_n above
        1e-30 of ||f|| at n = 2 head (the others are below rounding from there on)."""
        self.long_end = self.head + 1 + self.TAIL_LENGTH
        near = len(self.powers)
        n = np.arange(near, self.long_end)
        peak = np.abs(self.f) * np.exp(self.log_r * (near if not self.growing else self.long_end))
        M = max(self.TAIL_MODES, self._kept(peak, 1e-30 * self.f_norm))
        Fn = np.exp(np.outer(n, self.log_r[:M])) * self.f[:M]
        GFn = Fn @ G[:M, :M]
        far = np.column_stack([Fn @ self.lin[:M], np.einsum("ij,ij->i", Fn, Fn), np.einsum("ij,ij->i", GFn, Fn)])
        self.long_scalars = np.concatenate([self.step_scalars, far])
        T = min(self.TAIL_MODES, len(self.f))
        far_cross = GFn[:, :T] * np.exp(np.outer(n, self.log_r[:T]))
        self.long_cross = np.concatenate([self.step_cross[:, :T], far_cross])

    HEAD_PAIR_MODES = 64
    """The head tabulates (r_i r_k)^n for pairs of this many modes (more kept modes: computed directly)."""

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

    def evaluate(self, U: float, b: np.ndarray, s1: float, L1: int, s: float, lo: int, hi: int) -> np.ndarray:
        """Rows int k u, u(1), ||u||^2, ||w||^2 at block samples lo <= n < hi (lo >= 1).

        The block's modal state at its start is U f + e, e = b + s1 F_L1 + s f: the
        input steps s (at the block's start) and s1 (L1 <= head samples earlier) and
        the older deviation b, decayed since.
        """
        out = np.empty((4, hi - lo))
        at = 0
        floor = ROUNDING * ((abs(U) + abs(s1) + abs(s)) * self.f_norm + math.sqrt(float(b @ b)))
        # the head keeps the earlier step s1 apart; without one (or once it is merged) the older
        # deviation and the step s are evaluated as past the head, from the long tables
        if lo <= self.head and (s1 or self._kept1(b * self.powers[lo] * self.tail_peak(hi - lo), floor + 1e-300)
                                > self.long_cross.shape[1]):
            mid = min(hi, self.head + 1)
            self._head1(out[:, : mid - lo], U, b, s1, L1, s, lo, floor)
            at, lo = mid - lo, mid
        if lo < hi:
            E = b + s1 * self.step[L1] if s1 else b  # the older deviation; the step s f apart
            while lo < hi:  # segments of a table's length, split where the step's tables end
                end = min(hi, lo + self.TAIL_LENGTH)
                if lo < self.long_end < end:
                    end = self.long_end
                if s and end > self.long_end:  # past the step's tables: merge it
                    E, s = E + s * self.f, 0.0
                self._direct1(out[:, at:at + end - lo], U, E, s, lo, floor)
                at, lo = at + end - lo, end
        return out

    def evaluate_many(self, U: np.ndarray, B: np.ndarray, S1: np.ndarray, L1: np.ndarray, S: np.ndarray,
                      L: np.ndarray) -> np.ndarray:
        """:meth:`evaluate` (U[i], B[i], S1[i], L1[i], S[i], 1, L[i] + 1) for blocks i, concatenated.

        Every L[i] <= head + TAIL_LENGTH; the blocks are evaluated together, the steps'
        parts from the tables up to ``head`` samples, the whole deviation after that.
        """
        K, Lmax = len(L), int(L.max())
        rows = np.empty((4, K, Lmax))
        Lh = np.minimum(L, self.head)
        rows[:, :, : int(Lh.max())] = self._head(U, B, S1, L1, S, 1, Lh)
        longer = np.flatnonzero(L > self.head)
        if longer.size:
            Bl, S1l, Sl = B[longer], S1[longer], S[longer]
            E = Bl + S1l[:, None] * self.step[L1[longer]]
            rows[:, longer, self.head:] = self._direct(U[longer], E, Sl, self.head + 1, Lmax - self.head,
                                                       self._floor(U[longer], Bl, S1l, Sl))
        return rows[:, np.arange(Lmax) < L[:, None]]

    def _floor(self, U: Any, b: np.ndarray, s1: Any, s: Any) -> Any:
        """The size below which a mode's contribution is dropped."""
        size = np.sqrt(np.einsum("...j,...j->...", b, b))
        return ROUNDING * ((np.abs(U) + np.abs(s1) + np.abs(s)) * self.f_norm + size)

    def _head(self, U: np.ndarray, B: np.ndarray, S1: np.ndarray, L1: np.ndarray, S: np.ndarray, lo: int,
              L: np.ndarray) -> np.ndarray:
        """Rows (4, k, n) for blocks k at samples lo <= n < lo + max(L) <= head + 1 (padded past L[k]).

        The deviation r^n e = r^n b + s1 F_{n+L1} + s F_n: the steps' parts from the
        tables, the older part r^n b on its kept modes, every term one product of
        coefficients (per block) with a table of functions of n: r_i^n (the linear
        functionals), r_i^{2n} (||u||^2, a sum of squares in the modes), (r_i r_k)^n
        (b^T G b) and (G F_n)_k r_k^n (the cross terms with the steps in ||w||^2).
        """
        K, Lmax = len(L), int(L.max())
        n0, n1 = lo, lo + Lmax
        floor = self._floor(U, B, S1, S) + 1e-300
        peak = np.maximum(self.powers[n0], self.powers[n1 - 1]) if self.growing else self.powers[n0]
        r = max(1, self._kept((np.abs(B) * peak > floor[:, None]).any(axis=0), 0.5))
        Bk = B[:, :r]
        U2 = 2 * U
        # linear functionals of r^n b (the cross terms with U f carry 2U)
        CL = self.lin[:r].T[:, None, :] * Bk  # (4, k, r)
        CL[2:] *= U2[:, None]
        out = (CL.reshape(4 * K, r) @ self.powers[n0:n1, :r].T).reshape(4, K, Lmax)
        # the step s F_n: its functionals, ||F_n||^2, F_n^T G F_n and 2 s G F_n . r^n b, from step_all
        out += (self._step_coefficients(U2, S, 2 * S[:, None] * Bk).reshape(4 * K, 6 + r)
                @ self.step_all[n0:n1, :6 + r].T).reshape(4, K, Lmax)
        # ||u||^2: |r^n b|^2 + 2 s F_n . r^n b + 2 s1 F_{n+L1} . r^n b, all sums of b_i (...) r_i^{2n}
        has_s1 = bool(S1.any())
        C2 = Bk + 2 * S[:, None] * self.f[:r]
        if has_s1:
            C2 += 2 * S1[:, None] * self.step[L1, :r]
        out[2] += (Bk * C2) @ self.powers[2 * n0:2 * n1:2, :r].T
        # ||w||^2: (r^n b)^T G (r^n b): over pairs (r_i r_k)^n when the block is long enough for their
        # coefficients to pay off, else formed sample by sample
        P = r * (r + 1) // 2
        if P <= len(self.pair_i) and Lmax > r:
            i, k, w = self._pairs(r)
            out[3] += (w * Bk[:, i] * Bk[:, k]) @ self.pair_powers[n0:n1, :P].T
        else:
            Rb = self.powers[n0:n1, :r] * Bk[:, None, :]  # (k, n, modes): r^n b
            out[3] += np.einsum("knr,knr->kn", Rb @ self.G[:r, :r], Rb)
        if has_s1:
            # the earlier step s1 F_{n+L1}: the same columns of step_all at n + L1, with
            # G F_{n+L1} . r^n b = step_cross[n + L1] . (r^-L1 b); one product over the rows
            # every block needs, then each block's rows (n + L1)
            a1, b1 = int(L1.min()), int(L1.max())
            C1 = self._step_coefficients(U2, S1, 2 * S1[:, None] * Bk / self.powers[L1, :r])
            Y = (C1.reshape(4 * K, 6 + r) @ self.step_all[n0 + a1:n1 + b1, :6 + r].T).reshape(4, K, -1)
            out += Y[:, np.arange(K)[:, None], (L1 - a1)[:, None] + np.arange(Lmax)]
            later = L1[:, None] + np.arange(n0, n1)  # (k, n): samples since the earlier step
            out[2:] += 2 * (S * S1)[:, None] * self.step_pairs[np.arange(n0, n1), later].transpose(2, 0, 1)
        out += self._rest_rows(U)[..., None]
        return out

    def _step_coefficients(self, U2: np.ndarray, S: np.ndarray, cross: np.ndarray) -> np.ndarray:
        """(4, k, 6 + r): a step S's coefficients on the columns of ``step_all`` in the four rows; ``cross``
        (k, r) those of its G F . r^n b (in ||w||^2)."""
        K, r = cross.shape
        C = np.zeros((4, K, 6 + r))
        C[0, :, 0] = C[1, :, 1] = S
        C[2, :, 2] = C[3, :, 3] = U2 * S
        C[2, :, 4] = C[3, :, 5] = S * S
        C[3, :, 6:] = cross
        return C

    def _kept1(self, c: np.ndarray, floor: float) -> int:
        """Number of leading modes of c (one block) that hold every mode above ``floor`` (at least 1)."""
        idx = np.flatnonzero(np.abs(c) > floor)
        return int(idx[-1]) + 1 if idx.size else 1

    def _head1(self, out: np.ndarray, U: float, b: np.ndarray, s1: float, L1: int, s: float, lo: int,
               floor: float) -> None:
        """:meth:`_head` for one block, into ``out`` (4, n): samples lo <= n < lo + n, the same terms
        with the scalars of one block (fewer, larger operations)."""
        n0, n1 = lo, lo + out.shape[1]
        peak = np.maximum(self.powers[n0], self.powers[n1 - 1]) if self.growing else self.powers[n0]
        r = self._kept1(b * peak, floor + 1e-300)
        bk = b[:r]
        U2 = 2 * U
        C = self.lin[:r].T * bk  # linear functionals of r^n b, the cross terms with U f carry 2U
        C[2:] *= U2
        k0, p0, f0, w0 = self.rest
        UU = U * U
        # the step s F_n and the rest state U f: coefficients on the columns of step_rest
        coef = np.array([[s, 0.0, 0.0, 0.0, 0.0, 0.0, U * k0], [0.0, s, 0.0, 0.0, 0.0, 0.0, U * p0],
                         [0.0, 0.0, U2 * s, 0.0, s * s, 0.0, UU * f0], [0.0, 0.0, 0.0, U2 * s, 0.0, s * s, UU * w0]])
        np.matmul(C, self.powers[n0:n1, :r].T, out=out)
        out += coef @ self.step_rest[n0:n1].T
        c2 = bk + 2 * s * self.f[:r]
        if s1:
            c2 += 2 * s1 * self.step[L1, :r]
        out[2] += (bk * c2) @ self.powers[2 * n0:2 * n1:2, :r].T
        P = r * (r + 1) // 2
        if P <= len(self.pair_i) and n1 - n0 > r:
            i, k, w = self._pairs(r)
            out[3] += (w * bk[i] * bk[k]) @ self.pair_powers[n0:n1, :P].T
        else:
            Rb = self.powers[n0:n1, :r] * bk
            out[3] += np.einsum("nr,nr->n", Rb @ self.G[:r, :r], Rb)
        out[3] += (2 * s * bk) @ self.step_cross[n0:n1, :r].T
        if s1:
            m0, m1 = n0 + L1, n1 + L1
            coef1 = np.array([[s1, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, s1, 0.0, 0.0, 0.0, 0.0],
                              [0.0, 0.0, U2 * s1, 0.0, s1 * s1, 0.0], [0.0, 0.0, 0.0, U2 * s1, 0.0, s1 * s1]])
            out += coef1 @ self.step_scalars[m0:m1].T
            out[3] += (2 * s1 * bk / self.powers[L1, :r]) @ self.step_cross[m0:m1, :r].T
            n = np.arange(n0, n1)
            out[2:] += 2 * s * s1 * self.step_pairs[n, n + L1].T

    def _pairs(self, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pairs k <= i < m (ordered by i) and their ||w||^2 weights (2 - [i = k]) G_ik."""
        P = m * (m + 1) // 2
        if P <= len(self.pair_i):
            return self.pair_i[:P], self.pair_k[:P], self.pair_weight[:P]
        i, k = np.tril_indices(m)
        return i, k, np.where(i == k, 1.0, 2.0) * self.G[i, k]

    def _rest_rows(self, U: np.ndarray) -> np.ndarray:
        """(4, k): the rows at the rest state U f."""
        UU = U * U
        return self.rest[:, None] * np.stack([U, U, UU, UU])

    TAIL_LENGTH, TAIL_MODES, TAIL_PAIR_MODES = 4096, 20, 8
    """Past the head, segments of up to TAIL_LENGTH samples read a table of r_i^j and r_i^{2j} on the first
    TAIL_MODES modes and of (r_i r_k)^j on the first TAIL_PAIR_MODES (few modes: reading the pairs' powers
    is cheaper than forming z^T G z; more modes: the other way round)."""

    def _tail_table(self, m: int, L: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """r_i^j, r_i^{2j} (m, L) and, if m <= TAIL_PAIR_MODES, (r_i r_k)^j (pairs, L) at offsets 0 <= j < L."""
        if m > self.TAIL_MODES:
            lin = np.exp(np.outer(self.log_r[:m], np.arange(L)))
            return lin, lin * lin, None
        if not hasattr(self, "_tail"):
            M, Mp = min(self.TAIL_MODES, len(self.f)), min(self.TAIL_PAIR_MODES, len(self.f))
            i, k = np.tril_indices(Mp)
            rates = np.concatenate([self.log_r[:M], 2 * self.log_r[:M], self.log_r[i] + self.log_r[k]])
            table = np.exp(np.outer(rates, np.arange(self.TAIL_LENGTH)))
            table.flags.writeable = False
            self._tail = (M, Mp, table)
        M, Mp, table = self._tail
        pairs = table[2 * M:2 * M + m * (m + 1) // 2, :L] if m <= Mp else None
        return table[:m, :L], table[M:M + m, :L], pairs

    def _direct(self, U: np.ndarray, E: np.ndarray, S: np.ndarray, lo: int, L: int,
                floor: np.ndarray) -> np.ndarray:
        """Rows (4, k, n) for blocks k with the older deviation E[k] and the step S[k] f at samples
        lo <= n < lo + L <= long_end, L <= TAIL_LENGTH, lo > head.

        Past the head few modes of the older part are left: with c = r^lo e on its m
        kept modes, r^n e at n = lo + j is R_j = c r^j, whose terms are lin . R_j (int k u,
        u(1), the cross terms with U f), sum_i c_i^2 r_i^{2j} (||u||^2) and R_j^T G R_j
        (||w||^2 = z^T G z; a sum over pairs of c_i c_k (r_i r_k)^j when m is small). The step
        S F_n: its own terms and those with R_j from the long tables, or merged into E when
        E has more modes than the tables.
        """
        K = len(U)
        c = E * np.exp(self.log_r * lo)  # r^lo e
        m = max(1, self._kept((np.abs(c) * self.tail_peak(L) > floor[:, None]).any(axis=0), 0.5))
        if m > self.long_cross.shape[1] and S.any():
            return self._direct(U, E + S[:, None] * self.f, np.zeros(K), lo, L, floor)
        c = c[:, :m]
        lin, square, pairs = self._tail_table(m, L)
        U2 = 2 * U
        C = self.lin[:m].T[:, None, :] * c  # (4, k, m)
        C[2:] *= U2[:, None]
        out = (C.reshape(4 * K, m) @ lin).reshape(4, K, L)
        C2 = c * c
        if pairs is not None:
            i, k, w = self._pairs(m)
            out[3] += (w * c[:, i] * c[:, k]) @ pairs
        else:
            R = c[:, None, :] * lin.T  # (k, j, modes)
            out[3] += np.einsum("kjm,kjm->kj", R @ self.G[:m, :m], R)
        if S.any():  # the step: S F_n . r^n e = sum_i (S f_i r_i^lo c_i) r_i^{2j}, its functionals, G F_n . r^n e
            C2 += 2 * S[:, None] * self.f[:m] * np.exp(self.log_r[:m] * lo) * c
            out += (self._step_coefficients(U2, S, 2 * S[:, None] * E[:, :m]).reshape(4 * K, 6 + m)
                    @ np.column_stack([self.long_scalars[lo:lo + L], self.long_cross[lo:lo + L, :m]]).T
                    ).reshape(4, K, L)
        out[2] += C2 @ square
        out += self._rest_rows(U)[..., None]
        return out

    def _direct1(self, out: np.ndarray, U: float, E: np.ndarray, s: float, lo: int, floor: float) -> None:
        """:meth:`_direct` for one block, into ``out`` (4, L)."""
        L = out.shape[1]
        c = E * np.exp(self.log_r * lo)  # r^lo e
        m = self._kept1(c * self.tail_peak(L), floor + 1e-300)
        if s and m > self.long_cross.shape[1]:
            self._direct1(out, U, E + s * self.f, 0.0, lo, floor)
            return
        c = c[:m]
        lin, square, pairs = self._tail_table(m, L)
        U2 = 2 * U
        C = self.lin[:m].T * c
        C[2:] *= U2
        np.matmul(C, lin, out=out)
        c2 = c * c
        if pairs is not None:
            i, k, w = self._pairs(m)
            out[3] += (w * c[i] * c[k]) @ pairs
        else:
            R = lin.T * c  # (j, modes)
            out[3] += np.einsum("jm,jm->j", R @ self.G[:m, :m], R)
        k0, p0, f0, w0 = self.rest
        UU = U * U
        if s:
            c2 += 2 * s * self.f[:m] * np.exp(self.log_r[:m] * lo) * c
            coef = np.array([[s, 0.0, 0.0, 0.0, 0.0, 0.0, U * k0], [0.0, s, 0.0, 0.0, 0.0, 0.0, U * p0],
                             [0.0, 0.0, U2 * s, 0.0, s * s, 0.0, UU * f0],
                             [0.0, 0.0, 0.0, U2 * s, 0.0, s * s, UU * w0]])
            out += coef[:, :6] @ self.long_scalars[lo:lo + L].T
            out[3] += (2 * s * E[:m]) @ self.long_cross[lo:lo + L, :m].T
            out += coef[:, 6:]
        else:
            out += (self.rest * np.array([U, U, UU, UU]))[:, None]
        out[2] += c2 @ square

    def tail_peak(self, L: int) -> Any:
        """max over 0 <= j < L of r_i^j: 1 for decaying modes, r_i^(L-1) for growing ones."""
        return np.exp(np.maximum(self.log_r, 0.0) * (L - 1)) if self.growing else 1.0

    def decay(self, e: np.ndarray, n: int) -> np.ndarray:
        """r^n e: a deviation after n samples."""
        return e * (self.powers[n] if n < len(self.powers) else np.exp(self.log_r * n))

    def next_block(self, block: Block, L: int, U_new: float | None = None) -> Block:
        """The block that starts with an event L samples into ``block`` setting the input U_new.

        Blocks are (start sample, U, b, s1, L1, s), deviation b + s1 F_L1 + s f at the start
        (see :meth:`evaluate`). Without U_new the input is int k u at that sample, computed
        from the closed form (an event an engine guesses ahead).
        """
        start, U, b, s1, L1, s = block
        if L + L1 < len(self.powers):  # r^L (b + s1 F_L1) = r^L b + s1 F_{L+L1}, from the tables
            older = self.powers[L] * b
            if s1:
                older += s1 * self.step[L + L1]
        else:
            older = self.decay(b + s1 * self.step[L1] if s1 else b, L)
        if U_new is None:  # int k u = U k.f + k.(r^L older) + s k.F_L
            step_k = self._step_k[L] if L < self.long_end else float(self.kz @ self.decay(self.f, L))
            U_new = U * self._rest_k + float(self.kz @ older) + s * step_k
        if L <= self.head:
            return (start + L, U_new, older, s, L, U - U_new)
        return (start + L, U_new, older + s * self.decay(self.f, L), 0.0, 0, U - U_new)


def run_blocks(model: PlantModel, F: ProfileFunctionals, trigger: EventTrigger, rec: Any, u0: np.ndarray,
               n_samples: int, stride: int, period: float,
               progress: Callable[[float], None] | None = None, *, head: int = 128, max_chunk: int = 16384,
               max_ahead: int = 64) -> None:
    """Run ``trigger`` from its first event (already taken at t = 0) to sample ``n_samples``.

    Each block (one held input) is evaluated in chunks: the event-triggered cells
    in growing chunks until the trigger reports an event; a robust trigger whose
    max{0, W} branch flips consumes only up to the flip, and the block continues
    from there. Self-triggered cells go straight to their scheduled sample and,
    with the trigger's guess of the next intervals, evaluate up to ``max_ahead``
    short blocks ahead in one go (the state chain is exact given the guessed event
    samples; the trigger decides each block and stops at the first wrong guess).
    """
    # the products here are small: a second BLAS thread costs more than it gains (on a shared 2-core
    # machine it doubled the CPU time and, under load, the wall time), so BLAS runs on one thread
    with threadpool_limits(1, user_api="blas"):
        _run(model, F, trigger, rec, u0, n_samples, stride, period, progress, head, max_chunk, max_ahead)


def _run(model: PlantModel, F: ProfileFunctionals, trigger: EventTrigger, rec: Any, u0: np.ndarray, n_samples: int,
         stride: int, period: float, progress: Callable[[float], None] | None, head: int, max_chunk: int,
         max_ahead: int) -> None:
    bp = BlockPlant.cached(model, F, stride, head)
    U = trigger.U
    block = (0, U, bp.encode(u0), 0.0, 0, -U)  # before t = 0 the rest state is that of U = 0
    k = 0  # samples of the block consumed
    guess, ahead = head, 8
    while block[0] + k < n_samples:
        start = block[0]
        left = n_samples - start
        known = trigger.next_event_time()
        lo = k + 1
        if known is None:
            # a little past the last dwell, then by 25%
            hi = guess if k < guess else k + min(max(k // 4, head), max_chunk)
        elif math.isfinite(known):
            hi = math.ceil(known / period - 1e-9) - start
        else:  # no further event scheduled
            hi = k + max_chunk
        hi = min(max(hi, lo), left)
        out = bp.evaluate(*block[1:], lo, hi + 1)
        blocks, ends = [block], [hi - k]
        before = trigger.expected_interval() if known is not None and hi < left else None
        if known is not None and before is not None and ahead > 1 and math.isfinite(before):
            lengths: list[int] = []
            when, at, interval, growth = known, start + hi, before, trigger.interval_growth()
            while len(lengths) < ahead - 1:  # guessed event samples: the interval, growing as lately
                interval *= growth
                when += interval
                nxt = min(math.ceil(when / period - 1e-9), n_samples)
                if not at < nxt <= at + head + bp.TAIL_LENGTH or sum(lengths) + nxt - at > max_chunk // 4:
                    break
                lengths.append(nxt - at)
                at = nxt
            if lengths:
                L = hi
                for n in lengths:
                    blocks.append(bp.next_block(blocks[-1], L))
                    L = n
                chain = blocks[1:]
                U_, B_, S1_, L1_, S_ = (np.array([c[i] for c in chain]) for i in range(1, 6))
                more = bp.evaluate_many(U_, B_, S1_, L1_, S_, np.array(lengths))
                out = np.concatenate([out, more], axis=1)
                ends = list(itertools.accumulate([hi - k] + lengths))
                out[0, np.array(ends[:-1]) - 1] = [c[1] for c in chain]  # int k u at each guessed event: the next input
        ku, u1, nu2, nw2 = out
        first = start + lo
        samples = Samples((first + np.arange(out.shape[1])) * period, ku, u1, nu2, nw2)
        res = trigger.process(samples, ends if len(ends) > 1 else None)
        rec.block(samples, res)
        last = first + res.consumed - 1  # global index of the last consumed sample
        if len(ends) > 1:
            ahead = min(2 * ahead, max_ahead) if res.consumed == ends[-1] else max(2, ahead // 2)
        # the block holding the last consumed sample (a guessed event sample ends its block)
        if len(blocks) > 1:
            block = blocks[bisect.bisect_left([c[0] for c in blocks], last, 1) - 1]
        k = last - block[0]
        if res.event:
            block = bp.next_block(block, k, trigger.U)
            guess = k + k // 16 + 16
            k = 0
            if progress:
                progress(block[0] / n_samples)
    if progress:
        progress(1.0)
