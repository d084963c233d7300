"""Impairments measured end to end: real kernel UDP sockets in the hosts, payload timestamps
(CLOCK_MONOTONIC, shared by the namespaces) for one-way delay, sequence numbers for loss and
order. Receivers are stopped once they hold what the switch says it delivered (an event, not a
sleep), and every check first rules out local drops (socket buffer, reassembly)."""
import time

import pytest

pytest.importorskip("pyroute2", reason="the network lab needs pyroute2 (the ros extra)")

from netlab import Lab, NetworkSpec  # noqa: E402
from netlab.probe import Receiver, Sender, quantile, runs  # noqa: E402

pytestmark = pytest.mark.usefixtures("lab_ok")
HOSTS = ["plant", "controller", "monitor"]


def flows(lab, specs, started=None):
    """Run flows ``(src, dst, port, count, rate, size, log)`` at once; returns per flow
    ``(sender summary, Received, link stats)``. ``started()`` is called once the senders run."""
    rxs = [Receiver(lab, dst, port).start() for src, dst, port, *_ in specs]
    try:
        txs = [Sender(lab, src, (lab.address(dst), port), count, rate, size, log).start()
               for src, dst, port, count, rate, size, log in specs]
        if started is not None:
            started()
        sent = [tx.wait() for tx in txs]
        stats = lab.drain()
        out = []
        for (src, dst, *_), rx, s in zip(specs, rxs, sent, strict=True):
            link = stats["links"][f"{src}>{dst}"]
            got = rx.stop(link["delivered"]["udp"])
            kernel = got.summary["kernel"]
            assert kernel.get("Udp.RcvbufErrors", 0) == 0 and kernel.get("Ip.ReasmFails", 0) == 0, kernel
            assert s["errors"] == 0 and len(got.seq) == link["delivered"]["udp"], (s, got.summary, link)
            out.append((s, got, link))
        return out
    finally:
        for rx in rxs:
            rx.__exit__()


def test_loss_5_percent_per_datagram_also_for_fragmented_datagrams():
    net = NetworkSpec.parse(["plant>controller:loss=5%", "monitor>controller:loss=5%"], seed=7)
    with Lab(HOSTS, net) as lab:
        small, big = flows(lab, [("plant", "controller", 9000, 5000, 4000, 200, False),
                                 ("monitor", "controller", 9001, 5000, 4000, 1760, False)])
    for _, got, link in (small, big):
        # every datagram the receiver misses is one the switch dropped or one that never reached it (the host's
        # queue overflowed on a busy machine: not the lab's loss, and counted apart)
        offered, dropped = link["offered"]["udp"], link["dropped"]["loss"]["udp"]
        assert dropped <= len(got.lost(5000))
        assert offered >= 2500, f"only {offered} of 5000 datagrams reached the switch"
        assert 0.035 <= dropped / offered <= 0.065, f"measured loss {100 * dropped / offered:.2f}% for 5% configured"
    assert big[2]["offered"]["fragments"] >= 1.9 * big[2]["offered"]["udp"]  # 1760 B at MTU 1500: two each
    assert big[2]["dropped"]["loss"]["fragments"] == 2 * big[2]["dropped"]["loss"]["datagrams"]


def test_delay_20ms_jitter_5ms_one_way_p50():
    net = NetworkSpec.parse(["plant>controller:delay=20ms~5ms"], seed=3)
    with Lab(HOSTS, net) as lab:
        [(_, got, link)] = flows(lab, [("plant", "controller", 9000, 2000, 1000, 200, False)])
    delays = got.delays_s()
    assert len(delays) == 2000
    p50, p99 = quantile(delays, 0.5), quantile(delays, 0.99)
    # never early; how close to the drawn delays it comes is the machine's load, measured by
    # scripts/bench_network.py (delay accuracy), not asserted here
    assert p50 >= 0.019, f"one-way delay p50 {p50 * 1e3:.2f} ms for 20 ms configured"
    assert p99 > 0.025, f"p99 {p99 * 1e3:.2f} ms (normal 20+-5 ms: 31.6 ms): no jitter"
    assert link["delay_s"]["p50"] >= 0.019  # the switch's own account


def test_same_seed_same_drop_pattern_other_seed_another():
    specs = ["plant>controller:loss=10%,delay=2ms~1ms"]
    labs = [Lab(HOSTS, NetworkSpec.parse(specs, seed=s)) for s in (7, 7, 8)]
    try:
        for lab in labs:
            lab.start()
        rxs = [Receiver(lab, "controller", 9000).start() for lab in labs]
        txs = [Sender(lab, "plant", (lab.address("controller"), 9000), 3000, 3000).start() for lab in labs]
        assert all(tx.wait()["errors"] == 0 for tx in txs)
        got = [rx.stop(lab.drain()["links"]["plant>controller"]["delivered"]["udp"])
               for rx, lab in zip(rxs, labs, strict=True)]
    finally:
        for lab in labs:
            lab.close()
    lost = [g.lost(3000) for g in got]
    assert lost[0] == lost[1], "same seed, same datagrams, different drops"
    assert lost[0] != lost[2], "different seeds gave the same drops"
    assert 200 < len(lost[0]) < 400 and 200 < len(lost[2]) < 400


