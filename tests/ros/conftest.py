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


