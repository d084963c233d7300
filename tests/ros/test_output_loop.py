"""Output feedback over DDS: real plant, trigger, monitor and recorder processes, lockstep pacing (exact and
independent of the machine's load).

* the loop equals the offline simulate_output (plain engine) event for event, inputs to the last bit;
* the trigger has no subscription to the profile, seen from the graph by a separate participant;
* every reading the plant sent reached the trigger, none lost or rejected;
* the monitor's independent estimate agrees with the trigger's V^ and W^ (1e-12 relative) and it judges
  the true V against the same barrier;
* the bag's bytes per topic: the controller's side carries over 100x fewer bytes than the 1 ms profile.
"""
import time

import numpy as np
import pytest
import rclpy
from rclpy.signals import SignalHandlerOptions

import msg_schemas as ms
from pbetc_core import load_config
from pbetc_core.config import OUTPUT_DEFAULTS
from pbetc_core.output_scenario import output_scenario
from pbetc_core.simulate_output import simulate_output
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.analysis import analyze_bag
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph

PERIOD = 0.01
OUTPUT = {"trigger.feedback": "output", "observer.measurement_period": PERIOD}


def graph_view(domain_id, out):
    """After the plant's clock starts: who subscribes to what, from a participant of our own."""
    def look(graph):
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node("pbetc_test_graph", context=context)
        try:
            deadline = time.monotonic() + 60  # discovery of a new participant: seconds beside a busy CPU
            while not (("trigger", "/") in node.get_node_names_and_namespaces()
                       and node.count_subscribers("/pbetc/measurement") >= 3):
                assert time.monotonic() < deadline, "the test's participant did not discover the trigger in 60 s"
                time.sleep(0.05)
            out["trigger_subscriptions"] = {n for n, _ in node.get_subscriber_names_and_types_by_node("trigger", "/")}
            out["profile_subscribers"] = node.count_subscribers("/pbetc/profile")
            out["measurement_subscribers"] = node.count_subscribers("/pbetc/measurement")
        finally:
            node.destroy_node()
            context.try_shutdown()
    return look


FASTER = {"observer.corner": "P11", "observer.rate": 2.0}
"""The faster observer (docs/observer.md): its own gains, which the trigger and the monitor each take from the
parameters."""


@pytest.mark.parametrize("strategy, fewer, observer", [("p-cetc", 100, {}), ("p-petc", 10, {}),
                                                       ("p-cetc", 100, FASTER)], ids=["p-cetc", "p-petc", "p-cetc-P11"])
def test_output_feedback_loop_over_dds_equals_simulate_output(tmp_path, domain_id, strategy, fewer, observer):
    """``fewer``: how many times fewer bytes the controller's side carries than the profile (1 ms for CETC, the
    check period h = 10 ms for PETC); ``observer``: observer.* parameters beside the defaults."""
    horizon = 4.0  # at most 2x real time (lockstep's cap): the monitor sees several of the trigger's statuses
    seen: dict = {}
    run = run_graph(tmp_path, str(PAPER_EXAMPLE_YAML),
                    LoopOptions(strategy, horizon, 2.0, c=1.0, pacing="lockstep", domain_id=domain_id,
                                extra={**OUTPUT, **observer},
                                record=True, authenticate=False),  # bytes of output feedback alone: the tags
                    LoopHooks(after_start=graph_view(domain_id, seen)))  # add 96 per message (docs/security.md)
    plant, trig, mon = run["plant"], run["trigger"], run["monitor"]
    assert run["codes"] == {"recorder": 0, "monitor": 0, "trigger": 0, "plant": 0}, run["codes"]

    # from the graph: the trigger reads the measurement and the inputs' acknowledgements, never the profile
    assert "/pbetc/measurement" in seen["trigger_subscriptions"]
    assert "/pbetc/profile" not in seen["trigger_subscriptions"], seen
    assert seen["profile_subscribers"] == 2 and seen["measurement_subscribers"] == 3, seen  # monitor, recorder
    assert trig["profile_subscriptions"] == 0

    # every reading the plant sent reached the trigger
    readings = int(round(horizon / PERIOD)) + 1
    assert plant["measurement_messages_sent"] == readings == trig["samples"] == trig["readings"]
    assert trig["lost_samples"] == 0 and trig["rejected"] == 0 and trig["unknown_inputs"] == 0

    # event for event the offline loop
    cfg = load_config(PAPER_EXAMPLE_YAML).override(**{"trigger.strategy": strategy, "trigger.c": 1.0}, **OUTPUT,
                                                   **observer)
    ref = simulate_output(output_scenario(cfg), horizon=horizon, engine="plain")
    assert trig["updates"] == ref.updates >= 2
    np.testing.assert_array_equal(trig["event_times"], ref.event_times)
    np.testing.assert_array_equal(trig["inputs"], ref.inputs)
    if observer:  # the parameters reached the trigger: the default observer's loop is another one
        default = simulate_output(output_scenario(cfg.override(**{k: OUTPUT_DEFAULTS[k] for k in observer})),
                                  horizon=horizon, engine="plain")
        assert not np.array_equal(default.inputs[:2], ref.inputs[:2]), (default.inputs, ref.inputs)

    # the monitor's estimate, from its own copies of the streams, equals the trigger's
    assert mon["feedback"] == "output" and mon["readings"] == readings and mon["processed"] == readings
    assert mon["crosscheck_compared"] >= 2  # a status every 0.5 s wall, each compared; the cap: the run >= 2 s
    assert mon["crosscheck_max_rel_V"] <= 1e-12 and mon["crosscheck_max_rel_W"] <= 1e-12
    assert mon["barrier_violations"] == 0 and mon["updates"] == trig["updates"]
    assert mon["true_V_compared"] == readings  # the true V at every reading, against the same barrier
    assert mon["worst_true_V_over_barrier"] is not None

    # the bag: the profile stays the ground truth; the controller's side is a scalar every 10 ms
    analysis = analyze_bag(run["bag"])
    assert "output feedback" in analysis["barrier_note"]  # the state-feedback recomputation would mislead
    topics = analysis["topics"]
    assert topics["/pbetc/measurement"]["count"] == readings
    assert topics["/pbetc/profile"]["count"] == plant["profile_messages_sent"]
    controller = sum(topics[t]["bytes"] for t in ("/pbetc/measurement", "/pbetc/boundary_input",
                                                  "/pbetc/applied_input"))
    assert topics["/pbetc/profile"]["bytes"] > fewer * controller, topics


