#!/usr/bin/env python3
"""Cost of the msg_schemas codecs for a 201-node profile, side by side with rclpy's own (de)serialization.

Best of three runs of N calls each; prints microseconds per call and the ratio of each codec
to rclpy's serialize_message of the same message, so the numbers compare within one run.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="pbetc-bench-codec-"))

import msg_schemas as ms  # noqa: E402


def per_call(fn: Callable[[], object], n: int) -> float:
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - start) / n)
    return best


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--nodes", type=int, default=201)
    ap.add_argument("-n", type=int, default=5000, help="calls per run")
    args = ap.parse_args()
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    x = np.linspace(0.0, 1.0, args.nodes)
    u = 10 * np.sin(np.pi * x) * x
    msg = ms.encode_profile(0.0, u)
    data = serialize_message(msg)
    rows = {
        "encode_profile (new message)": per_call(lambda: ms.encode_profile(0.1, u), args.n),
        "encode_profile (reused message)": per_call(lambda: ms.encode_profile(0.1, u, msg), args.n),
        "decode_profile": per_call(lambda: ms.decode_profile(msg, args.nodes), args.n),
        "encode_boundary_input": per_call(lambda: ms.encode_boundary_input(0.1, 0.5, 3), args.n),
        "rclpy serialize_message": per_call(lambda: serialize_message(msg), args.n),
        "rclpy deserialize_message": per_call(lambda: deserialize_message(data, Image), args.n),
    }
    ref = rows["rclpy serialize_message"]
    for name, s in rows.items():
        print(f"{name:34s} {s * 1e6:7.2f} us   {s / ref:5.2f}x rclpy serialize")
    return 0


if __name__ == "__main__":
    sys.exit(main())
