"""rosbag2's ``metadata.yaml`` (bag-metadata version 9): render it from what a bag holds, and read it back.

Field names as rosbag2_storage's yaml.hpp writes them; multi-line strings (the QoS profiles)
as literal blocks, as yaml-cpp does.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .channels import MESSAGE_ENCODING, ROS_DISTRO, ChannelSpec
from .errors import BagError

__all__ = ["METADATA_YAML", "render_metadata", "read_metadata"]

METADATA_YAML = "metadata.yaml"


class _Dumper(yaml.SafeDumper):
    """SafeDumper writing multi-line strings as literal blocks (as yaml-cpp does for rosbag2)."""


def _str_representer(dumper: yaml.SafeDumper, value: str) -> yaml.Node:
    style = "|" if "\n" in value else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)


_Dumper.add_representer(str, _str_representer)


def render_metadata(file_name: str, channels: Sequence[ChannelSpec], counts: Mapping[str, int],
                    start_ns: int | None, end_ns: int | None, custom_data: Mapping[str, str]) -> str:
    """The metadata.yaml text of a one-file bag: its channels, message counts per topic and time span."""
    start = start_ns or 0
    duration = (end_ns - start) if end_ns is not None else 0
    total = sum(counts.get(c.name, 0) for c in channels)
    doc = {"rosbag2_bagfile_information": {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": c.name, "type": c.type_name, "serialization_format": MESSAGE_ENCODING,
                                "offered_qos_profiles": c.qos_yaml_v9, "type_description_hash": c.type_hash},
             "message_count": counts.get(c.name, 0)}
            for c in channels],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": dict(custom_data),
        "ros_distro": ROS_DISTRO,
    }}
    return str(yaml.dump(doc, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=4096))


def read_metadata(meta: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a metadata.yaml; BagError if it is not one."""
    try:
        doc = yaml.safe_load(meta.read_text("utf-8"))
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError
        return info
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{meta}: not a rosbag2 metadata file ({type(exc).__name__})") from None
