"""Output feedback across the lab: the plant <-> controller link carries the boundary sensor's scalar instead of
the profile, measured on the switch's counters (every datagram of both directions, classified by topic).

Both loops run in lockstep (every message the simulated time asks for is sent, none is dropped, so the counts
of the loop's topics are a function of the parameters): P-CETC c = 1 of the paper's example, state feedback
reading the profile every 1 ms, output feedback reading y every 10 ms with monitor and recorder beside the plant.

Why the bounds hold under any load. The link's bytes are of two kinds (``pbetc_ros.report.network.link_bytes``):
the loop's topics (profile or measurement, inputs, acknowledgements, progress, with their datagrams' headers)
are exact per simulated second in lockstep; statuses, discovery and idle heartbeats follow wall-clock timers,
so a slow (loaded) run carries more of them per simulated second, never more per wall second. The window runs
from the counters read at the relay's first /clock (its stamp is the window's start) to the horizon; each run
lasts 5 wall seconds at least. Measured with these horizons and caps (three runs, 2-core AMD EPYC VM,
2026-12-21): loop bytes 2.28-2.29 MB (state) against 66 kB (output) per simulated second, 35x; wall-clock traffic
12-16 kB (state) and 18-19 kB (output: three readers beside the plant) per wall second; both together at
real-time pace 2.30 MB against 84-85 kB, 27x. The bounds use the loop bytes per simulated second and the
wall-clock traffic per wall second, so 10x holds with a margin of 3.5x and 2.7x however slowly the machine ran
the loops.
"""
import signal

from netlab import NetworkSpec
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.analysis import analyze_bag
from pbetc_ros.lab import OUTPUT_PLACEMENT, PLACEMENT
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph
from pbetc_ros.report.network import link_bytes

PAPER = str(PAPER_EXAMPLE_YAML)
PROFILE_MESSAGE = 1688  # bytes of one profile DATA submessage at least (201 float64, the frame; signed: 1836)


def lockstep_run(out, domain_id, tracker, horizon, extra, record):
    handlers = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)]
    # 5 wall seconds at least (lockstep's cap at horizon / 5 s): the relay is no lockstep peer and reads its first
    # /clock, where the counters' window starts, a discovery after the plant's clock started (measured up to
    # 2 s; Fast DDS announces a participant every 3 s after the first burst), however fast this machine is
    run = run_graph(out, PAPER, LoopOptions("p-cetc", horizon, horizon / 5.0, c=1.0, pacing="lockstep",
                                            domain_id=domain_id, network=NetworkSpec(), record=record, extra=extra),
                    LoopHooks(after_start=lambda graph: tracker.note()))
    assert run["codes"] == {name: 0 for name in run["codes"]}, run["codes"]
    assert run["plant"]["dropped_peers"] == [] and run["trigger"]["lost_samples"] == 0
    # the lab's signal handlers went with it (its teardown ran under deferred signals)
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)] == handlers
    return run


def topics_on(run, link):
    return {cls: v["bytes"] for cls, v in run["network"]["final"]["links"][link]["rtps"]["classes"].items()
            if cls.startswith(("data:", "reliability:"))}


def test_output_feedback_keeps_the_profile_off_the_controller_link(tmp_path, domain_id, no_leftovers):
    output = lockstep_run(tmp_path / "output", domain_id, no_leftovers, 2.0,
                          {"trigger.feedback": "output", "observer.measurement_period": 0.01}, record=True)
    state = lockstep_run(tmp_path / "state", domain_id, no_leftovers, 1.0, {}, record=False)

    # placement as documented, in the run and in the bag; the state loop's is unchanged
    assert output["network"]["placement"] == OUTPUT_PLACEMENT and state["network"]["placement"] == PLACEMENT
    assert OUTPUT_PLACEMENT["monitor"] == OUTPUT_PLACEMENT["recorder"] == "plant"
    assert analyze_bag(output["bag"])["network"]["placement"] == OUTPUT_PLACEMENT
    # the recorder kept every profile and the monitor compared the true V at every reading, yet no profile
    # crossed any link: they ran beside the plant
    mon, sent = output["monitor"], output["plant"]["profile_messages_sent"]
    assert analyze_bag(output["bag"])["topics"]["/pbetc/profile"]["count"] == sent == 2001
    assert mon["true_V_compared"] == mon["processed"] == 201 and mon["profile_lost_samples"] == 0
    for name in output["network"]["final"]["links"]:
        carried = topics_on(output, name)
        assert not any("pbetc/profile" in cls for cls in carried), (name, carried)
        # nor hid as an unknown topic: DATA before the switch has seen its writer's announcement (a few small
        # messages at the start, 1760 bytes once) stays below 1 % of the 2001 profiles
        assert carried.get("data:?", 0) < 20 * PROFILE_MESSAGE, (name, carried)
    assert topics_on(output, "plant>controller")["data:rt/pbetc/measurement"] > 0
    assert topics_on(state, "plant>controller")["data:rt/pbetc/profile"] >= 1000 * PROFILE_MESSAGE

    out, st = link_bytes(output["network"]), link_bytes(state["network"])
    # the loop's topics: exact per simulated second (lockstep), whatever the load
    assert st["loop_bytes_per_sim_s"] >= 10 * out["loop_bytes_per_sim_s"], (st["loop_bytes_per_sim_s"],
                                                                            out["loop_bytes_per_sim_s"])
    # every datagram of both directions, at the pace of a real-time run (module docstring)
    assert st["real_time_bytes_per_s"] >= 10 * out["real_time_bytes_per_s"], (st, out)
    # and the run's own bytes: less than what one simulated second of profile alone would need on the link
    assert out["loop_bytes"] < 1000 * PROFILE_MESSAGE, out
