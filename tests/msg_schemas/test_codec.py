"""Encode/decode round trips, every rejection reason, stream checks, diagnostics."""
import array
import math

import numpy as np
import pytest

import msg_schemas as ms
from msg_schemas import DecodeError

N = 201


@pytest.fixture
def u():
    x = np.linspace(0.0, 1.0, N)
    return 10 * np.sin(np.pi * x) * x


def reason(fn, *args):
    with pytest.raises(DecodeError) as info:
        fn(*args)
    return info.value.reason


def test_profile_round_trip(u):
    msg = ms.encode_profile(1.2345, u)
    assert (msg.height, msg.width, msg.step, msg.encoding, msg.is_bigendian) == (1, N, 8 * N, "64FC1", 0)
    assert msg.header.frame_id == "pbetc_grid"
    assert isinstance(msg.data, array.array) and msg.data.typecode == "B"
    assert bytes(msg.data) == u.astype("<f8").tobytes()
    t, v = ms.decode_profile(msg, N)
    assert t == 1.2345 and v.dtype == np.float64 and np.array_equal(v, u)
    v[0] = 99.0
    assert ms.decode_profile(msg, N)[1][0] == u[0]


def test_profile_reuses_message(u):
    msg = ms.encode_profile(0.0, u)
    again = ms.encode_profile(0.5, 2 * u, msg)
    assert again is msg
    t, v = ms.decode_profile(msg, N)
    assert t == 0.5 and np.array_equal(v, 2 * u)


def test_profile_accepts_bytes_and_lists(u):
    msg = ms.encode_profile(0.25, u)
    msg.data = list(u.tobytes())
    assert np.array_equal(ms.decode_profile(msg, N)[1], u)


def test_profile_after_rclpy_serialization(u):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    msg = deserialize_message(serialize_message(ms.encode_profile(3.0, u)), Image)
    t, v = ms.decode_profile(msg, N)
    assert t == 3.0 and np.array_equal(v, u)


@pytest.mark.parametrize(
    "field,value,expected",
    [
        ("encoding", "32FC1", "wrong_encoding"),
        ("is_bigendian", 1, "wrong_encoding"),
        ("height", 2, "wrong_length"),
        ("width", N - 1, "wrong_length"),
        ("step", 8 * N + 8, "wrong_length"),
    ],
)
def test_profile_rejects_fields(u, field, value, expected):
    msg = ms.encode_profile(0.0, u)
    setattr(msg, field, value)
    assert reason(ms.decode_profile, msg, N) == expected


def test_profile_rejects_data_length_nodes_frame(u):
    msg = ms.encode_profile(0.0, u)
    assert reason(ms.decode_profile, msg, N + 1) == "wrong_length"
    msg.data = msg.data[:-8]
    assert reason(ms.decode_profile, msg, N) == "wrong_length"
    msg = ms.encode_profile(0.0, u)
    msg.header.frame_id = "map"
    assert reason(ms.decode_profile, msg, N) == "wrong_frame"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_profile_rejects_non_finite(u, bad):
    u = u.copy()
    u[7] = bad
    assert reason(ms.decode_profile, ms.encode_profile(0.0, u), N) == "non_finite"


def test_profile_encode_rejects_bad_input(u):
    with pytest.raises(ValueError):
        ms.encode_profile(0.0, u.reshape(3, 67))
    with pytest.raises(ValueError):
        ms.encode_profile(math.nan, u)


def test_boundary_round_trip():
    msg = ms.encode_boundary_input(0.004, -3.25, 7, 1_765_000_000_123)
    assert msg.header.frame_id == "pbetc_boundary_x1"
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (-3.25, 7.0, 1_765_000_000_123.0)
    got = ms.decode_boundary_input(msg)
    assert got == (0.004, -3.25, 7, 1_765_000_000_123) and got.key == (1_765_000_000_123, 7)
    assert ms.decode_boundary_input(ms.encode_boundary_input(0.0, 0.0, 0)) == (0.0, 0.0, 0, 0)


def test_inputs_order_by_epoch_then_index():
    a, b, c = (ms.BoundaryInput(0.0, 1.0, j, e) for j, e in ((5, 10), (6, 10), (0, 11)))
    assert a.key < b.key < c.key  # a restarted trigger (epoch 11) is newer whatever its j


@pytest.mark.parametrize("U,j,epoch", [(math.nan, 1, 0), (math.inf, 1, 0), (1.0, -1, 0), (1.0, 1.5, 0),
                                       (1.0, True, 0), (1.0, 1, -1), (1.0, 1, 0.5), (1.0, 1, 2**53)])
