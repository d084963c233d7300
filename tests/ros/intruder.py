"""An intruder on a loop's DDS domain: a real rclpy node that forges pbetc traffic (tests/ros/test_authentication.py).

It listens to the loop first (the trigger's epoch and j, the key id, one genuine input, acknowledgement and
sample to tamper with), waits until the loop's readers are matched to its writers, sends a warm-up forgery on
each writer until every reader has acknowledged it (reported apart as ``warmup``), then publishes each forgery
once per round and writes what it sent as JSON (``--out``):

    python tests/ros/intruder.py --out sent.json [--rounds 3] [--other-key FILE] [--same-key FILE]

``--other-key``: a key of another loop (its tags are ``wrong_key``); ``--same-key``: the loop's own key, used
only to sign a sample and an input of *another run* (``wrong_run``), which is what a replay of an earlier
run's traffic looks like. Without a key on the loop (``--unauthenticated``) it sends one input and one
acknowledgement with an epoch a day ahead (``future_epoch``).
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import time

import numpy as np
import rclpy
import rclpy.duration

import msg_schemas as ms
from msg_schemas.auth import Authenticator, load_key

DAY_MS = 86_400_000


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--other-key")
    p.add_argument("--same-key")
    p.add_argument("--unauthenticated", action="store_true")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--readers", type=int, default=3,
                   help="the loop's readers of inputs, acks and samples each: 3 with a recorder, 2 without")
    args = p.parse_args()
    rclpy.init()
    node = rclpy.create_node("intruder")
    seen: dict[str, object] = {}
    last_t = [0.0]  # the latest sample's time: the loop was running while the forgeries went out

    def keep(name: str):
        def take(msg: object) -> None:
            seen.setdefault(name, copy.deepcopy(msg))
            if name == "profile":
                last_t[0] = max(last_t[0], ms.stamp_to_seconds(msg.header.stamp))
        return take

    for name, topic in (("input", ms.BOUNDARY_INPUT), ("ack", ms.APPLIED_INPUT), ("profile", ms.PROFILE)):
        node.create_subscription(topic.msg_class(), topic.name, keep(name), topic.qos_profile())
    # a deep writer history (the contract's QoS otherwise): no forgery is replaced before every reader has it
    pubs = {name: node.create_publisher(t.msg_class(), t.name, t.qos_profile(depth=1000))
            for name, t in (("input", ms.BOUNDARY_INPUT), ("ack", ms.APPLIED_INPUT), ("profile", ms.PROFILE),
                            ("progress", ms.PROGRESS))}
    # readers to wait for: plant, monitor (and recorder) read inputs; trigger, monitor (and recorder) acks and
    # samples; the plant reads progress; and this node's own reader of inputs, acks and samples, which its
    # writer matches too (without it in the count, three matches could be this node, the trigger and the
    # recorder: a monitor matched after the forgeries went out skips them all, a volatile reader, and
    # acknowledges them as if it had them)
    wanted = {"input": args.readers + 1, "ack": args.readers + 1, "profile": args.readers + 1, "progress": 1}
    deadline = time.monotonic() + args.timeout
    while not (all(k in seen for k in ("input", "ack", "profile"))
               and all(pubs[k].get_subscription_count() >= n for k, n in wanted.items())):
        if time.monotonic() > deadline:
            print(f"intruder: loop not seen within {args.timeout:g} s: {sorted(seen)}", file=sys.stderr)
            return 3
        rclpy.spin_once(node, timeout_sec=0.05)
    sent: dict[str, int] = {}

    def send(name: str, kind: str, msg: object) -> None:
        """One forgery, 20 ms before the next (the plant's and trigger's readers of inputs and acknowledgements keep
        only the newest message, KEEP_LAST 1: a burst would replace forgeries before the node takes them)."""
        pubs[name].publish(msg)
        sent[f"{name}:{kind}"] = sent.get(f"{name}:{kind}", 0) + 1
        end = time.monotonic() + 0.02
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.005)

    genuine_input, genuine_ack, genuine_profile = seen["input"], seen["ack"], seen["profile"]
    epoch = int(genuine_input.vector.z)
    key_id = genuine_input.header.frame_id.rpartition(";mac=v1:")[2][:8]
    now_ms = time.time_ns() // 1_000_000
    # A first forgery per writer, then every reader's acknowledgement of it. Discovery is not symmetric: a reader
    # that matches this writer after the writer matched it drops what came before (a volatile reader), and a
    # round sent then would be lost to it in part. Whether the warm-up itself reached a reader is not known: it
    # is reported apart (``warmup``); everything after it reaches every reader.
    warm: dict[str, int] = {}
    if args.unauthenticated:
        warm_ups = [("input", "future_epoch", ms.encode_boundary_input(0.0, 1000.0, 0, now_ms + DAY_MS)),
                    ("ack", "future_epoch", ms.encode_boundary_input(0.0, 1000.0, 0, now_ms + DAY_MS))]
    else:
        warm_ups = [("input", "unauthenticated", ms.encode_boundary_input(0.0, 1000.0, 0, epoch + 1)),
                    ("ack", "unauthenticated", ms.encode_boundary_input(0.0, 1000.0, 10_000, epoch)),
                    ("profile", "unauthenticated", ms.encode_profile(0.0, np.full(genuine_profile.width, 5.0))),
                    ("progress", "unauthenticated", ms.encode_progress(ms.Progress("trigger", 0.0, 3600.0, 0, 0)))]
    for name, kind, msg in warm_ups:
        pubs[name].publish(msg)
        warm[f"{name}:{kind}"] = 1
    for name, _, _ in warm_ups:
        if not pubs[name].wait_for_all_acked(rclpy.duration.Duration(seconds=20.0)):
            print(f"intruder: {pubs[name].topic_name}: the warm-up was not acknowledged within 20 s", file=sys.stderr)
            return 4
    for _ in range(args.rounds):
        if args.unauthenticated:
            send("input", "future_epoch", ms.encode_boundary_input(0.0, 1000.0, 0, now_ms + DAY_MS))
            send("ack", "future_epoch", ms.encode_boundary_input(0.0, 1000.0, 0, now_ms + DAY_MS))
            rclpy.spin_once(node, timeout_sec=0.02)
            continue
        # inputs: a newer epoch, no tag (a lone forged datagram); the same epoch with a larger j and a made-up tag of
        # the right key id; a genuine input with U changed; a far-future epoch; another loop's key
        send("input", "unauthenticated", ms.encode_boundary_input(0.0, 1000.0, 0, epoch + 1))
        forged = ms.encode_boundary_input(0.0, 1000.0, 10_000, epoch)
        forged.header.frame_id += f";mac=v1:{key_id}:" + "0" * 32
        send("input", "bad_mac", forged)
        tampered = copy.deepcopy(genuine_input)
        tampered.vector.x = 1000.0
        send("input", "bad_mac", tampered)
        send("input", "unauthenticated", ms.encode_boundary_input(0.0, 1000.0, 0, now_ms + DAY_MS))
        send("input", "replay", copy.deepcopy(genuine_input))  # authentic: stale (or a repeat) by its (epoch, j)
        if args.other_key:
            other = Authenticator(load_key(args.other_key))
            send("input", "wrong_key", other.sign(ms.BOUNDARY_INPUT.resolved(),
                                                  ms.encode_boundary_input(0.0, 1000.0, 10_000, epoch)))
        # acknowledgements: no tag; a genuine one with another j (it would mislead the trigger's m)
        send("ack", "unauthenticated", ms.encode_boundary_input(0.0, 1000.0, 10_000, epoch))
        tampered = copy.deepcopy(genuine_ack)
        tampered.vector.y = 10_000.0
        send("ack", "bad_mac", tampered)
        # samples: no tag at t = 0 (a restarted plant, to a trigger); a genuine one with its data changed
        send("profile", "unauthenticated", ms.encode_profile(0.0, np.full(genuine_profile.width, 5.0)))
        tampered = copy.deepcopy(genuine_profile)
        data = bytearray(tampered.data)
        data[8:16] = np.float64(5.0).tobytes()
        tampered.data = bytes(data)
        send("profile", "bad_mac", tampered)
        send("profile", "replay", copy.deepcopy(genuine_profile))  # authentic, of this run: time moved on since
        # progress: a trigger that says it decides nothing for an hour (the plant would race ahead)
        send("progress", "unauthenticated", ms.encode_progress(ms.Progress("trigger", 0.0, 3600.0, 0, 0)))
        if args.same_key:
            auth = Authenticator(load_key(args.same_key))
            for name, msg, topic in (("profile", ms.encode_profile(0.0, np.zeros(genuine_profile.width)), ms.PROFILE),
                                     ("input", ms.encode_boundary_input(0.0, 1000.0, 0, epoch + 1),
                                      ms.BOUNDARY_INPUT)):
                msg.header.frame_id += ";run=0123456789abcdef"
                send(name, "wrong_run", auth.sign(topic.resolved(), msg))
        rclpy.spin_once(node, timeout_sec=0.02)
    for pub in pubs.values():  # reliable delivery of every forgery before leaving the graph
        if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20.0)):
            print(f"intruder: {pub.topic_name}: not every forgery acknowledged within 20 s", file=sys.stderr)
            return 4
    with open(args.out, "w") as f:
        json.dump({"sent": sent, "warmup": warm, "epoch": epoch, "key_id": key_id, "last_sample_t": last_t[0]}, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
