"""Nodes that survive faults, on one host: crash and restart of trigger and plant, a silent plant,
two namespaced loops on one domain. Real processes over real DDS; bounded waits on events."""
import signal
import time

import pytest

import msg_schemas as ms
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.launch import Graph
from pbetc_ros.orchestration import StatusWatcher
from pbetc_ros.summaries import status_key

PETC = {"trigger.strategy": "p-petc", "trigger.c": 1.0, "loop.sensor_period": 0.01, "loop.telemetry_period": 0.2}
# a node (re)joining a running loop must keep up with it from its first sample: 200 samples per wall second, where
# at 5x real time a busy machine kept a restarted monitor, or a restarted trigger, over ten seconds behind for a
# minute (the restarted trigger's inputs then acted seconds late and the loop diverged)
REJOIN = RESTART = {**PETC, "loop.real_time_factor": 2.0}


def start_loop(graph, record=False, **plant):
    peers = ["trigger", "monitor"] + (["recorder"] if record else [])
    nodes = []
    if record:
        nodes.append(graph.start("recorder", **{"record.output": str(graph.out / "bag")}))
    nodes += [graph.start("monitor"), graph.start("trigger"), graph.start("plant", **{"loop.wait_for": peers, **plant})]
    return nodes


def values(watcher, ns, node):
    return watcher.values(ms.peer_status_name(ns, node))


def wait_sim_time(watcher, t, nodes, ns="/", timeout=90):
    """Until the plant reached t and the watcher has heard the trigger and the monitor too (matching is
    per writer: the plant's status can arrive long before the others')."""
    watcher.wait(lambda: values(watcher, ns, "plant").get("sim_time", 0) >= t
                 and "updates" in values(watcher, ns, "trigger") and "processed" in values(watcher, ns, "monitor"),
                 timeout, f"the plant in {ns} to reach t = {t:g} s, with trigger and monitor statuses heard", nodes)


def crash_safe(graph):
    """UDP only for the nodes of a test that SIGKILLs one and starts it again: over Fast DDS shared memory a
    reader restarted after a crash can match its writer and yet never receive a sample (eProsima/Fast-DDS
    #5053; seen here once in 40 restarts: the new trigger heard nothing in 60 s). Over UDPv4 it was seen once
    too (a restarted monitor got the plant's samples but no input in 60 s, beside another job), so it is rarer
    here, not gone. Not what these tests are about; docs/limits.md tells users."""
    graph.env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    return graph


def recorder_settled(watcher, ns):
    """A predicate: true once two successive statuses of the recorder in ``ns`` report the same profile count
    (call it after the plant finished; statuses are events, one every ``loop.telemetry_period``)."""
    name, key = ms.peer_status_name(ns, "recorder"), status_key("received", f"{ns}/pbetc/profile")
    seen = {"status": None, "count": None}

    def settled():
        status = watcher.latest.get(name)
        if status is None or status is seen["status"]:
            return False
        count = status.get("values", {}).get(key)
        done = count is not None and count == seen["count"]
        seen.update(status=status, count=count)
        return done
    return settled


def kill(node):
    node.proc.send_signal(signal.SIGKILL)
    node.proc.wait(10)


