"""The closed loop across emulated hosts: plant on host plant, trigger on controller,
monitor and recorder on monitor, DDS over the lab's links only; ideal, lossy and broken links.

Every run is at real-time factor 1 (network runs) with the shortest horizon the assertion needs.
"""
import numpy as np
import pytest

from netlab import NetworkSpec
from pbetc_core import load_config, simulate
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.analysis import analyze_bag
from pbetc_ros.lab import LAB_HOSTS, LabLoop
from pbetc_ros.launch import Graph
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph
from pbetc_ros.report.summary import DEMO_KEYS, summarize

PAPER = str(PAPER_EXAMPLE_YAML)
PERIOD = 0.01  # p-petc, h = 10 ms


def lab_run(tmp_path, domain_id, tracker, network, horizon, record=False, pacing="realtime"):
    return run_graph(tmp_path, PAPER, LoopOptions("p-petc", horizon, 1.0, c=1.0, sensor_period=PERIOD,
                                                  domain_id=domain_id, network=network, record=record,
                                                  pacing=pacing),
                     LoopHooks(after_start=lambda graph: tracker.note()))


def applied(plant):
    return [r for r in plant["inputs"] if r["outcome"] == "applied"]


def test_ideal_lab_loop_matches_one_host_and_its_traffic_crosses_the_links(tmp_path, domain_id, no_leftovers):
    horizon = 12.0  # events at 0 and 5.29 s
    # lockstep capped at real time: the same rates on the links as a real-time run, and exact results
    run = lab_run(tmp_path / "lab", domain_id, no_leftovers, NetworkSpec(), horizon, record=True, pacing="lockstep")
    # the same loop on one host (loopback DDS) at the same real-time factor: the network is the only difference
    one_host = run_graph(tmp_path / "host", PAPER, LoopOptions("p-petc", horizon, 1.0, c=1.0, sensor_period=PERIOD,
                                                               domain_id=domain_id + 1, pacing="lockstep"))
    plant, trig, mon = run["plant"], run["trigger"], run["monitor"]
    assert run["codes"] == {"recorder": 0, "monitor": 0, "trigger": 0, "plant": 0}, run["codes"]
    expected = int(round(horizon / PERIOD)) + 1
    assert plant["profile_messages_sent"] == expected
    assert trig["samples"] == expected and trig["lost_samples"] == 0 and mon["lost_samples"] == 0
    assert mon["processed"] == expected
    ref = simulate(load_config(PAPER).override(**{"trigger.strategy": "p-petc", "trigger.c": 1.0})
                   .scenario(sensor_period=PERIOD), horizon=horizon, engine="plain")
    assert trig["event_times"] == pytest.approx(list(ref.event_times), abs=1e-9)
    assert one_host["trigger"]["event_times"] == trig["event_times"]
    assert mon["barrier_respected"] and mon["updates"] == trig["updates"]

    summary = summarize(run, horizon)
    assert all(summary[k] is not None for k in ("updates", "lost_samples", "barrier_respected")), summary
    assert summary["lost_samples"] == 0 and summary["barrier_respected"] is True
    assert set(DEMO_KEYS) <= set(summary)
    loop = summary["loop_network"]
    assert loop["inputs_sent"] == loop["inputs_received"] == loop["inputs_applied"] == trig["updates"]
    assert loop["input_delivery_wall_s"]["n"] == trig["updates"]  # (how fast: a latency, bench_network's)
    assert loop["open_loop_s"] is not None and loop["worst_V_over_barrier"] < 1.0

    # the traffic crossed the emulated links: the switch classified every profile and input
    net = summary["network"]
    links = run["network"]["final"]["links"]
    to_trigger = links["plant>controller"]["rtps"]["classes"]["data:rt/pbetc/profile"]
    assert to_trigger["submessages"] >= expected and to_trigger["bytes"] >= expected * 1600
    assert links["plant>monitor"]["rtps"]["classes"]["data:rt/pbetc/profile"]["submessages"] >= 2 * expected
    assert links["controller>plant"]["rtps"]["classes"]["data:rt/pbetc/boundary_input"]["submessages"] \
        >= trig["updates"]
    assert net["links"]["plant>controller"]["offered"]["fragments"] >= 2 * expected  # 1.7 kB at MTU 1500
    for link in links.values():
        assert sum(c["bytes"] for c in link["rtps"]["classes"].values()) == link["offered"]["bytes"]
    assert all(v["multicast"] == 0 for v in run["network"]["final"]["hosts"].values()), "multicast was sent"
    # 100 profiles per simulated second of one 1688-byte DATA submessage (repairs add a little); the summary's
    # rate is per wall second, which a busy machine lowers in lockstep
    assert 100 * 1688 <= to_trigger["bytes"] / horizon < 1.1 * 100 * 1688, to_trigger
    assert net["links"]["plant>controller"]["bytes_per_s"]["profile"] > 0

    bag = analyze_bag(run["bag"])
    assert bag["network"]["seed"] == 0 and bag["network"]["links"] == []
    assert bag["network"]["real_time_factor"] == 1.0 and set(bag["network"]["hosts"]) == set(LAB_HOSTS)


