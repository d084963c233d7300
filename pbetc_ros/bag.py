"""rosbag2-compatible MCAP bags of the pbetc topics: write, read, inspect, repair, analyze offline.

A bag is a folder ``<name>/`` with one MCAP file ``<name>_0.mcap`` (profile ``ros2``, schema
encoding ``ros2msg``, message encoding ``cdr``; chunked, indexed, with statistics and summary:
the mcap ``Writer`` defaults) and ``metadata.yaml`` (rosbag2 bag-metadata version 9), as
rosbag2's MCAP storage writes it. The MCAP format is handled by the ``mcap`` library only.

QoS: the MCAP channel metadata ``offered_qos_profiles`` uses integer policies (the form rosbag2
reads from an MCAP file that has no rosbag2 ``serialized_metadata`` record, i.e. version 8);
``metadata.yaml`` is version 9, whose reader (rosbag2_storage ``qos.cpp``) parses reliability,
durability and liveliness as strings, so there the profile has names (``reliable``, ...).
The ``custom_data`` are also written as an MCAP Metadata record ``pbetc`` right after the
header, so they survive a writer that was killed before ``close()``.

Only ``analyze_bag``/``decode`` need rclpy (no ROS graph); ``plot_analysis`` needs matplotlib.
"""
from __future__ import annotations

import io
import os
import shutil
import struct
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import IO, Any, Iterable, Iterator, NamedTuple, Sequence

import numpy as np

from pbetc_core.simulate import dwell_statistics
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

import msg_schemas as ms
from msg_schemas.schema import type_hash

__all__ = ["BagError", "BagMessage", "BagWriter", "read_messages", "bag_info", "load_metadata",
           "repair_bag", "decode", "analyze_bag", "plot_analysis"]

MCAP_PROFILE, SCHEMA_ENCODING, MESSAGE_ENCODING = "ros2", "ros2msg", "cdr"
METADATA_NAME = "pbetc"
METADATA_YAML = "metadata.yaml"
ROS_DISTRO = "jazzy"
_MAGIC = b"\x89MCAP0\r\n"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
# rmw enum values -> names (rmw/types.h), to turn a version-8 QoS profile into the version-9 form
_QOS_NAMES = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"},
}
_TRACE_POINTS = 5000


