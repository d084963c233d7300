"""``recorder`` node: every pbetc topic, /clock and /diagnostics to a rosbag2-style MCAP bag.

Subscribes with each topic's QoS to the serialized CDR bytes (no decode) and
writes them through :class:`pbetc_ros.bag.BagWriter`: logTime is the receive
time; simulation time is in the messages' stamps. publishTime should be the
sender's source timestamp, as rosbag2 records it, but in these wheels only the
default executor delivers MessageInfo and it cannot keep up with the 2 kHz
profile stream on two cores (it lost 4% of the profiles in our test), while the
EventsExecutor keeps up but crashes on a MessageInfo callback. So the recorder
uses the EventsExecutor and publishTime = logTime, said in the bag's custom data. ``record.profile_every`` N > 1 keeps every
N-th profile message and says so in the bag's metadata. On SIGINT/SIGTERM the
bag is finalised (summary, metadata.yaml) before exit.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import msg_schemas as ms

from .bag import BagWriter
from .common import profile_publishers, run_node
from .node import PbetcNode


class RecorderNode(PbetcNode):
    def __init__(self):
        super().__init__("recorder")
        from rcl_interfaces.msg import ParameterDescriptor


        def param(name, default, text):
            return self.declare_parameter(name, default, ParameterDescriptor(description=text, read_only=True)).value

        output = param("record.output", "", "bag folder to create (default: pbetc_bag_<date>)")
        compression = param("record.compression", "zstd", "chunk compression: zstd, lz4 or none")
        self.profile_every = int(param("record.profile_every", 1, "keep every N-th profile message"))
        names = list(param("record.topics", [t.name for t in ms.ALL_TOPICS], "topics to record"))
        if self.profile_every < 1:
            from pbetc_core.validation import ParameterError
            raise ParameterError(f"violated: record.profile_every >= 1 (got {self.profile_every})")
        known = {t.name: t for t in ms.ALL_TOPICS}
        unknown = [n for n in names if n not in known]
        if unknown:
            from pbetc_core.validation import ParameterError
            raise ParameterError(f"violated: record.topics must be pbetc topics ({', '.join(known)}); got {unknown}")
        topics = [known[n] for n in names]
        self.path = Path(output or time.strftime("pbetc_bag_%Y_%m_%d-%H_%M_%S"))
        custom = {"pbetc/config": self.cfg.to_yaml(), "profile_every": str(self.profile_every),
                  "recorded_by": "pbetc_ros recorder", "publish_time": "receive time (see pbetc_ros.recorder)"}
        self.writer = BagWriter(self.path, topics, compression=compression, custom_data=custom)
        self.received = {t.name: 0 for t in topics}
        self.skipped_profiles = 0
        for topic in topics:
            qos = topic.qos_profile()
            qos.depth = max(qos.depth, 1000)  # same policies as offered, a deep queue so bursts are not overwritten
            self.create_subscription(topic.msg_class(), topic.name, self._callback(topic.name), qos, raw=True)
        self.get_logger().info(f"recording {', '.join(names)} to {self.path} ({compression})")

    def _callback(self, name: str):
        profile = name == ms.PROFILE.name

        def on_message(data: bytes) -> None:
            now = time.time_ns()
            self.cpu.mark()
            self.received[name] += 1
            if profile and (self.received[name] - 1) % self.profile_every:
                self.skipped_profiles += 1
                return
            self.writer.write(name, data, now, now)

        return on_message

    def counters(self) -> dict:
        return {"node": "recorder", "cpu_s": self.cpu.seconds(), "bag": str(self.path),
                "profile_publishers": profile_publishers(self),
                "received": dict(self.received), "written": dict(self.writer.counts),
                "bytes": dict(self.writer.bytes), "profile_every": self.profile_every,
                "written_total": sum(self.writer.counts.values())}

    def status_values(self, c: dict) -> dict:
        return {"profile_publishers": c["profile_publishers"], "written_total": c["written_total"],
                **{f"written{k}": v for k, v in c["written"].items()},
                **{f"received{k}": v for k, v in c["received"].items()}}

    def status(self, c: dict) -> tuple[int, str, float]:
        return ms.LEVEL_OK, f"writing {self.path}", 0.0

    def shutdown(self) -> None:
        self.writer.close()
        super().shutdown()


def main(args=None) -> int:
    return run_node(RecorderNode, "recorder")


if __name__ == "__main__":
    sys.exit(main())
