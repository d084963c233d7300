"""Lab set-up and tear-down on real namespaces: host configuration, and nothing left behind on
any exit path (normal end, exception, failed start, SIGINT/SIGTERM/SIGKILL of the owner).

"Nothing left" means: no namespace named after the lab, no record directory, no process inside
or holding one of the lab's namespaces (so the namespaces and their TUN devices are freed by the
kernel), and neither the switch nor any process started in the hosts alive.
"""
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("pyroute2", reason="the network lab needs pyroute2 (the ros extra)")

from netlab import Lab, LabError, NetworkSpec, SpecError, netns  # noqa: E402
from netlab.probe import Receiver, send  # noqa: E402
from netlab.reaper import RUN_DIR, reap  # noqa: E402

pytestmark = pytest.mark.usefixtures("lab_ok")
HOSTS = ["plant", "controller", "monitor"]
SLEEP = [sys.executable, "-c", "import time; time.sleep(120)"]
OWNER = Path(__file__).with_name("lab_owner.py")


_PINS: list[int] = []  # this test's open namespace files (see pin)


@pytest.fixture(autouse=True)
def _unpin():
    yield
    while _PINS:
        os.close(_PINS.pop())


def pin(names):
    """Open the namespaces still named ``names`` until the test ends; returns their inodes. A freed namespace's
    inode number goes to the next namespace made on the machine at once (another worker's lab): held open, the
    lab's namespaces outlive its teardown, so a process found in them later is the lab's."""
    inodes = []
    for name in names:
        try:
            fd = os.open(netns.path(name), os.O_RDONLY)
        except OSError:  # already removed: it may be freed, its number another's, so it is not checked
            continue
        _PINS.append(fd)
        inodes.append(os.fstat(fd).st_ino)
    return inodes


def held_besides_pins(inodes):
    """Processes in or holding one of ``inodes``, this one only for a file other than its pins."""
    me = os.getpid()
    found = [p for p in netns.holders(inodes) if p != me]
    wanted = {f"net:[{i}]" for i in inodes}
    for fd in os.listdir("/proc/self/fd"):
        try:
            if int(fd) not in _PINS and os.readlink(f"/proc/self/fd/{fd}") in wanted:
                found.append(me)
                break
        except OSError:
            continue
    return sorted(found)


def describe(lab, kids=()):
    return {"lab_id": lab.lab_id, "inodes": lab.netns_inodes(), "switch_pid": lab.switch_pid,
            "children": [k.pid for k in kids], "pinned": pin(map(lab.netns, lab.hosts))}


def leftovers(info):
    out = []
    names = netns.listed(f"netlab-{info['lab_id']}-")
    if names:
        out.append(f"namespaces {names}")
    if (RUN_DIR / info["lab_id"]).exists():
        out.append("record directory")
    holders = held_besides_pins(info["pinned"])
    if holders:
        out.append(f"processes in or holding the namespaces: {holders}")
    alive = [p for p in [info["switch_pid"], *info["children"]] if p and netns.alive(p)]
    if alive:
        out.append(f"processes alive: {alive}")
    return out


def start_owner(mode):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(OWNER.parents[2]), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, str(OWNER), mode], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, start_new_session=True)
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        pytest.fail(f"lab owner ({mode}) did not start: {proc.communicate(timeout=10)[1].decode()[-800:]}")
    info = json.loads(line)
    info["pinned"] = pin(netns.listed(f"netlab-{info['lab_id']}-"))
    if mode == "wait":  # (the other modes are already tearing down)
        assert len(netns.listed(f"netlab-{info['lab_id']}-")) == 3
        assert netns.alive(info["switch_pid"]) and all(netns.alive(p) for p in info["children"])
    return proc, info


def test_hosts_have_mtu_1500_no_default_route_and_traffic_crosses_the_switch():
    from pyroute2 import IPRoute

    with Lab(HOSTS) as lab:
        assert len({lab.address(h) for h in HOSTS}) == 3
        for h in HOSTS:
            assert lab.address(h).startswith("198.18.") or lab.address(h).startswith("198.19.")
            with IPRoute(netns=lab.netns(h)) as ipr:
                mtus = {link.get("ifname"): link.get("mtu") for link in ipr.get_links()}
                assert mtus == {"lo": 1500, "lab0": 1500}, mtus
                for family in (socket.AF_INET, socket.AF_INET6):
                    defaults = [r for r in ipr.get_routes(family=family, table=0) if r["dst_len"] == 0
                                and r.get("table") != 255]
                    assert defaults == [], f"{h} has a default route: {defaults}"
                main = [(r.get("dst"), r["dst_len"]) for r in ipr.get_routes(family=socket.AF_INET, table=254)]
                assert main == [("198.18.0.0", 15)], main
        with Receiver(lab, "controller", 9000) as rx:
            sent = send(lab, "plant", (lab.address("controller"), 9000), count=200, rate=1000, size=1760)
            link = lab.drain()["links"]["plant>controller"]
            got = rx.stop(link["delivered"]["udp"])
        assert sent["sent"] == 200 and len(got.seq) == 200
        assert link["offered"]["udp"] == link["delivered"]["udp"] == 200
        assert link["offered"]["fragments"] == 400  # 1760 bytes at MTU 1500: two fragments each
        others = {k: v for k, v in lab.stats()["links"].items() if k != "plant>controller"}
        assert all(v["offered"]["udp"] == 0 for v in others.values()), others
        info = describe(lab)
    assert lab.final_stats["links"]["plant>controller"]["delivered"]["udp"] == 200
    assert leftovers(info) == []


