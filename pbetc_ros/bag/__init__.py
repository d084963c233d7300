"""rosbag2-compatible MCAP bags of the pbetc topics: write, read, inspect, repair.

A bag is a folder ``<name>/`` with one MCAP file ``<name>_0.mcap`` (profile ``ros2``, schema
encoding ``ros2msg``, message encoding ``cdr``; chunked, indexed, with statistics and summary:
the mcap ``Writer`` defaults) and ``metadata.yaml`` (rosbag2 bag-metadata version 9), as
rosbag2's MCAP storage writes it. The MCAP format is handled by the ``mcap`` library only.
One concern per module, as the rosbags library lays out its rosbag2 package: ``writer``,
``reader``, ``metadata`` (rendering metadata.yaml, a pure function), ``repair``, ``channels``
(channel specs and QoS forms), ``errors``. The offline analysis is :mod:`pbetc_ros.analysis`.

QoS: the MCAP channel metadata ``offered_qos_profiles`` uses integer policies (the form rosbag2
reads from an MCAP file that has no rosbag2 ``serialized_metadata`` record, i.e. version 8);
``metadata.yaml`` is version 9, whose reader (rosbag2_storage ``qos.cpp``) parses reliability,
durability and liveliness as strings, so there the profile has names (``reliable``, ...).

Only ``decode`` needs rclpy (no ROS graph).
"""
from .channels import ChannelSpec
from .errors import BagError
from .metadata import METADATA_YAML, render_metadata
from .reader import BagMessage, bag_info, decode, load_metadata, read_messages
from .repair import RepairReport, repair_bag
from .writer import CONFIG_KEY, PROFILE_EVERY_KEY, BagWriter

__all__ = ["BagError", "BagMessage", "BagWriter", "ChannelSpec", "CONFIG_KEY", "METADATA_YAML", "PROFILE_EVERY_KEY",
           "RepairReport", "bag_info",
           "decode", "load_metadata", "read_messages", "render_metadata", "repair_bag"]