def test_fifo_option_keeps_order_jitter_reorders():
    net = NetworkSpec.parse(["plant>controller:delay=10ms~5ms,reorder=no", "monitor>controller:delay=10ms~5ms"],
                            seed=1)
    with Lab(HOSTS, net) as lab:
        (_, fifo, _), (_, free, _) = flows(lab, [("plant", "controller", 9000, 1000, 1000, 200, False),
                                                 ("monitor", "controller", 9001, 1000, 1000, 200, False)])
    assert len(fifo.seq) == len(free.seq) == 1000
    assert fifo.inversions() == 0
    assert free.inversions() > 100, f"only {free.inversions()} reordered with 5 ms jitter at 1 ms spacing"


def when_every_link_carries(lab, links, timeout=30.0):
    """Wait (bounded) until the switch has seen a datagram on each of ``links``."""
    deadline = time.monotonic() + timeout
    while True:
        offered = {name: lab.stats()["links"][name]["offered"]["udp"] for name in links}
        if all(offered.values()):
            return
        assert time.monotonic() < deadline, f"no datagram reached the switch within {timeout:g} s: {offered}"
        time.sleep(0.005)


def same_fates(log, got, count):
    """The switch judged every datagram of a flow (its log, in arrival order, is the flow's by sequence number)
    and dropped exactly those the receiver missed; returns the judged times and the drop causes."""
    assert len(log) == count, f"the switch judged {len(log)} of {count} datagrams"
    t = [ti for ti, _ in log]
    cause = [c for _, c in log]
    assert sorted(i for i, c in enumerate(cause) if c is not None) == got.lost(count)
    return t, cause


def test_outage_drops_its_window_and_nothing_else_sim_and_wall_time():
    # sim 6 s + 1 s at rtf 2 is wall [3.0 s, 3.5 s) after time zero; the wall one is [2.5 s, 3.0 s). The flows
    # last 6 s and time zero is set once both reach the switch; the windows are checked on the switch's clock,
    # so a sender that starts late or stalls on a busy machine moves datagrams, not the verdicts
    net = NetworkSpec.parse(["plant>controller:outage=6s+1s", "controller>plant:outage=wall:2500ms+500ms"], seed=1)
    names = ["plant>controller", "controller>plant"]
    with Lab(HOSTS, net, log_verdicts=True) as lab:
        def zero():
            when_every_link_carries(lab, names)
            lab.set_time_zero(at=time.time(), rtf=2.0)

        results = flows(lab, [("plant", "controller", 9000, 6000, 1000, 200, False),
                              ("controller", "plant", 9001, 6000, 1000, 200, False)], started=zero)
        logs = lab.verdicts()
    for name, (_, got, link), (start, end) in zip(names, results, [(3.0, 3.5), (2.5, 3.0)], strict=True):
        t, cause = same_fates(logs[name], got, 6000)
        inside = [i for i, ti in enumerate(t) if start <= ti < end]
        assert len(inside) > 200 and len(t) - len(inside) > 1000, f"{len(inside)} datagrams judged in the window"
        assert [i for i in inside if cause[i] != "outage"] == [], "delivered during the outage"
        assert [i for i, c in enumerate(cause) if c is not None and not start <= t[i] < end] == [], \
            "dropped outside the outage"
        assert link["dropped"]["outage"]["udp"] == len(inside)
        assert sum(v["udp"] for k, v in link["dropped"].items() if k != "outage") == 0


def test_gilbert_elliott_bursts_have_the_configured_mean_length():
    # a burst is timed on the switch's clock: between its first and last dropped datagram lies inside the bad
    # period, between the delivered ones around it contains it; a switch or sender stalled by a busy machine
    # moves datagrams across the period's edges, never those bounds (the model's exact mean: test_impair.py)
    net = NetworkSpec.parse(["plant>controller:burst=25%/10ms"], seed=5)
    n, rate = 10000, 2000
    with Lab(HOSTS, net, log_verdicts=True) as lab:
        lab.set_time_zero()
        [(_, got, link)] = flows(lab, [("plant", "controller", 9000, n, rate, 200, False)])
        log = lab.verdicts()["plant>controller"]
    t, cause = same_fates(log, got, n)
    bursts = [(a, b) for a, b in runs(got.lost(n)) if a > 0 and b < n - 1]
    inner = sum(t[b] - t[a] for a, b in bursts) / len(bursts)
    outer = sum(t[b + 1] - t[a - 1] for a, b in bursts) / len(bursts)
    assert len(bursts) > 60, f"only {len(bursts)} bursts in {n / rate:g} s"
    assert inner < 0.013 and outer > 0.007, \
        f"mean burst between {inner * 1e3:.2f} and {outer * 1e3:.2f} ms for 10 ms configured"
    assert 0.15 < sum(b - a + 1 for a, b in bursts) / n < 0.35
    assert set(cause) == {None, "burst"} and link["dropped"]["burst"]["udp"] == len(got.lost(n))


def test_full_loss_one_way_leaves_the_other_way_working():
    net = NetworkSpec.parse(["plant>controller:loss=100%"], seed=1)
    with Lab(HOSTS, net) as lab:
        (_, there, l1), (_, back, l2) = flows(lab, [("plant", "controller", 9000, 300, 1000, 1760, False),
                                                    ("controller", "plant", 9001, 300, 1000, 1760, False)])
    assert len(there.seq) == 0 and l1["offered"]["udp"] == 300 and l1["dropped"]["loss"]["udp"] == 300
    assert len(back.seq) == 300 and l2["delivered"]["udp"] == 300
