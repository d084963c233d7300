"""The shape every pbetc node shares: parameters, status on /diagnostics, counters at shutdown."""
from __future__ import annotations

from rclpy.node import Node

import msg_schemas as ms

from .common import CpuMeter, declare_parameters, write_summary


class PbetcNode(Node):
    """Declares the pbetc parameters, publishes ``pbetc/<node name>`` status every
    ``loop.telemetry_period`` and writes ``counters()`` to ``loop.summary_file`` at shutdown."""

    def __init__(self, name: str):
        super().__init__(name)
        self.cfg, self.loop = declare_parameters(self)
        self.cpu = CpuMeter()
        self.finished = False
        self.status_pub = self.create_publisher(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name,
                                                ms.DIAGNOSTICS.qos_profile())
        self.create_timer(self.loop["telemetry_period"], self.publish_status)

    def start(self, executor) -> None:
        """Called once before spinning; the plant waits for its peers here."""

    def counters(self) -> dict:
        raise NotImplementedError

    def status(self, counters: dict) -> tuple[int, str, float]:
        """(level, message, simulation time) of the status message."""
        return ms.LEVEL_OK, "running", 0.0

    def status_values(self, counters: dict) -> dict:
        """The scalar counters (booleans as 0/1) as status key-values."""
        return {k: int(v) if isinstance(v, bool) else v for k, v in counters.items() if isinstance(v, (int, float))}

    def publish_status(self) -> None:
        c = self.counters()
        level, text, t = self.status(c)
        self.status_pub.publish(ms.encode_status(f"pbetc/{self.get_name()}", level, text, self.status_values(c), t))

    def shutdown(self) -> None:
        write_summary(self.loop["summary_file"], self.counters())


class ProfileStream:
    """Intake of ``/pbetc/profile``: decode, reject and count malformed samples (with a
    rate-limited warning), count gaps in the stamps (multiples of the sensor period) as lost."""

    def __init__(self, nodes: int, period: float, warn):
        self.nodes, self.period, self.warn = nodes, period, warn
        self.checker = ms.StreamChecker(strict=True)
        self.samples = self.lost = 0
        self.last_index = -1
        self.first_t = self.last_t = None

    def accept(self, msg):
        """(t, u) of a good sample, None for a rejected one."""
        got = self.checker.accept(ms.decode_profile, msg, self.nodes)
        if got is None:
            self.warn(f"rejected profile sample: {self.checker.last_error}")
            return None
        t = got[0]
        index = int(round(t / self.period))
        if self.last_index >= 0 and index > self.last_index + 1:
            self.lost += index - self.last_index - 1
        self.last_index = index
        self.samples += 1
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        return got

    @property
    def rejected(self) -> int:
        return self.checker.rejected
