"""Low-level helpers around named network namespaces and the processes inside them.

Namespaces are the ``ip netns`` kind (a bind mount under ``/run/netns``), created and removed
with ``pyroute2.netns``; processes are found by the inode of their ``/proc/<pid>/ns/net``.
"""
from __future__ import annotations

import os
import select
import shutil
import signal
import time
from collections.abc import Collection, Sequence

from pyroute2 import netns as pr_netns  # type: ignore[import-untyped]

NETNS_DIR = os.path.realpath(pr_netns.NETNS_RUN_DIR)


def path(name: str) -> str:
    """The namespace file of ``name`` (what ``nsenter --net=`` and ``setns`` take)."""
    return os.path.join(NETNS_DIR, name)


def create(name: str) -> int:
    """Create the named namespace; returns its inode (the identity of the namespace)."""
    pr_netns.create(name)
    return inode(name)


def remove(name: str) -> None:
    """Unmount and delete the named namespace (no error if it is already gone)."""
    if os.path.exists(path(name)):
        try:
            pr_netns.remove(name)
        except FileNotFoundError:
            pass


def listed(prefix: str = "") -> list[str]:
    """Names of the namespaces in ``/run/netns`` starting with ``prefix``."""
    return sorted(n for n in pr_netns.listnetns() if n.startswith(prefix))


def inode(name: str) -> int:
    return os.stat(path(name)).st_ino


def inside(pid: int, inode: int) -> bool:
    """Whether process ``pid`` is in the network namespace ``inode`` now."""
    try:
        return os.readlink(f"/proc/{pid}/ns/net") == f"net:[{inode}]"
    except OSError:
        return False


def pids_in(inodes: Collection[int]) -> list[int]:
    """Every live process whose network namespace is one of ``inodes``."""
    wanted = {f"net:[{i}]" for i in inodes}
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            if os.readlink(f"/proc/{entry}/ns/net") in wanted:
                pids.append(int(entry))
        except OSError:
            continue
    return pids


def holders(inodes: Collection[int]) -> list[int]:
    """Processes inside one of ``inodes`` or holding an fd to one (nothing may be left of a lab)."""
    wanted = {f"net:[{i}]" for i in inodes}
    found = set(pids_in(inodes))
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in found:
            continue
        try:
            fds = os.listdir(f"/proc/{entry}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{entry}/fd/{fd}") in wanted:
                    found.add(int(entry))
                    break
            except OSError:
                continue
    return sorted(found)


def enter_argv(name: str, argv: Sequence[str], mount_of: int | None = None) -> list[str]:
    """``argv`` wrapped to run inside namespace ``name`` (``nsenter`` enters and execs, no fork,
    so the process id is the program's own); with ``mount_of``, also in that process's mount namespace,
    keeping the working directory."""
    nsenter = shutil.which("nsenter") or "nsenter"
    mount = [f"--mount=/proc/{mount_of}/ns/mnt", "--wd=."] if mount_of is not None else []
    return [nsenter, f"--net={path(name)}", *mount, "--", *argv]


def start_time(pid: int) -> int | None:
    """The start time of ``pid`` (clock ticks since boot), or None if there is no such process;
    together with the pid it identifies a process across pid reuse."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2:].split()
    return int(fields[19]) if len(fields) > 19 and fields[0] != "Z" else None


def alive(pid: int, started: int | None = None) -> bool:
    """True if ``pid`` runs (and, given ``started``, is the process that started then)."""
    now = start_time(pid)
    return now is not None and (started is None or now == started)


def kill(pids: Collection[int], sig: int = signal.SIGKILL) -> None:
    for pid in pids:
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def wait_gone(pids: Collection[int], timeout: float) -> list[int]:
    """Wait up to ``timeout`` s until none of ``pids`` runs (on pidfds, no polling); returns the
    pids still running."""
    fds: dict[int, int] = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:
            continue
    deadline = time.monotonic() + timeout
    try:
        while fds:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            ready, _, _ = select.select(list(fds), [], [], left)
            for fd in ready:
                os.close(fd)
                del fds[fd]
        return sorted(p for p in fds.values() if alive(p))
    finally:
        for fd in fds:
            os.close(fd)


def kill_all_in(inodes: Collection[int], exclude: Collection[int] = (), rounds: int = 20) -> list[int]:
    """SIGKILL every process inside ``inodes`` until none is left: one /proc scan is not atomic
    with a fork under way, so scan again until a scan finds nobody (at most ``rounds`` times).
    Returns the pids still there at the end (empty on success)."""
    left: list[int] = []
    for _ in range(rounds):
        left = [p for p in pids_in(inodes) if p not in exclude]
        if not left:
            return []
        kill(left, signal.SIGKILL)
        wait_gone(left, 2.0)
    return left
