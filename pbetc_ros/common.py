"""What the pbetc nodes share: parameters from the pbetc config, start-up checks, shutdown.

Parameters are the dotted names of the config file (``plant.eps``, ``trigger.c``,
...), declared read-only with descriptors, so ``--ros-args --params-file
paper_example.yaml`` configures a node exactly as ``pbetc --config`` does.
``trigger.B``/``trigger.eta`` left unset are designed (as in a config file
that omits them). Loop settings live under ``loop.*``.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

from pbetc_core.config import PAPER_EXAMPLE, Config
from pbetc_core.validation import ParameterError

LOOP_DEFAULTS = {
    "loop.sensor_period": (0.0, "seconds of simulation time between profile samples; 0: dt (h for PETC)"),
    "loop.real_time_factor": (1.0, "simulated seconds per wall-clock second"),
    "loop.horizon": (0.0, "simulated seconds the plant runs (0: until stopped); it then idles until stopped"),
    "loop.clock_period": (0.01, "seconds of simulation time between /clock messages (a multiple of the sensor period)"),
    "loop.telemetry_period": (0.5, "wall seconds between status messages on /diagnostics"),
    "loop.summary_file": ("", "write this node's counters as JSON here at shutdown"),
    "loop.match_timeout": (30.0, "wall seconds to wait for the peers' subscriptions before giving up"),
}
_DYNAMIC = {"plant.lambda", "plant.u0", "trigger.B", "trigger.eta", "trigger.kappa"}
_DESCRIPTIONS = {
    "plant.eps": "diffusion eps > 0 (ctpe1)", "plant.lambda": "reaction lambda(x) >= 0: number, expression in x or samples",
    "plant.q": "boundary coefficient q > 0 (ctpe3)", "plant.theta1": "1: Neumann at x=0 (ctpe2)",
    "plant.theta2": "1: Dirichlet at x=0 (ctpe2)", "plant.u0": "initial profile: expression in x or samples",
    "plant.nodes": "grid nodes", "plant.dt": "implicit-Euler step [s]",
    "trigger.strategy": "r-cetc, p-cetc, r-petc, p-petc, r-stc or p-stc", "trigger.c": "performance-barrier weight c (mgw)",
    "trigger.gamma": "gamma > 0 (gmmt)", "trigger.sigma": "sigma in (0,1) (mdt)", "trigger.kappa": "kappa > 0 (hhjknbv)",
    "trigger.B": "B > 0 satisfying (Bs); unset: designed", "trigger.eta": "eta > 0, <= 2b/B for P-PETC/P-STC (qptya); unset: designed",
    "trigger.m0": "m(0) > 0", "trigger.h": "PETC period 0 < h <= tau (hjgfs)", "trigger.robust": "max{0, W} variant (mgwd)",
}


def declare_parameters(node) -> tuple[Config, dict]:
    """Declare every pbetc parameter read-only and return (core config, loop settings)."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for name, default in PAPER_EXAMPLE.items():
        dynamic = name in _DYNAMIC
        if name in ("trigger.B", "trigger.eta"):
            default = None
        descriptor = ParameterDescriptor(description=_DESCRIPTIONS.get(name, ""), read_only=True,
                                         dynamic_typing=dynamic)
        values[name] = node.declare_parameter(name, default, descriptor).value
    loop = {}
    for name, (default, text) in LOOP_DEFAULTS.items():
        descriptor = ParameterDescriptor(description=text, read_only=True)
        loop[name.split(".", 1)[1]] = node.declare_parameter(name, default, descriptor).value
    cfg = Config().override(**{k: v for k, v in values.items() if k not in ("trigger.B", "trigger.eta")})
    cfg.values["trigger.B"] = None if values["trigger.B"] is None else float(values["trigger.B"])
    cfg.values["trigger.eta"] = None if values["trigger.eta"] is None else float(values["trigger.eta"])
    cfg.source = "ROS parameters"
    for key in ("real_time_factor", "telemetry_period", "match_timeout"):
        if not (isinstance(loop[key], (int, float)) and math.isfinite(loop[key]) and loop[key] > 0):
            raise ParameterError(f"violated: loop.{key} > 0 (got {loop[key]!r})")
    if not (loop["sensor_period"] >= 0 and loop["horizon"] >= 0):
        raise ParameterError("violated: loop.sensor_period >= 0 and loop.horizon >= 0")
    return cfg, loop