def test_boundary_encode_rejects(U, j, epoch):
    with pytest.raises(ValueError):
        ms.encode_boundary_input(0.0, U, j, epoch)


@pytest.mark.parametrize(
    "x,y,z,expected",
    [(math.nan, 1.0, 0.0, "non_finite"), (-math.inf, 1.0, 0.0, "non_finite"), (1.0, -1.0, 0.0, "bad_index"),
     (1.0, 2.5, 0.0, "bad_index"), (1.0, math.nan, 0.0, "bad_index"), (1.0, math.inf, 0.0, "bad_index"),
     (1.0, 1.0, -2.0, "bad_epoch"), (1.0, 1.0, 0.25, "bad_epoch"), (1.0, 1.0, math.nan, "bad_epoch")],
)
def test_boundary_decode_rejects(x, y, z, expected):
    msg = ms.encode_boundary_input(0.0, 0.0, 0)
    msg.vector.x, msg.vector.y, msg.vector.z = x, y, z
    assert reason(ms.decode_boundary_input, msg) == expected


def test_boundary_decode_rejects_frame():
    msg = ms.encode_boundary_input(0.0, 0.0, 0)
    msg.header.frame_id = ""
    assert reason(ms.decode_boundary_input, msg) == "wrong_frame"


def test_stamps_exact_on_ms_and_ns_grid():
    for k in range(0, 600_001, 997):
        t = k / 1000
        stamp = ms.seconds_to_stamp(t)
        assert ms.stamp_to_nanoseconds(stamp) == k * 1_000_000
        assert ms.stamp_to_seconds(stamp) == t
    for ns in (1, 999_999_999, 1_000_000_001, 123_456_789_012):
        assert ms.stamp_to_nanoseconds(ms.seconds_to_stamp(ns / 1e9)) == ns
    n, dt = 12345, 0.0005
    assert ms.stamp_to_nanoseconds(ms.seconds_to_stamp(n * dt)) == n * 500_000
    neg = ms.seconds_to_stamp(-1.7)
    assert (neg.sec, neg.nanosec) == (-2, 300_000_000)


def test_stream_checker(u):
    checker = ms.StreamChecker()
    assert checker.accept(ms.decode_profile, ms.encode_profile(0.1, u), N)[0] == 0.1
    assert checker.accept(ms.decode_profile, ms.encode_profile(0.1, u), N) is not None
    assert checker.accept(ms.decode_profile, ms.encode_profile(0.05, u), N) is None
    assert checker.accept(ms.decode_profile, ms.encode_profile(0.2, u), N + 1) is None
    assert checker.accept(ms.decode_profile, ms.encode_profile(0.2, u), N)[0] == 0.2
    assert checker.accepted == 3 and checker.rejected == 2
    assert checker.counts == {"time_backwards": 1, "wrong_length": 1}
    assert checker.last_error.reason == "wrong_length"
    strict = ms.StreamChecker(strict=True)
    strict.accept(ms.decode_boundary_input, ms.encode_boundary_input(0.1, 1.0, 1))
    assert strict.accept(ms.decode_boundary_input, ms.encode_boundary_input(0.1, 1.0, 2)) is None
    assert strict.counts["time_backwards"] == 1


def test_rate_limited_warner():
    now = [0.0]
    logged = []
    warn = ms.RateLimitedWarner(logged.append, 1.0, clock=lambda: now[0])
    assert warn("a")
    for _ in range(4):
        now[0] += 0.2
        assert not warn("b")
    now[0] += 0.2
    assert warn("c")
    assert logged == ["a", "c (4 similar messages suppressed)"]
    assert warn.suppressed == 0


def test_status_round_trip():
    values = {"events": 12, "c": 1.0, "tau": 0.0020000000000000005, "strategy": "p-cetc", "neg": -3}
    msg = ms.encode_status("pbetc/controller", ms.LEVEL_WARN, "late", values, 2.5)
    (status,) = msg.status
    assert status.level == b"\x01" and status.hardware_id == "pbetc"
    assert ms.stamp_to_seconds(msg.header.stamp) == 2.5
    out = ms.decode_status(msg)
    assert out == {"pbetc/controller": {"level": 1, "message": "late", "hardware_id": "pbetc",
                                        "values": values}}
    assert type(out["pbetc/controller"]["values"]["c"]) is float
    assert type(out["pbetc/controller"]["values"]["events"]) is int
    with pytest.raises(ValueError):
        ms.encode_status("x", 7, "", {}, 0.0)
