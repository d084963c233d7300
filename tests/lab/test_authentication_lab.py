"""Authenticated traffic across emulated hosts: an intruder process on a third host of the lab (host ``monitor``,
on the same switch as the plant) forges inputs, acknowledgements, samples and progress into the running
lockstep loop; nothing is acted on, every cause is counted, the loop equals the offline one."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from netlab import NetworkSpec
from pbetc_core import load_config, simulate
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph

INTRUDER = Path(__file__).resolve().parents[1] / "ros" / "intruder.py"
HORIZON = 20.0


def test_an_intruder_on_another_host_changes_nothing(tmp_path, domain_id, no_leftovers):
    sent_path, codes = tmp_path / "intruder.json", []

    def intrude(graph):
        no_leftovers.note()
        lab = graph.placement
        with open(tmp_path / "intruder.log", "w") as log:
            proc = lab.lab.popen("monitor", [sys.executable, str(INTRUDER), "--out", str(sent_path), "--rounds", "2",
                                             "--readers", "2"],  # no recorder
                                 env=lab.node_env("intruder", graph.env), stdout=log, stderr=subprocess.STDOUT)
            try:
                codes.append(proc.wait(90))
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()

    run = run_graph(tmp_path / "loop", str(PAPER_EXAMPLE_YAML),
                    LoopOptions("p-petc", HORIZON, 1.0, c=1.0, pacing="lockstep", domain_id=domain_id,
                                network=NetworkSpec()),
                    LoopHooks(after_start=intrude))
    assert codes == [0], (tmp_path / "intruder.log").read_text()
    got = json.loads(sent_path.read_text())
    assert 0 < got["last_sample_t"] < HORIZON, "the forgeries went out while the loop ran"
    sent = got["sent"]
    plant, trig, mon = run["plant"], run["trigger"], run["monitor"]
    assert all(code == 0 for code in run["codes"].values()), run["codes"]
    scenario = load_config(PAPER_EXAMPLE_YAML).override(strategy="p-petc", c=1.0).scenario(coarse=True)
    ref = simulate(scenario, horizon=HORIZON, engine="plain")
    np.testing.assert_allclose(trig["event_times"], ref.event_times, rtol=0, atol=1e-9)
    assert mon["updates"] == trig["updates"] == plant["boundary_input_applied"] == len(ref.event_times)
    assert plant["held_epoch"] == trig["epoch"] and trig["superseded_by"] is None and mon["barrier_respected"]
    for summary, topic, name in ((plant, "boundary_input", "input"), (plant, "progress", "progress"),
                                 (trig, "applied_input", "ack"), (trig, "profile", "profile"),
                                 (mon, "profile", "profile")):
        causes = {k.split(":")[1] for k in sent if k.startswith(name + ":") and k != "input:replay"}
        counted = {k.rpartition(":")[2] for k in summary["auth_rejected"] if k.startswith(f"/pbetc/{topic}:")}
        assert counted == causes, (summary["node"], topic, summary["auth_rejected"])
