"""The RTPS classifier on hand-built datagrams (no root): header, submessage kinds, builtin vs user
entities, topics learned from SEDP, fragments joined, and every byte accounted for once."""
import struct

from netlab.rtps import ClassCounters, RtpsClassifier, is_builtin, rtps_pieces

PREFIX_A = bytes(range(1, 13))
PREFIX_B = bytes(range(101, 113))
SEDP_PUB = b"\x00\x00\x03\xc2"
SPDP_W, SPDP_R = b"\x00\x01\x00\xc2", b"\x00\x01\x00\xc7"
USER_W, USER_R = b"\x00\x00\x12\x03", b"\x00\x00\x13\x04"


def header(prefix=PREFIX_A):
    return b"RTPS" + b"\x02\x03" + b"\x01\x0f" + prefix


def sub(sid, body, flags=0x01):
    return struct.pack("<BBH", sid, flags, len(body)) + body


def info_ts():
    return sub(0x09, struct.pack("<II", 1, 2))


def data(reader, writer, payload, flags=0x05, inline=b""):
    body = struct.pack("<HH", 0, 16) + reader + writer + struct.pack("<iI", 0, 1) + inline + payload
    return sub(0x15, body, flags | (0x02 if inline else 0))


def heartbeat(reader, writer):
    return sub(0x07, reader + writer + struct.pack("<iIiII", 0, 1, 0, 5, 1))


def acknack(reader, writer):
    return sub(0x06, reader + writer + struct.pack("<iII", 0, 6, 0) + struct.pack("<I", 1))


def param(pid, value):
    value += b"\x00" * (-len(value) % 4)
    return struct.pack("<HH", pid, len(value)) + value


def sedp_payload(topic, guid):
    name = topic.encode() + b"\x00"
    return (b"\x00\x03\x00\x00" + param(0x005A, guid) + param(0x0005, struct.pack("<I", len(name)) + name)
            + struct.pack("<HH", 1, 0))


def udp_ip(payload, ip_id=1):
    udp = struct.pack(">HHHH", 7410, 7411, 8 + len(payload), 0) + payload
    return struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), ip_id, 0, 64, 17, 0,
                       bytes([198, 18, 0, 1]), bytes([198, 18, 0, 2])) + udp


def fragments(pkt, size=1480):
    """Split an IP packet into fragments of ``size`` payload bytes (a multiple of 8)."""
    ihl, body = 20, pkt[20:]
    out = []
    for off in range(0, len(body), size):
        chunk = body[off:off + size]
        more = 0x2000 if off + size < len(body) else 0
        out.append(pkt[:2] + struct.pack(">H", 20 + len(chunk)) + pkt[4:6] + struct.pack(">H", more | off // 8)
                   + pkt[8:ihl] + chunk)
    return out


def classes(pieces):
    out = {}
    for cls, _, size in pieces:
        out[cls] = out.get(cls, 0) + size
    return out


def test_builtin_entities_are_recognised_by_their_kind_octet():
    assert is_builtin(SPDP_W) and is_builtin(SEDP_PUB) and is_builtin(b"\x00\x03\x00\xc3")
    assert not is_builtin(USER_W) and not is_builtin(b"\x00\x00\x01\x02")


def test_a_user_topic_is_learned_from_sedp_and_its_data_and_acks_are_labelled():
    c = RtpsClassifier()
    payload = b"\x00\x01\x00\x00" + b"x" * 1700
    before = c.classify(header() + info_ts() + data(USER_R, USER_W, payload))
    assert classes(before)["data:?"] == 4 + 20 + len(payload)  # unknown writer before discovery
    sedp = header() + data(b"\x00\x00\x03\xc7", SEDP_PUB, sedp_payload("rt/pbetc/profile", PREFIX_A + USER_W))
    assert set(classes(c.classify(sedp))) == {"rtps_header", "discovery"}
    msg = header() + info_ts() + data(USER_R, USER_W, payload) + heartbeat(USER_R, USER_W)
    got = classes(c.classify(msg))
    assert got == {"rtps_header": 20 + 12, "data:rt/pbetc/profile": 4 + 20 + len(payload),
                   "reliability:rt/pbetc/profile": 4 + 28}
    assert sum(got.values()) == len(msg)
    # the reader's ACKNACK travels the other way; INFO_DST names the writer's participant
    ack = header(PREFIX_B) + sub(0x0E, PREFIX_A) + acknack(USER_R, USER_W)
    assert classes(c.classify(ack)) == {"rtps_header": 20 + 16, "reliability:rt/pbetc/profile": 4 + 24}


def test_discovery_vendor_submessages_and_garbage():
    c = RtpsClassifier()
    spdp = header() + info_ts() + data(SPDP_R, SPDP_W, b"\x00\x03\x00\x00" + struct.pack("<HH", 1, 0))
    vendor = sub(0x80, b"v" * 56)
    got = c.classify(spdp + vendor)
    assert classes(got) == {"rtps_header": 32, "discovery": len(spdp) - 32, "vendor": 60}
    assert got[-1] == ("vendor", "FASTDDS_STATISTICS", 60)  # the header says eProsima (0x010f)
    assert classes(c.classify(b"hello, not rtps")) == {"non_rtps": 15}
    truncated = header() + struct.pack("<BBH", 0x15, 1, 500) + b"short"
    assert classes(c.classify(truncated)) == {"rtps_header": 20, "other": 9}


def test_fragments_are_joined_before_classifying_and_headers_counted_per_packet():
    c = RtpsClassifier()
    c.classify(header() + data(b"\x00\x00\x03\xc7", SEDP_PUB, sedp_payload("rt/x", PREFIX_A + USER_W)))
    payload = b"\x00\x01\x00\x00" + b"y" * 1700
    pkt = udp_ip(header() + info_ts() + data(USER_R, USER_W, payload))
    frags = fragments(pkt)
    assert len(frags) == 2
    pieces = rtps_pieces(c, list(reversed(frags)))  # any order
    got = classes(pieces)
    assert got["ip_udp"] == 2 * 20 + 8 and got["data:rt/x"] == 4 + 20 + len(payload)
    assert sum(got.values()) == sum(len(f) for f in frags)
    counters = ClassCounters()
    counters.add(pieces, dropped=True)
    d = counters.to_dict()
    assert d["classes"]["data:rt/x"] == {"submessages": 1, "bytes": 4 + 20 + len(payload),
                                         "dropped_bytes": 4 + 20 + len(payload)}
    assert d["submessages"] == {"DATA (user)": 1, "INFO_TS": 1}


def test_non_udp_packets_are_one_class():
    icmp = bytearray(udp_ip(b"x" * 30))
    icmp[9] = 1
    assert classes(rtps_pieces(RtpsClassifier(), [bytes(icmp)])) == {"non_udp": len(icmp)}
