"""Write one rosbag2 MCAP bag folder: ``<name>/<name>_0.mcap`` and, on close, ``metadata.yaml``.

The MCAP file is the ``mcap`` library's (chunked, indexed, with statistics and summary); the
custom data also go into an MCAP Metadata record ``pbetc`` right after the header, so they
survive a writer that was killed before :meth:`BagWriter.close`.
"""
from __future__ import annotations

import os
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, Writer

import msg_schemas as ms
from pbetc_core.output import write_text_atomic

from .channels import MCAP_PROFILE, MESSAGE_ENCODING, SCHEMA_ENCODING, ChannelSpec
from .errors import BagError
from .metadata import METADATA_YAML, render_metadata

__all__ = ["BagWriter", "COMPRESSION", "METADATA_RECORD", "CONFIG_KEY", "PROFILE_EVERY_KEY"]

METADATA_RECORD = "pbetc"
"""Name of the MCAP Metadata record holding the bag's custom data."""
CONFIG_KEY = "pbetc/config"
"""custom_data key of the parameter file the run used (so the bag alone is enough to recompute V and W)."""
PROFILE_EVERY_KEY = "profile_every"
"""custom_data key: only every N-th profile message was recorded."""
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _library() -> str:
    def ver(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "?"
    return f"pbetc {ver('pbetc')} (pbetc_ros.bag); mcap {ver('mcap')}"


class BagWriter:
    """Writes one rosbag2 MCAP bag folder; ``close()`` (idempotent) adds summary and metadata.yaml."""

    def __init__(self, folder: Path | str, topics: Sequence[ms.Topic | ChannelSpec], *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, custom_data: dict[str, str] | None = None,
                 file_name: str | None = None) -> None:
        if compression not in COMPRESSION:
            raise BagError(f"unknown compression {compression!r}; choose zstd, lz4 or none")
        folder = Path(folder)
        if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
            raise BagError(f"bag folder {folder} already exists and is not empty")
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        specs = [t if isinstance(t, ChannelSpec) else ChannelSpec.from_topic(t) for t in topics]
        if len({s.name for s in specs}) != len(specs):
            raise BagError("duplicate topic names")
        folder.mkdir(parents=True, exist_ok=True)
        self.folder, self.compression = folder, compression
        self.path = folder / (file_name or f"{folder.name}_0.mcap")
        self._file: IO[bytes] = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSION[compression])
        self._writer.start(profile=MCAP_PROFILE, library=_library())
        self._writer.add_metadata(METADATA_RECORD, self.custom_data)
        self._specs: dict[str, ChannelSpec] = {}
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
        write_text_atomic(self.folder / METADATA_YAML, self.metadata_yaml(), fsync=True)

    def metadata_yaml(self) -> str:
        """rosbag2 bag-metadata version 9 of what was written so far."""
        return render_metadata(self.path.name, list(self._specs.values()), self.counts, self.start_ns, self.end_ns,
                               self.custom_data)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
