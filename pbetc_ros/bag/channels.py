"""What a bag channel needs (name, type, schema, QoS, type hash) and the constants of rosbag2's MCAP profile."""
from __future__ import annotations

from dataclasses import dataclass

import yaml
from mcap.records import Channel, Schema

import msg_schemas as ms
from msg_schemas.schema import type_hash

__all__ = ["MCAP_PROFILE", "SCHEMA_ENCODING", "MESSAGE_ENCODING", "ROS_DISTRO", "ChannelSpec", "qos_v9"]

MCAP_PROFILE, SCHEMA_ENCODING, MESSAGE_ENCODING = "ros2", "ros2msg", "cdr"
ROS_DISTRO = "jazzy"
# rmw enum values -> names (rmw/types.h), to turn a version-8 QoS profile into the version-9 form
_QOS_NAMES = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown", 5: "best_available"},
}


@dataclass(frozen=True)
class ChannelSpec:
    """What a channel needs: from a msg_schemas Topic or copied from a recovered file."""

    name: str
    type_name: str
    schema_text: str
    qos_yaml: str        # channel metadata form (integer policies)
    qos_yaml_v9: str     # metadata.yaml version 9 form (policy names)
    type_hash: str

    @classmethod
    def from_topic(cls, topic: ms.Topic, namespace: str = "/") -> ChannelSpec:
        """The channel of ``topic`` as a node in ``namespace`` resolves it (rosbag2 records full names)."""
        return cls(topic.resolved(namespace), topic.type_name, topic.schema_text(), topic.offered_qos_yaml(),
                   topic.offered_qos_yaml(names=True), type_hash(topic.type_name) or "")

    @classmethod
    def from_records(cls, channel: Channel, schema: Schema) -> ChannelSpec:
        qos = channel.metadata.get("offered_qos_profiles", "")
        return cls(channel.topic, schema.name, schema.data.decode("utf-8"), qos, qos_v9(qos),
                   channel.metadata.get("topic_type_hash", ""))


def qos_v9(text: str) -> str:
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
    return str(yaml.safe_dump(profiles, default_flow_style=False, sort_keys=False)).rstrip("\n")