def test_trigger_killed_and_restarted_mid_run(tmp_path, domain_id):
    """The plant keeps its last input (never zero, never an older one); the new trigger starts a new epoch
    with an event at its first sample (or the newest one once it knows what the plant holds) and a fresh
    barrier; the monitor reports the outage and judges the
    barrier per epoch, respected from the restart on."""
    with crash_safe(Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, RESTART)) as graph:
        monitor, trigger, plant = start_loop(graph)
        watcher = StatusWatcher(domain_id)
        try:
            wait_sim_time(watcher, 8.0, [monitor, trigger, plant])
            kill(trigger)
            old = trigger.summary()
            held = values(watcher, "/", "plant")
            watcher.wait(lambda: values(watcher, "/", "monitor").get("trigger_outages", 0) >= 1, 30,
                         "the monitor to notice that the trigger is gone", [monitor, plant])
            t_kill = values(watcher, "/", "plant")["sim_time"]
            new = graph.start("trigger", label="trigger_restarted")
            watcher.wait(lambda: values(watcher, "/", "plant").get("held_epoch", 0) > held.get("held_epoch", 0)
                         and values(watcher, "/", "monitor").get("epochs", 0) >= 2, 60,
                         "the plant to apply the new epoch's first input", [monitor, new, plant])
            wait_sim_time(watcher, t_kill + 10.0, [monitor, new, plant])
        finally:
            watcher.close()
        # the monitor first: the graph stops the last started first, and a monitor that outlived the restarted
        # trigger by its trigger timeout (2 s) would count the stop as a second outage (seen once: the plant
        # took 2 s to stop under load)
        assert monitor.stop() == 0
        assert graph.stop() == {"monitor": 0, "trigger": -signal.SIGKILL, "plant": 0, "trigger_restarted": 0}
    p, m, t2 = plant.summary(), monitor.summary(), new.summary()
    assert "may be deaf" not in monitor.output()  # it heard the new trigger's inputs
    applied = [r for r in p["inputs"] if r["outcome"] == "applied"]
    keys = [(r["epoch"], r["j"]) for r in applied]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)  # strictly increasing: never an older input
    assert all(r["U"] != 0.0 for r in applied)
    assert t2["epoch"] > max(e for e, _ in keys if e != t2["epoch"])
    first_new = next(r for r in applied if r["epoch"] == t2["epoch"])
    # its first sample, or the newest one when it learned what the plant holds (a later one: the older ones
    # are history, and U_0 decided from them would act only when it reaches the plant)
    assert first_new["j"] == 0 and first_new["t_j"] == pytest.approx(t2["loop_start_t"])
    assert t2["waited_samples"] >= 1 and t2["loop_start_t"] >= t2["first_sample_t"], t2
    if t2["gaps"] == 0:  # the newest of the samples that came while it waited, not the oldest
        newest = t2["first_sample_t"] + (t2["waited_samples"] - 1) * t2["sensor_period"]
        assert t2["loop_start_t"] == pytest.approx(newest, abs=1e-6), t2
    # its barrier starts where U_0 acted, not where it was decided (pbetc_core.actuation)
    assert t2["barrier_start_t"] == pytest.approx(first_new["applied_t"]), t2
    assert m["epochs"] == 2 and m["trigger_outages"] == 1 and m["trigger_outage_s"] > 0
    assert m["open_loop_s"] >= m["trigger_outage_s"]
    assert m["barrier_violations_by_epoch"].get(str(t2["epoch"]), 0) == 0
    assert old is None  # a SIGKILLed trigger writes no summary; the plant's and monitor's records tell the story


def test_plant_silence_is_stale_and_resuming_is_no_event_storm(tmp_path, domain_id):
    """SIGSTOP of the plant: trigger and monitor report STALE (their silence timeout is 0.5 s; how much later the
    status says so depends on the machine's load, so it is not asserted); on SIGCONT the plant catches up and the
    loop goes on with at most one forced update, never a storm."""
    params = {**PETC, "loop.real_time_factor": 5.0, "loop.silence_timeout": 0.5}
    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, params) as graph:
        monitor, trigger, plant = start_loop(graph)
        watcher = StatusWatcher(domain_id)
        try:
            wait_sim_time(watcher, 10.0, [monitor, trigger, plant])
            before = values(watcher, "/", "trigger")["updates"]
            plant.proc.send_signal(signal.SIGSTOP)
            try:
                watcher.wait(lambda: watcher.latest.get("pbetc/trigger", {}).get("level") == ms.LEVEL_STALE
                             and watcher.latest.get("pbetc/monitor", {}).get("level") == ms.LEVEL_STALE, 10,
                             "trigger and monitor to report STALE", [monitor, trigger])
                time.sleep(1.0)  # the plant stays silent a while longer: nothing to wait for, a fault to inject
            finally:
                plant.proc.send_signal(signal.SIGCONT)
            t_resume = values(watcher, "/", "plant")["sim_time"]
            wait_sim_time(watcher, t_resume + 10.0, [monitor, trigger, plant])
            watcher.wait(lambda: watcher.latest.get("pbetc/trigger", {}).get("level") != ms.LEVEL_STALE, 10,
                         "the trigger to leave STALE", [trigger])
            after = values(watcher, "/", "trigger")
        finally:
            watcher.close()
    # a resumed plant is not an event storm (one check every 10 ms: a storm is hundreds); real time, so a busy
    # machine's late samples can cost an update or two more than the one forced
    assert after["updates"] - before <= 6, after
    assert after["forced_events"] <= 1