def _library() -> str:
    from importlib.metadata import PackageNotFoundError, version

    def ver(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "?"
    return f"pbetc {ver('pbetc')} (pbetc_ros.bag); mcap {ver('mcap')}"


class BagError(Exception):
    """A bag that cannot be written, read or repaired; the message is one line."""


class BagMessage(NamedTuple):
    """One recorded message, still CDR-serialized."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


@dataclass(frozen=True)
class _ChannelSpec:
    """What a channel needs: from a msg_schemas Topic or copied from a recovered file."""

    name: str
    type_name: str
    schema_text: str
    qos_yaml: str        # channel metadata form (integer policies)
    qos_yaml_v9: str     # metadata.yaml version 9 form (policy names)
    type_hash: str

    @classmethod
    def from_topic(cls, topic: ms.Topic) -> "_ChannelSpec":
        return cls(topic.name, topic.type_name, topic.schema_text(), topic.offered_qos_yaml(),
                   topic.offered_qos_yaml(names=True), type_hash(topic.type_name) or "")

    @classmethod
    def from_records(cls, channel: Channel, schema: Schema) -> "_ChannelSpec":
        qos = channel.metadata.get("offered_qos_profiles", "")
        return cls(channel.topic, schema.name, schema.data.decode("utf-8"), qos, _qos_v9(qos),
                   channel.metadata.get("topic_type_hash", ""))


def _qos_v9(text: str) -> str:
    """A version-8 (integer policies) offered_qos_profiles YAML in the version-9 (names) form."""
    if not text:
        return text
    try:
        profiles = yaml.safe_load(text)
        for p in profiles:
            for key, names in _QOS_NAMES.items():
                if isinstance(p.get(key), int):
                    p[key] = names.get(p[key], "unknown")
    except (yaml.YAMLError, TypeError, AttributeError):
        return text
    if len(profiles) == 1:  # the exact block text msg_schemas writes, when the profile is one of ours
        p = profiles[0]
        try:
            topic = ms.Topic("/x", "x/msg/X", ms.Qos(p["reliability"], p["history"], p["depth"], p["durability"]))
            if yaml.safe_load(topic.offered_qos_yaml(names=True)) == profiles:
                return topic.offered_qos_yaml(names=True)
        except (KeyError, ValueError, TypeError):
            pass
    return yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False).rstrip("\n")


class _Dumper(yaml.SafeDumper):
    """SafeDumper writing multi-line strings as literal blocks (as yaml-cpp does for rosbag2)."""


def _str_representer(dumper: yaml.SafeDumper, value: str) -> yaml.Node:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_Dumper.add_representer(str, _str_representer)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class BagWriter:
    """Writes one rosbag2 MCAP bag folder; ``close()`` (idempotent) adds summary and metadata.yaml."""

    def __init__(self, folder: Path, topics: Sequence[ms.Topic | _ChannelSpec], *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, custom_data: dict[str, str] | None = None,
                 _file_name: str | None = None):
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression {compression!r}; choose zstd, lz4 or none")
        folder = Path(folder)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise BagError(f"bag folder {folder} already exists and is not empty")
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        specs = [t if isinstance(t, _ChannelSpec) else _ChannelSpec.from_topic(t) for t in topics]
        if len({s.name for s in specs}) != len(specs):
            raise BagError("duplicate topic names")
        folder.mkdir(parents=True, exist_ok=True)
        self.folder, self.compression = folder, compression
        self.path = folder / (_file_name or f"{folder.name}_0.mcap")
        self._file: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile=MCAP_PROFILE, library=_library())
        self._writer.add_metadata(METADATA_NAME, self.custom_data)
        self._specs: dict[str, _ChannelSpec] = {}
        self._channels: dict[str, int] = {}
        schema_ids: dict[tuple[str, str], int] = {}
        for s in specs:
            key = (s.type_name, s.schema_text)
            if key not in schema_ids:
                schema_ids[key] = self._writer.register_schema(s.type_name, SCHEMA_ENCODING, s.schema_text.encode())
            self._channels[s.name] = self._writer.register_channel(
                s.name, MESSAGE_ENCODING, schema_ids[key],
                {"offered_qos_profiles": s.qos_yaml, "topic_type_hash": s.type_hash})
            self._specs[s.name] = s
        self.counts: dict[str, int] = {s.name: 0 for s in specs}
        self.bytes: dict[str, int] = {s.name: 0 for s in specs}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self.closed = False

    def write(self, topic_name: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one serialized message."""
        if self.closed:
            raise BagError(f"bag {self.folder} is closed")
        try:
            channel = self._channels[topic_name]
        except KeyError:
            raise BagError(f"topic {topic_name!r} is not in this bag") from None
        self._writer.add_message(channel, int(log_time_ns), data, int(publish_time_ns), self.counts[topic_name])
        self.counts[topic_name] += 1
        self.bytes[topic_name] += len(data)
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)

    def flush(self) -> None:
        """Write the chunk in progress to disk (costs compression ratio if called often)."""
        if not self.closed:
            self._writer.flush()
            self._file.flush()

    def close(self) -> None:
        """Finish the MCAP (summary, footer) and write metadata.yaml atomically."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        _write_atomic(self.folder / METADATA_YAML, self.metadata_yaml())

    def metadata_yaml(self) -> str:
        """rosbag2 bag-metadata version 9 (rosbag2_storage yaml.hpp field names)."""
        start = self.start_ns or 0
        duration = (self.end_ns - start) if self.end_ns is not None else 0
        total = sum(self.counts.values())
        doc = {"rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": s.name, "type": s.type_name, "serialization_format": MESSAGE_ENCODING,
                                    "offered_qos_profiles": s.qos_yaml_v9, "type_description_hash": s.type_hash},
                 "message_count": self.counts[s.name]}
                for s in self._specs.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [{"path": self.path.name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": total}],
            "custom_data": dict(self.custom_data),
            "ros_distro": ROS_DISTRO,
        }}
        return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=4096)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- reading ---------------------------------------------------------------------------------
def _locate(bag_path: Path | str) -> tuple[Path, Path]:
    """(bag folder, .mcap file) for a bag folder or its .mcap file."""
    p = Path(bag_path)
    if not p.exists():
        raise BagError(f"bag {p} does not exist")
    if p.is_file():
        return p.parent, p
    meta = p / METADATA_YAML
    if meta.is_file():
        files = _load_yaml(meta).get("relative_file_paths") or []
        if len(files) != 1:
            raise BagError(f"bag {p}: expected one storage file in {METADATA_YAML}, found {len(files)}")
        f = p / Path(files[0]).name
        if not f.is_file():
            raise BagError(f"bag {p}: storage file {f.name} named in {METADATA_YAML} is missing")
        return p, f
    found = sorted(p.glob("*.mcap"))
    if len(found) != 1:
        raise BagError(f"bag {p} has no {METADATA_YAML} and {len(found)} .mcap files (expected one)")
    return p, found[0]


def _load_yaml(meta: Path) -> dict:
    try:
        doc = yaml.safe_load(meta.read_text("utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError
        return info
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__})") from None


def load_metadata(bag_path: Path | str) -> dict:
    """The ``rosbag2_bagfile_information`` mapping of a bag folder; BagError if metadata.yaml is missing."""
    folder, _ = _locate(bag_path)
    meta = folder / METADATA_YAML
    if not meta.is_file():
        raise BagError(f"bag {folder}: missing {METADATA_YAML} (writer did not finish? try repair_bag)")
    return _load_yaml(meta)


def _check_file(path: Path) -> bool:
    """Validate magic and profile; True if the file ends with a footer and magic (complete)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            raise BagError(f"{path}: not an MCAP file" + (" (empty)" if size == 0 else " (bad magic)"))
        try:
            header = next(StreamReader(f, skip_magic=True).records)
        except (McapError, struct.error, StopIteration, ValueError, UnicodeDecodeError):
            raise BagError(f"{path}: truncated MCAP file (incomplete header record)") from None
        if not isinstance(header, Header):
            raise BagError(f"{path}: not an MCAP file (first record is not a header)")
        if header.profile != MCAP_PROFILE:
            raise BagError(f"{path}: MCAP profile is {header.profile!r}, expected 'ros2'")
        if size < 2 * len(_MAGIC) + 29:
            return False
        f.seek(-len(_MAGIC), io.SEEK_END)
        return f.read(len(_MAGIC)) == _MAGIC


