"""The shape every pbetc node shares: parameters, the scenario, status on /diagnostics, summary at shutdown."""
from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from rclpy.executors import Executor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node

import msg_schemas as ms
from pbetc_core.output import write_json
from pbetc_core.output_scenario import OutputScenario, output_scenario
from pbetc_core.scenario import Scenario
from pbetc_core.validation import ParameterError

from .authentication import LoopAuth, security_unavailable
from .common import CpuMeter, declare, declare_parameters
from .summaries import status_values

__all__ = ["PbetcNode", "ProfileStream", "DEAF_AFTER_S"]

DEAF_AFTER_S = 10.0
"""Wall seconds before a reader says it may be deaf: a plant in the graph and no sample (trigger, monitor), or an
acknowledged input not received and no input since, with a trigger in the graph (monitor)."""


def _short(value: Any) -> str:
    """A counter as the shutdown line shows it."""
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, Mapping):
        return str(sum(v for v in value.values() if isinstance(v, (int, float))))
    return str(value)


class PbetcNode(Node):
    """Declares the pbetc parameters, publishes ``pbetc/<node name>`` status every
    ``loop.telemetry_period``; at shutdown logs one summary line (``SUMMARY_KEYS`` of ``counters()``) and
    writes ``counters()`` to ``loop.summary_file``."""

    SUMMARY_KEYS: tuple[str, ...] = ()
    """The counters of the shutdown line (a mapping shows as the sum of its values)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.cfg, self.loop = declare_parameters(self)
        self.cpu = CpuMeter()
        # authenticated traffic (pbetc_ros/authentication.py): a bad key file ends the node with its named error
        self.auth = LoopAuth.from_parameters(self.loop["key_file"], self.loop["run_id"],
                                             lambda text: self.get_logger().warning(text))
        for text in self.auth.start_warnings() + [t for t in (security_unavailable(),) if t]:
            self.get_logger().warning(text)
        self.started_wall = self.status_wall = time.monotonic()
        self._warned_once: set[str] = set()
        self.finished = False
        self.status_pub = self.create_publisher(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name,
                                                ms.DIAGNOSTICS.qos_profile())
        self.create_timer(self.loop["telemetry_period"], self.publish_status)
        reliability = str(self.param(
            "loop.profile_qos", "reliable", "reliability of the sensor stream pbetc/profile, the same on every "
            "node: reliable (lost samples retransmitted) or best_effort (KEEP_LAST 1, a lost sample is a gap)"))
        try:
            self.profile_topic = ms.profile_topic(reliability)
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self.lockstep = self.loop["pacing"] == "lockstep"
        if self.lockstep and reliability != "reliable":
            raise ParameterError("violated: loop.pacing lockstep needs loop.profile_qos reliable (a lost sample would "
                                 "hold the plant forever)")
        self.feedback = self.cfg.feedback
        measurement_qos = str(self.param(
            "loop.measurement_qos", "", "reliability of the boundary sensor's pbetc/measurement (output feedback): "
            "best_effort (KEEP_LAST 1: the observer predicts across a lost reading) or reliable; empty: reliable "
            "under lockstep pacing, best_effort otherwise"))
        if self.lockstep and measurement_qos == "best_effort":
            raise ParameterError("violated: loop.pacing lockstep needs loop.measurement_qos reliable (a lost reading "
                                 "would hold the plant forever)")
        try:
            self.measurement_topic = ms.measurement_topic(
                measurement_qos or ("reliable" if self.lockstep else "best_effort"))
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        # lockstep (pbetc_ros/pacing.py): this node's reports on pbetc/progress
        self._last_progress: ms.Progress | None = None  # sent again with every status: a lost report holds nothing
        self._progress = (self.create_publisher(ms.PROGRESS.msg_class(), ms.PROGRESS.name, ms.PROGRESS.qos_profile()),
                          ms.PROGRESS.msg_class()()) if self.lockstep else None

    def report_progress(self, t: float, until: float | None = None, key: tuple[int, int] = (0, 0)) -> None:
        """Lockstep: every sample up to ``t`` is processed, nothing is decided before ``until`` (default t), the
        newest input is ``key`` = (epoch, j) (:mod:`msg_schemas.progress`). Nothing in real time."""
        if self._progress is not None:
            pub, msg = self._progress
            self._last_progress = ms.Progress(self.get_name(), t, t if until is None else until, key[1], key[0])
            pub.publish(self.signed(ms.PROGRESS, ms.encode_progress(self._last_progress, msg)))

    def signed(self, topic: ms.Topic, msg: Any) -> Any:
        """``msg`` signed for ``topic`` in this node's namespace (unchanged without a key)."""
        return self.auth.sign(self.resolved(topic), msg)

    def verified(self, topic: ms.Topic, msg: Any) -> bool:
        """Whether a received ``msg`` of ``topic`` may be acted on (its tag stripped); a rejection is counted."""
        return self.auth.accept(self.resolved(topic), msg)

    def param(self, name: str, default: Any, description: str) -> Any:
        """Declare one more read-only parameter of this node (:func:`pbetc_ros.common.declare`)."""
        return declare(self, name, default, description)

    def scenario(self) -> Scenario:
        """The run the parameters describe, at the coarsest sensor period the strategy allows unless
        ``loop.sensor_period`` is set. A design condition missed by rounding is the design's warning, stated
        once per run where the run is started (``pbetc demo``, ``pbetc design``); a node logs it at INFO."""
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            scenario = self.cfg.scenario(sensor_period=self.loop["sensor_period"] or None, coarse=True)
        for w in caught:
            self.get_logger().info(str(w.message))
        for name, value in scenario.design.chosen.items():
            self.get_logger().info(f"trigger.{name} not given: designed as {value:.6g}")
        return scenario

    def output_scenario(self) -> OutputScenario:
        """The output-feedback run the parameters describe (``trigger.feedback: output``, ``observer.*``); its
        measurement period must be a multiple of the profile's sensor period (:meth:`scenario`)."""
        osc = output_scenario(self.cfg)
        profile_period = self.scenario().sensor_period
        ratio = osc.measurement_period / profile_period
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise ParameterError(f"violated: observer.measurement_period ({osc.measurement_period:g} s) a whole "
                                 f"multiple of the profile's sensor period ({profile_period:g} s)")
        return osc

    def deaf(self, samples: int, publishers: int) -> str | None:
        """A plant publishes ``pbetc/profile`` yet no sample came in ``DEAF_AFTER_S`` s: the text saying so (also
        logged, once), else None. Seen after a SIGKILL and restart over Fast DDS shared memory."""
        if samples or publishers < 1 or time.monotonic() - self.started_wall < DEAF_AFTER_S:
            return None
        text = (f"a plant publishes pbetc/profile but no sample arrived in {DEAF_AFTER_S:g} s: it may still wait "
                "for its peers, or this reader is deaf (started again after a crash, Fast DDS shared memory can do "
                "that: eProsima/Fast-DDS#5053; rarer with FASTDDS_BUILTIN_TRANSPORTS=UDPv4)")
        return self.warn_once("deaf", text)

    def warn_once(self, key: str, text: str) -> str:
        """Log ``text`` as a warning the first time ``key`` comes (a status repeats it), and return it."""
        if key not in self._warned_once:
            self._warned_once.add(key)
            self.get_logger().warning(text)
        return text

    def get_logger(self) -> RcutilsLogger:
        """This node's logger (rclpy's method is unannotated)."""
        return Node.get_logger(self)  # called on Node: mypy exempts rclpy (untyped_calls_exclude) only so

    def start(self, executor: Executor) -> None:
        """Called once before spinning; the plant waits for its peers here."""

    def counters(self) -> Mapping[str, Any]:
        raise NotImplementedError

    def status(self, counters: Mapping[str, Any]) -> tuple[int, str, float]:
        """(level, message, simulation time) of the status message."""
        return ms.LEVEL_OK, "running", 0.0

    def publish_status(self) -> None:
        self.status_wall = time.monotonic()
        if self._progress is not None and self._last_progress is not None:
            self._progress[0].publish(self.signed(ms.PROGRESS, ms.encode_progress(self._last_progress,
                                                                                  self._progress[1])))
        c = self.counters()
        level, text, t = self.status(c)
        level, text = self.auth.status(level, text)
        self.status_pub.publish(ms.encode_status(self.status_name, level, text, status_values(c), t))

    @property
    def status_name(self) -> str:
        """``pbetc`` + the fully qualified node name: namespaced loops do not mix on the global /diagnostics."""
        return ms.status_name(self.get_fully_qualified_name())

    def peer_status(self, node_name: str) -> str:
        """The status name of a peer node in this node's namespace."""
        return ms.peer_status_name(self.get_namespace(), node_name)

    def resolved(self, topic: ms.Topic) -> str:
        """The fully qualified name this node uses for ``topic``."""
        return topic.resolved(self.get_namespace())

    def summary_line(self, counters: Mapping[str, Any]) -> str:
        """``summary: key=value, ...``: what this node did, in one line."""
        return "summary: " + ", ".join(f"{key}={_short(counters[key])}" for key in self.SUMMARY_KEYS
                                       if key in counters)

    def shutdown(self) -> None:
        counters = self.counters()
        self.get_logger().info(self.summary_line(counters))
        if self.loop["summary_file"]:
            write_json(self.loop["summary_file"], counters)


