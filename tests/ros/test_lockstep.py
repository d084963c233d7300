"""Lockstep pacing over real DDS: a run equals the offline loop sample for sample, whatever the machine's load.

The plant advances only as far as trigger, monitor and recorder have processed (pbetc_ros/pacing.py), so these
tests assert exact counts and values, not rates: they hold beside a busy CPU, only slower.
"""
import json
import os
import signal

import numpy as np
import pytest

from pbetc_core import load_config, simulate
from pbetc_core.networked import simulate_actuated
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph
from pbetc_ros.report.summary import summarize


def offline(strategy, horizon, lag_samples=0, c=1.0):
    """The reference: ``pbetc simulate`` (the paper's loop) for lag 0, else every update lag samples late."""
    scenario = load_config(PAPER_EXAMPLE_YAML).override(strategy=strategy, c=c).scenario(coarse=True)
    if lag_samples == 0:
        ref = simulate(scenario, horizon=horizon, engine="plain")
        return scenario, list(ref.event_times), list(ref.inputs)
    run = simulate_actuated(scenario, horizon, lag=lag_samples * scenario.sensor_period)
    return scenario, run.event_times, run.m_nonpositive


def lockstep(tmp_path, domain_id, strategy, horizon, lag=0, record=False, rtf=0.0, **extra):
    return run_graph(tmp_path, str(PAPER_EXAMPLE_YAML),
                     LoopOptions(strategy, horizon, rtf, c=1.0, pacing="lockstep", lockstep_lag=lag,
                                 domain_id=domain_id, record=record, extra=extra))


def assert_same_loop(run, scenario, horizon, events, inputs=None, m_nonpositive=0):
    plant, trig, mon = run["plant"], run["trigger"], run["monitor"]
    assert all(code == 0 for code in run["codes"].values()), run["codes"]
    assert plant["pacing"] == "lockstep" and plant["dropped_peers"] == []
    expected = int(round(horizon / scenario.sensor_period)) + 1
    assert plant["profile_messages_sent"] == trig["samples"] == mon["processed"] == expected
    assert trig["lost_samples"] == mon["lost_samples"] == 0 and trig["rejected"] == 0
    assert len(trig["event_times"]) == len(events), (trig["event_times"], events)
    np.testing.assert_allclose(trig["event_times"], events, rtol=0, atol=1e-9)
    if inputs is not None:  # U_j = int k u(t_j): the same trajectory, to rounding
        np.testing.assert_allclose(trig["inputs"], inputs, rtol=1e-9, atol=1e-12)
    assert mon["updates"] == trig["updates"] == plant["boundary_input_applied"]
    assert mon["crosscheck_compared"] >= 1 and mon["crosscheck_max_rel_V"] < 1e-12
    # with a lag, m drains while the plant runs on the old input (networked.py): as often as offline
    assert mon["barrier_respected"] and mon["m_nonpositive"] == m_nonpositive
    assert summarize(run, horizon)["lost_samples"] == 0


@pytest.mark.parametrize("strategy, horizon", [("p-cetc", 3.0), ("p-petc", 18.0), ("r-stc", 1.5)])
def test_lockstep_equals_the_paper_loop(tmp_path, domain_id, strategy, horizon):
    """Lag 0: every update acts at its event, as in pbetc simulate: the same events, inputs and no delay."""
    scenario, events, inputs = offline(strategy, horizon)
    run = lockstep(tmp_path, domain_id, strategy, horizon)
    assert_same_loop(run, scenario, horizon, events, inputs)
    applied = [r for r in run["plant"]["inputs"] if r["outcome"] == "applied"]
    assert [r["applied_t"] for r in applied] == pytest.approx([r["t_j"] for r in applied], abs=1e-12)
    assert run["plant"]["actuation_delay_max_s"] == pytest.approx(0.0, abs=1e-12)


def test_lockstep_with_a_lag_equals_the_delayed_offline_loop(tmp_path, domain_id):
    """Lag 3 samples: each update after U_0 acts exactly 3 sensor periods after its event, recorded too."""
    scenario, events, m_nonpositive = offline("p-petc", 18.0, lag_samples=3)  # events at 0, 5.29, 16.36 s
    run = lockstep(tmp_path, domain_id, "p-petc", 18.0, lag=3, record=True)
    assert_same_loop(run, scenario, 18.0, events, m_nonpositive=m_nonpositive)
    delays = [r["applied_t"] - r["t_j"] for r in run["plant"]["inputs"] if r["outcome"] == "applied" and r["j"] > 0]
    assert delays and delays == pytest.approx([3 * scenario.sensor_period] * len(delays), abs=1e-12)
    assert run["recorder"]["written"]["/pbetc/profile"] == run["plant"]["profile_messages_sent"]
    assert "/pbetc/progress" not in run["recorder"]["written"], "pacing traffic is not recorded by default"


def test_the_real_time_factor_is_a_cap(tmp_path, domain_id):
    """Lockstep at most 4x real time: never faster (the wall time at least horizon / 4)."""
    run = lockstep(tmp_path, domain_id, "p-petc", 8.0, rtf=4.0)
    plant = run["plant"]
    assert plant["dropped_peers"] == [] and plant["reached_real_time_factor"] <= 4.0 * 1.02
    assert plant["wall_s"] >= 8.0 / 4.0 * 0.98


def test_a_participant_that_dies_is_left_out_after_the_timeout(tmp_path, domain_id):
    """SIGKILL of the monitor: the plant waits for it for loop.lockstep_timeout, then leaves it out, says so
    (ERROR) and finishes; the trigger's loop is unaffected. At most 2x real time (lockstep's cap): the 10 s run lasts
    5 s at least, so the monitor dies mid-run however fast this machine is (uncapped, a fast CPU finished the run
    before the orchestrator had seen the plant start and killed the monitor)."""
    def kill_monitor(graph):
        os.kill(graph.nodes["monitor"].proc.pid, signal.SIGKILL)

    run = run_graph(tmp_path, str(PAPER_EXAMPLE_YAML),
                    LoopOptions("p-petc", 10.0, 2.0, c=1.0, pacing="lockstep", domain_id=domain_id,
                                extra={"loop.lockstep_timeout": 2.0}),
                    LoopHooks(after_start=kill_monitor))
    plant = run["plant"]
    assert plant["dropped_peers"] == ["monitor"] and plant["finished"]
    assert run["codes"]["plant"] == 0 and run["codes"]["trigger"] == 0
    log = (tmp_path / "plant.log").read_text()
    assert "lockstep: monitor reported no progress" in log
    _, events, _ = offline("p-petc", 10.0)
    np.testing.assert_allclose(run["trigger"]["event_times"], events, atol=1e-9)
    assert json.loads((tmp_path / "plant.json").read_text())["blocked_s"]["monitor"] >= 2.0
