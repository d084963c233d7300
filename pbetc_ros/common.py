"""What the pbetc nodes share: parameters from the pbetc config, start-up checks, the run loop.

Parameters are the dotted names of the config file (``plant.eps``, ``trigger.c``,
...), declared read-only with descriptors, so ``--ros-args --params-file
paper_example.yaml`` configures a node exactly as ``pbetc --config`` does.
``trigger.B``/``trigger.eta`` left unset are designed (as in a config file
that omits them). Loop settings live under ``loop.*``.
"""
from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

import msg_schemas as ms
from pbetc_core.config import OUTPUT_DEFAULTS, PAPER_EXAMPLE, Config
from pbetc_core.errors import ParameterError, PbetcError

from .authentication import security_unavailable
from .pacing import parse_pacing

__all__ = ["LOOP_DEFAULTS", "declare", "feedback_parameter", "declare_parameters", "input_publishers",
           "profile_publishers", "ready_peers",
           "wait_until", "make_executor", "run_node", "CpuMeter", "require_positive"]

LOOP_DEFAULTS: dict[str, tuple[Any, str]] = {
    "loop.sensor_period": (0.0, "seconds of simulation time between profile samples; 0: dt (h for PETC)"),
    "loop.real_time_factor": (1.0, "simulated seconds per wall-clock second (lockstep: at most; 0: as fast as the "
                              "slowest participant)"),
    "loop.pacing": ("realtime", "realtime: the plant's clock follows the wall clock; lockstep: the plant advances "
                    "only as far as its peers have processed (pbetc_ros/pacing.py)"),
    "loop.lockstep_lag": (0, "lockstep: an input decided at sample j acts from sample j + lag (0: at its event)"),
    "loop.lockstep_window": (50, "lockstep: samples the monitor and recorder may fall behind the plant"),
    "loop.lockstep_timeout": (30.0, "lockstep: wall seconds a participant may hold the plant without a report before "
                              "it is left out"),
    "loop.horizon": (0.0, "simulated seconds the plant runs (0: until stopped); it then idles until stopped"),
    "loop.clock_period": (0.01, "seconds of simulation time between /clock messages (a multiple of the sensor period)"),
    "loop.telemetry_period": (0.5, "wall seconds between status messages on /diagnostics"),
    "loop.summary_file": ("", "write this node's counters as JSON here at shutdown"),
    "loop.match_timeout": (30.0, "wall seconds to wait for the peers' subscriptions before giving up"),
    "loop.key_file": ("", "the loop's secret key (pbetc keygen FILE; owner-only): sign and verify inputs, "
                      "acknowledgements, samples and progress (docs/security.md); empty: unauthenticated, with a WARN"),
    "loop.run_id": ("", "this run's id, the same on every node (with loop.key_file: another run's traffic is "
                    "rejected)"),
}
_DYNAMIC = {"plant.lambda", "plant.u0", "trigger.B", "trigger.eta", "trigger.kappa"}
_DESCRIPTIONS = {
    "plant.eps": "diffusion eps > 0 (ctpe1)",
    "plant.lambda": "reaction lambda(x) >= 0: number, expression in x or samples",
    "plant.q": "boundary coefficient q > 0 (ctpe3)",
    "plant.theta1": "1: Neumann at x=0 (ctpe2)",
    "plant.theta2": "1: Dirichlet at x=0 (ctpe2)",
    "plant.u0": "initial profile: expression in x or samples",
    "plant.nodes": "grid nodes",
    "plant.dt": "implicit-Euler step [s]",
    "trigger.strategy": "r-cetc, p-cetc, r-petc, p-petc, r-stc or p-stc",
    "trigger.c": "performance-barrier weight c (mgw)",
    "trigger.gamma": "gamma > 0 (gmmt)",
    "trigger.sigma": "sigma in (0,1) (mdt)",
    "trigger.kappa": "kappa > 0 (hhjknbv)",
    "trigger.B": "B > 0 satisfying (Bs); unset: designed",
    "trigger.eta": "eta > 0, <= 2b/B for P-PETC/P-STC (qptya); unset: designed",
    "trigger.m0": "m(0) > 0",
    "trigger.h": "PETC period 0 < h <= tau (hjgfs)",
    "trigger.robust": "max{0, W} variant (mgwd)",
    "trigger.feedback": "state (the trigger sees the profile) or output (a boundary observer's estimate, "
                        "docs/observer.md)",
    "observer.measurement_period": "seconds between boundary-sensor readings (0: plant.dt)",
}