def test_each_host_has_its_own_dev_shm_and_it_goes_with_the_lab(tmp_path):
    """A file a program puts in /dev/shm is seen by the other programs of its host only (not by another host,
    nor by the machine), in the directory the program was started from; the lab's end takes it along."""
    name = f"netlab-test-{os.getpid()}"
    write = ["sh", "-c", f"pwd > where.txt && echo x > /dev/shm/{name}"]
    look = ["sh", "-c", f"test -e /dev/shm/{name}"]
    with Lab(HOSTS) as lab:
        assert subprocess.run(lab.command("plant", write), cwd=tmp_path, timeout=30).returncode == 0
        assert (tmp_path / "where.txt").read_text().strip() == str(tmp_path)
        assert lab.popen("plant", look).wait(timeout=30) == 0, "not seen by another program of the host"
        assert lab.popen("controller", look).wait(timeout=30) == 1, "seen by another host"
        assert not Path("/dev/shm", name).exists(), "written to the machine's /dev/shm"
        info = describe(lab)
    assert leftovers(info) == []
    with Lab(HOSTS) as lab:
        assert lab.popen("plant", look).wait(timeout=30) == 1, "outlived its lab"


def test_normal_end_and_exception_leave_nothing():
    with Lab(HOSTS) as lab:
        kids = [lab.popen(h, SLEEP) for h in HOSTS]
        kids.append(lab.popen("plant", ["sh", "-c", "sleep 120 & wait"]))
        info = describe(lab, kids)
        assert netns.pids_in(info["inodes"])
    assert leftovers(info) == []
    assert all(k.returncode is not None for k in kids)

    with pytest.raises(RuntimeError, match="boom"):
        with Lab(HOSTS) as lab:
            kids = [lab.popen(h, SLEEP) for h in HOSTS]
            info = describe(lab, kids)
            raise RuntimeError("boom")
    assert leftovers(info) == []


def test_process_that_fails_to_start_leaves_nothing():
    with pytest.raises(FileNotFoundError, match="no-such-program"):
        with Lab(HOSTS) as lab:
            kids = [lab.popen("plant", SLEEP)]
            info = describe(lab, kids)
            lab.popen("controller", ["no-such-program-netlab"])
    assert leftovers(info) == []


def test_a_host_without_its_own_dev_shm_is_a_one_line_error_and_leaves_nothing(monkeypatch):
    import netlab.hosts

    which = shutil.which
    monkeypatch.setattr(netlab.hosts.shutil, "which",
                        lambda name, **kw: "/nonexistent/unshare" if name == "unshare" else which(name, **kw))
    lab = Lab(HOSTS)
    with pytest.raises(LabError, match=r"host 'plant': no private /dev/shm .*unshare") as err:
        lab.start()
    assert "\n" not in str(err.value)
    assert netns.listed(f"netlab-{lab.lab_id}-") == [] and not (RUN_DIR / lab.lab_id).exists()


@pytest.mark.parametrize("mode, sig, code", [("wait", signal.SIGINT, 130), ("wait", signal.SIGTERM, -signal.SIGTERM),
                                             ("wait", signal.SIGHUP, -signal.SIGHUP), ("raise", None, 1),
                                             ("crash", None, 1)])
def test_owner_process_exit_paths_leave_nothing(mode, sig, code):
    proc, info = start_owner(mode)
    if sig is not None:
        proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == code, err.decode()[-800:]
    if mode == "crash":
        assert b"node failed to start: exit 3" in err
    assert leftovers(info) == []


def test_sigkilled_owner_is_cleaned_up_by_its_switch():
    proc, info = start_owner("wait")
    proc.kill()
    proc.wait(timeout=10)
    assert netns.wait_gone([info["switch_pid"]], 20.0) == [], "the switch outlived its owner"
    assert leftovers(info) == []


def test_a_lab_start_leaves_a_dead_owners_lab_to_its_running_switch():
    proc, info = start_owner("wait")
    os.kill(info["switch_pid"], signal.SIGSTOP)  # the switch is slow to notice: another lab starts meanwhile
    try:
        proc.kill()
        proc.wait(timeout=10)
        assert reap(only=info["lab_id"], leave_to_switch=True) == []
        assert netns.alive(info["switch_pid"]) and leftovers(info), "the running switch was not left its own lab"
    finally:
        os.kill(info["switch_pid"], signal.SIGCONT)
    assert netns.wait_gone([info["switch_pid"]], 20.0) == [], "the switch outlived its owner"
    assert leftovers(info) == []


