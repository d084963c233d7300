"""``Lab``: emulated hosts (Linux network namespaces) joined by the impairing userspace switch.

Each host is a network namespace ``netlab-<lab id>-<host>`` (lab id = owner pid + 6 random hex
digits, so concurrent labs never collide) with loopback up, one TUN device ``lab0`` holding the
host's address from 198.18.0.0/15 (host i gets 198.18.0.<i+1>), MTU 1500 on every interface
including loopback, a transmit queue of ``TXQUEUELEN`` packets (so a few ms in which the switch
is not scheduled become delay, not loss the spec did not ask for), and no route but the lab
subnet's (so nothing can leave the lab: no default route, no multicast route), and no IPv6
link-local address (no IPv6 chatter). The switch (``netlab.switch``) joins the TUN devices.
Each host also has its own mount namespace with a private tmpfs on ``/dev/shm`` (held by one ``sleep``
process in the host): what programs in a host put there (Fast DDS's shared-memory segments) is seen
only by that host's programs and freed by the kernel when the last of them exits, whatever the exit.

    from netlab import Lab, NetworkSpec

    net = NetworkSpec.parse(["plant>controller:loss=5%,delay=10ms~3ms"], seed=7)
    with Lab(["plant", "controller", "monitor"], net) as lab:
        rx = lab.popen("controller", ["python3", "-m", "netlab.probe", "recv", "--port", "9000"])
        lab.set_time_zero()                # the loop's t = 0 is now (rtf from Lab(..., rtf=))
        print(lab.address("controller"), lab.stats()["links"]["plant>controller"])
    print(lab.final_stats)                 # counters at teardown

Everything a lab creates (namespaces, devices, the switch, processes started in the hosts,
even ones started there by other means) is removed on every exit path: ``close()``, the end of a
``with`` block (normal or by exception), SIGINT/SIGTERM/SIGHUP of the owning process (handlers
installed while the lab is open turn them into a teardown, then hand the signal to the previous
handler), interpreter exit (``atexit``), a failed start. After a SIGKILL of the owner the switch
removes the lab itself; if it was killed too, ``netlab.reaper.reap()`` (run by every ``Lab`` start, and by
``python -m netlab reap``) does.
"""
from __future__ import annotations

import atexit
import errno
import ipaddress
import json
import os
import secrets
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from netlab import netns, reaper
from netlab.errors import LabError, LabUnavailable
from netlab.pyenv import python_env
from netlab.spec import HOST_RE, NetworkSpec
from netlab.switch import SwitchControl

SUBNET = ipaddress.IPv4Network("198.18.0.0/15")
IFNAME = "lab0"
MTU = 1500
TXQUEUELEN = 5000  # packets a host's TUN device holds while the switch is not reading (TUN default: 500)
_HANDLED_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def host_address(index: int) -> str:
    """Address of the ``index``-th host (0-based): 198.18.0.1, 198.18.0.2, ..."""
    if not 0 <= index < SUBNET.num_addresses - 2:
        raise LabError(f"host index {index}: the lab subnet {SUBNET} has no room for it")
    return str(SUBNET.network_address + index + 1)


def unavailable_reason(probe: bool = True) -> str | None:
    """Why this process cannot run a lab (one line), or None if it can. With ``probe`` a
    namespace is created and removed to be sure (what tests use for their skip reason)."""
    if os.geteuid() != 0:
        return f"the network lab needs root (network namespaces, TUN devices); running as uid {os.geteuid()}"
    if not os.path.exists("/proc/self/ns/net"):
        return "the network lab needs network namespaces; this kernel has none (/proc/self/ns/net missing)"
    if not os.path.exists("/dev/net/tun"):
        return "the network lab needs TUN devices; /dev/net/tun is missing"
    for tool in ("nsenter", "unshare", "mount"):
        if shutil.which(tool) is None:
            return f"the network lab needs {tool} (util-linux) to set up and enter hosts; not on PATH"
    if probe:
        name = reaper.namespace_name(f"{os.getpid()}-{secrets.token_hex(3)}", "probe")
        try:
            netns.create(name)
        except Exception as e:  # pyroute2 reports failures of its helper process as various types
            return f"the network lab cannot create a network namespace here: {e}"
        finally:
            netns.remove(name)
    return None


