"""`pbetc demo` end to end, as a user runs it."""
import json
import os
import subprocess
import sys

import pytest

from pbetc_ros.report.summary import DEMO_KEYS


def test_demo_cli_writes_the_summary(tmp_path, domain_id):
    out, js = tmp_path / "out", tmp_path / "demo.json"
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    # the defaults but the sensor period (1 ms: 6001 lockstep round trips, 50 s in CI)
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "demo", "--horizon", "6", "--sensor-period", "0.01",
                           "--out", str(out), "--json", str(js)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(js.read_text())
    for key in DEMO_KEYS:
        assert key in summary, key
    assert summary["strategy"] == "p-cetc" and summary["horizon_s"] == 6
    assert summary["lost_samples"] == 0 and summary["barrier_respected"] is True
    assert summary["profile_messages"] == 601
    # the main job is lockstep: the same events as pbetc simulate, on any machine
    from pbetc_core import load_config, simulate
    from pbetc_ros import PAPER_EXAMPLE_YAML

    scenario = load_config(PAPER_EXAMPLE_YAML).override(strategy="p-cetc", c=1.0).scenario(sensor_period=0.01)
    ref = simulate(scenario, horizon=6.0, engine="plain")
    assert summary["pacing"] == "lockstep" and summary["updates"] == ref.updates
    assert "in lockstep (exact) at real-time factor" in proc.stdout
    assert summary["boundary_input_sent"] == summary["boundary_input_received"] == summary["updates"] >= 1
    assert summary["reduction_factor"] == summary["profile_messages"] / summary["updates"]
    assert "reduction factor" in proc.stdout and "Traceback" not in proc.stderr
    assert (out / "summary.json").is_file()
    assert {p.name for p in out.glob("*.log")} >= {"plant.log", "trigger.log", "monitor.log"}


def test_demo_refuses_bad_arguments_before_starting_anything(tmp_path, capsys):
    from pbetc_core.cli import main

    for args, needle in ((["--horizon", "0"], "--horizon > 0"),
                         (["--real-time-factor", "-1"], "--real-time-factor > 0"),
                         (["--real-time-factor", "0", "--pacing", "realtime"], "--real-time-factor > 0"),
                         (["--profile-every", "0"], "--profile-every >= 1"), (["--c", "-1"], "c >= 0")):
        assert main(["demo", "--out", str(tmp_path / "o"), *args]) == 2
        assert needle in capsys.readouterr().err
    (tmp_path / "o" / "bag").mkdir(parents=True)
    (tmp_path / "o" / "bag" / "x.mcap").write_bytes(b"x")
    assert main(["demo", "--out", str(tmp_path / "o")]) == 2
    assert "already holds a bag" in capsys.readouterr().err
    assert not list((tmp_path / "o").glob("*.log"))  # no node was started


def test_a_demo_whose_plant_gives_up_says_why_and_where_the_logs_are(tmp_path, domain_id):
    """A plant that gives up waiting for its peers (loop.match_timeout) ends the demo with one error line that
    names it, then where the nodes' logs are: the run's folder, a temporary one unless --out says otherwise."""
    from pbetc_ros import PAPER_EXAMPLE_YAML

    params = tmp_path / "params.yaml"
    params.write_text(PAPER_EXAMPLE_YAML.read_text() + "    loop: {match_timeout: 0.001}\n")
    out = tmp_path / "out"
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "demo", "--config", str(params), "--horizon", "1",
                           "--out", str(out), "--quiet"], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stdout + proc.stderr
    assert proc.stderr.count("pbetc: error:") == 1
    assert "plant exited with code 3" in proc.stderr, proc.stderr
    assert f"pbetc: the nodes' logs and summaries are in {out}" in proc.stderr.splitlines(), proc.stderr
    assert "not seen within 0.001 s" in (out / "plant.log").read_text()


