"""Table 1 of the paper over the full 500 s (slow; CI runs it)."""
import math

import pytest

from pbetc_core import load_config
from pbetc_core.report import format_table, table1

SENSITIVE = (0.001, 0.01, 0.1)  # only 40-75 events: sensitive to harmless discretisation choices


@pytest.fixture(scope="module")
def rows():
    rows = table1(load_config(None), horizon=500.0)
    print("\n" + format_table(rows))
    return rows


@pytest.mark.slow
def test_cetc_and_petc_cells(rows):
    for r in rows:
        if r["strategy"] == "stc":
            continue
        dev = abs(r["relative_deviation"])
        if r["c"] in SENSITIVE:
            assert dev <= 0.10, r
            assert abs(r["updates"] - r["paper_updates_at_most"]) <= 5, r
        else:
            assert dev <= 0.02, r


@pytest.mark.slow
def test_stc_cells(rows):
    for r in rows:
        if r["strategy"] == "stc":
            assert abs(r["relative_deviation"]) <= 0.06, r


@pytest.mark.slow
def test_invariants_over_the_table(rows):
    assert all(not r["invariant_violations"] and r["barrier_respected"] for r in rows)
    assert all(math.isfinite(r["avg_dwell_s"]) for r in rows)
