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

from .summaries import NodeOutcome, read_summary

__all__ = ["private_domain_id", "ros_environment", "NodeProcess", "Graph", "Placement", "raise_if_exited",
           "dds_shm_files", "stale_dds_shm", "remove_stale_dds_shm", "signals_deferred"]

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


SHM = Path("/dev/shm")
_DDS_SHM_PREFIXES = ("fastrtps_", "fastdds_", "sem.fastrtps_", "sem.fastdds_")


def dds_shm_files(prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES) -> set[str]:
    """The Fast DDS shared-memory files (or others by ``prefixes``) in /dev/shm now (empty without it)."""
    try:
        return {n for n in os.listdir(SHM) if n.startswith(prefixes)}
    except OSError:
        return set()


FileId = tuple[int, int]
"""(st_dev, st_ino): one file, whichever mount namespace names it. A lab host has its own tmpfs on /dev/shm
(:mod:`netlab.hosts`), where Fast DDS names its files as on the machine's: by path, a node's
``/dev/shm/fastrtps_port7000`` there would be taken for the machine's file of that name."""


def _used_ids(ignore_pids: frozenset[int] = frozenset()) -> set[FileId]:
    """Every file some live process (but ``ignore_pids``) has mapped or open: a file in use is never removed."""
    return _ids_of({int(pid) for pid in filter(str.isdigit, os.listdir("/proc"))} - ignore_pids)


