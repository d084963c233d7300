"""What a graph removes from /dev/shm: only files nobody uses, and after clean exits only orphaned port
semaphores (pbetc_ros.launch). Port numbers above 65535 cannot be a real participant's."""
import os
import sys

import pytest

from pbetc_ros.shm import SHM, dds_shm_files, orphan_port_mutexes

pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm on this machine")


@pytest.fixture
def shm_names():
    made = []

    def make(name, keep_open=False):
        path = SHM / name
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
        made.append((path, fd if keep_open else None))
        if not keep_open:
            os.close(fd)
        return name

    yield make
    for path, fd in made:
        if fd is not None:
            os.close(fd)
        path.unlink(missing_ok=True)


def test_only_a_semaphore_whose_port_segment_is_gone_and_that_nobody_uses_is_an_orphan(shm_names):
    before = dds_shm_files()
    orphan = shm_names("sem.fastrtps_port99901_mutex")
    with_segment = shm_names("sem.fastrtps_port99902_mutex")
    shm_names("fastrtps_port99902")
    in_use = shm_names("sem.fastrtps_port99903_mutex", keep_open=True)
    found = orphan_port_mutexes(before)
    assert orphan in found
    assert with_segment not in found and "fastrtps_port99902" not in found and in_use not in found
    assert orphan_port_mutexes(before | {orphan}) & {orphan} == set()  # older than the graph: not ours


def test_a_port_of_the_graph_goes_with_its_lock_and_semaphore_but_nothing_else(shm_names, tmp_path):
    from pbetc_ros.launch import Graph

    graph = Graph(tmp_path, domain_id=0)
    ours = [shm_names(n) for n in ("fastrtps_port99904", "fastrtps_port99904_el", "sem.fastrtps_port99904_mutex")]
    other = [shm_names(n) for n in ("fastrtps_port99905", "sem.fastrtps_port99905_mutex")]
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
    name = shm_names("fastrtps_port99909")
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
    name = shm_names("fastrtps_port99906")  # on the machine, used by nobody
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
    segment, mutex = shm_names("fastrtps_port99907"), shm_names("sem.fastrtps_port99907_mutex")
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
        while not segment_of_its_own(own) or not own <= graph.shm_seen():  # up, and seen by the graph's sampler
            assert node.alive(), node.output()
            assert time.monotonic() < deadline, f"the graph never noted the monitor's files {sorted(own)}"
            own = shm_files_of({node.proc.pid}) & (dds_shm_files() - before)
            time.sleep(0.05)
        other = {shm_names("fastrtps_port99908"), shm_names("sem.fastrtps_port99908_mutex")}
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


def test_a_record_of_a_process_tree_removes_a_killed_child_s_file_and_leaves_one_nobody_used(shm_names):
    """The test session's own record (tests/conftest.py): the files of this process's children, seen while
    they ran; a file nobody here was seen to use stays, and so does one last seen before ``since``."""
    import subprocess
    import time

    from pbetc_ros.shm import ShmRecord, process_tree

    before = dds_shm_files()
    record = ShmRecord(lambda: process_tree({os.getpid()}), sample_s=0.05)
    theirs = shm_names("fastrtps_port99911")  # as another job's, never used here
    old = shm_names("fastrtps_port99912")
    with open(SHM / old):
        record.note_users({os.getpid()})
    since = time.monotonic()
    child_file = "fastrtps_port99913"
    shm_names(child_file)  # removed at the end if the record did not
    child = subprocess.Popen([sys.executable, "-c", f"import time; f = open('/dev/shm/{child_file}'); "
                              "print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE)
    record.start()
    try:
        assert child.stdout.readline().strip() == b"ready"
        deadline = time.monotonic() + 30
        while child_file not in record.seen():
            assert time.monotonic() < deadline, "the record did not see the child's file within 30 s"
            time.sleep(0.05)
    finally:
        record.stop()
        child.kill()
        child.wait()
    removed = record.remove_stale(before, since)
    assert child_file in removed and not (SHM / child_file).exists()
    assert (SHM / theirs).exists() and (SHM / old).exists() and old not in removed
    assert old in record.remove_stale(before)  # without ``since`` it counts