def declare(node: Node, name: str, default: Any, description: str, dynamic: bool = False) -> Any:
    """Declare one read-only parameter with its description; returns its value (the one helper for all nodes)."""
    descriptor = ParameterDescriptor(description=description, read_only=True, dynamic_typing=dynamic)
    return node.declare_parameter(name, default, descriptor).value


def require_positive(*named: tuple[str, float]) -> None:
    """ParameterError naming the first (name, value) that is not a finite number > 0."""
    for name, value in named:
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ParameterError(f"violated: {name} > 0 (got {value!r})")


def declare_parameters(node: Node) -> tuple[Config, dict[str, Any]]:
    """Declare every pbetc parameter read-only and return (core config, loop settings)."""
    values = {}
    for name, default in {**PAPER_EXAMPLE, **OUTPUT_DEFAULTS}.items():
        if name in ("trigger.B", "trigger.eta"):
            default = None
        values[name] = declare(node, name, default, _DESCRIPTIONS.get(name, ""),
                               dynamic=name in _DYNAMIC or default is None or name == "observer.u0")
    loop = {name.split(".", 1)[1]: declare(node, name, default, text)
            for name, (default, text) in LOOP_DEFAULTS.items()}
    cfg = Config(source="ROS parameters").override(**values)  # an unset trigger.B / trigger.eta (None): designed
    parse_pacing(loop["pacing"])
    require_positive(*((f"loop.{key}", loop[key]) for key in ("telemetry_period", "match_timeout", "lockstep_timeout")))
    if not (loop["real_time_factor"] > 0 or (loop["pacing"] == "lockstep" and loop["real_time_factor"] == 0)):
        raise ParameterError(f"violated: loop.real_time_factor > 0 (0 only with loop.pacing: lockstep; got "
                             f"{loop['real_time_factor']!r})")
    if not (loop["sensor_period"] >= 0 and loop["horizon"] >= 0):
        raise ParameterError("violated: loop.sensor_period >= 0 and loop.horizon >= 0")
    return cfg, loop


class CpuMeter:
    """CPU seconds of this process since ``mark()`` (the first sample), not counting start-up."""

    def __init__(self) -> None:
        self.start: float | None = None

    def mark(self) -> None:
        if self.start is None:
            self.start = time.process_time()

    def seconds(self) -> float:
        return time.process_time() - self.start if self.start is not None else 0.0


def profile_publishers(node: Node) -> int:
    """Publishers of the profile this node sees (the peers' half of the start handshake).

    The last count is kept, so counters still work while the context shuts down.
    """
    if rclpy.ok(context=node.context):
        node._pbetc_profile_publishers = node.count_publishers(ms.PROFILE.name)  # type: ignore[attr-defined]
    return int(getattr(node, "_pbetc_profile_publishers", 0))


def input_publishers(sub: Any) -> int:
    """Publishers matched to a subscription of ``pbetc/boundary_input`` (the reader's side of the match).

    The last count is kept, so counters still work while the context shuts down.
    """
    try:
        sub._pbetc_matched = sub.get_publisher_count()
    except Exception:  # noqa: BLE001 - the subscription is being destroyed at shutdown
        pass
    return int(getattr(sub, "_pbetc_matched", 0))


def feedback_parameter(name: str) -> str:
    """``trigger.feedback`` as the node ``name`` would read it from its arguments (a short-lived probe node of
    that name, so remappings and parameter files apply): which class of node to build."""
    probe = rclpy.create_node(name, start_parameter_services=False, enable_rosout=False)
    try:
        return str(probe.declare_parameter("trigger.feedback", "state").value)
    finally:
        probe.destroy_node()