def _ids_of(pids: set[int]) -> set[FileId]:
    """The files the processes ``pids`` have mapped or open now (a process gone meanwhile adds none): from the
    device and inode columns of their maps and a stat of their open files."""
    used: set[FileId] = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    fields = line.split(None, 5)
                    if len(fields) == 6 and fields[4] != "0":
                        major, minor = fields[3].split(":")
                        used.add((os.makedev(int(major, 16), int(minor, 16)), int(fields[4])))
            fds = os.listdir(f"/proc/{pid}/fd")
        except (OSError, ValueError):
            continue
        for fd in fds:
            try:
                st = os.stat(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            used.add((st.st_dev, st.st_ino))
    return used


def _shm_ids(names: set[str]) -> dict[str, FileId]:
    """The identities of the files ``names`` in the machine's /dev/shm (a file gone meanwhile is left out)."""
    out = {}
    for name in names:
        try:
            st = os.stat(SHM / name)
        except OSError:
            continue
        out[name] = (st.st_dev, st.st_ino)
    return out


def stale_dds_shm(before: set[str], prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES,
                  ignore_pids: frozenset[int] = frozenset()) -> set[str]:
    """The Fast DDS files (or others by ``prefixes``) created since ``before`` that no live process uses
    (``ignore_pids``: processes about to exit, whose use does not count). A port's semaphore
    ``sem.fastrtps_port<N>_mutex`` is open only while a participant opens the port, so it counts as in use
    while its segment ``fastrtps_port<N>`` is there and not stale itself."""
    new = dds_shm_files(prefixes) - before
    if not new:
        return set()
    used = _used_ids(ignore_pids)
    stale = {n for n, i in _shm_ids(new).items() if i not in used}
    present = dds_shm_files()
    return {n for n in stale if (port := _port_of_mutex(n)) is None or port not in present or port in stale}


def _port_of_mutex(name: str) -> str | None:
    """``fastrtps_port<N>`` for the semaphore ``sem.fastrtps_port<N>_mutex``, else None."""
    if name.startswith("sem.fastrtps_port") and name.endswith("_mutex"):
        return name.removeprefix("sem.").removesuffix("_mutex")
    return None


def orphan_port_mutexes(before: set[str]) -> set[str]:
    """Port semaphores ``sem.fastrtps_port<N>_mutex`` created since ``before`` whose port segment
    ``fastrtps_port<N>`` is gone and that no live process uses. A clean exit removes both, but a port's
    semaphore outlives its segment when another participant still had it open as its owner exited (seen
    once under a CPU hog, left by the test process's own status watcher); removing a segment or a
    semaphore whose segment exists could break a live participant, so nothing else is touched."""
    files = dds_shm_files()
    return {n for n in stale_dds_shm(before) if (port := _port_of_mutex(n)) is not None and port not in files}


def with_port_companions(names: set[str]) -> set[str]:
    """``names`` and, for each segment ``fastrtps_<x>`` among them, its lock ``fastrtps_<x>_el`` (and for a port
    segment ``fastrtps_port<N>`` its semaphore ``sem.fastrtps_port<N>_mutex``): a participant maps or opens
    those only at times (a port's while it opens the port), so a look at its files can miss them while the
    segment is there."""
    segments = {n for n in names if n.startswith("fastrtps_") and not n.endswith("_el")}
    ports = {n for n in segments if n.removeprefix("fastrtps_port").isdigit()}
    return names | {f"{n}_el" for n in segments} | {f"sem.{n}_mutex" for n in ports}


def _process_tree(roots: set[int]) -> set[int]:
    """``roots`` and their live descendants (a node placed on a lab host runs under a wrapper)."""
    children: dict[int, list[int]] = {}
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    out, todo = set(), list(roots)
    while todo:
        pid = todo.pop()
        if pid not in out:
            out.add(pid)
            todo += children.get(pid, [])
    return out


def shm_ids_of(pids: set[int]) -> dict[str, FileId]:
    """The files of the machine's /dev/shm that the processes ``pids`` have mapped or open now, with their
    identities (not those of a lab host's own /dev/shm, whatever their names)."""
    used = _ids_of(pids)
    return {n: i for n, i in _shm_ids(dds_shm_files(("",))).items() if i in used}


def shm_files_of(pids: set[int]) -> set[str]:
    """The names of :func:`shm_ids_of`."""
    return set(shm_ids_of(pids))


def _unlink(names: set[str]) -> list[str]:
    removed = []
    for name in sorted(names):
        try:
            (SHM / name).unlink()
            removed.append(name)
        except OSError:
            pass
    return removed


def remove_stale_dds_shm(before: set[str], prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES,
                         ignore_pids: frozenset[int] = frozenset()) -> list[str]:
    """Remove :func:`stale_dds_shm`: a SIGKILLed node leaves its segments and semaphores behind (a clean
    exit removes them). Returns the names removed."""
    return _unlink(stale_dds_shm(before, prefixes, ignore_pids))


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
        self._shm_before = dds_shm_files()
        self._shm_seen: dict[FileId, str] = {}  # files the nodes were seen to map or hold open, by identity
        self._shm_lock = threading.Lock()
        self._sampling = threading.Event()  # set: the sampler of the nodes' files is to stop
        self._sampler: threading.Thread | None = None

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
        if self.placement is None and (self._sampler is None or not self._sampler.is_alive()):
            self._sampling = threading.Event()  # (a node started after a stop: sampled again)
            self._sampler = threading.Thread(target=self._sample_shm, args=(self._sampling,),
                                             name="pbetc-shm-sampler", daemon=True)
            self._sampler.start()
        return node

    SHM_SAMPLE_S = 0.5
    """How often the graph notes the /dev/shm files its live nodes map or hold open."""

    def _sample_shm(self, done: threading.Event) -> None:
        """Note the live nodes' files every SHM_SAMPLE_S until ``done``: a node killed by a signal cannot say
        which files are its own, and only files a node of the graph was seen using are removed."""
        while not done.wait(self.SHM_SAMPLE_S):
            live = {n.proc.pid for n in list(self.nodes.values()) if n.alive()}
            if live:
                self._note_shm(shm_ids_of(live))

    def _note_shm(self, found: dict[str, FileId]) -> None:
        with self._shm_lock:
            self._shm_seen.update((i, n) for n, i in found.items())

    def shm_seen(self) -> set[str]:
        """The names of the /dev/shm files the graph's nodes (and the processes given to :meth:`note_shm_users`)
        were seen to map or hold open."""
        with self._shm_lock:
            return set(self._shm_seen.values())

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
            self._sampling.set()
            if self._sampler is not None:
                self._sampler.join()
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
        self._note_shm(shm_ids_of(_process_tree(pids)))

    def remove_stale_shm(self) -> list[str]:
        """Remove what the graph's nodes left in /dev/shm: the files created since the graph started that one of
        them was seen to map or hold open (:meth:`note_shm_users`, and every SHM_SAMPLE_S while they run; the
        same file, by device and inode) and no live process uses any more, with each such segment's lock and
        port semaphore. A node killed by a signal leaves its own; a clean exit can leave a port segment whose
        last user goes after it, or a port's semaphore (see :func:`orphan_port_mutexes`). Files of other
        processes are left alone, even unused ones. Call it again after closing a participant of this
        process. Placed nodes (a lab's hosts) have their own /dev/shm, which goes with the lab: none of their
        files is here."""
        with self._shm_lock:
            seen = dict(self._shm_seen)
        stale = stale_dds_shm(self._shm_before)
        now = _shm_ids(stale | set(seen.values()))
        # by identity: a name Fast DDS gave one of the nodes' files can name another job's file by now
        ours = {n for n in stale if now.get(n) in seen}
        # a lock or semaphore goes with a file seen that is gone or is still the one seen
        companions = with_port_companions({n for i, n in seen.items() if now.get(n, i) == i})
        # the graph's own files first: a port segment removed here turns its semaphore into an orphan
        removed = _unlink(ours | (stale & companions))
        return removed + _unlink(orphan_port_mutexes(self._shm_before) & companions)

    def __enter__(self) -> Graph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

