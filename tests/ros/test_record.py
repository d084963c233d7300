"""Recording real runs to MCAP, reading them back with independent readers, replay, SIGINT/SIGKILL."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.analysis import analyze_bag
from pbetc_ros.bag import repair_bag
from pbetc_ros.launch import Graph
from pbetc_ros.orchestration import LoopOptions, StatusWatcher, run_graph
from pbetc_ros.report.summary import summarize
from pbetc_ros.summaries import status_key
from tests.domains import fresh_domain

HORIZON, RTF = 4.0, 2.0  # lockstep, never faster than RTF: every count below is exact under any load
PERIOD = 0.01  # the sensor period (401 samples: what is asserted is the same at 1 ms, in 4001 round trips)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("recorded")
    domain = fresh_domain()
    run = run_graph(out, str(PAPER_EXAMPLE_YAML), LoopOptions("p-cetc", HORIZON, RTF, c=1.0, domain_id=domain,
                                                           sensor_period=PERIOD, record=True, pacing="lockstep"))
    assert all(code == 0 for code in run["codes"].values()), run["codes"]
    return run


@pytest.fixture(scope="module")
def reference():
    """The paper's loop offline (lockstep lag 0: every update acts at its event)."""
    from pbetc_core import load_config, simulate

    scenario = load_config(PAPER_EXAMPLE_YAML).override(strategy="p-cetc", c=1.0).scenario(sensor_period=PERIOD)
    return simulate(scenario, horizon=HORIZON, engine="plain")


def test_recorder_wrote_exactly_what_was_sent(recorded):
    written = recorded["recorder"]["written"]
    assert written["/pbetc/profile"] == recorded["plant"]["profile_messages_sent"] == round(HORIZON / PERIOD) + 1
    assert written["/pbetc/boundary_input"] == recorded["trigger"]["boundary_input_sent"]
    assert written["/clock"] == recorded["plant"]["clock_messages_sent"]
    bag = Path(recorded["bag"])
    assert (bag / "metadata.yaml").is_file() and len(list(bag.glob("*.mcap"))) == 1


def test_independent_readers_agree_with_pbetc(recorded):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = Path(recorded["bag"])
    ours = analyze_bag(bag)
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        inputs = [reader.deserialize(raw, con.msgtype) for con, _, raw in
                  reader.messages(connections=[c for c in reader.connections if c.topic == "/pbetc/boundary_input"])]
        profiles = [c for c in reader.connections if c.topic == "/pbetc/profile"]
        first_profile = next(reader.deserialize(raw, con.msgtype) for con, _, raw in
                             reader.messages(connections=profiles))
    assert {k: v for k, v in counts.items()} == {k: v["count"] for k, v in ours["topics"].items()}
    assert [m.vector.x for m in inputs] == pytest.approx(recorded["trigger"]["inputs"], rel=0, abs=0)
    assert [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in inputs] == \
        pytest.approx(ours["event_times"], abs=1e-9)
    assert first_profile.encoding == "64FC1" and first_profile.width == 201
    u0 = np.frombuffer(bytes(first_profile.data), dtype="<f8")
    x = np.linspace(0, 1, 201)
    np.testing.assert_allclose(u0, 10 * x**2 * (x - 1) ** 2)
    mcap_inputs = [m.ros_msg.vector.x for m in read_ros2_messages(str(next(bag.glob("*.mcap"))),
                                                                  topics=["/pbetc/boundary_input"])]
    assert mcap_inputs == recorded["trigger"]["inputs"]


def test_analysis_matches_trigger_monitor_and_simulate(recorded, reference):
    result = analyze_bag(recorded["bag"])
    assert result["updates"] == recorded["trigger"]["updates"] == recorded["monitor"]["updates"]
    assert result["topics"]["/pbetc/profile"]["count"] == recorded["plant"]["profile_messages_sent"]
    assert result["topics"]["/pbetc/profile"]["rate_hz"] == pytest.approx(1 / PERIOD, rel=0.01)
    assert result["barrier_respected"] is True
    assert result["updates"] == reference.updates
    np.testing.assert_allclose(result["event_times"], reference.event_times, rtol=0, atol=1e-9)
    summary = summarize(recorded, HORIZON)
    assert summary["source"] == "bag" and summary["updates"] == result["updates"]
    assert summary["reduction_factor"] == pytest.approx(result["reduction_factor"])


def test_analyze_cli_json_and_plots(recorded, tmp_path):
    import json
    js, plots = tmp_path / "a.json", tmp_path / "plots"
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "analyze", recorded["bag"], "--json", str(js),
                           "--plot", str(plots)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(js.read_text())
    for key in ("topics", "updates", "avg_dwell_s", "min_dwell_s", "reduction_factor", "barrier_respected"):
        assert key in data
    assert len(list(plots.glob("*.png"))) >= 4


