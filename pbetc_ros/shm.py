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
from collections.abc import Callable, Mapping
from pathlib import Path

__all__ = ["SHM", "FileId", "ShmRecord", "dds_shm_files", "stale_dds_shm", "with_port_companions", "process_tree",
           "shm_ids_of", "shm_files_of"]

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
                if only_shm and not os.readlink(os.fsencode(f"/proc/{pid}/fd/{fd}")).startswith(_SHM_PATHS):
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


def stale_dds_shm(before: set[str] | Mapping[str, FileId], prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES,
                  ignore_pids: frozenset[int] = frozenset()) -> set[str]:
    """The Fast DDS files (or others by ``prefixes``) created since ``before`` (names, or names with the
    identities they had: a file made again under an old name is new) that no live process uses
    (``ignore_pids``: processes about to exit, whose use does not count). A port's semaphore
    ``sem.fastrtps_port<N>_mutex`` is open only while a participant opens the port, so it counts as in use
    while its segment ``fastrtps_port<N>`` is there and not stale itself."""
    return set(_stale_ids(_new_ids(before, prefixes), ignore_pids))


def _new_ids(before: set[str] | Mapping[str, FileId], prefixes: tuple[str, ...]) -> dict[str, FileId]:
    """The files (by ``prefixes``) there now that are not in ``before``, with their identities."""
    if isinstance(before, Mapping):
        return {n: i for n, i in _shm_ids(dds_shm_files(prefixes)).items() if before.get(n) != i}
    return _shm_ids(dds_shm_files(prefixes) - before)


def _stale_ids(ids: dict[str, FileId], ignore_pids: frozenset[int] = frozenset()) -> dict[str, FileId]:
    """Those of the files ``ids`` (names with the identities they had) that no live process but ``ignore_pids``
    uses (:func:`stale_dds_shm`); without any, the scan of every process is skipped. A name whose file was
    made again while the processes were looked at is left out."""
    if not ids:
        return {}
    used = _used_ids(ignore_pids)
    stale = {n: i for n, i in _shm_ids(set(ids)).items() if i not in used and ids[n] == i}
    present = dds_shm_files()
    return {n: i for n, i in stale.items()
            if (port := _port_of_mutex(n)) is None or port not in present or port in stale}


def _port_of_mutex(name: str) -> str | None:
    """``fastrtps_port<N>`` for the semaphore ``sem.fastrtps_port<N>_mutex``, else None."""
    if name.startswith("sem.fastrtps_port") and name.endswith("_mutex"):
        return name.removeprefix("sem.").removesuffix("_mutex")
    return None


def with_port_companions(names: set[str]) -> set[str]:
    """``names`` and, for each segment ``fastrtps_<x>`` among them, its lock ``fastrtps_<x>_el`` (and for a port
    segment ``fastrtps_port<N>`` its semaphore ``sem.fastrtps_port<N>_mutex``): a participant maps or opens
    those only at times (a port's while it opens the port), so a look at its files can miss them while the
    segment is there. A port has one segment at a time, so those of the name beside a segment in use are
    its own."""
    segments = {n for n in names if n.startswith("fastrtps_") and not n.endswith("_el")}
    ports = {n for n in segments if n.removeprefix("fastrtps_port").isdigit()}
    return names | {f"{n}_el" for n in segments} | {f"sem.{n}_mutex" for n in ports}


def process_tree(roots: set[int]) -> set[int]:
    """``roots`` and their live descendants (a node placed on a lab host runs under a wrapper). A process whose
    parent died has another parent now and is not found."""
    out, todo = set(), list(roots)
    by_parent: dict[int, list[int]] | None = None
    while todo:
        pid = todo.pop()
        if pid in out:
            continue
        out.add(pid)
        if by_parent is None:
            kids = _children_of(pid)
            if kids is not None:
                todo += kids
                continue
            by_parent = _children_by_parent()
        todo += by_parent.get(pid, [])
    return out


