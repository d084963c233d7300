"""What a graph and the test session remove from /dev/shm (pbetc_ros.shm): only files their own processes were
seen to use and nobody uses any more. The fake files here have port numbers above 65535, which no participant
can have, salted by this process's id so that two runs of these tests on one machine do not share them."""
import os
import sys

import pytest

from pbetc_ros.shm import SHM, dds_shm_files

pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm on this machine")
_BASE = 100_000 + 20 * os.getpid()


def port(k):
    """The name of this process's fake port segment number ``k`` (0..19)."""
    return f"fastrtps_port{_BASE + k}"


@pytest.fixture
def shm_names():
    made = []

    def make(name, keep_open=False):
        path = SHM / name
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
        except FileExistsError:  # left by an earlier run that had this process id (a live one cannot)
            path.unlink()
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
        made.append((path, fd if keep_open else None))
        if not keep_open:
            os.close(fd)
        return name

    yield make
    for path, fd in made:
        if fd is not None:
            os.close(fd)
        path.unlink(missing_ok=True)


def test_a_port_of_the_graph_goes_with_its_lock_and_semaphore_but_nothing_else(shm_names, tmp_path):
    from pbetc_ros.launch import Graph

    graph = Graph(tmp_path, domain_id=0)
    ours = [shm_names(n) for n in (port(4), f"{port(4)}_el", f"sem.{port(4)}_mutex")]
    other = [shm_names(n) for n in (port(5), f"sem.{port(5)}_mutex")]
    graph.note_shm_users(set())  # nothing mapped: the graph knows only what it is told
    with open(SHM / ours[0]):  # as if a node had mapped the segment when it was noted
        graph.note_shm_users({os.getpid()})
    assert sorted(graph.remove_stale_shm()) == sorted(ours)
    assert all((SHM / n).exists() for n in other)


def test_a_name_the_graph_saw_that_now_names_another_file_is_not_the_graph_s(shm_names, tmp_path):
    """Fast DDS reuses its names machine-wide (fastrtps_port<N>): a port file the graph's node used, gone and made
    again by another job, is that job's, and so are its lock and semaphore."""
    from pbetc_ros.launch import Graph

    graph = Graph(tmp_path, domain_id=0)
    name = shm_names(port(9))
    with open(SHM / name):
        graph.note_shm_users({os.getpid()})
    (SHM / name).unlink()
    theirs = [shm_names(n) for n in (name, f"{name}_el", f"sem.{name}_mutex")]  # another file of that name
    assert graph.remove_stale_shm() == []
    assert all((SHM / n).exists() for n in theirs)


@pytest.mark.skipif(os.geteuid() != 0 or not __import__("shutil").which("unshare"),
                    reason="needs root and unshare for a private /dev/shm")