def test_a_node_that_dies_is_reported_as_crashed_not_as_zeros(tmp_path, domain_id):
    """SIGKILL of the monitor mid-run: the loop finishes, the summary names the crash, its exit code
    and log, and the monitor's figures are n/a (null), never zeros."""
    import io
    import signal

    from pbetc_ros import PAPER_EXAMPLE_YAML
    from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph
    from pbetc_ros.report.summary import print_summary, summarize

    def kill_monitor(graph):
        graph.nodes["monitor"].proc.send_signal(signal.SIGKILL)
        graph.nodes["monitor"].proc.wait(10)

    run = run_graph(tmp_path, str(PAPER_EXAMPLE_YAML),
                    LoopOptions("p-petc", 20.0, 10.0, c=1.0, sensor_period=0.01, domain_id=domain_id,
                                pacing="lockstep", extra={"loop.lockstep_timeout": 2.0}),
                    LoopHooks(after_start=kill_monitor))
    summary = summarize(run, 20.0)
    assert set(summary["crashed"]) == {"monitor"} and summary["crashed"]["monitor"]["exit_code"] == -signal.SIGKILL
    assert summary["monitor_updates"] is None and summary["monitor_crosscheck_compared"] is None
    assert summary["barrier_respected"] is None  # nobody checked it
    assert summary["updates"] == run["trigger"]["updates"] >= 1 and summary["lost_samples"] == 0
    text = io.StringIO()
    print_summary(summary, text)
    assert "CRASHED: monitor (exit code -9)" in text.getvalue()
    json.dumps(summary, allow_nan=False)


def _demo_with_nodes_up(out, domain_id):
    """A long ``pbetc demo`` writing to ``out``, once its plant, trigger and monitor processes are up."""
    import signal
    import time

    from tests.lab.conftest import processes_naming

    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    proc = subprocess.Popen([sys.executable, "-m", "pbetc_core.cli", "demo", "--horizon", "600", "--no-record",
                             "--out", str(out), "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while len(processes_naming(str(out))) < 3:
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            for pid in processes_naming(str(out)):
                os.kill(pid, signal.SIGKILL)  # the nodes that did start
            pytest.fail("the demo's nodes did not start in 120 s")
        time.sleep(0.2)
    return proc


def test_sigterm_to_the_demo_stops_every_node(tmp_path, domain_id):
    """The nodes run in their own sessions; a SIGTERM to ``pbetc demo`` (a job scheduler's timeout) ends the run
    as Ctrl-C does and leaves no node behind."""
    import signal
    import time

    from tests.lab.conftest import processes_naming

    out = tmp_path / "out"
    proc = _demo_with_nodes_up(out, domain_id)
    try:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            pytest.fail("the demo did not end within 120 s of its SIGTERM")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in processes_naming(str(out)) if proc.returncode is None or proc.returncode == -9 else []:
            os.kill(pid, signal.SIGKILL)  # the test's own nodes, if the demo could not stop them
    assert proc.returncode != 0
    deadline = time.monotonic() + 30
    while processes_naming(str(out)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert processes_naming(str(out)) == [], "nodes left behind by a SIGTERMed demo"


def test_ctrl_c_pressed_again_while_the_demo_stops_still_stops_every_node(tmp_path, domain_id):
    """An impatient user presses Ctrl-C again and again while the nodes are being stopped: those SIGINTs are taken
    once the teardown is done, not in the middle of it (which left the nodes not yet stopped running)."""
    import signal
    import time

    from tests.lab.conftest import processes_naming

    out = tmp_path / "out"
    proc = _demo_with_nodes_up(out, domain_id)
    try:
        # one SIGINT every 10 ms from the first until the demo has ended: every step of its teardown, and of what
        # it prints after the teardown, gets one
        deadline = time.monotonic() + 120
        while proc.poll() is None:
            if time.monotonic() > deadline:
                pytest.fail("the demo did not end within 120 s of its first SIGINT")
            proc.send_signal(signal.SIGINT)
            time.sleep(0.01)
        _, err = proc.communicate()
        running = processes_naming(str(out))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in processes_naming(str(out)):
            os.kill(pid, signal.SIGKILL)  # the test's own nodes, if the demo could not stop them
    assert running == [], f"nodes left behind by Ctrl-C pressed during the teardown: {running}"
    assert proc.returncode == 130, err.decode()[-2000:]  # "pbetc: interrupted"
    assert "Traceback" not in err.decode(), err.decode()[-2000:]
