"""``pbetc design|simulate|table --feedback output``: exit codes, printed statements and the JSON contracts."""
import json

import pytest
import yaml

from pbetc_core.cli import main


def test_design_prints_the_output_conditions_and_what_is_only_measured(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["design", "--feedback", "output", "--strategy", "p-stc", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "observer_stable" in text and "measured, not guaranteed" in text and "Young split" in text
    d = json.loads(out.read_text())
    assert d["feedback"] == "output" and d["observer"]["rate"] == 0.2
    assert d["conditions"]["observer_stable"]["ok"] is True and d["conditions"]["Bs"]["ok"] is True
    assert "measured, not guaranteed" in d["guarantees"]["trigger"]  # STC
    assert d["chosen"]["B"] == d["B"] and d["B"] > d["B_min"]


def test_design_with_the_p11_corner_prints_its_boundary_gain_and_an_unproven_closed_loop(capsys):
    assert main(["design", "--feedback", "output", "--observer-corner", "P11", "--observer-rate", "2"]) == 0
    text = capsys.readouterr().out
    assert "p10 = P(0,0)   -11.25" in text and "P(1,1)         0" in text
    assert "closed_loop  measured, not guaranteed: with the boundary injection" in text
    with pytest.raises(SystemExit) as exc:
        main(["design", "--feedback", "output", "--observer-corner", "P99"])
    assert exc.value.code == 2
    from pbetc_core.observer_kernels import CORNERS
    from pbetc_core.output_cli import OBSERVER_CORNERS
    assert OBSERVER_CORNERS == CORNERS  # the CLI spells them out so that --help does not import the kernels
    assert "invalid choice: 'P99'" in capsys.readouterr().err


def test_design_refuses_petc_when_the_measurement_period_exceeds_tau(capsys):
    assert main(["design", "--feedback", "output", "--strategy", "p-petc", "--measurement-period", "0.02"]) == 2
    assert "(hjgfs) with output feedback" in capsys.readouterr().err


def test_simulate_json_carries_true_and_estimated_norms_and_the_checks(tmp_path, capsys):
    out, plot = tmp_path / "s.json", tmp_path / "s.png"
    assert main(["simulate", "--feedback", "output", "--horizon", "3", "--json", str(out), "--plot", str(plot),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "engine blocks has no output-feedback path; ran modal" in text
    s = json.loads(out.read_text())
    assert s["feedback"] == "output" and s["engine"] == "modal" and s["engine_requested"] == "blocks"
    assert s["updates"] == len(s["event_times"]) == len(s["dwell_times"]) + 1
    for key in ("norm_u", "norm_u_hat", "norm_e", "V_hat", "V_true", "barrier", "m", "innovation"):
        assert len(s["traces"][key]) == len(s["traces"]["t"]) > 10, key
    assert s["barrier_respected"] is True and s["invariant_violations"] == []
    assert s["observer_error"]["target_decay_rate"] > 0 and "true_V_vs_barrier" in s
    assert plot.stat().st_size > 10_000


def test_simulate_reads_the_observer_keys_from_a_config_and_names_bad_ones(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    tree = {"trigger": {"strategy": "r-petc", "feedback": "output"},
            "observer": {"rate": 0.1, "measurement_period": 0.002}}
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": tree}}))
    out = tmp_path / "s.json"
    assert main(["simulate", "--config", str(path), "--horizon", "1", "--engine", "plain", "--json", str(out),
                 "--quiet"]) == 0
    s = json.loads(out.read_text())
    assert s["measurement_period"] == 0.002 and s["observer_rate"] == 0.1 and s["engine"] == "plain"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"observer": {"gain": 1.0}}}}))
    assert main(["simulate", "--config", str(path), "--horizon", "1"]) == 2
    assert "unknown parameter 'observer.gain'" in capsys.readouterr().err
    assert main(["simulate", "--feedback", "output", "--sensor-period", "0.002", "--horizon", "1"]) == 2
    assert "use --measurement-period" in capsys.readouterr().err


def test_table_puts_the_state_feedback_column_beside_the_output_one(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert main(["table", "--feedback", "output", "--horizon", "0.5", "--json", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "output feedback" in text and "state feedback" in text
    d = json.loads(out.read_text())
    assert d["feedback"] == "output" and len(d["rows"]) == 21
    for row in d["rows"]:
        assert row["output"]["updates"] >= 1 and row["state"]["updates"] >= 1
        assert row["output"]["engine"] == "modal"