class Lab:
    """Hosts in network namespaces joined by the impairing switch (see the module docstring).

    ``hosts``: host names (lower-case, ``[a-z][a-z0-9_]*``, up to 20 characters), in address order.
    ``network``: the impairments (default: every link ideal); ``rtf``: initial real-time factor
    for simulation-time outages (``set_time_zero`` can change it); ``stats_path``: where to copy
    the final stats JSON at teardown; ``start_timeout``: how long a host's /dev/shm holder and the switch may
    take to say they are ready (a Python start-up on a busy machine: generous, it only bounds a wait);
    ``stop_timeout``: seconds processes in the hosts get
    between SIGTERM and SIGKILL at teardown; ``log_verdicts``: the switch keeps, per link, when it judged each
    UDP datagram and its fate (``verdicts()``), so a test can check impairments against the switch's own clock.
    """

    def __init__(self, hosts: Sequence[str], network: NetworkSpec | None = None, *, rtf: float = 1.0,
                 stats_path: str | Path | None = None, start_timeout: float = 60.0,
                 stop_timeout: float = 3.0, handle_signals: bool = True, log_verdicts: bool = False) -> None:
        if isinstance(hosts, str) or not list(hosts):
            raise LabError("a lab needs a list of at least one host name")
        hosts = list(hosts)
        for h in hosts:
            if not isinstance(h, str) or not HOST_RE.match(h):
                raise LabError(f"host name {h!r}: lower-case letter, then letters, digits or _, up to 20 characters")
        if len(set(hosts)) != len(hosts):
            raise LabError(f"host names must be unique: {hosts}")
        self.network = network if network is not None else NetworkSpec()
        self.network.check_hosts(hosts)
        if not rtf > 0:
            raise LabError(f"real-time factor {rtf!r}: must be positive")
        self.hosts = hosts
        self.rtf = rtf
        self.stats_path = Path(stats_path) if stats_path is not None else None
        self.start_timeout, self.stop_timeout = start_timeout, stop_timeout
        self.handle_signals = handle_signals
        self.log_verdicts = log_verdicts
        self._owner_pid = os.getpid()
        self.lab_id = f"{self._owner_pid}-{secrets.token_hex(3)}"
        self.dir = reaper.lab_dir(self.lab_id)
        self._addresses = {h: host_address(i) for i, h in enumerate(hosts)}
        self._record: dict[str, Any] = {}
        self._switch: subprocess.Popen[bytes] | None = None
        self._control = SwitchControl(self.dir / "control.sock")
        self._children: list[subprocess.Popen[Any]] = []
        self._shm_holders: dict[str, int] = {}  # host -> pid of the process holding its mount namespace
        self._prev_handlers: dict[int, Any] = {}
        self._state = "new"  # new -> running -> closing -> closed
        self.final_stats: dict[str, Any] | None = None

    # -- naming ----------------------------------------------------------------------------
    def address(self, host: str) -> str:
        """The IPv4 address of ``host`` (what peers use to reach it)."""
        return self._addresses[self._check_host(host)]

    def addresses(self) -> dict[str, str]:
        return dict(self._addresses)

    def netns(self, host: str) -> str:
        """The namespace name of ``host`` (``ip -n <name> ...`` works on it)."""
        return reaper.namespace_name(self.lab_id, self._check_host(host))

    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` wrapped to run inside ``host``, for callers that start processes themselves
        (processes started so are also removed at teardown)."""
        return netns.enter_argv(self.netns(host), list(argv), self._shm_holders.get(self._check_host(host)))

    @property
    def switch_pid(self) -> int | None:
        """Process id of the switch (None before start)."""
        return self._switch.pid if self._switch is not None else None

    def netns_inodes(self) -> list[int]:
        """Inodes of the hosts' namespaces: ``netns.holders(lab.netns_inodes())`` lists every
        process still inside or holding one. After teardown a number can name a newer namespace at once
        (the kernel reuses it): to check a teardown, hold the namespace files open before it."""
        return list(self._record.get("inodes", []))

    def _check_host(self, host: str) -> str:
        if host not in self._addresses:
            raise LabError(f"unknown host {host!r} (hosts: {', '.join(self.hosts)})")
        return host

    # -- life cycle ------------------------------------------------------------------------
    def __enter__(self) -> Lab:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def start(self) -> Lab:
        """Create the hosts and start the switch; raises ``LabUnavailable`` (no root, no netns,
        no TUN) or ``LabError``; on any failure everything created so far is removed."""
        if self._state != "new":
            raise LabError(f"lab {self.lab_id} was already started")
        reason = unavailable_reason(probe=False)
        if reason:
            raise LabUnavailable(reason)
        self._state = "running"
        self._install_handlers()
        try:
            reaper.reap(leave_to_switch=True)  # a lab whose switch runs is being removed by it
            self._create_hosts()
            self._start_switch()
        except BaseException:
            self.close()
            raise
        return self

    def _create_hosts(self) -> None:
        from pyroute2 import IPRoute  # type: ignore[import-untyped]

        names = [self.netns(h) for h in self.hosts]
        self._record = {"lab_id": self.lab_id, "owner_pid": os.getpid(),
                        "owner_start": netns.start_time(os.getpid()), "hosts": self.hosts,
                        "namespaces": names, "inodes": []}
        reaper.write_record(self.lab_id, self._record)
        for i, (host, name) in enumerate(zip(self.hosts, names, strict=True)):
            try:
                self._record["inodes"].append(netns.create(name))
            except Exception as e:
                if i == 0:
                    raise LabUnavailable(f"the network lab cannot create a network namespace here: {e}") from e
                raise LabError(f"cannot create namespace {name}: {e}") from e
            reaper.write_record(self.lab_id, self._record)
            with IPRoute(netns=name) as ipr:
                lo = ipr.link_lookup(ifname="lo")[0]
                ipr.link("set", index=lo, mtu=MTU, state="up")
                ipr.link("add", ifname=IFNAME, kind="tuntap", mode="tun")
                idx = ipr.link_lookup(ifname=IFNAME)[0]
                ipr.link("set", index=idx, mtu=MTU, txqlen=TXQUEUELEN)
                # no IPv6 link-local address, so no IPv6 chatter on the lab link
                ipr.link("set", index=idx, IFLA_AF_SPEC={"attrs": [["AF_INET6", {"attrs": [
                    ["IFLA_INET6_ADDR_GEN_MODE", 1]]}]]})  # IN6_ADDR_GEN_MODE_NONE
                ipr.addr("add", index=idx, address=self._addresses[host], prefixlen=SUBNET.prefixlen)
                ipr.link("set", index=idx, state="up")
            self._start_shm_holder(host)

    def _start_shm_holder(self, host: str) -> None:
        """The host's mount namespace: a process inside the host that mounts a private tmpfs on /dev/shm and
        sleeps (removed with the host's other processes; the namespace and the tmpfs go with the last one)."""
        script = "mount -t tmpfs -o mode=1777 netlab-shm /dev/shm && echo ready && exec sleep infinity"
        argv = netns.enter_argv(self.netns(host), [shutil.which("unshare") or "unshare", "--mount",
                                                  "--propagation", "slave", "--", "sh", "-c", script])
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                start_new_session=True, close_fds=True)
        self._children.append(proc)
        assert proc.stdout is not None and proc.stderr is not None
        ready, _, _ = select.select([proc.stdout], [], [], self.start_timeout)
        line = os.read(proc.stdout.fileno(), 64) if ready else b""
        proc.stdout.close()
        if line.strip() != b"ready":
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=5.0)
            err = proc.stderr.read().decode(errors="replace").strip()
            raise LabError(f"host {host!r}: no private /dev/shm (unshare --mount, mount -t tmpfs): "
                           f"{err or 'no answer within %g s' % self.start_timeout}")
        proc.stderr.close()
        self._shm_holders[host] = proc.pid

    def _start_switch(self) -> None:
        config = {"lab_id": self.lab_id, "owner_pid": os.getpid(), "rtf": self.rtf, "log_verdicts": self.log_verdicts,
                  "network": self.network.to_dict(),
                  "hosts": [{"name": h, "netns_path": netns.path(self.netns(h)), "ifname": IFNAME,
                             "address": self._addresses[h]} for h in self.hosts],
                  "control": str(self.dir / "control.sock"), "stats": str(self.dir / "stats.json")}
        (self.dir / "switch.json").write_text(json.dumps(config))
        env = python_env()
        with open(self.dir / "switch.log", "wb") as log:
            self._switch = subprocess.Popen([sys.executable, "-m", "netlab.switch", str(self.dir / "switch.json")],
                                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=log,
                                            env=env, start_new_session=True, close_fds=True)
        self._record.update(switch_pid=self._switch.pid, switch_start=netns.start_time(self._switch.pid))
        reaper.write_record(self.lab_id, self._record)
        assert self._switch.stdout is not None
        out = self._switch.stdout
        deadline = time.monotonic() + self.start_timeout
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - time.monotonic()
            ready, _, _ = select.select([out], [], [], max(0.0, left))
            if not ready:
                raise LabError(f"the switch did not get ready within {self.start_timeout:g} s{self._switch_log()}")
            chunk = os.read(out.fileno(), 256)
            if not chunk:
                raise LabError(f"the switch exited at start (code {self._switch.wait()}){self._switch_log()}")
            line += chunk
        out.close()
        if line.strip() != b"ready":
            raise LabError(f"the switch said {line!r} instead of ready{self._switch_log()}")

    def _switch_log(self) -> str:
        try:
            tail = (self.dir / "switch.log").read_text(errors="replace").strip().splitlines()[-3:]
        except OSError:
            return ""
        return (": " + " | ".join(tail)) if tail else ""

    # -- running ---------------------------------------------------------------------------
    def popen(self, host: str, argv: Sequence[str], env: Mapping[str, str] | None = None,
              **popen_kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` inside ``host`` (``subprocess.Popen`` keywords pass through). A program
        that cannot be found raises ``FileNotFoundError`` here, as ``Popen`` would."""
        self._require_running()
        argv = list(argv)
        if not argv:
            raise LabError("popen: empty argv")
        search = (env if env is not None else os.environ).get("PATH", os.defpath)
        exe = shutil.which(argv[0], path=search)
        if exe is None:
            raise FileNotFoundError(errno.ENOENT, f"no such program to run in lab host {host!r}", argv[0])
        proc = subprocess.Popen(self.command(host, [exe, *argv[1:]]),
                                env=dict(env) if env is not None else None, **popen_kwargs)
        self._children.append(proc)
        self._wait_inside(host, proc)
        return proc

    def _wait_inside(self, host: str, proc: subprocess.Popen[Any], timeout: float = 10.0) -> None:
        """Return once ``proc`` is inside ``host``'s namespace (nsenter has entered it) or has ended, so a
        caller that looks at the namespace right after :meth:`popen` finds the process there."""
        inode = self._record["inodes"][self.hosts.index(host)]
        deadline = time.monotonic() + timeout
        while proc.poll() is None and not netns.inside(proc.pid, inode):
            if time.monotonic() > deadline:
                raise LabError(f"popen: process {proc.pid} did not enter lab host {host!r} within {timeout:g} s")
            time.sleep(0.001)

    def stats(self) -> dict[str, Any]:
        """The switch's counters now (see ``netlab.stats``); after ``close()``, the final ones."""
        if self._state != "running":
            if self.final_stats is None:
                raise LabError(f"lab {self.lab_id} is not running and has no final stats")
            return self.final_stats
        stats: dict[str, Any] = self._request("stats")["stats"]
        return stats

    def _request(self, cmd: str, **args: Any) -> dict[str, Any]:
        try:
            return self._control.request(cmd, **args)
        except (OSError, ValueError, RuntimeError) as e:
            code = self._switch.poll() if self._switch is not None else None
            state = f"exited with code {code}" if code is not None else "running"
            raise LabError(f"the switch ({state}) did not answer {cmd!r}: {e}{self._switch_log()}") from e

    def verdicts(self) -> dict[str, list[tuple[float, str | None]]]:
        """Per link, (seconds after t = 0, drop cause or None) of every UDP datagram the switch judged, in
        arrival order (needs ``log_verdicts=True``)."""
        self._require_running()
        if not self.log_verdicts:
            raise LabError("the switch keeps no verdicts: create the lab with log_verdicts=True")
        return {name: [(t, cause) for t, cause in log] for name, log in self._request("verdicts")["verdicts"].items()}

    def drain(self, timeout: float = 5.0) -> dict[str, Any]:
        """Wait until the switch has nothing queued and nothing unread; returns the stats then."""
        self._require_running()
        reply = self._request("drain", timeout=timeout)
        if not reply.get("idle"):
            raise LabError(f"the switch still had packets in flight after {timeout:g} s")
        stats: dict[str, Any] = reply["stats"]
        return stats

    def set_time_zero(self, at: float | None = None, rtf: float | None = None) -> None:
        """Declare the loop's t = 0 as ``at`` (a ``time.time()`` value; None = now) and the
        real-time factor; simulation-time outages and burst timelines are laid out from it."""
        self._require_running()
        if rtf is not None and not rtf > 0:
            raise LabError(f"real-time factor {rtf!r}: must be positive")
        self._request("time_zero", wall=at, rtf=rtf)

    def _require_running(self) -> None:
        if self._state != "running":
            raise LabError(f"lab {self.lab_id} is {self._state}, not running")

    # -- teardown --------------------------------------------------------------------------
    def close(self) -> dict[str, Any] | None:
        """Stop every process in the hosts and the switch, remove the namespaces; idempotent.
        Returns the final stats (also in ``final_stats``)."""
        if self._state in ("new", "closing", "closed") or os.getpid() != self._owner_pid:
            return self.final_stats  # (a forked child of the owner never tears the lab down)
        self._state = "closing"
        try:
            self._stop_processes()
            self._stop_switch()
        finally:
            reaper.destroy(self.lab_id, self._record)
            self._restore_handlers()
            self._state = "closed"
        return self.final_stats

    def _stop_processes(self) -> None:
        inodes = self._record.get("inodes", [])
        victims = sorted(set(netns.pids_in(inodes)) | {p.pid for p in self._children if p.poll() is None})
        if victims:
            netns.kill(victims, signal.SIGTERM)
            left = netns.wait_gone(victims, self.stop_timeout)
            netns.kill(left, signal.SIGKILL)
            netns.wait_gone(left, 5.0)
        netns.kill_all_in(inodes)  # children forked while we were killing their parents
        for proc in self._children:
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass

    def _stop_switch(self) -> None:
        sw = self._switch
        if sw is None:
            return
        if sw.poll() is None:
            try:
                self._control.stop()
            except (OSError, RuntimeError, ValueError):
                sw.terminate()
            try:
                sw.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                sw.kill()
                sw.wait(timeout=5.0)
        try:
            self.final_stats = json.loads((self.dir / "stats.json").read_text())
        except (OSError, ValueError):
            self.final_stats = None
        if self.final_stats is not None and self.stats_path is not None:
            self.stats_path.write_text(json.dumps(self.final_stats, indent=1))

    # -- signals ---------------------------------------------------------------------------
    def _install_handlers(self) -> None:
        atexit.register(self.close)
        if not self.handle_signals or threading.current_thread() is not threading.main_thread():
            return
        for sig in _HANDLED_SIGNALS:
            self._prev_handlers[sig] = signal.signal(sig, self._on_signal)

    def _restore_handlers(self) -> None:
        atexit.unregister(self.close)
        self.restore_signal_handlers()

    def restore_signal_handlers(self) -> None:
        """Put back the handlers found at ``start`` where the lab's are still in place. ``close`` does; call it
        again after a block that put a handler over the lab's while it closed and its own back afterwards
        (pbetc_ros.launch.signals_deferred): until then the closed lab's handler hands each signal on as if
        it were not there."""
        if threading.current_thread() is not threading.main_thread():
            return
        for sig, prev in self._prev_handlers.items():
            if signal.getsignal(sig) == self._on_signal:
                signal.signal(sig, prev if prev is not None else signal.SIG_DFL)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if os.getpid() != self._owner_pid:
            # a forked child (pyroute2 helpers, multiprocessing) inherited the handler: act as if
            # it were not there
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        if self._state == "closing":
            return  # a teardown is under way; it is bounded, let it finish
        prev = self._prev_handlers.get(signum, signal.SIG_DFL)
        if self._state == "running":
            self.close()
        if callable(prev):
            prev(signum, frame)  # e.g. Python's SIGINT handler raises KeyboardInterrupt
        elif prev != signal.SIG_IGN:
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)  # die of the signal, as without the lab