def test_malformed_readings_are_rejected_counted_and_the_trigger_goes_on(tmp_path, domain_id):
    """Non-finite, wrongly framed and out-of-order readings: rejected, counted by reason, never an input."""
    from pbetc_ros.launch import Graph
    from pbetc_ros.orchestration import StatusWatcher

    graph = Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id,
                  {"loop.telemetry_period": 0.2, "loop.measurement_qos": "reliable", **OUTPUT})
    trigger = graph.start("trigger")
    watcher = StatusWatcher(domain_id)
    try:
        node = watcher.node
        pub = node.create_publisher(ms.MEASUREMENT.msg_class(), ms.MEASUREMENT.name,
                                    ms.measurement_topic("reliable").qos_profile())
        inputs = []
        node.create_subscription(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                 lambda m: inputs.append(ms.decode_boundary_input(m)), ms.BOUNDARY_INPUT.qos_profile())
        watcher.wait(lambda: watcher.values("pbetc/trigger").get("sensor_publishers", 0) >= 1
                     and pub.get_subscription_count() >= 1, 30, "the measurement matched on both sides", [trigger])
        nan = ms.encode_measurement(0.02, 0.0)
        nan.temperature = float("nan")
        framed = ms.encode_measurement(0.02, 0.1)
        framed.header.frame_id = "pbetc_grid"
        for msg in (ms.encode_measurement(0.0, 0.1), ms.encode_measurement(0.01, 0.09), nan, framed,
                    ms.encode_measurement(0.02, 0.08), ms.encode_measurement(0.005, 0.1),
                    ms.encode_measurement(0.03, 0.07), ms.encode_measurement(0.04, 0.06)):
            pub.publish(msg)
        watcher.wait(lambda: watcher.values("pbetc/trigger").get("samples", 0)
                     + watcher.values("pbetc/trigger").get("rejected", 0) >= 8, 30,
                     "the trigger to account for all 8 readings", [trigger])
        assert watcher.values("pbetc/trigger")["samples"] == 5
        watcher.wait(lambda: len(inputs) >= 1, 10, "the t = 0 boundary input", [trigger])
        assert all(inp.t in (0.0, 0.01, 0.02, 0.03, 0.04) for inp in inputs)
        assert trigger.alive()
    finally:
        watcher.close()
        code = trigger.stop()
    assert code == 0
    summary = trigger.summary()
    assert summary["rejected_by_reason"] == {"non_finite": 1, "wrong_frame": 1, "time_backwards": 1}
    assert summary["profile_subscriptions"] == 0 and "rejected reading" in trigger.output()


@pytest.mark.parametrize("params, needle", [
    ({"observer.measurement_period": 0.0015}, "multiple"),
    ({"loop.pacing": "lockstep", "loop.measurement_qos": "best_effort"}, "loop.measurement_qos reliable"),
])
def test_bad_output_parameters_exit_nonzero_naming_the_condition(tmp_path, domain_id, params, needle):
    from pbetc_ros.launch import Graph

    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id) as graph:
        proc = graph.start("trigger", **{**OUTPUT, **params})
        code = proc.proc.wait(60)
        out = proc.output()
    assert code == 2, out
    assert needle in out and "Traceback" not in out, out