def test_a_trigger_that_falls_behind_is_behind_not_gone(tmp_path, domain_id):
    """SIGSTOP of the trigger until the monitor gives up on it, then SIGCONT: the trigger works through its backlog
    in the same epoch, says how far behind it is (WARN), and the monitor charges no outage and no open loop for
    it (a stall, counted), where a trigger that never comes back would be an outage. At real-time factor 2 (200
    samples a second) a trigger works through its backlog even on a busy machine."""
    with Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, {**PETC, "loop.real_time_factor": 2.0}) as graph:
        monitor, trigger, plant = start_loop(graph)
        watcher = StatusWatcher(domain_id)
        try:
            wait_sim_time(watcher, 5.0, [monitor, trigger, plant])
            trigger.proc.send_signal(signal.SIGSTOP)
            try:
                watcher.wait(lambda: values(watcher, "/", "monitor").get("trigger_outages", 0) >= 1, 30,
                             "the monitor to give up on the stopped trigger", [monitor, plant])
            finally:
                trigger.proc.send_signal(signal.SIGCONT)
            watcher.wait(lambda: values(watcher, "/", "monitor").get("trigger_stalls", 0) >= 1
                         and values(watcher, "/", "monitor").get("trigger_outages", 1) == 0, 60,
                         "the monitor to hear the trigger again and take the outage back", [monitor, trigger, plant])
        finally:
            watcher.close()
        assert graph.stop() == {"monitor": 0, "trigger": 0, "plant": 0}
    m, t = monitor.summary(), trigger.summary()
    assert m["trigger_stalls"] >= 1 and m["trigger_outages"] == 0 and m["trigger_outage_s"] == 0.0
    # stopped past the timeout, its first sample after SIGCONT was at least one period late against the schedule
    assert m["epochs"] == 1 and t["backlog_max_s"] >= PETC["loop.sensor_period"] / 2.0


def test_restarted_plant_gets_the_acting_input_at_once(tmp_path, domain_id):
    """Kill the plant and start another: the latched input reaches it before its clock starts (not at the
    next event, which can be seconds away), and the trigger starts a new loop on the new plant's samples."""
    with crash_safe(Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, RESTART)) as graph:
        monitor, trigger, plant = start_loop(graph)
        watcher = StatusWatcher(domain_id)
        try:
            wait_sim_time(watcher, 15.0, [monitor, trigger, plant])
            kill(plant)
            plant2 = graph.start("plant", label="plant_restarted", **{"loop.wait_for": ["trigger", "monitor"]})
            watcher.wait(lambda: values(watcher, "/", "trigger").get("plant_restarts", 0) >= 1, 60,
                         "the trigger to see the restarted plant", [monitor, trigger, plant2])
            wait_sim_time(watcher, 5.0, [monitor, trigger, plant2])
        finally:
            watcher.close()
    p2, t = plant2.summary(), trigger.summary()
    first = p2["inputs"][0]
    # the input acting when the old plant died, latched: not the new loop's U_0, which the trigger decides on
    # the new plant's first sample (and which may be published, still in flight, just before the latched
    # input is taken), nor a later event
    # (a trigger behind the old plant can still decide on its last samples after the kill: the old loop's last
    # send is the one before the new loop's first, whose t_j starts again from the new plant's clock)
    restart = next((k for k in range(1, len(t["sends"])) if t["sends"][k]["t_j"] < t["sends"][k - 1]["t_j"]),
                   len(t["sends"]))
    acting = t["sends"][restart - 1]
    assert (first["epoch"], first["j"]) == (acting["epoch"], acting["j"]) and first["outcome"] == "applied", \
        (first, t["sends"])
    assert first["received_wall"] - p2["clock_started_wall"] < 3.0  # before its clock started, or just after
    assert first["applied_t"] == 0.0


