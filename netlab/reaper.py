"""Finding and removing what labs left behind.

Every lab has an id ``<owner pid>-<6 hex digits>``; its namespaces are ``netlab-<id>-<host>``
and its record (owner pid and start time, switch pid, namespace inodes), control socket and
stats file live in ``/run/netlab/<id>/``. A lab whose owner process is gone (e.g. SIGKILLed, so
its own teardown never ran) is a leftover: ``reap()`` kills every process inside its namespaces
and its switch, removes the namespaces and the record. ``Lab`` runs it at start; the switch runs
it for its own lab when its owner dies; ``python -m netlab reap`` runs it by hand.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
from pathlib import Path
from typing import Any

from netlab import netns

RUN_DIR = Path("/run/netlab")
NS_PREFIX = "netlab-"
_LAB_ID_RE = re.compile(r"^([0-9]+)-([0-9a-f]{6})$")


def namespace_name(lab_id: str, host: str) -> str:
    return f"{NS_PREFIX}{lab_id}-{host}"


def lab_dir(lab_id: str) -> Path:
    return RUN_DIR / lab_id


def lab_of_namespace(name: str) -> str | None:
    """The lab id in a namespace name ``netlab-<pid>-<hex>-<host>``, or None if it is not a lab's."""
    if not name.startswith(NS_PREFIX):
        return None
    parts = name[len(NS_PREFIX):].split("-", 2)
    if len(parts) != 3:
        return None
    lab_id = f"{parts[0]}-{parts[1]}"
    return lab_id if _LAB_ID_RE.match(lab_id) else None


def read_record(lab_id: str) -> dict[str, Any] | None:
    try:
        with open(lab_dir(lab_id) / "lab.json") as f:
            record: dict[str, Any] = json.load(f)
            return record
    except (OSError, ValueError):
        return None


def write_record(lab_id: str, record: dict[str, Any]) -> None:
    d = lab_dir(lab_id)
    d.mkdir(parents=True, exist_ok=True)
    tmp = d / "lab.json.tmp"
    tmp.write_text(json.dumps(record))
    os.replace(tmp, d / "lab.json")


def known_labs() -> set[str]:
    """Ids of every lab with a record or a namespace on this machine."""
    ids = {lab_of_namespace(n) for n in netns.listed(NS_PREFIX)}
    if RUN_DIR.is_dir():
        ids |= {p.name for p in RUN_DIR.iterdir() if _LAB_ID_RE.match(p.name)}
    return {i for i in ids if i}


def owner_alive(lab_id: str, record: dict[str, Any] | None = None) -> bool:
    m = _LAB_ID_RE.match(lab_id)
    if not m:
        return False
    started = (record or {}).get("owner_start")
    return netns.alive(int(m.group(1)), started)


def destroy(lab_id: str, record: dict[str, Any] | None = None, grace: float = 0.0) -> None:
    """Remove everything of lab ``lab_id``: processes in its namespaces (SIGTERM then, after
    ``grace`` s, SIGKILL), its switch, its namespaces, its record directory."""
    record = record if record is not None else (read_record(lab_id) or {})
    names = set(netns.listed(f"{NS_PREFIX}{lab_id}-")) | set(record.get("namespaces", []))
    # only the namespaces that still have the lab's names: the kernel gives a freed namespace's inode number to
    # the next namespace made on the machine at once, so a recorded inode without its name (a teardown cut off
    # after it removed names) may be another's namespace by now, whose processes are not the lab's
    inodes: set[int] = set()
    for name in names:
        try:
            inodes.add(netns.inode(name))
        except OSError:
            pass
    me = os.getpid()
    victims = [p for p in netns.pids_in(inodes) if p != me]
    switch_pid, switch_start = record.get("switch_pid"), record.get("switch_start")
    if switch_pid and switch_pid != me and netns.alive(switch_pid, switch_start):
        victims.append(switch_pid)
    if grace > 0 and victims:
        netns.kill(victims, signal.SIGTERM)
        victims = netns.wait_gone(victims, grace)
    netns.kill(victims, signal.SIGKILL)
    netns.wait_gone(victims, 5.0)
    netns.kill_all_in(inodes, exclude=(me,))  # and whatever was being forked meanwhile
    for name in names:
        netns.remove(name)
    shutil.rmtree(lab_dir(lab_id), ignore_errors=True)
    try:
        RUN_DIR.rmdir()  # only if no other lab has a record
    except OSError:
        pass


def switch_alive(record: dict[str, Any] | None) -> bool:
    """Whether the lab's switch runs: it removes its own lab when its owner dies, and exits after that."""
    record = record or {}
    pid = record.get("switch_pid")
    return pid is not None and netns.alive(int(pid), record.get("switch_start"))


def reap(only: str | None = None, include_live: bool = False, leave_to_switch: bool = False) -> list[str]:
    """Remove the labs whose owner process is gone (or lab ``only``; with ``include_live`` even if
    its owner runs). ``leave_to_switch``: not a lab whose switch still runs (it is removing that lab
    itself; a second reaper would kill it halfway and race it). Returns the ids removed."""
    removed = []
    for lab_id in sorted(known_labs()):
        if only is not None and lab_id != only:
            continue
        record = read_record(lab_id)
        if not include_live and owner_alive(lab_id, record):
            continue
        if leave_to_switch and switch_alive(record):
            continue
        destroy(lab_id, record)
        removed.append(lab_id)
    return removed
