"""What Fast DDS leaves in /dev/shm, and removing only what one's own processes were seen to use.

A participant maps a segment ``fastrtps_<x>`` (with its lock ``fastrtps_<x>_el``) and, per port, a segment
``fastrtps_port<N>`` with a semaphore ``sem.fastrtps_port<N>_mutex``; a clean exit removes them, a SIGKILL
does not. Fast DDS numbers ports machine-wide and reuses names, so files are judged by identity (device and
inode), and a file some live process maps or holds open is never removed. :class:`ShmRecord` notes which
files given processes use while they run, and removes those of them that are stale afterwards.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

__all__ = ["SHM", "FileId", "ShmRecord", "dds_shm_files", "stale_dds_shm", "remove_stale_dds_shm",
           "orphan_port_mutexes", "with_port_companions", "process_tree", "shm_ids_of", "shm_files_of"]

SHM = Path("/dev/shm")
_SHM_PATHS = tuple({b"/dev/shm/", os.path.realpath(SHM).encode() + b"/"})  # as /proc names them (a symlink resolved)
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


def _ids_of(pids: set[int], only_shm: bool = False) -> set[FileId]:
    """The files the processes ``pids`` have mapped or open now (a process gone meanwhile adds none): from the
    device and inode columns of their maps and a stat of their open files; with ``only_shm``, only those
    whose path there is under /dev/shm (in the process's own mount namespace: a lab host's files too)."""
    used: set[FileId] = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/maps", "rb") as f:
                maps = f.read()
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        lines = maps.splitlines()
        if only_shm:  # a few of a process's thousand mappings: skip the rest unparsed
            lines = [line for line in lines if any(p in line for p in _SHM_PATHS)]
        for line in lines:
            fields = line.split(None, 5)
            if len(fields) == 6 and fields[4] != b"0":
                try:
                    major, minor = fields[3].split(b":")
                    used.add((os.makedev(int(major, 16), int(minor, 16)), int(fields[4])))
                except ValueError:
                    continue
        for fd in fds:
            try:
                if only_shm and not os.readlink(f"/proc/{pid}/fd/{fd}").encode().startswith(_SHM_PATHS):
                    continue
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


def process_tree(roots: set[int]) -> set[int]:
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
    used = _ids_of(pids, only_shm=True)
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


class ShmRecord:
    """The /dev/shm files that some processes were seen to map or hold open, by identity, noted every
    ``sample_s`` by a daemon thread while :meth:`start`-ed (``pids`` says which processes, now), and the
    removal of those of them that are stale (:meth:`remove_stale`)."""

    def __init__(self, pids: Callable[[], set[int]], sample_s: float = 0.5,
                 prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES) -> None:
        self.pids, self.sample_s, self.prefixes = pids, sample_s, prefixes
        self.before = dds_shm_files(prefixes)
        self._seen: dict[FileId, tuple[str, float]] = {}  # name and when last seen (time.monotonic)
        self._lock = threading.Lock()
        self._done = threading.Event()  # set: the sampler is to stop
        self._sampler: threading.Thread | None = None

    def start(self) -> None:
        """Sample in the background (again, after a :meth:`stop`); nothing if it already does."""
        if self._sampler is None or not self._sampler.is_alive():
            self._done = threading.Event()
            self._sampler = threading.Thread(target=self._sample, args=(self._done,), name="pbetc-shm-sampler",
                                             daemon=True)
            self._sampler.start()

    def stop(self) -> None:
        """Stop sampling (it waits for a sample under way)."""
        self._done.set()
        if self._sampler is not None:
            self._sampler.join()

    def _sample(self, done: threading.Event) -> None:
        while not done.wait(self.sample_s):
            pids = self.pids()
            if pids:
                self.note(shm_ids_of(pids))

    def note(self, found: dict[str, FileId]) -> None:
        """Count ``found`` (:func:`shm_ids_of`) as seen."""
        now = time.monotonic()
        with self._lock:
            self._seen.update((i, (n, now)) for n, i in found.items())

    def note_users(self, pids: set[int]) -> None:
        """Count the files of ``pids`` and their children now as seen."""
        self.note(shm_ids_of(process_tree(pids)))

    def seen(self) -> set[str]:
        """The names of the files seen."""
        with self._lock:
            return {n for n, _ in self._seen.values()}

    def remove_stale(self, before: set[str] | None = None, since: float | None = None,
                     ignore_pids: frozenset[int] = frozenset()) -> list[str]:
        """Remove the files created since ``before`` (default: since the record was made) that were seen (since
        the ``time.monotonic()`` value ``since``, if given) and that no live process but ``ignore_pids`` uses
        any more (the same file, by device and inode), with each such segment's lock and port semaphore. Files
        not seen are left alone, even unused ones: another job's leftovers, or a file of a process killed within
        ``sample_s`` of creating it. Returns the names removed."""
        before = self.before if before is None else before
        with self._lock:
            seen = {i: n for i, (n, t) in self._seen.items() if since is None or t >= since}
        stale = stale_dds_shm(before, self.prefixes, ignore_pids)
        now = _shm_ids(stale | set(seen.values()))
        # by identity: a name Fast DDS gave one of the processes' files can name another job's file by now
        ours = {n for n in stale if now.get(n) in seen}
        # a lock or semaphore goes with a file seen that is gone or is still the one seen
        companions = with_port_companions({n for i, n in seen.items() if now.get(n, i) == i})
        # the own files first: a port segment removed here turns its semaphore into an orphan
        removed = _unlink(ours | (stale & companions))
        return removed + _unlink(orphan_port_mutexes(before) & companions)