def _children_of(pid: int) -> list[int] | None:
    """The children of ``pid`` from its threads' ``children`` lists in /proc (none if it is gone), or None on a
    kernel without those lists."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return []
    kids: list[int] = []
    for t in tasks:
        try:
            kids += [int(c) for c in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
        except FileNotFoundError:
            if os.path.exists(f"/proc/{pid}/task/{t}"):
                return None
        except (OSError, ValueError):
            continue
    return kids


def _children_by_parent() -> dict[int, list[int]]:
    children: dict[int, list[int]] = {}
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(entry))
    return children


def shm_ids_of(pids: set[int]) -> dict[str, FileId]:
    """The files of the machine's /dev/shm that the processes ``pids`` have mapped or open now, with their
    identities (not those of a lab host's own /dev/shm, whatever their names)."""
    try:
        dev = os.stat(SHM).st_dev
    except OSError:
        return {}
    used = _ids_of({p for p in pids if _shm_device_of(p) in (dev, None)}, only_shm=True)
    return {n: i for n, i in _shm_ids(dds_shm_files(("",))).items() if i in used}


def _shm_device_of(pid: int) -> int | None:
    """The device of /dev/shm as the process ``pid`` sees it (a lab host's node: its own tmpfs, whose maps
    need not be read), or None if that cannot be told."""
    try:
        return os.stat(f"/proc/{pid}/root{SHM}").st_dev
    except OSError:
        return None


def shm_files_of(pids: set[int]) -> set[str]:
    """The names of :func:`shm_ids_of`."""
    return set(shm_ids_of(pids))


def _unlink(expected: dict[str, FileId]) -> list[str]:
    """Remove the files named, each only if it is still the file of that identity."""
    removed = []
    for name in sorted(expected):
        if _shm_ids({name}).get(name) != expected[name]:
            continue
        try:
            (SHM / name).unlink()
            removed.append(name)
        except OSError:
            pass
    return removed


class ShmRecord:
    """The /dev/shm files that some processes were seen to map or hold open, by identity, noted every
    ``sample_s`` by a daemon thread while :meth:`start`-ed (``pids`` says which processes, now), and the
    removal of those of them that are stale (:meth:`remove_stale`)."""

    def __init__(self, pids: Callable[[], set[int]], sample_s: float = 0.5,
                 prefixes: tuple[str, ...] = _DDS_SHM_PREFIXES) -> None:
        self.pids, self.sample_s, self.prefixes = pids, sample_s, prefixes
        self.before: dict[str, FileId] = _shm_ids(dds_shm_files(prefixes))
        self._seen: dict[FileId, str] = {}
        self._lock = threading.Lock()
        self._done = threading.Event()  # set: the sampler is to stop
        self._sampler: threading.Thread | None = None
        self.sample_errors: list[str] = []
        """What went wrong in samples (the sampler goes on): the first few."""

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
            try:
                pids = self.pids()
                if pids:
                    self.note(shm_ids_of(pids))
            except Exception as exc:  # noqa: BLE001 (one sample lost; the next one notes the files again)
                if len(self.sample_errors) < 10:
                    self.sample_errors.append(f"{type(exc).__name__}: {exc}")

    def note(self, found: dict[str, FileId]) -> None:
        """Count ``found`` (:func:`shm_ids_of`) as seen, with the lock and semaphore files there now of each
        segment among them (:func:`with_port_companions`)."""
        companions = _shm_ids(with_port_companions(set(found)) - set(found))
        # a segment gone or made again since it was looked at: the files beside its name may be another owner's
        changed = {n for n, i in found.items() if _shm_ids({n}).get(n) != i}
        not_theirs = with_port_companions(changed)
        found = {**{n: i for n, i in companions.items() if n not in not_theirs}, **found}
        with self._lock:
            self._seen.update((i, n) for n, i in found.items())

    def note_users(self, pids: set[int]) -> None:
        """Count the files of ``pids`` and their children now as seen."""
        self.note(shm_ids_of(process_tree(pids)))

    def seen(self) -> set[str]:
        """The names of the files seen."""
        with self._lock:
            return set(self._seen.values())

    def baseline(self) -> dict[str, FileId]:
        """The files there now that were not seen, with their identities: a ``before`` for :meth:`remove_stale`
        under which the files seen so far and still there are looked at again."""
        seen = self._seen_ids()
        return {n: i for n, i in _shm_ids(dds_shm_files(self.prefixes)).items() if i not in seen}

    def ours(self, names: set[str]) -> set[str]:
        """Those of ``names`` whose file now is one that was seen."""
        seen = self._seen_ids()
        return {n for n, i in _shm_ids(names).items() if i in seen}

    def remove_stale(self, before: Mapping[str, FileId] | None = None,
                     ignore_pids: frozenset[int] = frozenset()) -> list[str]:
        """Remove the files created since ``before`` (names with identities; default: the files there when the
        record was made, and :meth:`baseline` gives another) that were seen and that no live process but
        ``ignore_pids`` uses any more: the same files, by device and inode (a name Fast DDS gave one of the
        processes' files can name another job's file by now). Files not seen are left alone, even unused ones:
        another job's leftovers, a file of a process killed within ``sample_s`` of creating it, or a segment's
        lock file made again by a liveness check after the segment's last sample (Fast DDS opens it with
        O_CREAT). Returns the names removed."""
        seen = self._seen_ids()
        candidates = {n: i for n, i in _new_ids(self.before if before is None else before, self.prefixes).items()
                      if i in seen}
        live = self.pids() - ignore_pids
        if candidates and live:  # in use by the processes watched: no need to look at every other process
            in_use = _ids_of(live, only_shm=True)
            candidates = {n: i for n, i in candidates.items() if i not in in_use}
        return _unlink(_stale_ids(candidates, ignore_pids))

    def _seen_ids(self) -> set[FileId]:
        with self._lock:
            return set(self._seen)
