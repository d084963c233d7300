"""Shared fixtures, and the test tiers: every test is ``unit``, ``ros`` or ``lab`` by where it lives.

* ``unit``: no DDS and no namespaces (tests/core, tests/msg_schemas, tests/*.py, the netlab tests that need no lab);
* ``ros``: real node processes over DDS (tests/ros, tests/lab);
* ``lab``: the network lab, root and namespaces (tests/lab, the netlab tests using the ``lab_ok`` fixture);
* ``slow`` is marked by hand, with its reason, on tests over about a second each (paper horizons, the
  independent reference, pbetc in a subprocess, Table 1 over 500 s) and can go with any of them.

``make test-fast`` runs ``-m "unit and not slow"`` for edit loops; ``make test`` (CI) runs everything.
"""
from pathlib import Path

import pytest

from pbetc_core import load_config

_TESTS = Path(__file__).resolve().parent
_TIERS = {"ros": ("ros",), "lab": ("ros", "lab")}
"""Directory under tests/ -> its markers; any other directory (and tests/ itself) is ``unit``."""


def pytest_configure(config):
    """Ctrl-C and hang-up as on a terminal: a run started in the background of a script (``make test &``, under
    nohup or a job runner) inherits SIGINT (and SIGHUP) ignored, and so would every process the tests start, while
    the tests of Ctrl-C, SIGHUP and teardown send them and wait for what they do."""
    import signal

    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGHUP) == signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)


def pytest_collection_modifyitems(config, items):
    for item in items:
        try:
            area = Path(item.path).resolve().relative_to(_TESTS).parts[0]
        except ValueError:  # a test outside tests/ (given by path): no tier
            continue
        tiers = _TIERS.get(area, ())
        if "lab_ok" in getattr(item, "fixturenames", ()):
            tiers = (*tiers, "lab")
        for name in tiers or ("unit",):
            item.add_marker(name)
        # pytest-xdist (make test, --dist loadgroup): the tests of a file with a module fixture on one worker
        # (it runs once); every other test goes to whichever worker is free (lab tests check only labs their
        # own process tree owns, tests/lab/conftest.py)
        if _uses_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(str(Path(item.path).relative_to(_TESTS))))
    # the longest files first (lab, ROS, with a slow test, the rest; a file stays in one piece, so its module
    # fixtures run once), so that the last tests a worker takes are short ones (make test passes
    # --no-loadscope-reorder to keep this order)
    rank: dict[Path, int] = {}
    for item in items:
        rank[item.path] = min(rank.get(item.path, 3), _cost_rank(item))
    items.sort(key=lambda item: rank[item.path])


def _uses_module_fixture(item):
    defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
    return any(d.scope in ("module", "package", "class") for ds in defs.values() for d in ds)


def _cost_rank(item):
    names = {m.name for m in item.iter_markers()}
    return 0 if "lab" in names else 1 if "ros" in names else 2 if "slow" in names else 3


# what a SIGKILLed process leaves in /dev/shm: Fast DDS segments and semaphores, multiprocessing semaphores
_SHM_PREFIXES = ("fastrtps_", "fastdds_", "sem.fastrtps_", "sem.fastdds_", "sem.mp-")


@pytest.fixture(autouse=True, scope="session")
def shm_of_this_session():
    """The /dev/shm files this test process and its descendants are seen to map or hold open (by identity,
    twice a second: :class:`pbetc_ros.shm.ShmRecord`). Tests kill processes on purpose (SIGKILL of nodes, of a
    sweep's client and its pool); the clean-ups below remove what those left, and only that: another job's
    files on the machine are not the session's, even unused ones. At the end of the session it removes those
    of the files it saw that are left and that no other live process uses (this process maps the segments of
    killed peers its own DDS participants talked to, and is about to exit)."""
    import os

    from pbetc_ros.shm import ShmRecord, process_tree

    me = os.getpid()
    record = ShmRecord(lambda: process_tree({me}), prefixes=_SHM_PREFIXES)
    record.start()
    yield record
    record.stop()
    record.remove_stale(ignore_pids=frozenset({me}))
    if record.sample_errors:
        import warnings

        warnings.warn(f"the /dev/shm record lost samples: {record.sample_errors}", stacklevel=1)


@pytest.fixture(autouse=True)
def no_stale_dds_files_after_a_test(shm_of_this_session):
    """After each test, the session's files (made during it, or earlier and in use until now) that no live
    process uses any more: Fast DDS numbers its port files machine-wide, so a later test's participant would be
    given a killed node's port, and a reader on such a port can hear nothing (eProsima/Fast-DDS#5053: matched,
    yet no sample arrives). A file of a process killed within half a second of making it is not known as the
    session's and stays."""
    record = shm_of_this_session
    before = record.baseline()
    yield
    record.remove_stale(before)


@pytest.fixture(scope="session")
def paper_config():
    return load_config(None)


@pytest.fixture(scope="session")
def paper_plant(paper_config):
    return paper_config.plant()
