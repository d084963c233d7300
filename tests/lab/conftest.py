"""The closed loop across emulated hosts: real node processes in the network lab's namespaces, real
DDS over the lab's TUN links and the impairing switch.

Tests skip with the lab's own one-line reason without root (or namespaces, TUN, nsenter, pyroute2).
Run them under the shared lock: ``flock /tmp/pbetc-heavy.lock python -m pytest tests/lab``.
``no_leftovers`` checks after a test that nothing of it is left: no lab namespace of the test's
own (a lab owned by the test's process or one of its children: lab ids begin with the owner's pid, so
lab tests can run beside each other on pytest-xdist workers), no process inside or holding one of its
namespaces, no process whose command line names the test's folder, and no /dev/shm file that the
test's processes used and no live process uses any more.
"""
import os
from pathlib import Path

import pytest

from tests.domains import fresh_domain

pytest.importorskip("rclpy", reason="the lab loop tests need the [ros] extra")
pytest.importorskip("pyroute2", reason="the network lab needs pyroute2 (the ros extra)")



@pytest.fixture(scope="session")
def lab_reason():
    from netlab.hosts import unavailable_reason

    return unavailable_reason(probe=True)


@pytest.fixture
def domain_id():
    return fresh_domain()


def _shm():
    return set(os.listdir("/dev/shm")) if os.path.isdir("/dev/shm") else set()


def processes_naming(text):
    """Pids of live processes whose command line contains ``text``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            found.append(int(entry))
    return found


def descends_from_this_process(pid):
    """Whether ``pid`` is this process or a live descendant of it."""
    me = os.getpid()
    while pid > 1:
        if pid == me:
            return True
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            return False
    return False


class Tracker:
    """The test's own lab namespaces seen during it (their inodes), to check later that nothing holds them."""

    def __init__(self, folder=None):
        from netlab import netns

        self.folder = folder
        self.netns = netns
        self.before = set(netns.listed("netlab-"))
        self.seen = set()  # the test's own namespaces seen by note()
        self.inodes = set()
        self.shm = set()  # /dev/shm files the test's own processes used

    def mine(self):
        """Namespaces that appeared since the test began and belong to a lab its process (tree) owns, or that
        note() saw as such while their owner lived."""
        from netlab.reaper import lab_of_namespace

        def owned(name):
            lab = lab_of_namespace(name)
            return lab is not None and descends_from_this_process(int(lab.split("-")[0]))

        return {n for n in set(self.netns.listed("netlab-")) - self.before if n in self.seen or owned(n)}

    def note(self):
        """The test's namespaces now, and the /dev/shm files the processes in them (or naming ``folder``) use."""
        for name in self.mine():
            self.seen.add(name)
            try:
                self.inodes.add(self.netns.inode(name))
            except OSError:
                pass
        named = processes_naming(str(self.folder)) if self.folder is not None else []
        from pbetc_ros.shm import shm_files_of

        self.shm |= shm_files_of(set(self.netns.pids_in(self.inodes)) | set(named))

    def _ours(self, pid, folder):
        from netlab.reaper import lab_of_namespace

        marks = [str(folder).encode()] + [lab.encode() for lab in {lab_of_namespace(n) for n in self.seen} if lab]
        for what in ("cmdline", "environ"):
            try:
                text = Path(f"/proc/{pid}/{what}").read_bytes()
            except OSError:
                continue
            if any(m in text for m in marks):
                return True
        return descends_from_this_process(pid)

    def leftovers(self, folder):
        out = []
        names = sorted(self.mine())
        if names:
            out.append(f"namespaces {names}")
        # a freed namespace's inode number can be reused by another worker's lab at once: a holder is the test's
        # if its command line or environment names the test's folder or lab, or it descends from the test
        holders = [pid for pid in (self.netns.holders(self.inodes) if self.inodes else []) if self._ours(pid, folder)]
        if holders:
            out.append(f"processes in or holding the lab's namespaces: {holders}")
        named = processes_naming(str(folder))
        if named:
            out.append(f"processes naming {folder}: {named}")
        return out


@pytest.fixture
def no_leftovers(lab_reason, tmp_path, monkeypatch):
    if lab_reason:
        pytest.skip(lab_reason)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    if not os.environ.get("HOME"):
        monkeypatch.setenv("HOME", str(tmp_path))
    shm = _shm()
    tracker = Tracker(tmp_path)
    yield tracker
    left = tracker.leftovers(tmp_path)
    from pbetc_ros.shm import stale_dds_shm

    # files the test's own processes used that are still there and used by no live process (another job's files
    # on the machine are not the test's)
    new_shm = sorted(set(stale_dds_shm(shm, ("fastrtps", "fast_datasharing", "sem.fastrtps"))) & tracker.shm)
    if new_shm:
        left.append(f"/dev/shm files {new_shm}")
    assert not left, "left behind: " + "; ".join(left)
