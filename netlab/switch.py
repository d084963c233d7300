"""The userspace switch: one process holding one TUN device per host, forwarding IP packets between
them through each link's seeded impairment and a time-ordered delivery queue.

Run as ``python -m netlab.switch CONFIG.json`` (``netlab.hosts.Lab`` does this). The process
attaches to the TUN device of every host (it enters each host's network namespace just long
enough to open ``/dev/net/tun``), prints ``ready`` on stdout, then loops:

* read every IP packet a host writes to its TUN device; route it by destination IPv4 address to
  the host owning that address (the *link* is source host -> destination host, so each direction
  of each pair has its own impairment, streams and counters);
* decide its fate with the link's ``LinkImpairment`` (``netlab.impair``): drop with a cause, or
  deliver at a time T; queue it in a heap ordered by T and write it to the destination's TUN when
  T comes (``select`` with microsecond timeouts; the applied delay is measured, see ``stats``).

Decisions
  * **Fragments**: the impairments decide per IP datagram. The first fragment of a datagram seen
    (key: source host, IP id, addresses, protocol) draws the verdict; the other fragments get the
    same verdict and delivery time (kept until all the datagram's bytes have passed, so a reused IP
    id is a new datagram; incomplete ones are forgotten after 5 s). So ``loss=5%`` drops 5 % of 1760-byte DDS
    samples, not ~10 %, and a lost datagram never leaves half its fragments in the receiver's
    reassembly queue. (A real network that drops fragments independently loses about 2P of
    two-fragment datagrams; model that as ``loss`` 2P.)
  * **Multicast and broadcast** (224.0.0.0/4, 255.255.255.255) are dropped and counted per source
    host as ``multicast``; so are packets to addresses no host has (``no_route``) and non-IPv4
    packets (``not_ipv4``, e.g. IPv6 link-local chatter). DDS in the lab uses unicast discovery
    (``ROS_STATIC_PEERS``); no host has a multicast route anyway.
  * **Queue**: at most ``MAX_IN_FLIGHT`` packets wait per link; beyond that, drop cause ``queue``.

Control: a unix stream socket, one JSON request line per connection, one JSON answer line:
``{"cmd": "stats"}``, ``{"cmd": "time_zero", "wall": <time.time() of the loop's t = 0, or null
for now>, "rtf": <real-time factor>}``, ``{"cmd": "drain", "timeout": s}`` (answered with the
stats once nothing is queued or unread, ``"idle": false`` if the timeout came first),
``{"cmd": "verdicts"}`` (per link, the time after t = 0 at which each UDP datagram was judged and its drop
cause or null, in arrival order: kept only with ``"log_verdicts": true`` in the config, up to
``VERDICT_LOG`` per link), ``{"cmd": "stop"}``. On stop, SIGTERM or death of the
owner process, the switch writes the final stats to its stats file and exits; on owner death
it also removes the lab's namespaces and processes (``netlab.reaper``).
"""
from __future__ import annotations

import errno
import fcntl
import heapq
import json
import os
import select
import signal
import socket
import struct
import sys
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from netlab.impair import LinkImpairment, Verdict
from netlab.rtps import ClassCounters, RtpsClassifier, rtps_pieces
from netlab.spec import NetworkSpec
from netlab.stats import UNROUTABLE, LinkCounters

TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
MAX_IN_FLIGHT = 65536
FRAGMENT_TTL = 5.0
READ_BATCH = 64
VERDICT_LOG = 1_000_000


@dataclass(frozen=True)
class HostPort:
    """One host as the switch sees it: its name, namespace file, TUN device name and IPv4 address."""

    name: str
    netns_path: str
    ifname: str
    address: str


def attach_tun(netns_path: str, ifname: str) -> int:
    """Open the TUN device ``ifname`` that lives in the namespace ``netns_path``; returns a
    non-blocking fd carrying bare IP packets (IFF_NO_PI). The calling thread enters the
    namespace for the open (a TUN fd is bound to the namespace it was opened in) and returns."""
    from pyroute2 import netns as pr_netns  # type: ignore[import-untyped]

    home = os.open("/proc/self/ns/net", os.O_RDONLY)
    target = os.open(netns_path, os.O_RDONLY)
    try:
        pr_netns.setns(target)
        try:
            fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK | os.O_CLOEXEC)
            try:
                fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH22x", ifname.encode(), IFF_TUN | IFF_NO_PI))
            except OSError:
                os.close(fd)
                raise
        finally:
            pr_netns.setns(home)
    finally:
        os.close(target)
        os.close(home)
    return fd


