"""The monitor's plottable telemetry: ``pbetc/telemetry/*`` at ``telemetry.rate`` Hz of simulation time.

Standard stamped messages (msg_schemas/README.md, "Telemetry") that Foxglove, PlotJuggler and
rqt_plot plot field by field, and that the recorder puts in the bag:

* ``pbetc/telemetry/lyapunov``: V, the barrier e^{-b* t} V0 and W, the monitor's recomputation
  (abx), (hhf), (aacbnmh), at the first processed sample at or after each k / rate;
* ``pbetc/telemetry/input``: the held boundary input U(t), the update count and t_j of the last
  update, at the same instants;
* ``pbetc/telemetry/profile``: u(x, t) as a curve, at the first received sample at or after each k / rate;
* ``pbetc/telemetry/trigger``: m, W and V as the trigger reported them in its /diagnostics status
  (one message per new trigger status, stamped with the sample time that status refers to).

The rate is capped at half the sensor rate, so telemetry never runs at the full sensor rate.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from rclpy.node import Node

import msg_schemas as ms
from pbetc_core.validation import ParameterError

__all__ = ["TelemetryPublisher", "telemetry_rate"]


def telemetry_rate(requested: Any, sensor_period: float) -> float:
    """The rate in Hz of simulation time: ``requested`` (0 turns telemetry off), at most half the sensor rate."""
    if isinstance(requested, bool) or not isinstance(requested, (int, float)) or not math.isfinite(requested) \
            or requested < 0:
        raise ParameterError(f"violated: telemetry.rate >= 0 Hz of simulation time (got {requested!r})")
    return min(float(requested), 0.5 / sensor_period)


class _Schedule:
    """Due at the first time at or after each k / rate (k = 0, 1, ...)."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.last = -1

    def due(self, t: float) -> bool:
        if self.rate <= 0:
            return False
        k = math.floor(t * self.rate + 1e-9)
        if k <= self.last:
            return False
        self.last = k
        return True


class TelemetryPublisher:
    """Publishes the telemetry topics of a node (the monitor); ``sent`` counts messages per fully qualified name."""

    def __init__(self, node: Node, rate: float, x: np.ndarray) -> None:
        self.rate = rate
        self.x = np.asarray(x, dtype=float)
        self.pubs = {t.name: node.create_publisher(t.msg_class(), t.name, t.qos_profile()) for t in ms.TELEMETRY_TOPICS}
        self.names = {t.name: node.resolve_topic_name(t.name) for t in ms.TELEMETRY_TOPICS}
        self.sent = {self.names[t.name]: 0 for t in ms.TELEMETRY_TOPICS}
        self._samples, self._profiles = _Schedule(rate), _Schedule(rate)
        self._trigger_t = -math.inf
        self._curve: Any = None

    def _publish(self, topic: ms.Topic, msg: Any) -> None:
        self.pubs[topic.name].publish(msg)
        self.sent[self.names[topic.name]] += 1

    def on_profile(self, t: float, u: np.ndarray) -> None:
        """A received profile sample: the curve, when due."""
        if self._profiles.due(t):
            self._curve = ms.encode_curve(t, self.x, u, self._curve)
            self._publish(ms.TELEMETRY_PROFILE, self._curve)

    def sample_due(self, t: float) -> bool:
        """Whether the series are due at this processed sample (then call :meth:`publish_sample`)."""
        return self._samples.due(t)

    def publish_sample(self, t: float, V: float, barrier: float, W: float, U: float, updates: int,
                       last_update_t: float) -> None:
        """The series at a processed sample (V, W and the held input known)."""
        self._publish(ms.TELEMETRY_LYAPUNOV, ms.encode_vector(t, V, barrier, W))
        self._publish(ms.TELEMETRY_INPUT, ms.encode_vector(t, U, updates, last_update_t))

    def on_trigger_status(self, values: Mapping[str, Any]) -> None:
        """The trigger's decoded status values: (m, W, V) at its time t, once per new t."""
        t = float(values.get("t", -1.0))
        if self.rate <= 0 or t < 0 or t <= self._trigger_t or not all(k in values for k in ("m", "W", "V")):
            return
        self._trigger_t = t
        self._publish(ms.TELEMETRY_TRIGGER, ms.encode_vector(t, float(values["m"]), float(values["W"]),
                                                             float(values["V"])))
