"""``pbetc replay BAG``: republish a recorded bag with its original timing and QoS, like ``ros2 bag play``.

Messages go out as the recorded CDR bytes, spaced by their receive (log)
times divided by ``--rate``. Before the first message the player waits until
every node named in ``--wait-for`` reports on /diagnostics that it sees the
profile publisher (the same handshake the plant uses), so nothing is lost at start.
"""
from __future__ import annotations

import sys
import time

import msg_schemas as ms

from .bag import BagError, bag_info, read_messages
from .common import ready_peers


def replay(bag: str, *, rate: float = 1.0, topics: list[str] | None = None, wait_for: list[str] | None = None,
           domain_id: int | None = None, timeout: float = 30.0) -> dict:
    """Publish the bag's messages; returns counts per topic. Raises BagError for a bad bag."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    if not rate > 0:
        raise ValueError(f"--rate must be > 0 (got {rate!r})")
    info = bag_info(bag)
    known = {t.name: t for t in ms.ALL_TOPICS}
    names = [n for n in (topics or list(info["topics"])) if n in info["topics"]]
    missing = [n for n in (topics or []) if n not in info["topics"]]
    if missing:
        raise BagError(f"topics not in the bag {bag}: {', '.join(missing)}")
    context = rclpy.Context()
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("pbetc_replay", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pubs = {n: node.create_publisher(known[n].msg_class(), n, known[n].qos_profile()) for n in names if n in known}
    ready: set[str] = set()
    wanted = set(wait_for or [])

    def on_status(msg):
        ready.update(ready_peers(ms.decode_status(msg), wanted))

    node.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, on_status, ms.DIAGNOSTICS.qos_profile())
    sent = {n: 0 for n in pubs}
    try:
        deadline = time.monotonic() + timeout
        while not (ready >= wanted):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{', '.join(sorted(wanted - ready))} did not report the replayed profile "
                                   f"within {timeout:g} s")
            executor.spin_once(timeout_sec=0.05)
        wall0 = t0 = None
        for m in read_messages(bag, topics=list(pubs)):
            if t0 is None:
                t0, wall0 = m.log_time_ns, time.monotonic()
            due = wall0 + (m.log_time_ns - t0) * 1e-9 / rate
            while (delay := due - time.monotonic()) > 0:
                executor.spin_once(timeout_sec=min(delay, 0.05))
            pubs[m.topic].publish(m.data)
            sent[m.topic] += 1
        # let reliable messages drain and late status come through before leaving
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    return sent


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="pbetc replay", description=__doc__)
    ap.add_argument("bag")
    ap.add_argument("--rate", type=float, default=1.0)
    ap.add_argument("--topics", nargs="+")
    ap.add_argument("--wait-for", nargs="*", default=[], metavar="NODE")
    args = ap.parse_args(argv)
    try:
        sent = replay(args.bag, rate=args.rate, topics=args.topics, wait_for=args.wait_for)
    except (BagError, ValueError, TimeoutError) as exc:
        print(f"pbetc replay: error: {exc}", file=sys.stderr)
        return 2
    for topic, n in sent.items():
        print(f"  {topic:24s} {n:8d} messages")
    return 0


if __name__ == "__main__":
    sys.exit(main())
