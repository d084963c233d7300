"""Integration tests with real node processes over real DDS (Fast DDS from the PyPI wheels).

Each test gets its own ROS_DOMAIN_ID and discovery stays on localhost.
"""
import itertools
import os

import pytest

rclpy = pytest.importorskip("rclpy", reason="the ROS tests need the [ros] extra (make test installs it)")

from pbetc_ros.launch import dds_shm_files, remove_stale_dds_shm  # noqa: E402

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


@pytest.fixture
def shm_guard():
    """SIGKILL leaves Fast DDS shared-memory files in /dev/shm: remove those the test created that no live
    process uses any more."""
    before = dds_shm_files()
    yield
    remove_stale_dds_shm(before)