def test_replay_reproduces_the_live_monitor(recorded, tmp_path, domain_id):
    """A lockstep replay: the player publishes only as far as the replayed monitor has processed, so the replay
    loses nothing under any load and the monitor's V equals the live one."""
    from pbetc_ros.replay import replay

    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"trigger.strategy": "p-cetc", "loop.pacing": "lockstep",
                                                               "loop.telemetry_period": 0.2,
                                                               "loop.sensor_period": PERIOD}) as graph:
        monitor = graph.start("monitor", name="monitor_replay")  # the bag holds the live monitor's status
        sent = replay(recorded["bag"], rate=1.0, topics=["/pbetc/profile", "/pbetc/boundary_input",
                                                          "/pbetc/applied_input", "/diagnostics"],
                      wait_for=["monitor_replay"], domain_id=domain_id, timeout=60, lockstep=50).sent
        assert sent["/pbetc/profile"] == recorded["plant"]["profile_messages_sent"]
        watcher = StatusWatcher(domain_id)
        try:
            watcher.wait(lambda: watcher.values("pbetc/monitor_replay").get("processed", 0) >= sent["/pbetc/profile"],
                         60, "the replayed monitor to process every sample", [monitor])
        finally:
            watcher.close()
        assert monitor.stop() == 0
    live, again = recorded["monitor"], monitor.summary()
    assert again["updates"] == live["updates"] and again["lost_samples"] == live["lost_samples"] == 0
    assert again["V"] == pytest.approx(live["V"], rel=1e-12)
    assert again["W"] == pytest.approx(live["W"], rel=1e-9, abs=1e-12)


def _start_recording(tmp_path, domain_id):
    graph = Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2})
    recorder = graph.start("recorder", **{"record.output": str(tmp_path / "bag"), "record.compression": "zstd"})
    trigger = graph.start("trigger")
    plant = graph.start("plant", **{"loop.wait_for": ["trigger", "recorder"]})
    watcher = StatusWatcher(domain_id)
    try:
        watcher.wait(lambda: watcher.values("pbetc/recorder").get(status_key("written", "/pbetc/profile"), 0) > 3000,
                     60, "the recorder to write 3000 profiles", [recorder, trigger, plant])
    finally:
        watcher.close()
    return graph, recorder


def test_sigint_mid_run_leaves_a_complete_bag(tmp_path, domain_id):
    graph, recorder = _start_recording(tmp_path, domain_id)
    with graph:
        assert recorder.stop() == 0
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    bag = tmp_path / "bag"
    assert (bag / "metadata.yaml").is_file()
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        n = sum(c.msgcount for c in reader.connections if c.topic == "/pbetc/profile")
    assert n == recorder.summary()["written"]["/pbetc/profile"] > 3000
    assert repair_bag(bag)["complete"] is True


def test_sigkill_leaves_a_bag_that_repair_recovers(tmp_path, domain_id):
    graph, recorder = _start_recording(tmp_path, domain_id)
    with graph:
        recorder.proc.send_signal(signal.SIGKILL)
        recorder.proc.wait(10)
    bag = tmp_path / "bag"
    assert not (bag / "metadata.yaml").exists()
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "analyze", str(bag)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "repair" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "bag", "repair", str(bag)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "recovered" in proc.stdout
    result = analyze_bag(bag)
    assert result["topics"]["/pbetc/profile"]["count"] > 0


def test_bag_times_are_receive_and_source_timestamps(recorded):
    """logTime = receive time, publishTime = the sender's time (wall clock ns), as rosbag2 records them."""
    from pbetc_ros.bag import read_messages

    msgs = list(read_messages(recorded["bag"], topics=["/pbetc/profile"]))
    log = np.array([m.log_time_ns for m in msgs])
    pub = np.array([m.publish_time_ns for m in msgs])
    assert np.all(log >= pub)  # received after it was sent
    assert np.all(np.diff(pub) >= 0)  # the plant publishes in order
    span = (pub[-1] - pub[0]) / 1e9
    plant = recorded["plant"]
    assert span >= HORIZON / RTF * 0.98  # the real-time factor is a cap: never faster
    assert plant["reached_real_time_factor"] <= RTF * 1.02


def test_ctrl_c_during_replay_says_the_replay_is_partial(recorded, domain_id):
    """SIGINT mid-replay: exit code 130 and a line saying how much was published, not a silent 0.

    Without ``--wait-for`` the player starts at once, so the listener's discovery eats into the replay: at
    rate 0.1 the bag (recorded in about 2 wall s) takes about 20 s, far longer than discovery beside a busy CPU."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    import msg_schemas as ms

    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    proc = subprocess.Popen([sys.executable, "-m", "pbetc_core.cli", "replay", recorded["bag"], "--rate", "0.1",
                             "--topics", "/pbetc/profile"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node("replay_listener", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got = []
    node.create_subscription(ms.PROFILE.msg_class(), ms.PROFILE.name, got.append, ms.PROFILE.qos_profile())
    try:
        deadline = time.monotonic() + 60
        while len(got) < 10:
            assert proc.poll() is None, ("the replay ended before 10 replayed profiles arrived", len(got),
                                         proc.communicate())
            assert time.monotonic() < deadline, "no replayed profile arrived within 60 s"
            executor.spin_once(timeout_sec=0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
    assert proc.returncode == 130, out + err
    assert "interrupted: partial replay" in out and "Traceback" not in err, out + err
