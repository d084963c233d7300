"""Start pbetc nodes as separate processes on a private ROS domain and stop them cleanly.

There is no ros2 launch in the PyPI wheels, so the demo and the integration
tests use this: each node is ``python -m pbetc_ros.<node> --ros-args
--params-file FILE -p ...``, its output in ``<out>/<node>.log``, its counters
in ``<out>/<node>.json`` at shutdown. Discovery stays on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless the caller's environment says otherwise.
With a ``placement`` (``pbetc_ros.lab.LabLoop``), each node runs inside an emulated host of the
network lab with that host's DDS environment.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

from .shm import ShmRecord
from .summaries import NodeOutcome, read_summary

__all__ = ["private_domain_id", "ros_environment", "NodeProcess", "Graph", "Placement", "raise_if_exited",
           "signals_deferred"]

LOG_TAIL_CHARS = 3000
"""How much of a node's log an outcome keeps (the end, where a crash shows)."""


def private_domain_id(salt: int = 0) -> int:
    """A domain id in 101..200 derived from the pid (and ``salt``), away from the default 0."""
    return 101 + (os.getpid() * 7 + salt) % 100


def ros_environment(domain_id: int, log_dir: Path, base: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_LOG_DIR"] = str(log_dir)
    env.setdefault("HOME", str(log_dir))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _param_arg(name: str, value: Any) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, (list, tuple)):
        text = "[" + ",".join(f'"{v}"' if isinstance(v, str) else repr(v) for v in value) + "]"
    elif isinstance(value, str):  # quoted: rcl reads -p values as YAML, so "5962544178987911" would be an integer
        text = "'" + value.replace("'", "''") + "'"
    else:
        text = repr(value)
    return f"{name}:={text}"


class Placement(Protocol):
    """Where a node of a kind runs: its environment and its command line (``pbetc_ros.lab.LabLoop``)."""

    def node_env(self, kind: str, env: dict[str, str]) -> dict[str, str]: ...

    def node_argv(self, kind: str, argv: list[str]) -> list[str]: ...