class _Fragments:
    """The verdict shared by the fragments of one datagram, until all its bytes have passed
    (and the fragments themselves, for the RTPS classification of the whole datagram)."""

    __slots__ = ("verdict", "expires", "seen", "total", "packets", "link")

    def __init__(self, verdict: Verdict, expires: float, link: _Link) -> None:
        self.verdict, self.expires, self.link = verdict, expires, link
        self.seen = 0
        self.total: int | None = None
        self.packets: list[bytes] = []


class _Link:
    __slots__ = ("name", "impairment", "counters", "out_fd", "rtps", "verdicts")

    def __init__(self, name: str, impairment: LinkImpairment, out_fd: int, log_verdicts: bool = False) -> None:
        self.name, self.impairment, self.out_fd = name, impairment, out_fd
        self.counters = LinkCounters()
        self.rtps = ClassCounters()
        self.verdicts: list[tuple[float, str | None]] | None = [] if log_verdicts else None


class Switch:
    """The forwarding state: hosts, links, delivery heap and counters (no I/O set-up of its own,
    so it can be driven by ``run`` or inspected)."""

    def __init__(self, hosts: Sequence[HostPort], fds: Sequence[int], network: NetworkSpec,
                 lab_id: str = "", rtf: float = 1.0, log_verdicts: bool = False) -> None:
        network.check_hosts(h.name for h in hosts)
        self.hosts, self.fds, self.lab_id = list(hosts), list(fds), lab_id
        self.started = time.monotonic()
        self.time_zero, self.rtf = self.started, rtf
        self.time_zero_wall = time.time()
        self._addr_index = {socket.inet_aton(h.address): i for i, h in enumerate(hosts)}
        self.links: list[list[_Link | None]] = []
        for i, src in enumerate(hosts):
            row: list[_Link | None] = []
            for j, dst in enumerate(hosts):
                if i == j:
                    row.append(None)
                    continue
                spec = network.link(src.name, dst.name)
                row.append(_Link(spec.name, LinkImpairment(spec, network.seed, self.time_zero, rtf), fds[j],
                                 log_verdicts))
            self.links.append(row)
        self.unroutable = [{k: 0 for k in UNROUTABLE} for _ in hosts]
        self._heap: list[tuple[float, int, int, bytes, float, _Link, bool, bool, bool]] = []
        self._seq = 0
        self._fragments: OrderedDict[tuple[int, bytes, bytes, int], _Fragments] = OrderedDict()
        self.classifier = RtpsClassifier()

    # -- control ---------------------------------------------------------------------------
    def set_time_zero(self, wall: float | None = None, rtf: float | None = None) -> None:
        """Declare the loop's t = 0 (``wall`` in ``time.time()`` seconds, None = now) and the
        real-time factor; outages and burst timelines are laid out again from it."""
        now_mono, now_wall = time.monotonic(), time.time()
        wall = now_wall if wall is None else float(wall)
        rtf = self.rtf if rtf is None else float(rtf)
        if not rtf > 0:
            raise ValueError(f"real-time factor {rtf!r}: must be positive")
        self.time_zero, self.time_zero_wall, self.rtf = now_mono - (now_wall - wall), wall, rtf
        for row in self.links:
            for link in row:
                if link is not None:
                    link.impairment.set_time_zero(self.time_zero, rtf)

    def stats(self) -> dict[str, Any]:
        """The stats document (see ``netlab.stats``)."""
        t = os.times()
        links = {link.name: {**link.counters.to_dict(), "rtps": link.rtps.to_dict()}
                 for row in self.links for link in row if link is not None}
        return {"lab_id": self.lab_id, "uptime_s": time.monotonic() - self.started,
                "cpu_s": t.user + t.system, "time_zero": self.time_zero_wall, "rtf": self.rtf,
                "links": links, "hosts": {h.name: dict(u) for h, u in zip(self.hosts, self.unroutable, strict=True)}}

    def verdicts(self) -> dict[str, list[tuple[float, str | None]]]:
        """Per link with a verdict log: (seconds after t = 0, drop cause or None) of each UDP datagram judged."""
        return {link.name: [(t - self.time_zero, cause) for t, cause in link.verdicts]
                for row in self.links for link in row if link is not None and link.verdicts is not None}

    # -- forwarding ------------------------------------------------------------------------
    def on_packet(self, src: int, pkt: bytes, now: float) -> None:
        """Route and impair one IP packet read from host ``src``'s TUN device."""
        size = len(pkt)
        if size < 20 or pkt[0] >> 4 != 4:
            self.unroutable[src]["not_ipv4" if size and pkt[0] >> 4 != 4 else "malformed"] += 1
            return
        dst_addr = pkt[16:20]
        j = self._addr_index.get(dst_addr)
        if j is None or j == src:
            first = pkt[16]
            self.unroutable[src]["multicast" if 224 <= first <= 239 or dst_addr == b"\xff\xff\xff\xff"
                                 else "no_route"] += 1
            return
        link = self.links[src][j]
        assert link is not None
        flags_offset = (pkt[6] << 8) | pkt[7]
        frag = flags_offset & 0x3FFF
        udp = pkt[9] == 17
        if frag:
            key = (src, pkt[4:6], pkt[12:20], pkt[9])
            state = self._fragments.get(key)
            first_of_datagram = state is None
            if state is None:
                state = self._fragments[key] = _Fragments(link.impairment.decide(now), now + FRAGMENT_TTL, link)
            verdict = state.verdict
            payload = size - (pkt[0] & 0x0F) * 4
            state.seen += payload
            state.packets.append(pkt)
            if not flags_offset & 0x2000:  # the last fragment tells the datagram's length
                state.total = (flags_offset & 0x1FFF) * 8 + payload
            if state.total is not None and state.seen >= state.total:
                del self._fragments[key]  # complete: the IP id may be reused from now on
                link.rtps.add(rtps_pieces(self.classifier, state.packets), verdict.cause is not None)
        else:
            verdict = link.impairment.decide(now)
            first_of_datagram = True
            link.rtps.add(rtps_pieces(self.classifier, [pkt]), verdict.cause is not None)
        c = link.counters
        c.offered.add(size, first_of_datagram, udp, bool(frag))
        cause = verdict.cause
        if cause is None and c.in_flight >= MAX_IN_FLIGHT:
            cause = "queue"
        if link.verdicts is not None and udp and first_of_datagram and len(link.verdicts) < VERDICT_LOG:
            link.verdicts.append((now, cause))
        if cause is not None:
            c.dropped[cause].add(size, first_of_datagram, udp, bool(frag))
            return
        c.in_flight += 1
        self._seq += 1
        heapq.heappush(self._heap, (verdict.deliver_at, self._seq, link.out_fd, pkt, now, link,
                                    first_of_datagram, udp, bool(frag)))

    def flush(self, now: float) -> None:
        """Write every queued packet whose delivery time has come."""
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, fd, pkt, read_at, link, first, udp, frag = heapq.heappop(heap)
            c = link.counters
            c.in_flight -= 1
            try:
                os.write(fd, pkt)
            except OSError:
                c.dropped["tx_error"].add(len(pkt), first, udp, frag)
                continue
            c.delivered.add(len(pkt), first, udp, frag)
            c.delay.add(time.monotonic() - read_at)

    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    def prune_fragments(self, now: float) -> None:
        cache = self._fragments
        while cache:
            key, state = next(iter(cache.items()))
            if state.expires > now:
                break
            del cache[key]
            # never completed (a fragment was lost before the switch): its bytes stay accounted
            state.link.rtps.add([("incomplete", None, sum(len(p) for p in state.packets))],
                                state.verdict.cause is not None)

    def read_host(self, src: int) -> None:
        fd = self.fds[src]
        for _ in range(READ_BATCH):
            try:
                pkt = os.read(fd, 65536)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno in (errno.EINTR, errno.EAGAIN):
                    return
                raise
            self.on_packet(src, pkt, time.monotonic())