def _check_channel(path: Path, schema: Schema | None, channel: Channel) -> None:
    if channel.message_encoding != MESSAGE_ENCODING:
        raise BagError(f"{path}: channel {channel.topic} has message encoding {channel.message_encoding!r}, expected 'cdr'")
    if schema is None or schema.encoding != SCHEMA_ENCODING:
        enc = schema.encoding if schema else "none"
        raise BagError(f"{path}: channel {channel.topic} has schema encoding {enc!r}, expected 'ros2msg'")


# what the mcap library raises on a corrupt file (besides McapError): turned into BagError
_MCAP_ERRORS = (McapError, struct.error, ValueError, KeyError, EOFError, OSError, UnicodeDecodeError, MemoryError)


def read_messages(bag_path: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages of a complete bag (folder or .mcap) in log-time order; BagError on bad input.

    The file is checked before this returns; corruption found later raises BagError while iterating.
    """
    _, path = _locate(bag_path)
    if not _check_file(path):
        raise BagError(f"{path}: truncated MCAP file (no footer; writer killed? try repair_bag)")
    return _iter_messages(path, None if topics is None else list(topics))


def _iter_messages(path: Path, topics: list[str] | None) -> Iterator[BagMessage]:
    checked: set[int] = set()
    try:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
                if channel.id not in checked:
                    _check_channel(path, schema, channel)
                    checked.add(channel.id)
                yield BagMessage(channel.topic, schema.name, message.log_time, message.publish_time, message.data)
    except BagError:
        raise
    except _MCAP_ERRORS as exc:
        raise BagError(f"{path}: corrupt MCAP file ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def bag_info(bag_path: Path | str) -> dict:
    """Topics (type, count, payload bytes), custom_data, start/end log times, compression, summary presence."""
    folder, path = _locate(bag_path)
    complete = _check_file(path)
    if not complete:
        raise BagError(f"{path}: truncated MCAP file (no footer; writer killed? try repair_bag)")
    topics: dict[str, dict] = {}
    custom: dict[str, str] | None = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            for md in reader.iter_metadata():
                if md.name == METADATA_NAME:
                    custom = dict(md.metadata)
            compression = sorted({c.compression or "none" for c in summary.chunk_indexes}) if summary else []
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                t = topics.setdefault(channel.topic, {"type": schema.name if schema else "", "count": 0, "bytes": 0})
                t["count"] += 1
                t["bytes"] += len(message.data)
            if summary:
                for ch in summary.channels.values():
                    topics.setdefault(ch.topic, {"type": summary.schemas[ch.schema_id].name if ch.schema_id else "",
                                                 "count": 0, "bytes": 0})
            stats = summary.statistics if summary else None
    except _MCAP_ERRORS as exc:
        raise BagError(f"{path}: corrupt MCAP file ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    meta_file = folder / METADATA_YAML
    meta = _load_yaml(meta_file) if meta_file.is_file() else None
    if meta is not None and isinstance(meta.get("custom_data"), dict):
        custom = {str(k): str(v) for k, v in meta["custom_data"].items()}
    count = sum(t["count"] for t in topics.values())
    return {
        "path": str(path), "file_bytes": path.stat().st_size, "topics": topics, "message_count": count,
        "custom_data": custom or {},
        "start_ns": stats.message_start_time if stats and count else None,
        "end_ns": stats.message_end_time if stats and count else None,
        "compression": compression, "summary": summary is not None,
        "metadata_yaml": meta is not None,
    }


# -- repair ----------------------------------------------------------------------------------
class _Truncated(Exception):
    pass


class _ExactReader:
    """File wrapper whose short reads raise _Truncated (so a cut record is never half-parsed)."""

    def __init__(self, f: IO[bytes]):
        self.f, self.pos = f, 0

    def read(self, n: int = -1) -> bytes:
        data = self.f.read(n)
        if n >= 0 and len(data) < n:
            raise _Truncated
        self.pos += len(data)
        return data


def _scan(path: Path) -> dict:
    """Stream the records up to the first incomplete one; collect complete chunks' contents."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    custom: dict[str, str] = {}
    compressions: list[str] = []
    good_end = 0
    footer = False
    with open(path, "rb") as f:
        src = _ExactReader(f)
        records = StreamReader(src, emit_chunks=True, record_size_limit=path.stat().st_size).records
        while True:
            try:
                record = next(records)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except StopIteration:
                break
            except Exception:  # _Truncated, or whatever a cut/corrupt record makes mcap raise: stop here
                break
            if isinstance(record, Chunk):
                compressions.append(record.compression or "none")
            for r in inner:
                if isinstance(r, Schema):
                    schemas[r.id] = r
                elif isinstance(r, Channel):
                    channels[r.id] = r
                elif isinstance(r, Message):
                    messages.append(r)
                elif isinstance(r, Metadata) and r.name == METADATA_NAME:
                    custom = dict(r.metadata)
            good_end = src.pos
            if isinstance(record, Footer):
                footer = True
                good_end += len(_MAGIC)
                break
    return {"schemas": schemas, "channels": channels, "messages": messages, "custom": custom,
            "compressions": compressions, "good_end": good_end, "footer": footer}


def repair_bag(bag_path: Path | str, out: Path | None = None) -> dict:
    """Recover the complete chunks of a bag whose writer died; write a complete bag.

    In place (``out=None``): the new bag is built in a sibling temp folder and swapped in; the
    original file is kept as ``<name>.mcap.damaged``. Returns {recovered_messages, total_recovered,
    bytes_lost, complete}; ``complete=True`` means the file was already complete (left as is,
    except that a missing metadata.yaml is regenerated).
    """
    folder, path = _locate(bag_path)
    complete = _check_file(path)
    size = path.stat().st_size
    scan = _scan(path)
    if complete and scan["footer"]:
        report = {"recovered_messages": {}, "total_recovered": 0, "bytes_lost": 0, "complete": True}
        if not (folder / METADATA_YAML).is_file():  # finished MCAP, killed before metadata.yaml
            _write_atomic(folder / METADATA_YAML, _metadata_from_scan(path, scan))
            report["metadata_written"] = True
        return report
    specs, by_channel = [], {}
    for cid, ch in sorted(scan["channels"].items()):
        schema = scan["schemas"].get(ch.schema_id)
        if schema is None or ch.message_encoding != MESSAGE_ENCODING:
            continue
        spec = _ChannelSpec.from_records(ch, schema)
        if spec.name not in {s.name for s in specs}:
            specs.append(spec)
        by_channel[cid] = spec.name
    compression = scan["compressions"][0] if scan["compressions"] else "zstd"
    compression = compression if compression in _COMPRESSION else "zstd"
    target = Path(out) if out is not None else folder.parent / f".{folder.name}.repair-{os.getpid()}"
    if out is None and target.exists():
        shutil.rmtree(target)
    staging = target if out is not None else target / folder.name
    writer = BagWriter(staging, specs, compression=compression, custom_data=scan["custom"],
                       _file_name=None if out is not None else path.name)
    recovered: dict[str, int] = {}
    try:
        for m in sorted(scan["messages"], key=lambda m: m.log_time):
            name = by_channel.get(m.channel_id)
            if name is not None:
                writer.write(name, m.data, m.log_time, m.publish_time)
                recovered[name] = recovered.get(name, 0) + 1
    finally:
        writer.close()
    if out is None:
        damaged = path.with_name(path.name + ".damaged")
        os.replace(path, damaged)
        os.replace(writer.path, folder / writer.path.name)
        os.replace(staging / METADATA_YAML, folder / METADATA_YAML)
        shutil.rmtree(target)
    return {"recovered_messages": recovered, "total_recovered": sum(recovered.values()),
            "bytes_lost": max(0, size - scan["good_end"]), "complete": False}


def _metadata_from_scan(path: Path, scan: dict) -> str:
    """metadata.yaml for a complete MCAP file (same text BagWriter.close() writes)."""
    w = BagWriter.__new__(BagWriter)
    w.path, w.custom_data = path, scan["custom"]
    w._specs, w.counts = {}, {}
    for ch in scan["channels"].values():
        schema = scan["schemas"].get(ch.schema_id)
        if schema is not None:
            w._specs[ch.topic] = _ChannelSpec.from_records(ch, schema)
            w.counts.setdefault(ch.topic, 0)
    times = [m.log_time for m in scan["messages"]]
    for m in scan["messages"]:
        topic = scan["channels"][m.channel_id].topic
        if topic in w.counts:
            w.counts[topic] += 1
    w.start_ns, w.end_ns = (min(times), max(times)) if times else (None, None)
    return w.metadata_yaml()


# -- decoding and offline analysis ---------------------------------------------------------
@lru_cache(maxsize=None)
def _msg_class(type_name: str) -> type:
    topic = next((t for t in ms.ALL_TOPICS if t.type_name == type_name), None)
    topic = topic or ms.Topic("/_", type_name, ms.Qos("reliable", "keep_last", 1, "volatile"))
    try:
        return topic.msg_class()
    except (ImportError, AttributeError, ValueError):
        raise BagError(f"message type {type_name!r} is not installed") from None


def decode(message: BagMessage) -> Any:
    """The rclpy message object of a BagMessage (no ROS graph needed)."""
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(message.data, _msg_class(message.type_name))
    except BagError:
        raise
    except Exception as exc:  # rclpy raises plain exceptions on bad CDR
        raise BagError(f"cannot deserialize a {message.type_name} on {message.topic}: {exc}".splitlines()[0]) from None


def _decimate(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, _TRACE_POINTS)).round().astype(int)) if n else np.zeros(0, int)


