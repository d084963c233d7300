"""Seeded impairment models of one link: given a datagram and the time, drop it (with a cause) or
say when to deliver it.

Every link has its own random streams, one per concern (``loss``, ``burst_loss``, ``delay``,
``burst`` timeline), each a ``random.Random`` seeded from the text ``netlab/<seed>/<src>>dst>/<concern>``
(Python seeds ``Random`` from a string through SHA-512, so the streams are stable across runs and
independent across links and concerns). A datagram draws one number from the loss, burst-loss and
delay streams whatever its fate, so the same seed and the same sequence of datagrams give the
same drops and the same delays, and adding one impairment does not shift another's pattern.

Times are ``time.monotonic()`` seconds (the switch's clock). ``time_zero`` is the wall instant
the orchestrator declares as the loop's t = 0; outages and the burst timeline are laid out from it.
"""
from __future__ import annotations

import math
import random
from statistics import NormalDist
from typing import NamedTuple

from netlab.spec import Burst, LinkSpec

LOSS, BURST, OUTAGE = "loss", "burst", "outage"
CAUSES = (OUTAGE, BURST, LOSS)


def stream(seed: int, link: str, concern: str) -> random.Random:
    """The random stream of one concern of one link (independent of every other stream)."""
    return random.Random(f"netlab/{seed}/{link}/{concern}")


class Verdict(NamedTuple):
    """Fate of one datagram: ``cause`` is None (delivered at ``deliver_at``) or the drop cause."""

    cause: str | None
    deliver_at: float


class DelayModel:
    """One-way delay: constant, normal truncated at 0 (redrawn), or uniform on [mean-j, mean+j]."""

    def __init__(self, mean: float, jitter: float, dist: str) -> None:
        self.mean, self.jitter, self.dist = mean, jitter, dist
        self._normal = NormalDist(mean, jitter) if jitter > 0 and dist == "normal" else None

    def sample(self, rng: random.Random) -> float:
        if self.jitter <= 0:
            rng.random()  # keep one draw per datagram even without jitter
            return self.mean
        if self.dist == "uniform":
            return self.mean - self.jitter + 2.0 * self.jitter * rng.random()
        for _ in range(64):
            x = rng.gauss(self.mean, self.jitter)
            if x >= 0.0:
                return x
        return 0.0

    def quantile(self, q: float) -> float:
        """The q-quantile of the configured distribution (what a perfect emulator would apply)."""
        if self.jitter <= 0:
            return self.mean
        if self.dist == "uniform":
            return self.mean - self.jitter + 2.0 * self.jitter * q
        assert self._normal is not None
        below = self._normal.cdf(0.0)
        return self._normal.inv_cdf(below + q * (1.0 - below))


class BurstTimeline:
    """Gilbert-Elliott state in continuous time: alternating good/bad periods with exponential
    lengths (means ``burst.mean_good``, ``burst.mean_bad``), starting at ``origin`` from the
    stationary distribution. Queries must come in non-decreasing time; times before the origin
    are in the good state. ``periods`` lists the bad periods reached so far (up to 100 000)."""

    def __init__(self, burst: Burst, rng: random.Random, origin: float) -> None:
        self.burst, self.rng, self.origin = burst, rng, origin
        self.bad = burst.share >= 1.0 or (burst.share > 0 and rng.random() < burst.share)
        self.until = origin + self._sojourn()
        self.periods: list[tuple[float, float]] = [(origin, self.until)] if self.bad else []

    def _sojourn(self) -> float:
        mean = self.burst.mean_bad if self.bad else self.burst.mean_good
        if math.isinf(mean) or self.burst.share >= 1.0:
            return math.inf
        return self.rng.expovariate(1.0 / mean)

    def is_bad(self, now: float) -> bool:
        if now < self.origin:
            return False
        while now >= self.until:
            start = self.until
            self.bad = not self.bad
            self.until = start + self._sojourn()
            if self.bad and len(self.periods) < 100_000:
                self.periods.append((start, self.until))
        return self.bad


class LinkImpairment:
    """All impairments of one direction of one host pair, decided per datagram."""

    def __init__(self, spec: LinkSpec, seed: int, time_zero: float, rtf: float = 1.0) -> None:
        self.spec, self.seed = spec, seed
        name = spec.name
        self._loss = stream(seed, name, "loss")
        self._burst_loss = stream(seed, name, "burst_loss")
        self._delay_rng = stream(seed, name, "delay")
        self.delay = DelayModel(spec.delay, spec.jitter, spec.dist)
        self._last_deliver = -math.inf
        self.set_time_zero(time_zero, rtf)

    def set_time_zero(self, time_zero: float, rtf: float = 1.0) -> None:
        """Lay outages and the burst timeline out from ``time_zero`` (monotonic seconds) with the
        real-time factor ``rtf`` (simulation seconds per wall second). The burst timeline restarts
        from its seed, so its bad periods relative to time zero are the same in every run."""
        if not rtf > 0:
            raise ValueError(f"real-time factor {rtf!r}: must be positive")
        self.time_zero, self.rtf = time_zero, rtf
        self.outage_windows = [o.wall_window(time_zero, rtf) for o in self.spec.outages]
        self.timeline = (BurstTimeline(self.spec.burst, stream(self.seed, self.spec.name, "burst"), time_zero)
                         if self.spec.burst is not None else None)

    def decide(self, now: float) -> Verdict:
        """Fate of a datagram entering the link at ``now``."""
        u_loss = self._loss.random()
        u_burst = self._burst_loss.random()
        delay = self.delay.sample(self._delay_rng)
        cause: str | None = None
        if any(start <= now < end for start, end in self.outage_windows):
            cause = OUTAGE
        elif self.timeline is not None and self.timeline.is_bad(now) and u_burst < self.spec.burst_loss:
            cause = BURST
        elif u_loss < self.spec.loss:
            cause = LOSS
        if cause is not None:
            return Verdict(cause, math.inf)
        at = now + delay
        if not self.spec.reorder:
            at = max(at, self._last_deliver)
            self._last_deliver = at
        return Verdict(None, at)
