"""The pure helpers of scripts/bench_network.py's loop runs (scripts/loop_faults.py): the delay-margin
bisection and the barrier verdict (no lab, no ROS: the bisection is fed a threshold function)."""
import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "scripts" / "loop_faults.py"
_spec = importlib.util.spec_from_file_location("loop_faults", _PATH)
assert _spec is not None and _spec.loader is not None
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


@pytest.mark.parametrize("threshold", [0.0, 3.0, 17.0, 99.9, 100.0, 150.0, 250.0])
def test_bisection_brackets_the_threshold(threshold):
    tried = []

    def held(x):
        tried.append(x)
        return x <= threshold

    res = bench.margin_bisect(held, 200.0, 5)
    assert len(tried) == 5 and 0.0 not in tried and 200.0 not in tried  # midpoints only, the ends never
    assert res["resolution_ms"] == 200.0 / 32
    lo = res["held_ms"] if res["held_ms"] is not None else 0.0
    hi = res["failed_ms"] if res["failed_ms"] is not None else 200.0
    assert lo <= threshold or res["held_ms"] is None
    assert hi > threshold or res["failed_ms"] is None
    assert hi - lo == pytest.approx(res["resolution_ms"])
    if threshold >= 200.0:
        assert res["failed_ms"] is None  # never saw a failure: the table says so
    if threshold < 200.0 / 32:
        assert res["held_ms"] is None  # never saw the barrier hold


def test_a_failed_run_counts_as_not_held():
    res = bench.margin_bisect(lambda x: None, 200.0, 3)
    assert res["held_ms"] is None and res["failed_ms"] == 25.0
    assert [ok for _, ok in res["tried"]] == [None, None, None]


def test_bad_bracket_is_a_named_error():
    with pytest.raises(ValueError, match="hi > lo"):
        bench.margin_bisect(lambda x: True, 0.0, 5)
    with pytest.raises(ValueError, match="steps >= 1"):
        bench.margin_bisect(lambda x: True, 10.0, 0)


def test_barrier_held_needs_both_verdicts():
    assert bench.barrier_held({"barrier_monitor": True, "barrier_bag": True}) is True
    assert bench.barrier_held({"barrier_monitor": True, "barrier_bag": False}) is False
    assert bench.barrier_held({"barrier_monitor": False, "barrier_bag": True}) is False
    assert bench.barrier_held({"barrier_monitor": True, "barrier_bag": None}) is None
    assert bench.barrier_held({"error": "lab failed"}) is None
