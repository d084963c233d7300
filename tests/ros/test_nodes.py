"""Node behaviour with real processes: bad parameters, malformed messages, signals."""
import os
import signal
import time

import numpy as np
import pytest

import msg_schemas as ms
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.launch import Graph
from pbetc_ros.orchestration import StatusWatcher


@pytest.mark.parametrize("node, params, needle", [
    ("trigger", {"trigger.sigma": 1.5}, "sigma in (0, 1)"),
    ("trigger", {"trigger.B": 3000.0}, "(Bs)"),
    ("trigger", {"trigger.strategy": "p-petc", "trigger.h": 0.05}, "(hjgfs)"),
    ("monitor", {"trigger.eta": 0.05, "trigger.strategy": "p-stc"}, "(qptya)"),
    ("plant", {"plant.q": 1.0}, "Assumption 1"),
    ("plant", {"plant.lambda": "__import__('os')"}, "function not allowed"),
    ("plant", {"loop.sensor_period": 0.0015}, "multiple of plant.dt"),
    ("trigger", {"loop.profile_qos": "sometimes"}, "loop.profile_qos in ['best_effort', 'reliable']"),
    ("monitor", {"loop.run_id": 5962544178987911}, "loop.run_id"),
])
def test_bad_parameters_exit_nonzero_naming_the_condition(tmp_path, domain_id, node, params, needle):
    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id) as graph:
        proc = graph.start(node, **params)
        code = proc.proc.wait(60)
        out = proc.output()
    assert code == 2, out
    assert needle in out and "Traceback" not in out, out


def test_a_plant_whose_peers_never_come_says_what_it_saw_of_each(tmp_path, domain_id):
    """Alone in its domain, the plant gives up after loop.match_timeout with exit code 3, and its message says
    how far each peer got (here: no reader, no status), so that a failed start names the peer that is missing."""
    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id) as graph:
        proc = graph.start("plant", **{"loop.match_timeout": 1.0, "loop.wait_for": ["trigger", "monitor"]})
        code = proc.proc.wait(60)
        out = proc.output()
    assert code == 3, out
    assert "plant: error: subscriptions of trigger, monitor to pbetc/profile" in out, out
    assert "(seen: 0 of 2 profile readers; 0 input writers; pbetc/monitor: no status; pbetc/trigger: no status)" \
        in out, out
    assert "Traceback" not in out, out


@pytest.mark.parametrize("text", ["5962544178987911", "1e5", "0123", "true", "it's", "",
                                  '{"seed": 0, "links": ["a>b:delay=5ms"], "x": "it\'s"}'])
def test_a_string_parameter_reaches_the_node_as_that_string(text):
    """rcl reads ``-p`` values as YAML: a run id of decimal digits must not arrive as an integer."""
    import rclpy
    from rclpy.node import Node

    from pbetc_ros.launch import _param_arg

    context = rclpy.Context()
    rclpy.init(args=["--ros-args", "-p", _param_arg("loop.run_id", text)], context=context)
    try:
        node = Node("param_check", context=context)
        assert node.declare_parameter("loop.run_id", "").value == text
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def _wait_status(watcher, name, predicate, timeout, what, nodes):
    watcher.wait(lambda: predicate(watcher.values(name)), timeout, what, nodes)


def test_a_reader_with_a_plant_in_the_graph_but_no_sample_says_it_may_be_deaf(tmp_path, domain_id):
    """A profile publisher that never publishes (a plant waiting for its peers, or a reader left deaf after a
    crash): trigger and monitor name both causes on /diagnostics, after DEAF_AFTER_S."""
    from pbetc_ros.node import DEAF_AFTER_S

    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2}) as graph:
        nodes = [graph.start("trigger"), graph.start("monitor")]
        watcher = StatusWatcher(domain_id)
        try:
            watcher.node.create_publisher(ms.PROFILE.msg_class(), ms.PROFILE.name, ms.PROFILE.qos_profile())
            for name in ("pbetc/trigger", "pbetc/monitor"):
                _wait_status(watcher, name, lambda v: v.get("profile_publishers", 0) >= 1, 30,
                             f"{name} to see the publisher", nodes)
            for name in ("pbetc/trigger", "pbetc/monitor"):
                watcher.wait(lambda name=name: "no sample arrived" in watcher.latest.get(name, {}).get("message", ""),
                             DEAF_AFTER_S + 20, f"{name} to say no sample arrived", nodes)
                status = watcher.latest[name]
                assert status["level"] == ms.LEVEL_WARN and "Fast-DDS#5053" in status["message"], status
        finally:
            watcher.close()
        assert graph.stop() == {"trigger": 0, "monitor": 0}


