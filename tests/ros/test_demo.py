"""`pbetc demo` end to end, as a user runs it."""
import json
import os
import subprocess
import sys

from pbetc_ros.demo import DEMO_KEYS


def test_demo_cli_writes_the_summary(tmp_path, domain_id):
    out, js = tmp_path / "out", tmp_path / "demo.json"
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "demo", "--horizon", "6", "--out", str(out),
                           "--json", str(js)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(js.read_text())
    for key in DEMO_KEYS:
        assert key in summary, key
    assert summary["strategy"] == "p-cetc" and summary["horizon_s"] == 6
    assert summary["lost_samples"] == 0 and summary["barrier_respected"] is True
    assert summary["profile_messages"] == 6001
    assert summary["boundary_input_sent"] == summary["boundary_input_received"] == summary["updates"] >= 1
    assert summary["reduction_factor"] == summary["profile_messages"] / summary["updates"]
    assert "reduction factor" in proc.stdout and "Traceback" not in proc.stderr
    assert (out / "summary.json").is_file()
    assert {p.name for p in out.glob("*.log")} >= {"plant.log", "trigger.log", "monitor.log"}


def test_demo_refuses_bad_arguments_before_starting_anything(tmp_path, capsys):
    from pbetc_core.cli import main

    for args, needle in ((["--horizon", "0"], "--horizon > 0"), (["--real-time-factor", "0"], "--real-time-factor > 0"),
                         (["--profile-every", "0"], "--profile-every >= 1"), (["--c", "-1"], "c >= 0")):
        assert main(["demo", "--out", str(tmp_path / "o"), *args]) == 2
        assert needle in capsys.readouterr().err
    (tmp_path / "o" / "bag").mkdir(parents=True)
    (tmp_path / "o" / "bag" / "x.mcap").write_bytes(b"x")
    assert main(["demo", "--out", str(tmp_path / "o")]) == 2
    assert "already holds a bag" in capsys.readouterr().err
    assert not list((tmp_path / "o").glob("*.log"))  # no node was started
