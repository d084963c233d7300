"""Counters of the switch: per link and direction, what was offered, dropped (by cause) and
delivered, and the delay actually applied.

Units counted in every group:

``packets``, ``bytes``
    IP packets as read from / written to the TUN devices (an IP fragment is one packet).
``datagrams``
    IP datagrams, the unit the impairments decide on: an unfragmented packet, or all fragments
    of one fragmented datagram together (counted once, at its first fragment).
``udp``
    Of those datagrams, the UDP ones.
``fragments``
    IP packets that are fragments (MF set or a non-zero offset); a 1760-byte datagram at MTU
    1500 is one datagram, two fragments.

The stats document (``Switch.stats()``, the control socket's ``stats`` answer, the stats file
written at exit) is JSON::

    {"lab_id": ..., "uptime_s": ..., "cpu_s": ..., "time_zero": ..., "rtf": ...,
     "links": {"plant>controller": {"offered": {...}, "delivered": {...},
                                    "dropped": {"loss": {...}, "burst": {...}, "outage": {...},
                                                "queue": {...}, "tx_error": {...}},
                                    "in_flight": 0,
                                    "delay_s": {"n": ..., "mean": ..., "p50": ..., "p99": ..., "max": ...},
                                    "rtps": {"classes": {"data:rt/pbetc/profile": {"submessages": ...,
                                                         "bytes": ..., "dropped_bytes": ...}, ...},
                                             "submessages": {"DATA (user)": ..., ...}}}},
     "hosts": {"plant": {"multicast": 0, "no_route": 0, "not_ipv4": 0, "malformed": 0}}}

``delay_s`` is the applied delay per delivered IP packet (write time minus read time, so it
includes the switch's own latency), from a histogram with 1 % wide bins. ``rtps`` splits the
offered bytes of every datagram by what they carry (``netlab.rtps``: topic data, reliability
traffic, discovery, headers); its bytes add up to ``offered.bytes``.
"""
from __future__ import annotations

import math
from typing import Any

DROP_CAUSES = ("loss", "burst", "outage", "queue", "tx_error")
UNROUTABLE = ("multicast", "no_route", "not_ipv4", "malformed")


class Count:
    """Packets, bytes, datagrams, UDP datagrams and fragments of one group."""

    __slots__ = ("packets", "bytes", "datagrams", "udp", "fragments")

    def __init__(self) -> None:
        self.packets = self.bytes = self.datagrams = self.udp = self.fragments = 0

    def add(self, size: int, datagram: bool, udp: bool, fragment: bool) -> None:
        self.packets += 1
        self.bytes += size
        if datagram:
            self.datagrams += 1
            if udp:
                self.udp += 1
        if fragment:
            self.fragments += 1

    def to_dict(self) -> dict[str, int]:
        return {k: getattr(self, k) for k in self.__slots__}


class DelayHistogram:
    """Log-binned histogram (bins 1 % wide from 1 us) with exact count, mean and max."""

    _LOG_STEP = math.log(1.01)

    def __init__(self) -> None:
        self.bins: dict[int, int] = {}
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, seconds: float) -> None:
        self.n += 1
        self.total += seconds
        if seconds > self.max:
            self.max = seconds
        b = int(math.log(seconds * 1e6) / self._LOG_STEP) + 1 if seconds >= 1e-6 else 0
        self.bins[b] = self.bins.get(b, 0) + 1

    def quantile(self, q: float) -> float | None:
        """The q-quantile (bin centre, within 0.5 %), or None if empty."""
        if not self.n:
            return None
        rank = q * (self.n - 1)
        seen = 0
        for b in sorted(self.bins):
            seen += self.bins[b]
            if seen > rank:
                if b == 0:
                    return 0.0
                return min(1e-6 * math.exp((b - 0.5) * self._LOG_STEP), self.max)
        return self.max

    def to_dict(self) -> dict[str, float | int | None]:
        return {"n": self.n, "mean": self.total / self.n if self.n else None,
                "p50": self.quantile(0.5), "p99": self.quantile(0.99), "max": self.max if self.n else None}


class LinkCounters:
    """Everything counted on one direction ``src>dst``."""

    def __init__(self) -> None:
        self.offered = Count()
        self.delivered = Count()
        self.dropped = {cause: Count() for cause in DROP_CAUSES}
        self.delay = DelayHistogram()
        self.in_flight = 0

    def to_dict(self) -> dict[str, Any]:
        return {"offered": self.offered.to_dict(), "delivered": self.delivered.to_dict(),
                "dropped": {c: v.to_dict() for c, v in self.dropped.items()},
                "in_flight": self.in_flight, "delay_s": self.delay.to_dict()}


def dropped_total(link: dict[str, Any], unit: str = "datagrams") -> int:
    """Sum over all drop causes of one link's stats dict."""
    return sum(int(v[unit]) for v in link["dropped"].values())
