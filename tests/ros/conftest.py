"""Integration tests with real node processes over real DDS (Fast DDS from the PyPI wheels).

Each test gets its own ROS_DOMAIN_ID and discovery stays on localhost.
"""
import itertools
import os

import pytest

rclpy = pytest.importorskip("rclpy", reason="the ROS tests need the [ros] extra (make test installs it)")

_domains = itertools.count()


@pytest.fixture
def domain_id():
    """A fresh domain per test: 120..219, offset by the pid so parallel runs do not meet."""
    return 120 + (os.getpid() * 13 + next(_domains)) % 100


@pytest.fixture(autouse=True)
def _ros_home(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if not os.environ.get("HOME"):
        monkeypatch.setenv("HOME", str(tmp_path))


def _mapped_files() -> set[str]:
    """Every file some live process has mapped or open (so a file in use by anyone is never removed)."""
    used: set[str] = set()
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/maps") as f:
                used.update(line.split(None, 5)[5].strip() for line in f if len(line.split(None, 5)) == 6)
            used.update(os.path.realpath(f"/proc/{pid}/fd/{fd}") for fd in os.listdir(f"/proc/{pid}/fd"))
        except OSError:
            continue
    return used


@pytest.fixture
def shm_guard():
    """SIGKILL leaves Fast DDS shared-memory files in /dev/shm: remove those the test created that no live
    process uses any more."""
    shm = "/dev/shm"
    before = set(os.listdir(shm)) if os.path.isdir(shm) else set()
    yield
    if not os.path.isdir(shm):
        return
    used = _mapped_files()
    for name in set(os.listdir(shm)) - before:
        path = os.path.join(shm, name)
        if name.startswith(("fastrtps_", "fastdds_", "sem.fastrtps_", "sem.fastdds_")) and path not in used:
            try:
                os.remove(path)
            except OSError:
                pass