def test_full_loss_plant_to_controller_the_trigger_receives_nothing(tmp_path, domain_id, no_leftovers):
    net = NetworkSpec.parse(["plant>controller:loss=100%"], seed=1)
    loop = LabLoop(net, tmp_path, 1.0).start()
    try:
        graph = Graph(tmp_path, PAPER, domain_id, {"trigger.strategy": "p-petc", "loop.horizon": 3.0,
                                                    "loop.real_time_factor": 1.0, "loop.input_wait": 2.0},
                      placement=loop)
        watcher = loop.watcher(graph.env)
        try:
            no_leftovers.note()
            graph.start("monitor")
            trigger = graph.start("trigger")
            plant = graph.start("plant", **{"loop.wait_for": ["monitor"]})
            watcher.wait(lambda: bool(watcher.values("pbetc/plant").get("finished")), 60.0,
                         "the plant to reach the horizon", (plant, trigger))
            sent = int(watcher.values("pbetc/plant")["profile_messages_sent"])
            mv = watcher.values
            watcher.wait(lambda: mv("pbetc/monitor").get("pending", 0) + mv("pbetc/monitor").get("processed", 0)
                         >= sent, 30.0, "the monitor to receive every profile")
        finally:
            graph.stop()
            graph.note_shm_users({watcher.pid})  # the watcher and the lab's relay are the ports' last users
            watcher.close()
    finally:
        stats = loop.close()
        graph.remove_stale_shm()  # as pbetc_ros.orchestration.ClosedLoop does once they are gone
    trig = graph.nodes["trigger"].summary()
    assert sent == 301 and trig["samples"] == 0 and trig["updates"] == 0
    # no sample reaches the trigger, so no U_0 reaches the plant: it waits loop.input_wait, then runs open loop
    plant = graph.nodes["plant"]
    assert plant.summary()["started_without_input"] is True and "starting the clock holding U" in plant.output()
    lost = stats["links"]["plant>controller"]
    assert lost["offered"]["datagrams"] > 0 and lost["delivered"]["datagrams"] == 0
    assert lost["dropped"]["loss"]["datagrams"] == lost["offered"]["datagrams"]
    assert stats["links"]["plant>monitor"]["rtps"]["classes"]["data:rt/pbetc/profile"]["submessages"] >= sent


