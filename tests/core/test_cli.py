import json
import subprocess
import sys

import pytest

from pbetc_core.cli import main

PAPER = {
    "plant": {"eps": 0.1, "lambda": "0.25", "q": 2.0, "theta1": 1, "theta2": 0, "u0": "10*x**2*(x-1)**2",
              "nodes": 201, "dt": 0.001},
    "trigger": {"strategy": "p-cetc", "c": 1.0, "gamma": 1.0, "sigma": 0.9, "kappa": 5.0, "B": 3308.7,
                "eta": 0.0383, "m0": 1.0e-4, "h": 0.01},
}


def write_config(tmp_path, plant=None, trigger=None, drop=()):
    import copy

    import yaml

    tree = copy.deepcopy(PAPER)
    tree["plant"].update(plant or {})
    tree["trigger"].update(trigger or {})
    for dotted in drop:
        section, key = dotted.split(".")
        tree[section].pop(key)
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": tree}}))
    return str(path)


def test_design_json_has_the_contract_keys(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["design", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    for key in "alpha1 alpha2 beta1 beta2 rho1 a tau rho b b_star eta B kappa gamma sigma L_tilde K_tilde M".split():
        assert isinstance(d[key], float), key
    assert d["conditions"]["Bs"]["ok"] is False and d["conditions"]["assumption1"]["ok"] is True
    assert "misses by 0.1" in capsys.readouterr().err


def test_shipped_config_is_the_built_in_default(tmp_path):
    from pbetc_core import load_config
    from pbetc_ros import PAPER_EXAMPLE_YAML
    assert load_config(PAPER_EXAMPLE_YAML).values == load_config(None).values


@pytest.mark.slow  # a paper-horizon run
def test_simulate_json_contract(tmp_path):
    out = tmp_path / "s.json"
    plot = tmp_path / "s.png"
    assert main(["simulate", "--strategy", "p-petc", "--c", "1", "--horizon", "30", "--json", str(out),
                 "--plot", str(plot)]) == 0
    s = json.loads(out.read_text())
    for key in ("updates", "event_times", "dwell_times", "avg_dwell_s", "min_dwell_s", "barrier_respected",
                "invariant_violations"):
        assert key in s
    assert s["updates"] == len(s["event_times"]) == len(s["dwell_times"]) + 1
    assert s["event_times"][0] == 0.0 and s["barrier_respected"] is True and s["invariant_violations"] == []
    assert plot.stat().st_size > 10_000


def test_omitted_b_and_eta_are_designed_and_reported(tmp_path, capsys):
    cfg = write_config(tmp_path, drop=("trigger.B", "trigger.eta"))
    assert main(["design", "--config", cfg]) == 0
    out = capsys.readouterr().out
    import re

    for name in ("B", "eta"):
        assert re.search(rf"^  {name} +[0-9.e+-]+  \(chosen automatically\)$", out, re.M), out
    assert not re.search(r"^  kappa .*chosen automatically", out, re.M)  # kappa was given (5.0)


@pytest.mark.parametrize("plant, trigger, args, needle", [
    ({"q": 1.0}, {}, [], "Assumption 1"),
    ({"theta1": 1, "theta2": 1}, {}, [], "theta1*theta2 = 0"),
    ({"theta1": 0, "theta2": 0}, {}, [], "theta1 + theta2 = 1"),
    ({}, {"sigma": 1.0}, [], "sigma in (0, 1)"),
    ({}, {"gamma": 0.0}, [], "gamma > 0"),
    ({}, {"eta": -1.0}, [], "eta > 0"),
    ({}, {"kappa": 0.0}, [], "kappa > 0"),
    ({}, {"B": -5.0}, [], "B > 0"),
    ({}, {"B": 3000.0}, [], "(Bs)"),
    ({}, {"kappa": 0.5}, [], "(Bs): kappa >"),
    ({}, {"eta": 0.05}, ["--strategy", "p-petc"], "(qptya)"),
    ({}, {"eta": 0.05}, ["--strategy", "p-stc"], "(qptya)"),
    ({}, {"h": 0.05}, ["--strategy", "p-petc"], "(hjgfs)"),
    ({}, {"h": 0.0}, ["--strategy", "p-petc"], "h > 0"),
    ({"eps": 0.0}, {}, [], "eps > 0"),
    ({"lambda": "-0.2"}, {}, [], "lambda(x) >= 0"),
    ({"lambda": "0.25 + y"}, {}, [], "unknown name"),
    ({"lambda": "0.25 +"}, {}, [], "cannot parse expression"),
    ({"lambda": "__import__('os')"}, {}, [], "function not allowed"),
    ({"u0": [0.0, 1.0, 0.0]}, {}, [], "one value per grid node"),
    ({"nodes": 5}, {}, [], "nodes must be an integer >= 11"),
    ({"dt": -0.001}, {}, [], "dt > 0"),
    ({"lambda": "0"}, {}, ["--strategy", "p-stc"], "lambda_max > 0"),
    ({"q": "two"}, {}, [], "plant.q must be float"),
    ({}, {"m0": 0.0}, [], "m0 > 0"),
])
def test_bad_input_exits_nonzero_naming_the_condition(tmp_path, capsys, plant, trigger, args, needle):
    cfg = write_config(tmp_path, plant, trigger)
    code = main(["simulate", "--config", cfg, "--horizon", "1", *args])
    err = capsys.readouterr().err
    assert code == 2
    assert needle in err, err
    assert "Traceback" not in err


def test_bad_config_files(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert main(["design", "--config", str(missing)]) == 2
    assert "cannot read config" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**: {ros__parameters: {plant: {epz: 1}}}")
    assert main(["design", "--config", str(bad)]) == 2
    assert "unknown parameter 'plant.epz'" in capsys.readouterr().err
    bad.write_text("{{{ not yaml")
    assert main(["design", "--config", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err


def test_allow_design_violations_runs_anyway(tmp_path, capsys):
    cfg = write_config(tmp_path, trigger={"B": 3000.0})
    assert main(["simulate", "--config", cfg, "--horizon", "5", "--allow-design-violations"]) == 0
    assert "violations are allowed" in capsys.readouterr().err


@pytest.mark.slow  # pbetc in subprocesses
def test_entry_point_reports_errors_without_traceback(tmp_path):
    cfg = write_config(tmp_path, plant={"q": 1.0})
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "design", "--config", cfg],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Assumption 1" in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "pbetc_core.cli", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "simulate" in proc.stdout and "table" in proc.stdout


def test_petc_sensor_period_must_divide_h(capsys):
    assert main(["simulate", "--strategy", "p-petc", "--horizon", "1", "--sensor-period", "0.003"]) == 2
    assert "must divide h" in capsys.readouterr().err


def test_cli_prints_every_warning_not_only_design_ones(tmp_path, capsys):
    """numpy overflow while computing the kernels is shown, and the error names the cause."""
    cfg = write_config(tmp_path, plant={"eps": 0.001, "lambda": "1000", "q": 1.0e6})
    assert main(["design", "--config", cfg]) == 2
    err = capsys.readouterr().err
    assert "pbetc: warning: RuntimeWarning: overflow" in err, err
    assert "kernels: K, L or k is not finite" in err and "Traceback" not in err


def test_huge_initial_profile_is_refused_by_name(tmp_path, capsys):
    cfg = write_config(tmp_path, plant={"u0": 1.0e154})
    assert main(["simulate", "--config", cfg, "--horizon", "1"]) == 2
    assert "V(0) = B/2 ||w(0)||^2 + m0 must be finite" in capsys.readouterr().err


def test_json_outputs_are_strict(tmp_path):
    """A run with one update has no dwell time: the JSON says null, never NaN."""
    out = tmp_path / "s.json"
    cfg = write_config(tmp_path, plant={"u0": 0.0}, trigger={"strategy": "p-stc", "c": 0.01})
    assert main(["simulate", "--config", cfg, "--horizon", "1", "--json", str(out)]) == 0
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    s = json.loads(text)
    assert s["updates"] == 1 and s["avg_dwell_s"] is None and s["min_dwell_s"] is None


def test_ctrl_c_in_a_command_run_in_process_gives_130_and_puts_the_sigint_handler_back(monkeypatch, capsys):
    """Called with ``argv`` (as from a script or a test), ``main`` ignores SIGINT only while it prints its last
    lines after an interrupt: the caller gets its own handler back, not a process deaf to Ctrl-C."""
    import signal

    import pbetc_core.cli as cli

    def interrupted(args):
        raise KeyboardInterrupt

    before = signal.getsignal(signal.SIGINT)
    monkeypatch.setattr(cli, "cmd_design", interrupted)
    assert main(["design"]) == 130
    assert capsys.readouterr().err.strip().endswith("pbetc: interrupted")
    assert signal.getsignal(signal.SIGINT) is before