def _rate(stamps_ns: list[int]) -> float | None:
    if len(stamps_ns) < 2 or max(stamps_ns) == min(stamps_ns):
        return None
    return (len(stamps_ns) - 1) / ((max(stamps_ns) - min(stamps_ns)) / 1e9)


def _load_cfg(text: str):
    from pbetc_core.config import load_config

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "config.yaml"
        p.write_text(text)
        return load_config(p)


def analyze_bag(bag_path: Path | str) -> dict:
    """Offline analysis of a pbetc bag (no ROS graph): rates, events, dwell times, V/W vs barrier.

    V, W and the barrier are recomputed from the recorded profiles and input stamps with the
    config in custom_data["pbetc/config"]; unavailable (None, with a reason) without it or when
    only every N-th profile was recorded (custom_data["profile_every"] > 1).
    """
    info = bag_info(bag_path)
    custom = info["custom_data"]
    every = int(float(custom.get("profile_every", "1") or 1))
    stamps: dict[str, list[int]] = {}
    prof_ns: list[int] = []
    prof_u: list[np.ndarray] = []
    inputs: list[tuple[int, float, int]] = []
    rejected: dict[str, int] = {}
    for msg in read_messages(bag_path):
        obj = decode(msg)
        try:
            if msg.topic == ms.CLOCK.name:
                stamps.setdefault(msg.topic, []).append(ms.stamp_to_nanoseconds(obj.clock))
                continue
            header = getattr(obj, "header", None)
            t_ns = ms.stamp_to_nanoseconds(header.stamp) if header is not None else msg.log_time_ns
            stamps.setdefault(msg.topic, []).append(t_ns)
            if msg.topic == ms.PROFILE.name:
                _, u = ms.decode_profile(obj, int(obj.width))
                prof_ns.append(t_ns)
                prof_u.append(u)
            elif msg.topic == ms.BOUNDARY_INPUT.name:
                _, U, j = ms.decode_boundary_input(obj)
                inputs.append((t_ns, U, j))
        except ms.DecodeError as exc:
            rejected[f"{msg.topic}:{exc.reason}"] = rejected.get(f"{msg.topic}:{exc.reason}", 0) + 1
    topics = {name: {"type": t["type"], "count": t["count"], "bytes": t["bytes"],
                     "rate_hz": _rate(stamps.get(name, []))} for name, t in info["topics"].items()}
    order = np.argsort(np.array(prof_ns, dtype=np.int64), kind="stable")
    p_ns = np.array(prof_ns, dtype=np.int64)[order]
    p_t = p_ns / 1e9
    inputs.sort()
    ev = [t / 1e9 for t, _, _ in inputs]
    period = float(np.median(np.diff(p_t))) if len(p_t) > 1 else None
    horizon = float(p_t[-1] - p_t[0]) if len(p_t) else None
    if not inputs:
        reduction = None
    elif every > 1:
        reduction = len(p_t) * every / len(inputs)
    else:
        reduction = (round(horizon / period) + 1) / len(inputs) if period else None
    from pbetc_core.model import Grid

    profiles = np.stack([prof_u[i] for i in order]) if len(order) else np.zeros((0, 11))
    norm_u = np.sqrt(Grid(profiles.shape[1]).norm2(profiles)) if len(order) else np.zeros(0)
    result: dict[str, Any] = {
        "path": info["path"], "topics": topics, "updates": len(inputs), "event_times": ev,
        **dwell_statistics(ev),
        "sensor_period_s": period, "horizon_s": horizon, "reduction_factor": reduction,
        "profile_every": every, "rejected": rejected, "barrier_respected": None, "barrier_note": None,
        "profile_gaps": int(np.count_nonzero(np.diff(p_t) > 1.5 * period)) if period else 0,
    }
    idx = _decimate(len(p_t))
    traces: dict[str, Any] = {"t": p_t[idx].tolist(), "norm_u": norm_u[idx].tolist(),
                              "V": None, "W": None, "barrier": None}
    reason = None
    if every > 1:
        reason = f"only every {every}-th profile was recorded; m cannot be integrated exactly"
    elif "pbetc/config" not in custom:
        reason = "custom_data has no 'pbetc/config'"
    elif not len(p_t):
        reason = "no profiles recorded"
    if reason is None:
        from pbetc_core.design import DesignWarning
        from pbetc_core.lyapunov import PerformanceTracker, ProfileFunctionals
        from pbetc_core.validation import ParameterError

        try:
            cfg = _load_cfg(custom["pbetc/config"])
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DesignWarning)
                design = cfg.design()
        except ParameterError as exc:
            cfg, reason = None, f"custom_data 'pbetc/config' is unusable: {exc}".splitlines()[0]
        if cfg is not None:
            F = ProfileFunctionals(design)
            tracker = PerformanceTracker(design, cfg.effective_c, cfg["trigger.robust"])
            S = F(p_t, profiles)
            updates = {t for t, _, _ in inputs}
            V, W, _ = tracker.observe_all(S, np.array([int(t) in updates for t in p_ns]))
            barrier = tracker.state.barrier(p_t)
            violated = bool(np.any(tracker.state.above_barrier(p_t, W)))
            traces.update(V=V[idx].tolist(), W=W[idx].tolist(), barrier=barrier[idx].tolist())
            result["barrier_respected"] = not violated
            result["max_V_over_barrier"] = float(np.max(V[1:] / barrier[1:])) if len(V) > 1 else None
            unmatched = len(updates - set(p_ns.tolist()))
            if cfg["trigger.robust"]:
                reason = "robust variant: W < 0 is allowed, barrier_respected is informational"
            elif unmatched:
                reason = f"{unmatched} input stamps match no recorded profile stamp"
            elif result["profile_gaps"]:
                reason = f"{result['profile_gaps']} gaps in the profile stamps: m integrated across them"
    result["barrier_note"] = reason
    result["traces"] = traces
    return result


def plot_analysis(result: dict, out_dir: Path | str) -> list[Path]:
    """PNGs of an analyze_bag result: V vs barrier (log y), ||u||, dwell times, cumulative updates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tr, ev = result["traces"], result["event_times"]
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    if tr.get("V") is not None:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.semilogy(tr["t"], tr["barrier"], "k--", label="barrier e^{-b* t} V(0)")
        ax.semilogy(tr["t"], tr["V"], label="V(t)")
        ax.set(xlabel="t [s]", ylabel="V", title="Lyapunov function and performance barrier")
        ax.legend()
        save(fig, "v_barrier.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(tr["t"], tr["norm_u"])
    ax.set(xlabel="t [s]", ylabel="||u||", title="L2 norm of the profile")
    save(fig, "norm_u.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    if len(ev) > 1:
        ax.plot(ev[1:], np.diff(ev), "o", ms=3)
    ax.set(xlabel="event time [s]", ylabel="dwell time [s]", title="Inter-event times")
    save(fig, "dwell.png")
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.step(ev, np.arange(1, len(ev) + 1), where="post")
    ax.set(xlabel="t [s]", ylabel="updates", title="Cumulative input updates")
    save(fig, "updates.png")
    return written