def test_a_monitor_whose_inputs_the_plant_acknowledges_but_that_gets_none_says_it_may_be_deaf(tmp_path, domain_id):
    """An input publisher that never publishes while acknowledgements arrive (a monitor restarted after a crash
    was seen to match the trigger and to receive the plant's acknowledgements, but no input in 60 s, over
    UDPv4): the monitor says so on /diagnostics DEAF_AFTER_S after the acknowledgement, not before. The plant's
    acknowledgement of its own initial hold (epoch 0, an open-loop start) is no input: it does not count."""
    from pbetc_ros.node import DEAF_AFTER_S

    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2}) as graph:
        nodes = [graph.start("monitor")]
        watcher = StatusWatcher(domain_id)
        try:
            node = watcher.node
            node.create_publisher(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                  ms.BOUNDARY_INPUT.qos_profile())
            acks = node.create_publisher(ms.APPLIED_INPUT.msg_class(), ms.APPLIED_INPUT.name,
                                         ms.APPLIED_INPUT.qos_profile())
            _wait_status(watcher, "pbetc/monitor", lambda v: v.get("input_publishers", 0) >= 1
                         and acks.get_subscription_count() >= 1, 30, "the monitor and the publishers matched", nodes)
            acks.publish(ms.encode_boundary_input(0.0, 0.0, 0, epoch=0))  # the plant's initial hold
            _wait_status(watcher, "pbetc/monitor", lambda v: v.get("acknowledged", 0) >= 1, 30,
                         "the monitor to count the initial hold's acknowledgement", nodes)
            time.sleep(3.0)  # not a synchronisation: the gap a monitor counting from the hold would warn early by
            acks.publish(ms.encode_boundary_input(0.1, 1.5, 0, epoch=int(time.time() * 1e3)))
            sent = time.monotonic()
            _wait_status(watcher, "pbetc/monitor", lambda v: v.get("acknowledged", 0) >= 2, 30,
                         "the monitor to count the acknowledgement", nodes)
            early, early_at = watcher.latest["pbetc/monitor"], time.monotonic()
            watcher.wait(lambda: "did not arrive here" in watcher.latest.get("pbetc/monitor", {}).get("message", ""),
                         DEAF_AFTER_S + 20, "the monitor to say no input arrived", nodes)
            status = watcher.latest["pbetc/monitor"]
            assert status["level"] == ms.LEVEL_WARN and "Fast-DDS#5053" in status["message"], status
            assert time.monotonic() - sent >= DEAF_AFTER_S
            if early_at - sent < DEAF_AFTER_S:  # the monitor got the acknowledgement after it was sent
                assert "did not arrive here" not in early["message"], early
        finally:
            watcher.close()
        assert graph.stop() == {"monitor": 0}
    assert (tmp_path / "monitor.log").read_text().count("did not arrive here") == 1  # logged once


def test_malformed_profiles_are_rejected_counted_and_the_loop_goes_on(tmp_path, domain_id):
    graph = Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2})
    trigger = graph.start("trigger")
    watcher = StatusWatcher(domain_id)
    try:
        node = watcher.node
        pub = node.create_publisher(ms.PROFILE.msg_class(), ms.PROFILE.name, ms.PROFILE.qos_profile())
        inputs = []
        node.create_subscription(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                 lambda m: inputs.append(ms.decode_boundary_input(m)), ms.BOUNDARY_INPUT.qos_profile())
        # both sides matched: we see the trigger's subscription, the trigger reports our publisher
        _wait_status(watcher, "pbetc/trigger", lambda v: v.get("profile_publishers", 0) >= 1
                     and pub.get_subscription_count() >= 1, 30, "profile publisher matched on both sides", [trigger])
        x = np.linspace(0, 1, 201)
        u = 10 * x**2 * (x - 1) ** 2

        def good(t):
            return ms.encode_profile(t, u * np.exp(-t))

        nan = ms.encode_profile(0.002, u)
        nan.data = np.full(201, np.nan).tobytes()
        short = ms.encode_profile(0.003, u[:150])
        backwards = ms.encode_profile(0.0005, u)
        for msg in (good(0.0), good(0.001), nan, short, good(0.002), backwards, good(0.003), good(0.004)):
            pub.publish(msg)
        _wait_status(watcher, "pbetc/trigger", lambda v: v.get("samples", 0) + v.get("rejected", 0) >= 8, 30,
                     "the trigger to account for all 8 messages", [trigger])
        v = watcher.values("pbetc/trigger")
        assert v["samples"] == 5 and v["rejected"] == 3
        assert watcher.latest["pbetc/trigger"]["level"] == ms.LEVEL_WARN
        assert trigger.alive()
        watcher.wait(lambda: len(inputs) >= 1, 10, "the t = 0 boundary input", [trigger])
        assert all(inp.t in (0.0, 0.001, 0.002, 0.003, 0.004) for inp in inputs)
    finally:
        watcher.close()
        code = trigger.stop()
    assert code == 0
    summary = trigger.summary()
    assert summary["rejected_by_reason"] == {"non_finite": 1, "wrong_length": 1, "time_backwards": 1}
    assert "rejected profile sample" in trigger.output()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_every_node_cleanly(tmp_path, domain_id, sig):
    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2}) as graph:
        nodes = [graph.start("monitor"), graph.start("trigger"),
                 graph.start("plant", **{"loop.wait_for": ["trigger", "monitor"]})]
        watcher = StatusWatcher(domain_id)
        try:
            watcher.wait(lambda: watcher.values("pbetc/plant").get("profile_messages_sent", 0) > 200, 60,
                         "the loop to run", nodes)
        finally:
            watcher.close()
        _signal_each(nodes, sig)


