"""Network-lab tests: real namespaces, real kernel UDP sockets, real switch process.

Tests that need a lab use the ``lab_ok`` fixture: it skips with the lab's own one-line reason
(no root, no network namespaces, no TUN, no nsenter) and afterwards checks that nothing of a
lab owned by this process is left (namespaces, records).
"""
import os

import pytest


@pytest.fixture(scope="session")
def lab_reason():
    try:
        from netlab.hosts import unavailable_reason
    except ImportError as e:  # pyroute2 missing
        return f"the network lab needs pyroute2: {e}"
    return unavailable_reason(probe=True)


@pytest.fixture
def lab_ok(lab_reason):
    if lab_reason:
        pytest.skip(lab_reason)
    yield
    from netlab import netns
    from netlab.reaper import RUN_DIR

    mine = f"netlab-{os.getpid()}-"
    assert netns.listed(mine) == [], "a test left lab namespaces behind"
    left = [p.name for p in RUN_DIR.glob(f"{os.getpid()}-*")] if RUN_DIR.is_dir() else []
    assert left == [], f"a test left lab records behind: {left}"