def _write_json(path: str, doc: dict[str, Any]) -> None:
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f)
    os.replace(tmp, path)


def _reply(conn: socket.socket, doc: dict[str, Any]) -> None:
    try:
        conn.sendall(json.dumps(doc).encode() + b"\n")
    except OSError:
        pass
    finally:
        conn.close()


def _answer(sw: Switch, conn: socket.socket) -> tuple[bool, float | None]:
    """Serve one control request. Returns (keep running, drain deadline): a ``drain`` request is
    answered later, once nothing is queued or unread (or at the deadline), by ``run``."""
    try:
        conn.settimeout(2.0)
        buf = b""
        while not buf.endswith(b"\n") and len(buf) < 65536:
            chunk = conn.recv(4096)
            if not chunk:
                break
            buf += chunk
        req = json.loads(buf or b"{}")
        cmd = req.get("cmd")
        if cmd == "stats":
            _reply(conn, {"ok": True, "stats": sw.stats()})
        elif cmd == "time_zero":
            sw.set_time_zero(req.get("wall"), req.get("rtf"))
            _reply(conn, {"ok": True, "time_zero": sw.time_zero_wall, "rtf": sw.rtf})
        elif cmd == "verdicts":
            _reply(conn, {"ok": True, "verdicts": sw.verdicts()})
        elif cmd == "drain":
            return True, time.monotonic() + float(req.get("timeout", 5.0))
        elif cmd == "stop":
            _reply(conn, {"ok": True})
            return False, None
        else:
            known = "stats, time_zero, verdicts, drain, stop"
            _reply(conn, {"ok": False, "error": f"unknown command {cmd!r} (known: {known})"})
    except (OSError, ValueError) as e:
        _reply(conn, {"ok": False, "error": str(e)})
    return True, None