def test_a_file_of_the_same_name_in_a_private_dev_shm_is_another_file(shm_names):
    """A lab host's node has its own /dev/shm, where Fast DDS names its files as on the machine's (every
    participant's first port is fastrtps_port7000): its files neither keep the machine's file of that name
    in use nor count as the machine's."""
    import subprocess

    from pbetc_ros.shm import shm_files_of, stale_dds_shm

    before = dds_shm_files()
    name = shm_names(port(6))  # on the machine, used by nobody
    script = f"mount -t tmpfs pbetc-test /dev/shm && exec 3>/dev/shm/{name} && echo ready && exec sleep 60"
    holder = subprocess.Popen(["unshare", "--mount", "--propagation", "private", "sh", "-c", script],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert holder.stdout.readline().strip() == b"ready", holder.stderr.read().decode()
        assert os.path.realpath(f"/proc/{holder.pid}/fd/3") == str(SHM / name)  # the same path, by name
        assert name in stale_dds_shm(before)
        assert name not in shm_files_of({holder.pid})
        with open(SHM / name):  # the machine's file in use: not stale, and this process's
            assert name not in stale_dds_shm(before) and name in shm_files_of({os.getpid()})
    finally:
        holder.kill()
        holder.wait()


def test_a_port_semaphore_is_in_use_while_its_port_segment_is(shm_names):
    """A live participant keeps its port segment mapped but its semaphore open only while it opens the port:
    the semaphore is not stale (a cleanup beside a running loop must not take it) until the segment is."""
    from pbetc_ros.shm import stale_dds_shm

    before = dds_shm_files()
    segment, mutex = shm_names(port(7)), shm_names(f"sem.{port(7)}_mutex")
    fd = os.open(SHM / segment, os.O_RDONLY)  # the participant that owns the port
    try:
        assert stale_dds_shm(before) & {segment, mutex} == set()
    finally:
        os.close(fd)
    assert stale_dds_shm(before) & {segment, mutex} == {segment, mutex}  # the participant is gone


def test_a_killed_node_s_files_go_and_another_process_s_unused_files_stay(shm_names, tmp_path, domain_id):
    """A node killed by a signal cannot say which files are its own: the graph removes those it saw the node
    use (sampled as it ran, by identity) with their locks, and leaves an unused file of another process made
    meanwhile. Judged by inode: a file of the same name made later (another test's participant, or a lock a
    liveness check opens again: Fast DDS's RobustExclusiveLock::is_locked creates it) is not the node's."""
    import signal
    import time

    from pbetc_ros.launch import Graph
    from pbetc_ros.shm import shm_files_of, stale_dds_shm, with_port_companions

    def inodes(names):
        out = {}
        for n in names:
            try:
                out[n] = (SHM / n).stat().st_ino
            except OSError:
                pass
        return out

    def segment_of_its_own(names):  # the participant's segment fastrtps_<hex> comes after its first port's
        return any(not n.startswith("fastrtps_port") and not n.endswith("_el") for n in names)

    before = dds_shm_files()
    graph = Graph(tmp_path, domain_id=domain_id)
    try:
        node = graph.start("monitor")
        deadline = time.monotonic() + 60
        own: set[str] = set()
        # up, and its files seen by the graph's sampler, by identity: a node replaces its first participant's
        # files (the same port names) within about 50 ms of making them
        while not segment_of_its_own(own) or graph.shm.ours(own) != own:
            assert node.alive(), node.output()
            assert time.monotonic() < deadline, f"the graph never noted the monitor's files {sorted(own)}"
            own = shm_files_of({node.proc.pid}) & (dds_shm_files() - before)
            time.sleep(0.05)
        other = {shm_names(port(8)), shm_names(f"sem.{port(8)}_mutex")}
        node.proc.send_signal(signal.SIGKILL)
        node.proc.wait(10)
        left_by_it = inodes(stale_dds_shm(before) & with_port_companions(own))
        assert left_by_it, "the killed monitor left nothing: nothing to test"
    finally:
        codes = graph.stop()
    assert codes == {"monitor": -signal.SIGKILL}

    def still_there():
        return {n for n, ino in inodes(left_by_it).items() if ino == left_by_it[n]}

    assert still_there() < set(left_by_it), "the stop removed none of the killed monitor's files"
    # a file another participant had open at that moment (Fast DDS opens others' files to find dead ones; CI
    # runs tests side by side) is left: removed when the graph is asked again once nobody uses it
    deadline = time.monotonic() + 30
    while still_there():
        assert time.monotonic() < deadline, f"the killed monitor's files are left: {sorted(still_there())}"
        time.sleep(0.2)
        graph.remove_stale_shm()
    assert all((SHM / n).exists() for n in other)  # unused too, and made while the graph ran, but not its own


def test_a_record_of_a_process_tree_removes_a_killed_child_s_files_and_leaves_what_it_did_not_see(shm_names):
    """The test session's own record (tests/conftest.py): a killed child's segment and the lock beside it when it
    was seen go; a file nobody here used stays, and so do a lock and a semaphore made under the name of a
    segment the record saw once it is gone (another job's port of that number)."""
    import subprocess
    import time

    from pbetc_ros.shm import ShmRecord, process_tree

    before = dds_shm_files()
    record = ShmRecord(lambda: process_tree({os.getpid()}), sample_s=0.05)
    theirs = shm_names(port(11))  # as another job's, never used here
    gone = shm_names(port(12))
    with open(SHM / gone):
        record.note_users({os.getpid()})
    (SHM / gone).unlink()
    later = [shm_names(f"{gone}_el"), shm_names(f"sem.{gone}_mutex")]  # made after the segment went
    child_file, child_lock = shm_names(port(13)), shm_names(f"{port(13)}_el")
    child = subprocess.Popen([sys.executable, "-c", f"import time; f = open('/dev/shm/{child_file}'); "
                              "print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE)
    record.start()
    try:
        assert child.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 30
        while not {child_file, child_lock} <= record.seen():
            assert time.monotonic() < deadline, f"the record did not see the child's files within 30 s: {record.seen()}"
            time.sleep(0.05)
    finally:
        record.stop()
        child.kill()
        child.wait()
    assert record.ours({child_file, theirs, *later}) == {child_file}
    assert sorted(record.remove_stale(before)) == sorted([child_file, child_lock])
    assert all((SHM / n).exists() for n in [theirs, *later])
    assert record.sample_errors == []


def test_a_file_made_again_under_a_name_that_was_there_before_is_new(shm_names):
    """Fast DDS makes a dead owner's port again under its name: a node's file of a name that was there when the
    record began is still the node's, and goes when stale."""
    from pbetc_ros.shm import ShmRecord

    name = shm_names(port(16))  # an earlier job's leftover
    record = ShmRecord(lambda: set())
    (SHM / name).unlink()
    shm_names(port(16))  # made again by one of the record's processes
    with open(SHM / name):
        record.note_users({os.getpid()})
    assert record.remove_stale() == [name]


def test_shm_ids_of_a_process_with_a_file_name_that_is_not_utf8(tmp_path):
    """Any path can be open in a process the record watches: the sampler must not stop at one."""
    from pbetc_ros.shm import shm_ids_of

    fd = os.open(os.fsencode(tmp_path) + b"/x\xff", os.O_CREAT | os.O_RDWR, 0o600)
    try:
        assert isinstance(shm_ids_of({os.getpid()}), dict)
    finally:
        os.close(fd)


_INNER = '''
import os, subprocess, sys, time
from pbetc_ros.shm import SHM

NAMES = os.environ["PBETC_TEST_SHM_NAMES"].split(",")


def test_a_child_makes_a_file_and_is_killed(shm_of_this_session):
    os.close(os.open(SHM / NAMES[1], os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600))  # never open at a sample
    child = subprocess.Popen([sys.executable, "-c", f"import time; f = open('/dev/shm/{NAMES[0]}', 'x'); "
                              "print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE)
    try:
        assert child.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 30
        while NAMES[0] not in shm_of_this_session.seen():
            assert time.monotonic() < deadline, "not seen"
            time.sleep(0.05)
    finally:
        child.kill()
        child.wait()


def test_the_next_test_finds_it_removed_and_the_unused_file_kept():
    assert not (SHM / NAMES[0]).exists()
    assert (SHM / NAMES[1]).exists()


CHILD = []


def test_a_child_that_outlives_its_test(shm_of_this_session):
    CHILD.append(subprocess.Popen([sys.executable, "-c", f"import time; f = open('/dev/shm/{NAMES[2]}', 'x'); "
                                   "print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE))
    assert CHILD[0].stdout.readline().strip() == b"ready"
    deadline = time.monotonic() + 30
    while NAMES[2] not in shm_of_this_session.seen():
        assert time.monotonic() < deadline, "not seen"
        time.sleep(0.05)


def test_kills_it():
    assert (SHM / NAMES[2]).exists()  # in use at the last teardown: kept
    CHILD[0].kill()
    CHILD[0].wait()


def test_finds_its_file_removed_after_the_test_that_killed_it():
    assert not (SHM / NAMES[2]).exists()
'''


def test_the_test_session_removes_after_a_test_what_its_killed_child_used_and_nothing_else(tmp_path):
    """tests/conftest.py's own clean-up, in a pytest session of its own (the conftest loaded as a plugin): after a
    test, the file its killed child used is gone, and so is one of a child that outlived the test that started
    it, after the test that killed it; a file made meanwhile that no process of the session used (another
    job's) stays, at the end of the session too."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    used, unused, outlives = port(14), port(15), port(17)  # all made in the inner session
    (tmp_path / "test_inner.py").write_text(_INNER)
    env = {**os.environ, "PBETC_TEST_SHM_NAMES": f"{used},{unused},{outlives}"}
    try:
        proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
                               "-p", "no:xdist", "-p", "tests.conftest", "--rootdir", str(tmp_path),
                               str(tmp_path / "test_inner.py")], cwd=root, env=env, capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert "5 passed" in proc.stdout, proc.stdout
        assert not (SHM / used).exists() and (SHM / unused).exists()
    finally:
        for name in (used, unused, outlives):
            (SHM / name).unlink(missing_ok=True)
