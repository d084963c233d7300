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

import hashlib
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


def _quadratic(R: np.ndarray, M: np.ndarray | None = None) -> np.ndarray:
    """Row-wise R_n . R_n, or R_n^T M R_n."""
    return np.einsum("ij,ij->i", R if M is None else R @ M, R)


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
        self.step_pair_vectors = np.stack([self.step, GF], axis=1)  # [n] = F_n, G F_n
        # [n] = (int k, u(1), <f, .>, <G f, .>) of F_n, ||F_n||^2, F_n^T G F_n
        self.step_scalars = np.column_stack([self.step @ self.lin, np.einsum("ij,ij->i", self.step, self.step),
                                             np.einsum("ij,ij->i", GF, self.step)])
        # [n, p] = F_n . F_p, F_n^T G F_p for n <= head: two steps, p - n samples apart
        first = self.step[: self.head + 1]
        self.step_pairs = np.stack([first @ self.step.T, GF[: self.head + 1] @ self.step.T], axis=2)
        for value in vars(self).values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False
        self._layouts: dict[int, tuple[np.ndarray, ...]] = {}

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
        out = np.empty((4, 1, hi - lo))
        at = 0
        args = (np.array([U]), b[None], np.array([s1]), np.array([L1]), np.array([s]))
        if lo <= self.head:
            mid = min(hi, self.head + 1)
            out[:, :, : mid - lo] = self._head(*args, lo, np.array([mid - lo]))
            at, lo = mid - lo, mid
        if lo < hi:
            E = (b + s1 * self.step[L1] + s * self.f)[None]
            floor = self._floor(*args[:2], args[2], args[4])
            while lo < hi:  # segments [lo, 2 lo) (at least 1024 long): later ones keep fewer modes
                end = min(hi, max(2 * lo, lo + 1024), lo + self.TAIL_LENGTH)
                out[:, :, at:at + end - lo] = self._direct(args[0], E, lo, end - lo, floor)
                at, lo = at + end - lo, end
        return out[:, 0]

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
            E = Bl + S1l[:, None] * self.step[L1[longer]] + Sl[:, None] * self.f
            rows[:, longer, self.head:] = self._direct(U[longer], E, self.head + 1, Lmax - self.head,
                                                       self._floor(U[longer], Bl, S1l, Sl))
        return rows[:, np.arange(Lmax) < L[:, None]]

    def _floor(self, U: Any, b: np.ndarray, s1: Any, s: Any) -> Any:
        """The size below which a mode's contribution is dropped."""
        size = np.sqrt(np.einsum("...j,...j->...", b, b))
        return ROUNDING * ((np.abs(U) + np.abs(s1) + np.abs(s)) * self.f_norm + size)

    def _power_table(self, m: int, columns: np.ndarray) -> np.ndarray:
        """Rows 1, r_i^n, (r_i r_k)^n (see :meth:`_tail_layout`) for m modes at sample offsets ``columns``."""
        lin_rows, pair_rows, i, k = self._tail_layout(m)[:4]
        rates = np.zeros(1 + m * (m + 3) // 2)
        rates[lin_rows] = self.log_r[:m]
        rates[pair_rows] = self.log_r[i] + self.log_r[k]
        return np.exp(np.outer(rates, columns))

    def _coefficients(self, U: np.ndarray, c: np.ndarray, m: int) -> np.ndarray:
        """(k, 4, rows): the rows' coefficients on 1, c_i r_i^n and c_i c_k (r_i r_k)^n (z_n = U f + r^n c)."""
        lin_rows, pair_rows, i, k, diagonal, weight = self._tail_layout(m)
        C = np.zeros((len(U), 4, 1 + m * (m + 3) // 2))
        C[:, :, 0] = self.rest * np.stack([U, U, U * U, U * U], axis=1)
        C[:, :, lin_rows] = (c[:, :, None] * self.lin[:m]).transpose(0, 2, 1)
        C[:, 2:, lin_rows] *= 2 * U[:, None, None]
        C[:, 3, pair_rows] = weight * (c[:, i] * c[:, k])
        C[:, 2, diagonal] = c * c
        return C

    def _head(self, U: np.ndarray, B: np.ndarray, S1: np.ndarray, L1: np.ndarray, S: np.ndarray, lo: int,
              L: np.ndarray) -> np.ndarray:
        """Rows (4, k, n) for blocks k at samples lo <= n < lo + max(L) <= head + 1 (padded past L[k]).

        The deviation r^n e = r^n b + s1 F_{n+L1} + s F_n: the steps' parts from the
        tables, the older part r^n b on its kept modes.
        """
        K, Lmax = len(L), int(L.max())
        n = np.arange(lo, lo + Lmax)
        later = L1[:, None] + n  # (k, n): samples since the earlier step
        floor = self._floor(U, B, S1, S) + 1e-300
        size = np.abs(B) * np.maximum(self.powers[lo], self.powers[lo + Lmax - 1]) / floor[:, None]
        r = max(1, self._kept(size.max(axis=0), 1.0))
        Rb = self.powers[lo:lo + Lmax, :r] * B[:, None, :r]  # (k, n, modes): r^n b
        Rb2 = Rb.reshape(-1, r)
        pairs = self.step_pair_vectors[:, :, :r]
        Xn = np.einsum("kir,icr->kic", Rb, pairs[lo:lo + Lmax])  # F_n . r^n b, G F_n . r^n b
        Xl = np.einsum("kir,kicr->kic", Rb, pairs[later])  # the same with F_{n+L1}
        Sn, Sl = self.step_scalars[lo:lo + Lmax], self.step_scalars[later]
        S1c, Sc = S1[:, None, None], S[:, None, None]
        # lin . (r^n b + s1 F_{n+L1} + s F_n)
        lin = (Rb2 @ self.lin[:r]).reshape(K, Lmax, 4) + S1c * Sl[..., :4] + Sc * Sn[:, :4]
        quad = (np.stack([np.einsum("ij,ij->i", Rb2, Rb2), _quadratic(Rb2, self.G[:r, :r])], axis=1).reshape(K, Lmax, 2)
                + S1c * S1c * Sl[..., 4:] + Sc * Sc * Sn[:, 4:] + 2 * S1c * Xl + 2 * Sc * Xn
                + 2 * (Sc * S1c) * self.step_pairs[n, later])
        k0, p0, f0, w0 = self.rest
        Uc = U[:, None]
        return np.stack([Uc * k0 + lin[..., 0], Uc * p0 + lin[..., 1],
                         Uc * Uc * f0 + 2 * Uc * lin[..., 2] + quad[..., 0],
                         Uc * Uc * w0 + 2 * Uc * lin[..., 3] + quad[..., 1]])

    TAIL_LENGTH, TAIL_MODES = 4096, 20
    """Past the head, segments of up to TAIL_LENGTH samples read a table of powers on the first TAIL_MODES modes."""

    def _tail_layout(self, m: int) -> tuple[np.ndarray, ...]:
        """Rows of the power table: 1, then for each mode i: r_i^j and (r_i r_k)^j for k <= i.

        With m modes the first 1 + m (m + 3)/2 rows hold every power a segment needs, so
        that the four rows on a segment are one product of coefficients with the table.
        Returns the rows of r_i^j, of (r_i r_k)^j, i, k, the rows with k = i, and the
        ||w||^2 weight of each pair, (2 - [i = k]) G_ik.
        """
        if m not in self._layouts:
            i, k = np.tril_indices(m)  # pairs k <= i, ordered by i
            lin_rows = 1 + np.arange(m) * (np.arange(m) + 3) // 2
            pair_rows = lin_rows[i] + 1 + k
            self._layouts[m] = (lin_rows, pair_rows, i, k, pair_rows[i == k], np.where(i == k, 1.0, 2.0) * self.G[i, k])
        return self._layouts[m]

    def _tail_table(self) -> tuple[int, np.ndarray]:
        if not hasattr(self, "_tail"):
            M = min(self.TAIL_MODES, len(self.f))
            table = self._power_table(M, np.arange(self.TAIL_LENGTH))
            table.flags.writeable = False
            self._tail = (M, table)
        return self._tail

    def _direct(self, U: np.ndarray, E: np.ndarray, lo: int, L: int, floor: np.ndarray) -> np.ndarray:
        """Rows (4, k, n) for deviations E[k] at samples lo <= n < lo + L, L <= TAIL_LENGTH.

        Past the head few modes are left. With c = r^lo e on the m kept modes, the rows
        are sums of c_i r_i^j (int k u, u(1), the cross terms with U f) and of
        c_i c_k (r_i r_k)^j (||u||^2, ||w||^2 = z^T G z): one product of the
        coefficients with the table of powers (built for this segment if m > TAIL_MODES).
        """
        K = len(U)
        size = np.abs(E) * np.exp(self.log_r * np.where(self.log_r > 0, lo + L - 1, lo)) / (floor[:, None] + 1e-300)
        m = max(1, self._kept(size.max(axis=0), 1.0))  # largest over the segment
        M, table = self._tail_table()
        n_rows = 1 + m * (m + 3) // 2
        powers = table[:n_rows, :L] if m <= M else self._power_table(m, np.arange(L))
        C = self._coefficients(U, E[:, :m] * np.exp(self.log_r[:m] * lo), m)  # c = r^lo e
        return (C.reshape(4 * K, n_rows) @ powers).reshape(K, 4, L).transpose(1, 0, 2)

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
            older = self.powers[L] * b + s1 * self.step[L + L1]
        else:
            older = self.decay(b + s1 * self.step[L1], L)
        if U_new is None:
            step_k = self.step_scalars[L, 0] if L < len(self.powers) else float(self.lin[:, 0] @ self.decay(self.f, L))
            U_new = U * float(self.rest[0]) + float(self.lin[:, 0] @ older) + s * step_k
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
    guess, ahead, growth = head, 8, 1.0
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
            when, at, interval = known, start + hi, before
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
                ends = list(np.cumsum([hi - k] + lengths))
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
        block = next(c for i, c in enumerate(blocks) if i + 1 == len(blocks) or blocks[i + 1][0] >= last)
        k = last - block[0]
        if res.event:
            after = trigger.expected_interval()
            if before is not None and after is not None and math.isfinite(after) and res.events:
                growth = (after / before) ** (1.0 / len(res.events)) if before > 0 and after > 0 else 1.0
            block = bp.next_block(block, k, trigger.U)
            guess = k + k // 16 + 16
            k = 0
            if progress:
                progress(block[0] / n_samples)
    if progress:
        progress(1.0)