def quiet_design(cfg: Config, plant):
    """The design; conditions missed by rounding are logged by the node, not warned twice."""
    import warnings

    from pbetc_core.design import DesignWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DesignWarning)
        return cfg.design(plant)


def sensor_period(cfg: Config, loop: dict) -> float:
    """The profile sampling period: loop.sensor_period, else dt (h for PETC)."""
    if loop["sensor_period"] > 0:
        period = float(loop["sensor_period"])
    else:
        period = cfg["trigger.h"] if cfg["trigger.strategy"].endswith("petc") else cfg["plant.dt"]
    ratio = period / cfg["plant.dt"]
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ParameterError(f"violated: loop.sensor_period must be a positive multiple of plant.dt "
                             f"(got {period!r}, dt={cfg['plant.dt']!r})")
    if cfg["trigger.strategy"].endswith("petc"):
        per_check = cfg["trigger.h"] / period
        if abs(per_check - round(per_check)) > 1e-9 or round(per_check) < 1:
            raise ParameterError(f"violated: for PETC loop.sensor_period must divide trigger.h, so that a sample "
                                 f"exists at every t = n h (petwq) (got {period!r}, h={cfg['trigger.h']!r})")
    return period


class CpuMeter:
    """CPU seconds of this process since ``mark()`` (the first sample), not counting start-up."""

    def __init__(self):
        self.start = None

    def mark(self) -> None:
        if self.start is None:
            self.start = time.process_time()

    def seconds(self) -> float:
        return time.process_time() - self.start if self.start is not None else 0.0


def profile_publishers(node) -> int:
    """Publishers of the profile this node sees (the peers' half of the start handshake).

    The last count is kept, so counters still work while the context shuts down.
    """
    import rclpy

    import msg_schemas as ms

    if rclpy.ok(context=node.context):
        node._pbetc_profile_publishers = node.count_publishers(ms.PROFILE.name)
    return getattr(node, "_pbetc_profile_publishers", 0)


def ready_peers(statuses: dict, wanted) -> set[str]:
    """Names in ``wanted`` whose decoded /diagnostics status says they see the profile publisher."""
    return {name.rsplit("/", 1)[-1] for name, status in statuses.items()
            if name.rsplit("/", 1)[-1] in wanted and status["values"].get("profile_publishers", 0) >= 1}


def write_summary(path: str, payload: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(path).with_suffix(".tmp")
        tmp.write_text(json.dumps(payload, indent=2, default=float) + "\n")
        tmp.replace(path)


_STOP = threading.Event()


def _request_stop(signum, frame) -> None:
    _STOP.set()


def wait_until(node, executor, predicate: Callable[[], bool], timeout: float, what: str) -> None:
    """Spin until ``predicate()``; raise TimeoutError naming ``what`` (KeyboardInterrupt on SIGINT/SIGTERM)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if _STOP.is_set():
            raise KeyboardInterrupt
        if time.monotonic() > deadline:
            raise TimeoutError(f"{what} not seen within {timeout:g} s")
        executor.spin_once(timeout_sec=0.05)


def make_executor(events: bool = True):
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
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor()


def run_node(factory: Callable[[], object], name: str, events_executor: bool = True) -> int:
    """Start a node built by ``factory``, spin until SIGINT/SIGTERM or the node finishes; exit code.

    Parameter errors are printed as ``<name>: error: violated: ...`` and give exit code 2.
    SIGINT/SIGTERM only set a flag that the spin loop checks every 0.1 s, so the node
    leaves between callbacks, writes its summary and exits 0 (rclpy's own handlers
    shut the context down mid-spin, which the EventsExecutor reports as an error).
    """
    from rclpy.signals import SignalHandlerOptions

    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        from rclpy._rclpy_pybind11 import RCLError
    except ImportError:  # pragma: no cover
        RCLError = RuntimeError

    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)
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
    except ParameterError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except TimeoutError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
        code = 3
    except (RCLError, RuntimeError):
        if rclpy.ok() and not _STOP.is_set():
            raise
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