def _signal_each(nodes, sig):
    for node in nodes:
        t0 = time.monotonic()
        node.proc.send_signal(sig)
        code = node.proc.wait(10)
        elapsed = time.monotonic() - t0
        out = node.output()
        assert code == 0 and elapsed < 5.0, (node.name, code, elapsed, out[-2000:])
        assert "Traceback" not in out, out
        assert node.summary()["node"] == node.name  # counters written on the way out
        with pytest.raises(ProcessLookupError):
            os.killpg(node.proc.pid, 0)  # no process left in the node's group
        node.stop()


def test_monitor_checks_the_barrier_for_the_robust_variant_too(tmp_path, domain_id):
    """A profile that grows while the input is held makes V exceed the barrier; with trigger.robust the
    monitor used to report barrier_respected = true without checking. Here the test plays plant and trigger:
    it publishes the profile, the decision and its acknowledgement, and the two statuses the monitor
    waits for."""
    from pbetc_core import ProfileFunctionals, load_config

    x = np.linspace(0, 1, 201)
    u0 = 10 * x**2 * (x - 1) ** 2
    U0 = ProfileFunctionals(load_config(PAPER_EXAMPLE_YAML).design()).control(u0)  # d = 0 at t = 0 (etcla)
    epoch, n = 1_765_000_000_000, 50
    graph = Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {"loop.telemetry_period": 0.2, "trigger.robust": True})
    monitor = graph.start("monitor")
    watcher = StatusWatcher(domain_id)
    try:
        node = watcher.node
        prof = node.create_publisher(ms.PROFILE.msg_class(), ms.PROFILE.name, ms.PROFILE.qos_profile())
        inp = node.create_publisher(ms.BOUNDARY_INPUT.msg_class(), ms.BOUNDARY_INPUT.name,
                                    ms.BOUNDARY_INPUT.qos_profile())
        ack = node.create_publisher(ms.APPLIED_INPUT.msg_class(), ms.APPLIED_INPUT.name, ms.APPLIED_INPUT.qos_profile())
        diag = node.create_publisher(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, ms.DIAGNOSTICS.qos_profile())
        _wait_status(watcher, "pbetc/monitor", lambda v: v.get("profile_publishers", 0) >= 1
                     and all(p.get_subscription_count() >= 1 for p in (prof, inp, ack, diag)), 30,
                     "the monitor matched on every topic", [monitor])
        inp.publish(ms.encode_boundary_input(0.0, U0, 0, epoch))
        ack.publish(ms.encode_boundary_input(0.0, U0, 0, epoch))  # applied at once
        for i in range(n):
            prof.publish(ms.encode_profile(i * 0.001, u0 * (1 + 20 * i * 0.001)))  # grows: V rises above the barrier
        t_end = (n - 1) * 0.001
        diag.publish(ms.encode_status("pbetc/trigger", ms.LEVEL_OK, "fake", {
            "t": t_end, "epoch": epoch, "loop_start_t": 0.0, "barrier_start_t": 0.0, "last_j": 0}, t_end))
        diag.publish(ms.encode_status("pbetc/plant", ms.LEVEL_OK, "fake", {
            "sim_time": t_end, "held_epoch": epoch, "held_j": 0, "finished": True}, t_end))  # nothing more to apply
        _wait_status(watcher, "pbetc/monitor", lambda v: v.get("processed", 0) >= n, 30,
                     "the monitor to process every sample", [monitor])
    finally:
        watcher.close()
        code = monitor.stop()
    assert code == 0
    s = monitor.summary()
    assert s["barrier_violations"] > 0 and s["barrier_respected"] is False, s
    assert s["worst_V_over_barrier"] > 1 and s["epochs"] == 1
    assert "exceeds the barrier" in monitor.output()


def test_ready_peers_wants_the_input_match_once_a_trigger_is_in_the_graph():
    """The plant's start handshake (pbetc_ros.common.ready_peers): every peer sees the profile; with a
    trigger in the graph, a peer that reports ``input_publishers`` must have matched its writer too (the
    input is latched with depth 1, so a late match gets only the newest); a recorder that does not record
    the input reports none and is not held to it."""
    from pbetc_ros.common import ready_peers

    statuses = {"pbetc/monitor": {"values": {"profile_publishers": 1, "input_publishers": 0}},
                "pbetc/recorder": {"values": {"profile_publishers": 1}},
                "pbetc/trigger": {"values": {"profile_publishers": 1}},
                "pbetc/viz": {"values": {"profile_publishers": 0}}}
    wanted = {"pbetc/monitor", "pbetc/recorder", "pbetc/trigger"}
    assert ready_peers(statuses, wanted) == wanted
    assert ready_peers(statuses, wanted, inputs=True) == {"pbetc/recorder", "pbetc/trigger"}
    statuses["pbetc/monitor"]["values"]["input_publishers"] = 1
    assert ready_peers(statuses, wanted | {"pbetc/viz"}, inputs=True) == wanted
