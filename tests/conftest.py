import pytest

from pbetc_core import load_config

# what a SIGKILLed process leaves in /dev/shm: Fast DDS segments and semaphores, multiprocessing semaphores
_SHM_PREFIXES = ("fastrtps_", "fastdds_", "sem.fastrtps_", "sem.fastdds_", "sem.mp-")


@pytest.fixture(autouse=True, scope="session")
def no_shm_left():
    """Tests kill processes on purpose (SIGKILL of nodes, of a sweep's client and its pool): at the end of
    the session remove what they left in /dev/shm that no other live process uses (this process maps the
    segments of killed peers its own DDS participants talked to, and is about to exit)."""
    try:
        from pbetc_ros.launch import dds_shm_files, remove_stale_dds_shm
    except ImportError:  # without the ROS extra nothing here starts DDS
        yield
        return
    import os

    before = dds_shm_files(_SHM_PREFIXES)
    yield
    remove_stale_dds_shm(before, _SHM_PREFIXES, ignore_pids=frozenset({os.getpid()}))


@pytest.fixture(scope="session")
def paper_config():
    return load_config(None)


@pytest.fixture(scope="session")
def paper_plant(paper_config):
    return paper_config.plant()
