"""A minimal RTPS classifier: what the bytes of each UDP datagram on a lab link carry.

The switch sees raw IP packets. For every UDP datagram (after joining its IP fragments) this
module splits the datagram's bytes into *classes*, so the stats can say how much of a link is the
data of one topic and how much is protocol overhead. Only what is needed for that is parsed
(RTPS 2.x, OMG DDSI-RTPS 2.5 section 9.4):

* the RTPS header (``RTPS``, version, vendor, GUID prefix of the sender: 20 bytes);
* each submessage's header (id, flags with the endianness bit E = 0x01, octetsToNextHeader;
  0 means "to the end of the datagram" except for PAD and INFO_TS);
* in DATA, DATA_FRAG, HEARTBEAT, GAP, HEARTBEAT_FRAG, ACKNACK, NACK_FRAG: the reader and writer
  entity ids (4 octets each, big-endian octet arrays, at the same place in all of them);
  INFO_DST (the destination GUID prefix) and INFO_SRC (a new source prefix);
* in DATA of the builtin SEDP writers (publications 0x000003c2, subscriptions 0x000004c2): the
  parameter list of the discovered endpoint, for PID_TOPIC_NAME (0x0005) and PID_ENDPOINT_GUID
  (0x005a) (or PID_KEY_HASH 0x0070 in the inline QoS). That is how a user entity is mapped to its
  topic (``rt/pbetc/profile``, ...): the switch learns it from the discovery traffic it forwards.

An entity id is *builtin* when the two top bits of its kind octet are set (0xc0: SPDP, SEDP,
participant message/WLP, type lookup); otherwise it is a user entity.

Classes (every byte of a UDP datagram goes to exactly one; IP packets that are not UDP go to
``non_udp``):

``ip_udp``            IP headers (one per packet, so every IP fragment adds 20 bytes) and the UDP header
``rtps_header``       the 20-byte RTPS header, INFO_TS / INFO_DST / INFO_SRC / INFO_REPLY*, PAD
``discovery``         every submessage of a builtin entity: SPDP participant announcements, SEDP
                      endpoint announcements, their HEARTBEATs / ACKNACKs / GAPs, liveliness (WLP)
``data:<topic>``      DATA / DATA_FRAG submessages (header, inline QoS and serialized payload) of a
                      user writer on that DDS topic (``data:?`` while the topic is not known yet)
``reliability:<topic>``  HEARTBEAT, HEARTBEAT_FRAG, GAP (from the writer), ACKNACK, NACK_FRAG (from the
                      reader) of user entities on that topic
``vendor``            vendor-specific submessages (ids 0x80-0xff). From Fast DDS (vendor id 0x010f),
                      id 0x80 is its statistics module's network submessage (kind
                      ``FASTDDS_STATISTICS``: a timestamp, the destination locator and message/byte
                      counters, 60 bytes appended to every RTPS message when Fast DDS is built with
                      FASTDDS_STATISTICS, as the ROS 2 Jazzy binaries are)
``other``             submessages of unknown ids, and the bytes of a malformed datagram from the point
                      where it stops parsing
``non_rtps``          UDP payloads that do not start with ``RTPS`` (the UDP header still is ``ip_udp``)

For each class the counters keep submessages, bytes offered and bytes dropped (by the link's
impairment); per submessage kind (``DATA``, ``HEARTBEAT``, ...) and builtin/user, a count.
Pure Python with ``struct``; no dependency, no ROS.
"""
from __future__ import annotations

import struct
from typing import Any

__all__ = ["SUBMESSAGES", "RtpsClassifier", "ClassCounters", "is_builtin", "rtps_pieces"]

SUBMESSAGES: dict[int, str] = {
    0x00: "RTPS_HE", 0x01: "PAD", 0x06: "ACKNACK", 0x07: "HEARTBEAT", 0x08: "GAP", 0x09: "INFO_TS", 0x0C: "INFO_SRC",
    0x0D: "INFO_REPLY_IP4", 0x0E: "INFO_DST", 0x0F: "INFO_REPLY", 0x12: "NACK_FRAG", 0x13: "HEARTBEAT_FRAG",
    0x15: "DATA", 0x16: "DATA_FRAG",
}
_HEADERISH = {0x00, 0x01, 0x09, 0x0C, 0x0D, 0x0E, 0x0F}  # RTPS_HE, PAD, INFO_*
_FROM_WRITER = {0x07, 0x08, 0x13, 0x15, 0x16}  # submessages a writer sends (entity of interest: writerId)
_FROM_READER = {0x06, 0x12}  # sent by a reader
_DATA = {0x15, 0x16}
_SEDP_WRITERS = {b"\x00\x00\x03\xc2", b"\x00\x00\x04\xc2"}
PID_SENTINEL, PID_TOPIC_NAME, PID_ENDPOINT_GUID, PID_KEY_HASH = 0x0001, 0x0005, 0x005A, 0x0070
RTPS_MAGIC = b"RTPS"
IP_UDP = "ip_udp"
RTPS_HEADER = "rtps_header"
DISCOVERY = "discovery"
OTHER = "other"
VENDOR = "vendor"
EPROSIMA = b"\x01\x0f"  # RTPS vendor id of Fast DDS
NON_RTPS = "non_rtps"
NON_UDP = "non_udp"
UNKNOWN_TOPIC = "?"
Piece = tuple[str, "str | None", int]
"""(class, submessage kind or None, bytes)"""