def run(config: dict[str, Any]) -> int:
    """The switch process: attach, announce ``ready``, forward until stopped; returns the exit code."""
    hosts = [HostPort(**h) for h in config["hosts"]]
    network = NetworkSpec.from_dict(config.get("network"))
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal ^C is the owner's to handle
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        owner_fd = os.pidfd_open(int(config["owner_pid"]))
    except ProcessLookupError:
        return 3
    fds = [attach_tun(h.netns_path, h.ifname) for h in hosts]
    sw = Switch(hosts, fds, network, config.get("lab_id", ""), float(config.get("rtf", 1.0)),
                bool(config.get("log_verdicts", False)))
    ctl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    ctl.bind(config["control"])
    ctl.listen(8)
    ctl.setblocking(False)
    print("ready", flush=True)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    fd_index = {fd: i for i, fd in enumerate(fds)}
    watch = [*fds, ctl.fileno(), wake_r, owner_fd]
    owner_died = False
    next_prune = time.monotonic() + 1.0
    running = True
    drains: list[tuple[socket.socket, float]] = []
    while running:
        now = time.monotonic()
        due = sw.next_due()
        timeout = 1.0 if due is None else min(1.0, max(0.0, due - now))
        if drains:
            timeout = min(timeout, max(0.0, min(d for _, d in drains) - now))
        ready, _, _ = select.select(watch, [], [], timeout)
        for fd in ready:
            i = fd_index.get(fd)
            if i is not None:
                sw.read_host(i)
            elif fd == ctl.fileno():
                try:
                    conn, _ = ctl.accept()
                except BlockingIOError:
                    continue
                conn.setblocking(True)
                keep, drain_until = _answer(sw, conn)
                running = running and keep
                if drain_until is not None:
                    drains.append((conn, drain_until))
            elif fd == wake_r:
                os.read(wake_r, 512)
                running = False
            elif fd == owner_fd:
                owner_died, running = True, False
        now = time.monotonic()
        sw.flush(now)
        if now >= next_prune:
            sw.prune_fragments(now)
            next_prune = now + 1.0
        if drains:
            idle = sw.next_due() is None and not select.select(fds, [], [], 0)[0]
            waiting = []
            for conn, until in drains:
                if idle or now >= until:
                    _reply(conn, {"ok": True, "idle": idle, "stats": sw.stats()})
                else:
                    waiting.append((conn, until))
            drains = waiting
    for conn, _ in drains:
        _reply(conn, {"ok": False, "error": "the switch is stopping"})
    _write_json(config["stats"], sw.stats())
    for fd in fds:
        os.close(fd)
    ctl.close()
    if owner_died:
        from netlab.reaper import reap

        reap(only=config.get("lab_id"), include_live=True)
    return 0


class SwitchControl:
    """Client of a running switch's control socket (what ``Lab`` uses)."""

    def __init__(self, path: str | Path, timeout: float = 5.0) -> None:
        self.path, self.timeout = str(path), timeout

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(self.timeout + float(args.get("timeout") or 0.0))
            s.connect(self.path)
            s.sendall(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(1 << 16)
                if not chunk:
                    break
                buf += chunk
        reply: dict[str, Any] = json.loads(buf)
        if not reply.get("ok"):
            raise RuntimeError(f"switch: {reply.get('error')}")
        return reply

    def stats(self) -> dict[str, Any]:
        stats: dict[str, Any] = self.request("stats")["stats"]
        return stats

    def set_time_zero(self, wall: float | None = None, rtf: float | None = None) -> None:
        self.request("time_zero", wall=wall, rtf=rtf)

    def stop(self) -> None:
        self.request("stop")


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m netlab.switch CONFIG.json", file=sys.stderr)
        return 2
    with open(args[0]) as f:
        config = json.load(f)
    return run(config)


if __name__ == "__main__":
    sys.exit(main())