def test_five_percent_loss_every_link_inputs_all_delivered_and_losses_reported(tmp_path, domain_id, no_leftovers):
    horizon = 12.0  # events at 0 and about 5.3 s
    specs = [f"{a}>{b}:loss=5%" for a in LAB_HOSTS for b in LAB_HOSTS if a != b]
    run = lab_run(tmp_path, domain_id, no_leftovers, NetworkSpec.parse(specs, seed=5), horizon, record=True)
    summary = summarize(run, horizon)
    assert summary["crashed"] == {} and set(summary["exit_codes"].values()) == {0}, summary["crashed"]
    plant, trig, mon = run["plant"], run["trigger"], run["monitor"]
    # every boundary input delivered and applied, in order (RELIABLE)
    keys = [(r["epoch"], r["j"]) for r in applied(plant)]
    assert [j for _, j in keys] == list(range(trig["updates"])) and trig["updates"] >= 2
    loop = summary["loop_network"]
    assert loop["inputs_sent"] == loop["inputs_applied"] == trig["updates"]
    # the links did lose datagrams; the nodes' own loss counts are what the summary reports
    for name in ("plant>controller", "controller>plant", "plant>monitor"):
        link = summary["network"]["links"][name]
        share = link["dropped"]["by_cause"].get("loss", 0) / link["offered"]["datagrams"]
        assert 0.025 < share < 0.08, (name, share)
    sent = plant["profile_messages_sent"]
    assert trig["samples"] + trig["lost_samples"] + trig["rejected"] == sent
    assert loop["lost_samples_trigger"] == trig["lost_samples"] and loop["lost_samples_monitor"] == mon["lost_samples"]
    assert summary["lost_samples"] == trig["lost_samples"]
    # the summary is complete
    for key in ("updates", "lost_samples", "barrier_respected", "monitor_updates", "profile_messages"):
        assert summary[key] is not None, key
    for key in ("inputs_sent", "inputs_received", "inputs_applied", "open_loop_s", "barrier_respected_monitor",
                "worst_V_over_barrier", "input_delivery_source"):
        assert loop[key] is not None, key
    assert loop["input_delivery_wall_s"]["n"] == trig["updates"]


def test_two_second_outage_of_the_input_link_plant_holds_its_input_and_the_loop_recovers(
        tmp_path, domain_id, no_leftovers):
    # p-petc's second event comes at t = 5.29 s in the ideal loop: the input link is down over it
    horizon, down, up = 12.0, 5.0, 7.0
    net = NetworkSpec.parse([f"controller>plant:outage={down:g}s+{up - down:g}s"], seed=1)
    run = lab_run(tmp_path, domain_id, no_leftovers, net, horizon)
    summary = summarize(run, horizon)
    plant, trig = run["plant"], run["trigger"]
    assert summary["crashed"] == {}, summary["crashed"]
    # real time: the switch lays the outage out on the wall clock from the lab's time zero, and a busy machine
    # moves where it falls on the loop's clock; judged on the wall clock, as the switch does (one clock for all
    # the namespaces), nothing a busy machine can change is asserted
    zero, rtf = run["network"]["time_zero"], run["network"]["real_time_factor"]
    w_down, w_up = zero + down / rtf, zero + up / rtf
    sends = {(s["epoch"], s["j"]): s for s in trig["sends"]}
    # first sent with the link down (the wall time is taken after the publish: 0.05 s for the call itself)
    inside = [s for s in trig["sends"] if w_down + 0.05 <= s["sent_wall"] < w_up - 0.1]
    assert inside, (f"no input first sent while the link was down: sent at "
                    f"{[round(s['sent_wall'] - zero, 3) for s in trig['sends']]} s after the time zero")
    got = applied(plant)
    keys = [(r["epoch"], r["j"]) for r in got]
    assert keys == sorted(set(keys)), f"applied out of order: {keys}"  # never an older one
    assert all(r["U"] != 0.0 for r in got)  # never zero
    crossed = [r for r in got if sends[(r["epoch"], r["j"])]["sent_wall"] >= w_down + 0.05
               and r["received_wall"] < w_up]
    assert crossed == [], f"crossed the link while it was down: {crossed}"
    before = [r for r in got if r["received_wall"] < w_down]
    assert before, got
    held = before[-1]
    first_after = next(r for r in got if (r["epoch"], r["j"]) == (inside[0]["epoch"], inside[0]["j"]))
    assert first_after["j"] > held["j"] and first_after["applied_t"] > first_after["t_j"]
    assert all(r["received_wall"] < w_down for r in got if r["j"] < first_after["j"])  # held["U"] until then
    # the loop recovers: the input decided in the outage arrives soon after the link returns, and the plant
    # ends up holding the trigger's latest input
    assert first_after["received_wall"] - w_up < 4.0, first_after
    assert plant["held_j"] == trig["updates"] - 1
    loop = summary["loop_network"]
    assert loop["open_loop_longest_from_t"] == pytest.approx(first_after["t_j"], abs=1e-9)
    assert np.isclose(loop["open_loop_longest_s"], first_after["applied_t"] - first_after["t_j"], atol=0.02)
    drops = summary["network"]["links"]["controller>plant"]["dropped"]["by_cause"]
    assert drops.get("outage", 0) > 0 and set(drops) == {"outage"}