def _decode_profile(msg: Any, nodes: int) -> tuple[float, np.ndarray]:
    return ms.decode_profile(msg, nodes)


class ProfileStream:
    """Intake of ``pbetc/profile``: decode, reject and count malformed samples (with a
    rate-limited warning), count gaps in the stamps (multiples of the sensor period) as lost
    and as gaps (count, longest), and note when the last sample arrived (silence of the plant)."""

    def __init__(self, nodes: int, period: float, warn: ms.RateLimitedWarner,
                 decode: Callable[[Any], Any] | None = None, what: str = "profile sample") -> None:
        """``decode``: msg -> a tuple starting with t (default: the profile's, with ``nodes`` values); ``what``:
        what a message is, for the warnings (the measurement stream uses the same intake)."""
        self.nodes, self.period, self.warn = nodes, period, warn
        self.decode = decode or functools.partial(_decode_profile, nodes=nodes)
        self.what = what
        self.checker = ms.StreamChecker(strict=True)
        self.samples = self.lost = self.gaps = self.restarts = 0
        self.longest_gap = 0.0  # simulation seconds between two received samples, beyond one period
        self.last_gap = 0.0  # the gap before the sample just accepted (0: none)
        self.last_index = -1
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.last_arrival = time.monotonic()

    def accept(self, msg: Any) -> Any:
        """(t, u) of a good sample, None for a rejected one.

        A sample stamped t = 0 after later ones is a restarted plant, not time going backwards: the
        stream starts again (``restarts`` counts them; counters keep adding up).
        """
        got = self.checker.accept(self.decode, msg)
        if got is None and self.checker.last_error is not None and self.checker.last_error.reason == "time_backwards" \
                and ms.stamp_to_nanoseconds(msg.header.stamp) == 0:
            self.checker.counts["time_backwards"] -= 1
            self.checker.last_t, self.last_index = None, -1
            self.restarts += 1
            got = self.checker.accept(self.decode, msg)
        if got is None:
            self.warn(f"rejected {self.what}: {self.checker.last_error}")
            return None
        t = got[0]
        index = int(round(t / self.period))
        self.last_gap = 0.0
        if self.last_index >= 0 and index > self.last_index + 1:
            self.lost += index - self.last_index - 1
            self.gaps += 1
            self.last_gap = (index - self.last_index) * self.period
            self.longest_gap = max(self.longest_gap, self.last_gap)
        self.last_index = index
        self.samples += 1
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        self.last_arrival = time.monotonic()
        return got

    def silent_for(self) -> float:
        """Wall seconds since the last accepted sample (or since the intake was created)."""
        return time.monotonic() - self.last_arrival

    @property
    def rejected(self) -> int:
        return self.checker.rejected