def is_builtin(entity_id: bytes) -> bool:
    """True for a builtin entity (kind octet 0b11xxxxxx)."""
    return len(entity_id) == 4 and entity_id[3] & 0xC0 == 0xC0


def _param_list(buf: bytes, start: int, end: int, little: bool) -> dict[int, bytes]:
    """Parameters (id & 0x3fff -> value) of an RTPS ParameterList in ``buf[start:end]``."""
    out: dict[int, bytes] = {}
    fmt = "<HH" if little else ">HH"
    pos = start
    while pos + 4 <= end:
        pid, length = struct.unpack_from(fmt, buf, pos)
        pos += 4
        if pid == PID_SENTINEL:
            break
        out.setdefault(pid & 0x3FFF, bytes(buf[pos:pos + length]))
        pos += length
    return out


def _param_list_end(buf: bytes, start: int, end: int, little: bool) -> int:
    """Offset just past a ParameterList's sentinel (``end`` if there is none)."""
    fmt = "<HH" if little else ">HH"
    pos = start
    while pos + 4 <= end:
        pid, length = struct.unpack_from(fmt, buf, pos)
        pos += 4
        if pid == PID_SENTINEL:
            return pos
        pos += length
    return end


def _topic_name(value: bytes, little: bool) -> str | None:
    if len(value) < 4:
        return None
    (n,) = struct.unpack_from("<I" if little else ">I", value, 0)
    raw = value[4:4 + n]
    return raw.rstrip(b"\x00").decode("utf-8", "replace") if n and len(raw) == n else None


