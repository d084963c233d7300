"""Recover the complete chunks of a bag whose writer was killed (``pbetc bag repair``).

The file is streamed record by record up to the first incomplete or corrupt one; every
message of the complete chunks before it is written into a new, complete bag.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TypedDict

from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from pbetc_core.output import write_text_atomic

from .channels import MESSAGE_ENCODING, ChannelSpec
from .metadata import METADATA_YAML, render_metadata
from .reader import MAGIC, check_file, locate
from .writer import COMPRESSION, METADATA_RECORD, BagWriter

__all__ = ["RepairReport", "repair_bag"]


class RepairReport(TypedDict, total=False):
    """What :func:`repair_bag` did; ``complete``: the file was already complete (left as is)."""

    recovered_messages: dict[str, int]
    total_recovered: int
    bytes_lost: int
    complete: bool
    metadata_written: bool


class _Truncated(Exception):
    pass


class _ExactReader:
    """File wrapper whose short reads raise _Truncated (so a cut record is never half-parsed)."""

    def __init__(self, f: IO[bytes]) -> None:
        self.f, self.pos = f, 0

    def read(self, n: int = -1) -> bytes:
        data = self.f.read(n)
        if n >= 0 and len(data) < n:
            raise _Truncated
        self.pos += len(data)
        return data


@dataclass
class _Scan:
    """The complete records of a (possibly cut) MCAP file."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    custom: dict[str, str] = field(default_factory=dict)
    compressions: list[str] = field(default_factory=list)
    good_end: int = 0
    footer: bool = False

    def specs(self) -> tuple[list[ChannelSpec], dict[int, str]]:
        """Channel specs (first channel of each topic) and channel id -> topic for the cdr channels."""
        specs: list[ChannelSpec] = []
        by_channel: dict[int, str] = {}
        for cid, ch in sorted(self.channels.items()):
            schema = self.schemas.get(ch.schema_id)
            if schema is None or ch.message_encoding != MESSAGE_ENCODING:
                continue
            spec = ChannelSpec.from_records(ch, schema)
            if spec.name not in {s.name for s in specs}:
                specs.append(spec)
            by_channel[cid] = spec.name
        return specs, by_channel


def _scan(path: Path) -> _Scan:
    """Stream the records up to the first incomplete one; collect complete chunks' contents."""
    scan = _Scan()
    with open(path, "rb") as f:
        src = _ExactReader(f)
        records = StreamReader(src, emit_chunks=True, record_size_limit=path.stat().st_size).records  # type: ignore[arg-type]
        while True:
            try:
                record = next(records)
                inner = breakup_chunk(record, validate_crc=True) if isinstance(record, Chunk) else [record]
            except StopIteration:
                break
            except Exception:  # _Truncated, or whatever a cut/corrupt record makes mcap raise: stop here
                break
            if isinstance(record, Chunk):
                scan.compressions.append(record.compression or "none")
            for r in inner:
                if isinstance(r, Schema):
                    scan.schemas[r.id] = r
                elif isinstance(r, Channel):
                    scan.channels[r.id] = r
                elif isinstance(r, Message):
                    scan.messages.append(r)
                elif isinstance(r, Metadata) and r.name == METADATA_RECORD:
                    scan.custom = dict(r.metadata)
            scan.good_end = src.pos
            if isinstance(record, Footer):
                scan.footer = True
                scan.good_end += len(MAGIC)
                break
    return scan


def _metadata_from_scan(path: Path, scan: _Scan) -> str:
    """metadata.yaml for a complete MCAP file (the same text BagWriter.close() writes)."""
    specs, by_channel = scan.specs()
    counts = {s.name: 0 for s in specs}
    times = []
    for m in scan.messages:
        name = by_channel.get(m.channel_id)
        if name is not None:
            counts[name] += 1
            times.append(m.log_time)
    return render_metadata(path.name, specs, counts, min(times) if times else None, max(times) if times else None,
                           scan.custom)


def repair_bag(bag_path: Path | str, out: Path | None = None) -> RepairReport:
    """Recover the complete chunks of a bag whose writer died; write a complete bag.

    In place (``out=None``): the new bag is built in a sibling temp folder and swapped in; the
    original file is kept as ``<name>.mcap.damaged``. ``complete=True`` means the file was already
    complete (left as is, except that a missing metadata.yaml is regenerated).
    """
    folder, path = locate(bag_path)
    complete = check_file(path)
    size = path.stat().st_size
    scan = _scan(path)
    if complete and scan.footer:
        report: RepairReport = {"recovered_messages": {}, "total_recovered": 0, "bytes_lost": 0, "complete": True}
        if not (folder / METADATA_YAML).is_file():  # finished MCAP, killed before metadata.yaml
            write_text_atomic(folder / METADATA_YAML, _metadata_from_scan(path, scan), fsync=True)
            report["metadata_written"] = True
        return report
    specs, by_channel = scan.specs()
    compression = scan.compressions[0] if scan.compressions else "zstd"
    compression = compression if compression in COMPRESSION else "zstd"
    target = Path(out) if out is not None else folder.parent / f".{folder.name}.repair-{os.getpid()}"
    if out is None and target.exists():
        shutil.rmtree(target)
    staging = target if out is not None else target / folder.name
    writer = BagWriter(staging, specs, compression=compression, custom_data=scan.custom,
                       file_name=None if out is not None else path.name)
    recovered: dict[str, int] = {}
    try:
        for m in sorted(scan.messages, key=lambda m: m.log_time):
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
            "bytes_lost": max(0, size - scan.good_end), "complete": False}


