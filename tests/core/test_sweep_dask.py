"""pbetc sweep on Dask distributed: a LocalCluster gives the local pool's table; a killed worker loses only
its running batch of cells. Loads both cores: run under ``flock /tmp/pbetc-heavy.lock``."""
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pbetc_core.sweep import load_spec, run_sweep
from tests.core.sweep_helpers import (
    ROOT,
    deterministic,
    logged_rows,
    run_sweep_process,
    sweep_process,
    wait_for_rows,
    write_spec,
)

pytestmark = pytest.mark.slow  # Dask clusters, a killed worker: make test-fast leaves it out

distributed = pytest.importorskip("distributed", reason="Dask distributed is missing (pip install 'pbetc[sweep]')")
pd = pytest.importorskip("pandas", reason="the sweep tests read results with pandas (pip install 'pbetc[sweep]')")
pytest.importorskip("pyarrow", reason="pbetc sweep writes Parquet with pyarrow (pip install 'pbetc[sweep]')")

SPEC = dict(name="dask", base="paper", horizon=20.0,
            axes={"family": ["cetc", "petc"], "trigger.c": [0.0, 0.01, 1.0], "trigger.m0": [1e-4, 2e-4]})
STC_SPEC = dict(name="dask-kill", base="paper", horizon=10.0,
                axes={"family": ["stc"], "trigger.c": [0.0, 0.001, 0.01, 0.1, 1.0, 10.0, 100.0],
                      "trigger.m0": [1e-4, 2e-4]})


def test_a_local_cluster_gives_the_local_pools_table(tmp_path):
    spec = load_spec(write_spec(tmp_path, **SPEC))
    pool = run_sweep(spec, tmp_path / "pool", workers=2)
    dask = run_sweep(spec, tmp_path / "dask", workers=2, dask=True)
    assert dask.executor.startswith("Dask LocalCluster, 2 worker processes")
    assert pool.computed == dask.computed == 12 and dask.errors == 0
    a, b = pd.read_parquet(pool.table), pd.read_parquet(dask.table)
    assert (b["status"] == "ok").all()
    pd.testing.assert_frame_equal(deterministic(a), deterministic(b))


def test_the_local_cluster_runs_its_workers_without_the_per_tick_callbacks():
    """--dask starts its workers with LOCAL_CLUSTER_CONFIG (no 10 ms profiler, a 1 s tick), not Dask's
    defaults: the settings reach the worker processes, which is what a cell pays for."""
    import dask

    from pbetc_core.sweep.executors import LOCAL_CLUSTER_CONFIG, local_cluster

    assert dask.config.get("distributed.admin.tick.interval") != LOCAL_CLUSTER_CONFIG["distributed.admin.tick.interval"]
    with local_cluster(2) as cluster, distributed.Client(cluster) as client:
        seen = client.run(lambda: {key: dask.config.get(key) for key in LOCAL_CLUSTER_CONFIG})
    assert len(seen) == 2 and all(got == LOCAL_CLUSTER_CONFIG for got in seen.values()), seen
    assert dask.config.get("distributed.admin.tick.interval") != LOCAL_CLUSTER_CONFIG["distributed.admin.tick.interval"]


@pytest.fixture
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
        yield cluster


def test_killing_a_dask_worker_mid_sweep_still_completes_every_cell(tmp_path, cluster):
    spec = write_spec(tmp_path, **STC_SPEC)
    out = tmp_path / "out"
    proc = sweep_process(spec, out, "--scheduler", cluster.scheduler_address)
    try:
        with distributed.Client(cluster) as client:
            wait_for_rows(out, 2, proc)
            pids = client.run(os.getpid)
            deadline = time.monotonic() + 30
            while not any((processing := client.processing()).get(addr) for addr in pids):
                assert time.monotonic() < deadline, "no Dask worker was running a cell"
                time.sleep(0.01)
            victim = next(addr for addr in pids if processing.get(addr))
            killed_at = time.time()
            os.kill(pids[victim], signal.SIGKILL)  # with the batch of cells it holds
            stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, stderr
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 14 and df["key"].is_unique and (df["status"] == "ok").all(), df[["key", "status", "reason"]]
    keys = [json.loads(line)["key"] for line in logged_rows(out)]
    assert len(keys) == len(set(keys)) == 14  # every cell written once, the lost ones by a live worker
    by_victim = df[df["worker"].str.endswith(f":{pids[victim]}")]
    assert (by_victim["finished_at"] < killed_at).all()
    assert (df["finished_at"] > killed_at).any()  # the lost batch was computed again after the kill


def _address_in(scheduler_file):
    """The scheduler's address from its file, or None while the file is missing or not yet whole."""
    try:
        return json.loads(scheduler_file.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


@pytest.fixture
def hand_started_cluster(tmp_path):
    """``dask scheduler`` and two ``dask worker`` processes started from the command line, as on two machines
    (here all on 127.0.0.1); every process is stopped on the way out."""
    dask_cli = Path(sys.executable).with_name("dask")
    if not dask_cli.exists():
        pytest.skip(f"no dask command beside {sys.executable}")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    scheduler_file = tmp_path / "scheduler.json"
    procs = []

    def start(*args):
        procs.append(subprocess.Popen([str(dask_cli), *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                      env=env, cwd=tmp_path, start_new_session=True))
        return procs[-1]

    try:
        scheduler = start("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                          "--scheduler-file", str(scheduler_file))
        deadline = time.monotonic() + 60
        while (address := _address_in(scheduler_file)) is None:  # the file appears before its content is written
            assert scheduler.poll() is None, f"dask scheduler exited: {scheduler.stderr.read().decode()}"
            assert time.monotonic() < deadline, "dask scheduler wrote no scheduler file within 60 s"
            time.sleep(0.05)
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):  # one per "machine", each with one single-threaded worker process
            start("worker", address, "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                  "--no-dashboard")
        with distributed.Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=120)
            yield address, client.run(os.getpid)
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def test_a_sweep_on_two_hand_started_workers_gives_the_local_table(tmp_path, hand_started_cluster):
    address, pids = hand_started_cluster
    spec = write_spec(tmp_path, **SPEC)
    code, stdout, stderr = run_sweep_process(spec, tmp_path / "two", "--scheduler", address)
    assert code == 0, stderr
    assert f"on Dask scheduler {address} (2 threads" in stdout
    two = pd.read_parquet(tmp_path / "two" / "results.parquet")
    assert len(two) == 12 and (two["status"] == "ok").all()
    assert {w.split(":")[1] for w in two["worker"]} == {str(p) for p in pids.values()}  # both computed cells
    local = run_sweep(load_spec(spec), tmp_path / "local", workers=0)
    pd.testing.assert_frame_equal(deterministic(pd.read_parquet(local.table)), deterministic(two))