class RtpsClassifier:
    """Splits UDP payloads into classes; learns user entity -> topic from SEDP as it goes."""

    def __init__(self) -> None:
        self.topics: dict[bytes, str] = {}  # GUID (prefix + entity id, 16 bytes) -> DDS topic name

    def topic(self, guid: bytes) -> str:
        return self.topics.get(guid, UNKNOWN_TOPIC)

    def _learn(self, buf: bytes, body: int, end: int, little: bool, flags: int) -> None:
        """SEDP DATA: remember the announced endpoint's topic (``body`` = offset of extraFlags)."""
        if not flags & 0x04:  # no serialized data (a dispose / unregister carries only the key)
            return
        octets_to_qos = struct.unpack_from("<H" if little else ">H", buf, body + 2)[0]
        pos = body + 4 + octets_to_qos
        guid: bytes | None = None
        if flags & 0x02:  # inline QoS
            qos_end = _param_list_end(buf, pos, end, little)
            key = _param_list(buf, pos, qos_end, little).get(PID_KEY_HASH)
            if key is not None and len(key) == 16:
                guid = key
            pos = qos_end
        if pos + 4 > end:
            return
        scheme = buf[pos:pos + 2]
        if scheme not in (b"\x00\x02", b"\x00\x03"):  # PL_CDR_BE, PL_CDR_LE
            return
        pl_little = scheme == b"\x00\x03"
        params = _param_list(buf, pos + 4, end, pl_little)
        endpoint = params.get(PID_ENDPOINT_GUID)
        if endpoint is not None and len(endpoint) == 16:
            guid = endpoint
        name = params.get(PID_TOPIC_NAME)
        topic = _topic_name(name, pl_little) if name is not None else None
        if guid is not None and topic is not None:
            self.topics[guid] = topic

    def classify(self, payload: bytes) -> list[Piece]:
        """(class, submessage kind or None, bytes) pieces of one UDP payload (without the UDP header).

        The bytes of the pieces add up to ``len(payload)``."""
        n = len(payload)
        if n < 20 or payload[:4] != RTPS_MAGIC:
            return [(NON_RTPS, None, n)]
        pieces: list[Piece] = [(RTPS_HEADER, None, 20)]
        src = bytes(payload[8:20])
        dst: bytes | None = None
        vendor = bytes(payload[6:8])
        pos = 20
        while pos + 4 <= n:
            sid, flags = payload[pos], payload[pos + 1]
            little = bool(flags & 0x01)
            (length,) = struct.unpack_from("<H" if little else ">H", payload, pos + 2)
            end = n if (length == 0 and sid not in (0x01, 0x09)) else pos + 4 + length
            if end > n:
                break
            kind = SUBMESSAGES.get(sid)
            size = end - pos
            body = pos + 4
            if sid in _HEADERISH:
                pieces.append((RTPS_HEADER, kind, size))
                if sid == 0x0E and size >= 16:
                    dst = bytes(payload[body:body + 12])
                elif sid == 0x0C and size >= 24:
                    src = bytes(payload[body + 8:body + 20])
            elif sid >= 0x80:  # vendor-specific
                name = "FASTDDS_STATISTICS" if sid == 0x80 and vendor == EPROSIMA else f"VENDOR_{sid:#04x}"
                pieces.append((VENDOR, name, size))
            elif kind is None or body + 12 > end:
                pieces.append((OTHER, kind or f"UNKNOWN_{sid:#04x}", size))
            else:
                # readerId and writerId sit at the same offsets in every entity submessage
                # (DATA / DATA_FRAG after extraFlags and octetsToInlineQos)
                off = body + 4 if sid in _DATA else body
                reader_id, writer_id = bytes(payload[off:off + 4]), bytes(payload[off + 4:off + 8])
                if is_builtin(writer_id) or is_builtin(reader_id):
                    cls = DISCOVERY
                    if sid == 0x15 and writer_id in _SEDP_WRITERS:
                        self._learn(payload, body, end, little, flags)
                elif sid in _FROM_WRITER:
                    cls = ("data:" if sid in _DATA else "reliability:") + self.topic(src + writer_id)
                else:  # from a reader: its own GUID, else the writer's (prefix from INFO_DST)
                    topic = self.topics.get(src + reader_id)
                    if topic is None and dst is not None:
                        topic = self.topics.get(dst + writer_id)
                    cls = "reliability:" + (topic or UNKNOWN_TOPIC)
                pieces.append((cls, kind, size))
            pos = end
        if pos < n:
            pieces.append((OTHER, None, n - pos))
        return pieces


def rtps_pieces(classifier: RtpsClassifier, packets: list[bytes]) -> list[Piece]:
    """Classify one IP datagram given as its IP packets (one, or every fragment in any order)."""
    ip_bytes = 0
    parts: list[tuple[int, bytes]] = []
    for pkt in packets:
        ihl = (pkt[0] & 0x0F) * 4
        ip_bytes += ihl
        offset = ((pkt[6] << 8 | pkt[7]) & 0x1FFF) * 8
        parts.append((offset, pkt[ihl:]))
    parts.sort(key=lambda p: p[0])
    data = parts[0][1] if len(parts) == 1 else b"".join(p for _, p in parts)
    if packets[0][9] != 17:
        return [(NON_UDP, None, ip_bytes + len(data))]
    pieces: list[Piece] = [(IP_UDP, None, ip_bytes + min(8, len(data)))]
    if len(data) > 8:
        pieces += classifier.classify(data[8:])
    return pieces


class ClassCounters:
    """Per class: submessages, bytes offered, bytes dropped; per submessage kind (builtin/user): count."""

    __slots__ = ("classes", "kinds")

    def __init__(self) -> None:
        self.classes: dict[str, list[int]] = {}
        self.kinds: dict[str, int] = {}

    def add(self, pieces: list[Piece], dropped: bool) -> None:
        for cls, kind, size in pieces:
            c = self.classes.get(cls)
            if c is None:
                c = self.classes[cls] = [0, 0, 0]
            if kind is not None:
                c[0] += 1
                tag = "" if cls in (RTPS_HEADER, OTHER, VENDOR) else " (builtin)" if cls == DISCOVERY else " (user)"
                key = kind + tag
                self.kinds[key] = self.kinds.get(key, 0) + 1
            c[1] += size
            if dropped:
                c[2] += size

    def to_dict(self) -> dict[str, Any]:
        return {"classes": {k: {"submessages": v[0], "bytes": v[1], "dropped_bytes": v[2]}
                            for k, v in sorted(self.classes.items())},
                "submessages": dict(sorted(self.kinds.items()))}