def ready_peers(statuses: dict[str, dict[str, Any]], wanted: Sequence[str] | set[str],
                inputs: bool = False, telemetry: bool = False) -> set[str]:
    """Status names in ``wanted`` (see :func:`msg_schemas.peer_status_name`) whose decoded /diagnostics
    status says they see the profile publisher (an output-feedback trigger: the measurement's, its
    ``sensor_publishers``); with ``inputs`` (a trigger is in the graph), a peer that
    reports ``input_publishers`` (monitor, recorder) must also have matched the trigger's input writer, so
    that it does not miss U_0 and the first events (the input is latched with depth 1: a late match gets
    only the newest); with ``telemetry`` (a monitor publishes it), a peer that reports
    ``telemetry_publishers`` (the recorder) must have matched the telemetry writer too (latched with depth 1: a
    late match gets only the newest)."""
    return {name for name, status in statuses.items()
            if name in wanted and status["values"].get("sensor_publishers", status["values"].get(
                "profile_publishers", 0)) >= 1
            and (not inputs or status["values"].get("input_publishers", 1) >= 1)
            and (not telemetry or status["values"].get("telemetry_publishers", 1) >= 1)}


_STOP = threading.Event()


def _request_stop(signum: int, frame: object) -> None:
    _STOP.set()


def wait_until(executor: Executor, predicate: Callable[[], bool], timeout: float, what: str,
               seen: Callable[[], str] | None = None) -> None:
    """Spin until ``predicate()``; raise TimeoutError naming ``what`` and, with ``seen``, what was seen by
    then (KeyboardInterrupt on SIGINT/SIGTERM)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if _STOP.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not seen within {timeout:g} s" + (f" (seen: {seen()})" if seen else ""))
        executor.spin_once(timeout_sec=0.05)


def make_executor(events: bool = True) -> Executor:
    """EventsExecutor where rclpy has it (several times the default executor's throughput here).

    Only ``spin_once`` is used: in these wheels ``EventsExecutor.spin()`` runs no
    callbacks and ignores signals.
    """
    if events:
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor()
        except ImportError:  # pragma: no cover
            pass
    return SingleThreadedExecutor()


def _rcl_message(exc: Exception) -> str:
    """An rcl error in one line, with what to do when it is about DDS Security (docs/security.md)."""
    text = " ".join(str(exc).split())
    if "secur" in text.lower():
        missing = security_unavailable()
        text += (" (ROS_SECURITY_* asked for DDS Security, which this Fast DDS does not have: unset "
                 "ROS_SECURITY_ENABLE "
                 "and use loop.key_file; docs/security.md)" if missing and "no security plugins" in missing
                 else " (ROS_SECURITY_*: see docs/security.md)")
    return text


def run_node(factory: Callable[[], Any], name: str, args: list[str] | None = None,
             events_executor: bool = True) -> int:
    """Start a node built by ``factory``, spin until SIGINT/SIGTERM or the node finishes; exit code.

    ``args`` go to ``rclpy.init`` (``None``: sys.argv), as in ROS 2's examples. Errors of the tree
    (:mod:`pbetc_core.errors`: a violated parameter, ...) are printed as ``<name>: error: violated: ...``
    with their exit code (2), a start-up timeout with code 3.
    SIGINT/SIGTERM only set a flag that the spin loop checks every 0.1 s, so the node leaves
    between callbacks, writes its summary and exits 0. Anything else is a bug: it propagates
    (traceback, exit code 1) after the summary has been written.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:  # e.g. ROS_SECURITY_* naming a keystore or enclave that is not there
        print(f"{name}: error: {_rcl_message(exc)}", file=sys.stderr, flush=True)
        return 2
    signal.signal(signal.SIGINT, _request_stop)
    signal.signal(signal.SIGTERM, _request_stop)
    node = None
    executor = make_executor(events_executor)
    code = 0
    try:
        node = factory()
        executor.add_node(node)
        node.start(executor)
        while rclpy.ok() and not node.finished and not _STOP.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except PbetcError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        code = exc.exit_code
    except TimeoutError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        code = 3
    except RCLError as exc:  # the middleware refused the node: an SROS2 enclave without DDS Security, ...
        print(f"{name}: error: {_rcl_message(exc)}", file=sys.stderr, flush=True)
        code = 2
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:  # -p loop.run_id:=123 (an int)
        print(f"{name}: error: parameter {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            try:
                node.shutdown()
            except Exception as exc:  # the summary must not turn a clean stop into a traceback
                print(f"{name}: warning: shutdown: {exc}", file=sys.stderr)
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return code