class NodeProcess:
    """One node process; ``stop`` sends SIGINT and waits.

    ``name`` renames the node (its status name follows), ``namespace`` moves it (``-r __ns:=...``),
    ``label`` names its log and summary files (default: the node name), e.g. for a restarted node;
    ``wrap`` rewrites the command line (e.g. to run it inside a lab host).
    """

    def __init__(self, kind: str, out: Path, env: dict[str, str], params_file: str | None, params: dict[str, Any],
                 name: str | None = None, namespace: str | None = None, label: str | None = None,
                 wrap: Callable[[list[str]], list[str]] | None = None) -> None:
        self.kind, self.name, self.out = kind, label or name or kind, out
        self.summary_path = out / f"{self.name}.json"
        self.log_path = out / f"{self.name}.log"
        args = [sys.executable, "-m", f"pbetc_ros.{kind}", "--ros-args"]
        if name:
            args += ["-r", f"__node:={name}"]
        if namespace:
            args += ["-r", f"__ns:={namespace}"]
        if params_file:
            args += ["--params-file", str(params_file)]
        for key, value in {**params, "loop.summary_file": str(self.summary_path)}.items():
            args += ["-p", _param_arg(key, value)]
        self.args = args
        self.log = open(self.log_path, "w")
        try:
            self.proc = subprocess.Popen(wrap(args) if wrap else args, env=env, stdout=self.log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError:
            self.log.close()
            raise

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 5.0, sig: int = signal.SIGINT) -> int:
        """Signal the node and wait; SIGKILL only if it does not exit within ``timeout``."""
        if self.alive():
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        return self.proc.returncode

    def summary(self) -> dict[str, Any] | None:
        """The node's summary file, or None if it wrote none (it crashed, or was killed)."""
        return read_summary(self.summary_path)

    def output(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return self.log_path.read_text(errors="replace")

    def outcome(self) -> NodeOutcome:
        """Exit code (None while running), summary and the tail of the log."""
        return {"name": self.name, "exit_code": self.proc.poll(), "summary": self.summary(),
                "log_tail": self.output()[-LOG_TAIL_CHARS:]}


def raise_if_exited(nodes: Sequence[NodeProcess], what: str) -> None:
    """RuntimeError with the log's tail if a node of ``nodes`` has exited while waiting for ``what``."""
    for n in nodes:
        if not n.alive():
            raise RuntimeError(f"{n.name} exited with code {n.proc.returncode} while waiting for {what}; "
                               f"its log:\n{n.output()[-4000:]}")


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP that arrive inside the block are delivered after it, to the handlers in place
    before (main thread only: elsewhere Python runs no signal handlers anyway)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    old = {s: h for s, h in old.items() if h is not None}  # None: a handler not set from Python, left alone
    for s in old:
        signal.signal(s, lambda n, _f: got.append(n))
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if got:
            signal.raise_signal(got[0])


class Graph:
    """A set of node processes sharing one private domain, parameter file and output folder
    (and, with a ``placement``, each on its emulated host)."""

    SHM_SAMPLE_S = 0.5
    """How often the graph notes the /dev/shm files its live nodes map or hold open."""

    def __init__(self, out: Path, params_file: str | None = None, domain_id: int | None = None,
                 params: dict[str, Any] | None = None, namespace: str | None = None,
                 placement: Placement | None = None) -> None:
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.domain_id = private_domain_id() if domain_id is None else domain_id
        self.env = ros_environment(self.domain_id, self.out / "ros_log")
        self.namespace = namespace
        self.params_file, self.params = params_file, dict(params or {})
        self.nodes: dict[str, NodeProcess] = {}
        self.placement = placement
        # the files the live nodes map or hold open, noted while they run
        self.shm = ShmRecord(lambda: {n.proc.pid for n in list(self.nodes.values()) if n.alive()}, self.SHM_SAMPLE_S)

    def start(self, kind: str, name: str | None = None, label: str | None = None, **params: Any) -> NodeProcess:
        """Start ``pbetc_ros.<kind>`` in the graph's namespace; ``name`` renames the node (and its status),
        ``label`` names its files and its entry in ``nodes`` (to start a node again after it died)."""
        env, wrap = self.env, None
        if self.placement is not None:
            placement = self.placement
            env = placement.node_env(kind, self.env)
            wrap = lambda argv: placement.node_argv(kind, argv)  # noqa: E731
        with signals_deferred():  # a Ctrl-C inside Popen would leave the node running, known to nobody
            node = NodeProcess(kind, self.out, env, self.params_file, {**self.params, **params}, name,
                               self.namespace, label, wrap)
            self.nodes[node.name] = node
        if self.placement is None:  # (a node started after a stop: sampled again)
            self.shm.start()
        return node

    def shm_seen(self) -> set[str]:
        """The names of the /dev/shm files the graph's nodes (and the processes given to :meth:`note_shm_users`)
        were seen to map or hold open."""
        return self.shm.seen()

    def stop(self, timeout: float = 5.0) -> dict[str, int]:
        """Stop every node (last started first); SIGINT, SIGTERM and SIGHUP meanwhile are delivered afterwards."""
        codes: dict[str, int] = {}
        nodes = list(reversed(list(self.nodes.items())))

        def stop_from(i: int) -> None:
            if i < len(nodes):
                name, node = nodes[i]
                try:
                    codes[name] = node.stop(timeout)
                finally:
                    stop_from(i + 1)

        with signals_deferred():  # a second Ctrl-C is taken once every node is stopped and its files removed
            self.shm.stop()
            live = {n.proc.pid for n in self.nodes.values() if n.alive()}
            if live:
                self.note_shm_users(live)
            try:
                stop_from(0)
            finally:
                self.remove_stale_shm()
        return codes

    def note_shm_users(self, pids: set[int]) -> None:
        """Count the /dev/shm files of ``pids`` (and their children) as the graph's, for :meth:`remove_stale_shm`:
        a participant beside the nodes (a status watcher, the lab's relay) leaves its port's lock file too."""
        self.shm.note_users(pids)

    def remove_stale_shm(self) -> list[str]:
        """Remove what the graph's nodes left in /dev/shm: the files created since the graph started that one of
        them was seen to map or hold open (:meth:`note_shm_users`, and every SHM_SAMPLE_S while they run), or
        that were the lock or port semaphore beside such a segment then, and that no live process uses any more:
        the same files, by device and inode (:meth:`pbetc_ros.shm.ShmRecord.remove_stale`). A node killed by a
        signal leaves its own; a clean exit can leave a port segment whose last user goes after it, or a port's
        semaphore. Files its nodes were not seen to use are left alone, even unused ones. Call it again after
        closing a participant of this process. Placed nodes (a lab's hosts) have their own /dev/shm, which goes
        with the lab: none of their files is here."""
        return self.shm.remove_stale()

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