def test_two_namespaced_loops_on_one_domain_do_not_cross_talk(tmp_path, domain_id):
    """Two loops, /line_a and /line_b, on one domain. Line b also runs its sensor stream BEST_EFFORT
    (``loop.profile_qos``), which every node of that loop must agree on; its bag says so. One clock per
    domain (docs/ros.md): line b's plant runs with ``loop.publish_clock: false``, so /clock has one
    publisher and both bags hold one clock (stamps that only increase) that line a's plant sent."""
    qos = {"/line_a": "reliable", "/line_b": "best_effort"}
    clock = {"/line_a": True, "/line_b": False}
    graphs = {ns: Graph(tmp_path / ns.strip("/"), str(PAPER_EXAMPLE_YAML), domain_id,
                        {**PETC, "loop.real_time_factor": 5.0, "loop.horizon": 20.0, "loop.profile_qos": qos[ns],
                         # line a: every sample taken however loaded the machine is (lockstep needs reliable)
                         "loop.pacing": "lockstep" if qos[ns] == "reliable" else "realtime"},
                        namespace=ns)
              for ns in ("/line_a", "/line_b")}
    watcher = StatusWatcher(domain_id)
    try:
        nodes = {ns: start_loop(g, record=True, **{"loop.publish_clock": clock[ns]}) for ns, g in graphs.items()}
        everything = [n for ns in nodes for n in nodes[ns]]
        for ns in graphs:
            watcher.wait(lambda ns=ns: values(watcher, ns, "plant").get("sim_time", 0) > 0, 90,
                         f"the plant in {ns} to start its clock", everything)
        clock_publishers = watcher.node.count_publishers("/clock")  # both plants are up and running
        for ns in graphs:
            watcher.wait(lambda ns=ns: bool(values(watcher, ns, "plant").get("finished")), 90,
                         f"the plant in {ns} to reach the horizon", everything)
        for ns in graphs:
            if qos[ns] == "reliable":
                watcher.wait(lambda ns=ns: values(watcher, ns, "recorder").get(
                    status_key("received", f"{ns}/pbetc/profile"), 0) >= 2001, 30, f"the recorder in {ns}", everything)
            else:  # a lost sample never comes: done once two statuses after the plant finished show one count
                watcher.wait(recorder_settled(watcher, ns), 30, f"the recorder in {ns} to settle", everything)
    finally:
        watcher.close()
        for g in graphs.values():
            g.stop()
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    assert clock_publishers == 1
    clock_sent = {ns: plants[3].summary()["clock_messages_sent"] for ns, plants in nodes.items()}
    assert clock_sent["/line_a"] > 0 and clock_sent["/line_b"] == 0, clock_sent
    for ns, (_recorder, monitor, trigger, plant) in nodes.items():
        t, p = trigger.summary(), plant.summary()
        applied = [(r["epoch"], r["j"]) for r in p["inputs"] if r["outcome"] == "applied"]
        assert applied == sorted(set(applied)) and set(applied) <= {(r["epoch"], r["j"]) for r in t["sends"]}, ns
        assert p["profile_messages_sent"] == 2001
        if qos[ns] == "reliable":  # every sample and every input arrives
            m = monitor.summary()
            assert t["updates"] == p["boundary_input_applied"] == m["updates"], \
                (ns, t["sends"], p["inputs"], {k: m[k] for k in ("boundary_input_received", "inputs_unseen",
                                                                 "input_publishers", "actuation")})
            assert t["samples"] == 2001
        else:  # a lost sample is a gap: counted, and handled by the PETC gap rule (covered or a forced event)
            assert 0 < t["samples"] and t["samples"] + t["lost_samples"] <= 2001, t  # a lost last sample is unseen
            assert t["gaps_covered"] + t["forced_events"] <= t["gaps"], t
        with AnyReader([graphs[ns].out / "bag"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            topics = {c.topic for c in reader.connections}
            other = "/line_b" if ns == "/line_a" else "/line_a"
            assert not [tp for tp in topics if tp.startswith(other)], topics
            assert f"{ns}/pbetc/profile" in topics
            epochs = {reader.deserialize(raw, c.msgtype).vector.z for c, _, raw in
                      reader.messages(connections=[c for c in reader.connections
                                                   if c.topic == f"{ns}/pbetc/boundary_input"])}
            assert epochs == {float(t["epoch"])}  # only its own trigger's inputs
            clocks = [c for c in reader.connections if c.topic == "/clock"]
            stamps = [(m.clock.sec, m.clock.nanosec) for m in (reader.deserialize(raw, c.msgtype) for c, _, raw in
                                                               reader.messages(connections=clocks))]
            assert 0 < len(stamps) <= clock_sent["/line_a"] and stamps == sorted(set(stamps)), ns  # one clock
        with open(next((graphs[ns].out / "bag").glob("*.mcap")), "rb") as f:
            offered = next(c for c in make_reader(f).get_summary().channels.values()
                           if c.topic == f"{ns}/pbetc/profile").metadata["offered_qos_profiles"]
        assert f"reliability: {1 if qos[ns] == 'reliable' else 2}\n" in offered, offered  # rosbag2's integers


def test_monitor_and_recorder_killed_and_restarted_mid_run(tmp_path, domain_id):
    """SIGKILL of the monitor and the recorder leaves the loop alone; the restarted monitor gets the latched
    input, its acknowledgement and the trigger's status at once and joins the running loop (seeded from the
    trigger); the restarted recorder writes a new bag; the old one is readable after ``pbetc bag repair``."""
    from pbetc_ros.analysis import analyze_bag
    from pbetc_ros.bag import repair_bag

    with crash_safe(Graph(tmp_path, str(PAPER_EXAMPLE_YAML), domain_id, REJOIN)) as graph:
        recorder, monitor, trigger, plant = start_loop(graph, record=True)
        watcher = StatusWatcher(domain_id)
        try:
            wait_sim_time(watcher, 10.0, [recorder, monitor, trigger, plant])
            kill(monitor)
            kill(recorder)
            monitor2 = graph.start("monitor", label="monitor_restarted")
            recorder2 = graph.start("recorder", label="recorder_restarted",
                                    **{"record.output": str(tmp_path / "bag_restarted")})
            try:
                watcher.wait(lambda: values(watcher, "/", "monitor").get("seeded_from_trigger") == 1  # 0/1 there
                             and values(watcher, "/", "monitor").get("processed", 0) > 0, 60,
                             "the restarted monitor to join the running loop", [monitor2, trigger, plant])
            except TimeoutError as e:
                raise AssertionError(f"{e}; its status {values(watcher, '/', 'monitor')}; the trigger's "
                                     f"{values(watcher, '/', 'trigger')}; its log:\n{monitor2.output()[-3000:]}") from e
            t_join = values(watcher, "/", "plant")["sim_time"]
            wait_sim_time(watcher, t_join + 10.0, [monitor2, recorder2, trigger, plant])
        finally:
            watcher.close()
        codes = graph.stop()
    assert codes == {"recorder": -signal.SIGKILL, "monitor": -signal.SIGKILL, "trigger": 0, "plant": 0,
                     "monitor_restarted": 0, "recorder_restarted": 0}, codes
    p, t, m2 = plant.summary(), trigger.summary(), monitor2.summary()
    assert "may be deaf" not in monitor2.output()
    # the loop never noticed: every decision of the one trigger epoch applied, none stale or repeated twice
    applied = {(r["epoch"], r["j"]) for r in p["inputs"] if r["outcome"] == "applied"}
    sent = [(r["epoch"], r["j"]) for r in t["sends"]]
    # all but the last, which can be in flight when the graph stops
    assert set(sent[:-1]) <= applied <= set(sent) and p["boundary_input_stale"] == 0
    assert t["epoch"] == max(e for e, _ in applied) and len({e for e, _ in applied}) == 1
    # the restarted monitor: the latched input and its acknowledgement at once, then judged the barrier
    assert m2["seeded_from_trigger"] and m2["acknowledged"] >= 1 and m2["updates"] >= 1
    assert m2["epochs"] == 1 and m2["barrier_respected"] is True, m2
    old = tmp_path / "bag"
    assert not (old / "metadata.yaml").exists()  # its writer died
    assert repair_bag(old)["total_recovered"] > 0
    before, after = analyze_bag(old), analyze_bag(tmp_path / "bag_restarted")
    assert before["topics"]["/pbetc/profile"]["count"] > 0 and after["topics"]["/pbetc/profile"]["count"] > 0
    assert after["topics"]["/pbetc/boundary_input"]["count"] >= 1  # the latched input, before any new event