def test_reaper_removes_the_lab_of_a_sigkilled_owner_and_switch():
    proc, info = start_owner("wait")
    os.kill(info["switch_pid"], signal.SIGKILL)
    proc.kill()
    proc.wait(timeout=10)
    assert netns.wait_gone([info["switch_pid"]], 10.0) == []
    assert leftovers(info), "nothing was left to reap: the test would prove nothing"
    assert reap(only=info["lab_id"]) == [info["lab_id"]]  # (only: another worker's lab start reaps dead labs too)
    assert leftovers(info) == []


def test_the_reaper_leaves_alone_a_namespace_that_took_a_dead_labs_inode():
    """A record whose namespaces are gone (a teardown cut off after it removed them): the kernel has given their
    inode numbers to newer namespaces, so the reaper must not take a process in such a namespace for the lab's."""
    from netlab.reaper import write_record

    other = f"pbetc-test-{os.getpid()}-{secrets.token_hex(3)}"
    inode = netns.create(other)
    sleeper = subprocess.Popen(netns.enter_argv(other, SLEEP))
    try:
        deadline = time.monotonic() + 10
        while not netns.inside(sleeper.pid, inode):
            assert sleeper.poll() is None and time.monotonic() < deadline, "the sleeper did not enter its namespace"
            time.sleep(0.01)  # nsenter has no event to wait on; it execs within milliseconds
        gone = subprocess.Popen(["true"])
        gone.wait()
        lab_id = f"{gone.pid}-{secrets.token_hex(3)}"
        write_record(lab_id, {"lab_id": lab_id, "owner_pid": gone.pid, "owner_start": 0, "hosts": ["plant"],
                              "namespaces": [f"netlab-{lab_id}-plant"], "inodes": [inode]})
        assert reap(only=lab_id) == [lab_id]
        assert sleeper.poll() is None, "the reaper killed a process of a namespace that is not the lab's"
        assert not (RUN_DIR / lab_id).exists()
    finally:
        sleeper.kill()
        sleeper.wait()
        netns.remove(other)


def test_two_labs_at_once_do_not_collide():
    with Lab(HOSTS) as a, Lab(HOSTS) as b:
        assert a.lab_id != b.lab_id
        assert set(map(a.netns, HOSTS)).isdisjoint(map(b.netns, HOSTS))
        assert a.address("controller") == b.address("controller")  # same plan, separate networks
        with Receiver(a, "controller", 9000) as rx:
            send(a, "plant", (a.address("controller"), 9000), count=100, rate=1000)
            got = rx.stop(a.drain()["links"]["plant>controller"]["delivered"]["udp"])
        assert len(got.seq) == 100
        assert b.stats()["links"]["plant>controller"]["offered"]["packets"] == 0
        infos = [describe(a), describe(b)]
    assert [leftovers(i) for i in infos] == [[], []]


def test_a_closed_labs_handler_put_back_by_another_hands_the_signal_on():
    """A handler put over the lab's while it closes (a run's teardown deferring Ctrl-C) puts the lab's back
    afterwards: that closed lab's handler must act as if it were not there, not swallow the signal."""
    before = signal.getsignal(signal.SIGINT)
    # Python's own handler under the lab's (a closed lab of an earlier test in this process may still be there,
    # handing the signal on to whatever it found)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with Lab(HOSTS):
            labs = signal.getsignal(signal.SIGINT)
            signal.signal(signal.SIGINT, lambda n, f: None)  # someone else's, over the lab's
        signal.signal(signal.SIGINT, labs)  # ... who puts back what was there
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, before)


def test_bad_names_and_handlers_restored():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(LabError, match="unique"):
        Lab(["plant", "plant"])
    with pytest.raises(LabError, match="host name"):
        Lab(["Plant"])
    with pytest.raises(SpecError, match="unknown host 'nobody'"):
        Lab(HOSTS, NetworkSpec.parse(["plant>nobody:loss=1%"]))
    with Lab(HOSTS) as lab:
        assert signal.getsignal(signal.SIGINT) != before[0]
        with pytest.raises(LabError, match="unknown host 'nobody'"):
            lab.popen("nobody", SLEEP)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with pytest.raises(LabError, match="not running"):
        lab.popen("plant", SLEEP)


@pytest.mark.skipif(shutil.which("setpriv") is None, reason="needs setpriv (util-linux) to drop capabilities")
def test_without_namespace_rights_a_one_line_error():
    drop = ["setpriv", "--bounding-set", "-all", "--inh-caps", "-all", sys.executable]
    env = dict(os.environ, PYTHONPATH=str(OWNER.parents[2]))
    check = subprocess.run([*drop, "-m", "netlab", "check"], capture_output=True, text=True, env=env, timeout=60)
    assert check.returncode == 1
    assert check.stderr.count("\n") == 1 and "cannot create a network namespace" in check.stderr, check.stderr
    code = ("from netlab import Lab, LabUnavailable\n"
            "try:\n    Lab(['a', 'b']).start()\nexcept LabUnavailable as e:\n    print('unavailable:', e)")
    run = subprocess.run([*drop, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert run.stdout.startswith("unavailable: the network lab cannot create"), run.stdout + run.stderr
