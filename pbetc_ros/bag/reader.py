"""Read a bag: locate its file, check it, iterate its messages in log-time order, summarise it, decode one."""
from __future__ import annotations

import io
import struct
from collections.abc import Iterable, Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Schema
from mcap.stream_reader import StreamReader

import msg_schemas as ms

from .channels import MCAP_PROFILE, MESSAGE_ENCODING, SCHEMA_ENCODING
from .errors import BagError
from .metadata import METADATA_YAML, read_metadata
from .writer import METADATA_RECORD

__all__ = ["BagMessage", "MAGIC", "locate", "check_file", "read_messages", "bag_info", "load_metadata", "decode"]

MAGIC = b"\x89MCAP0\r\n"
# what the mcap library raises on a corrupt file (besides McapError): turned into BagError
_MCAP_ERRORS = (McapError, struct.error, ValueError, KeyError, EOFError, OSError, UnicodeDecodeError, MemoryError)


class BagMessage(NamedTuple):
    """One recorded message, still CDR-serialized."""

    topic: str
    type_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes


def locate(bag_path: Path | str) -> tuple[Path, Path]:
    """(bag folder, .mcap file) for a bag folder or its .mcap file."""
    p = Path(bag_path)
    if not p.exists():
        raise BagError(f"bag {p} does not exist")
    if p.is_file():
        return p.parent, p
    meta = p / METADATA_YAML
    if meta.is_file():
        files = read_metadata(meta).get("relative_file_paths") or []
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


def load_metadata(bag_path: Path | str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag folder; BagError if metadata.yaml is missing."""
    folder, _ = locate(bag_path)
    meta = folder / METADATA_YAML
    if not meta.is_file():
        raise BagError(f"bag {folder}: missing {METADATA_YAML} (writer did not finish? try repair_bag)")
    return read_metadata(meta)


def check_file(path: Path) -> bool:
    """Validate magic and profile; True if the file ends with a footer and magic (complete)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise BagError(f"{path}: not an MCAP file" + (" (empty)" if size == 0 else " (bad magic)"))
        try:
            header = next(StreamReader(f, skip_magic=True).records)
        except (McapError, struct.error, StopIteration, ValueError, UnicodeDecodeError):
            raise BagError(f"{path}: truncated MCAP file (incomplete header record)") from None
        if not isinstance(header, Header):
            raise BagError(f"{path}: not an MCAP file (first record is not a header)")
        if header.profile != MCAP_PROFILE:
            raise BagError(f"{path}: MCAP profile is {header.profile!r}, expected 'ros2'")
        if size < 2 * len(MAGIC) + 29:
            return False
        f.seek(-len(MAGIC), io.SEEK_END)
        return f.read(len(MAGIC)) == MAGIC


def _check_channel(path: Path, schema: Schema | None, channel: Channel) -> None:
    if channel.message_encoding != MESSAGE_ENCODING:
        raise BagError(f"{path}: channel {channel.topic} has message encoding {channel.message_encoding!r}, "
                       "expected 'cdr'")
    if schema is None or schema.encoding != SCHEMA_ENCODING:
        enc = schema.encoding if schema else "none"
        raise BagError(f"{path}: channel {channel.topic} has schema encoding {enc!r}, expected 'ros2msg'")


def read_messages(bag_path: Path | str, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages of a complete bag (folder or .mcap) in log-time order; BagError on bad input.

    The file is checked before this returns; corruption found later raises BagError while iterating.
    """
    _, path = locate(bag_path)
    if not check_file(path):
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
                assert schema is not None  # checked above
                yield BagMessage(channel.topic, schema.name, message.log_time, message.publish_time, message.data)
    except BagError:
        raise
    except _MCAP_ERRORS as exc:
        raise BagError(f"{path}: corrupt MCAP file ({type(exc).__name__}: {exc})".splitlines()[0]) from None


def bag_info(bag_path: Path | str) -> dict[str, Any]:
    """Topics (type, count, payload bytes), custom_data, start/end log times, compression, summary presence."""
    folder, path = locate(bag_path)
    if not check_file(path):
        raise BagError(f"{path}: truncated MCAP file (no footer; writer killed? try repair_bag)")
    topics: dict[str, dict[str, Any]] = {}
    custom: dict[str, str] | None = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            for md in reader.iter_metadata():
                if md.name == METADATA_RECORD:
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
    meta = read_metadata(meta_file) if meta_file.is_file() else None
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
