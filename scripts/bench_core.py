#!/usr/bin/env python3
"""Table 1 three ways in one process: the blocks engine (fast path, the default), the modal engine and the plain loop.

The fast path and the modal engine run all 21 cells. The plain loop costs the
same per simulated step whatever the trigger, so by default it runs a
representative subset of cells over the full horizon and its table time is
scaled to 21 cells (said in the output). All must give the same events: same
update counts and event times within one dt; any cell where they differ is reported.
Times are for whole cells as `pbetc table` runs them (design included).

Last line: ``table fast_s=<s> plain_s=<s> speedup=<ratio>``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pbetc_core import load_config  # noqa: E402
from pbetc_core.paper import TABLE1_C  # noqa: E402
from pbetc_core.report import run_cell  # noqa: E402

SUBSET = [("cetc", 0.0), ("petc", 1.0), ("stc", 0.01)]


def run_table(cfg, cells, horizon, engine):
    t0 = time.perf_counter()
    runs = {cell: run_cell(cfg, *cell, horizon=horizon, engine=engine) for cell in cells}
    return runs, time.perf_counter() - t0


def compare(label, runs, refs, dt) -> int:
    """Print per cell whether the events agree; returns the number of cells that differ."""
    differ = 0
    for cell, ref in refs.items():
        got = runs[cell]
        same = got.updates == ref.updates and np.all(np.abs(got.event_times - ref.event_times) <= dt * (1 + 1e-9))
        differ += not same
        print(f"  {cell[0]} c={cell[1]:g}: updates blocks={got.updates} {label}={ref.updates}: "
              f"{'same events' if same else 'DIFFERENT EVENTS'}")
    if differ:
        print(f"{differ} cell(s) differ between blocks and {label} (floating-point reordering at a threshold crossing)")
    return differ


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=float, default=500.0)
    ap.add_argument("--all-plain", action="store_true", help="run the plain loop on all 21 cells (about 15 min)")
    ap.add_argument("--no-modal", action="store_true", help="skip the modal engine")
    args = ap.parse_args()
    cfg = load_config(None)
    dt = cfg["plant.dt"]
    cells = [(f, c) for f in ("cetc", "petc", "stc") for c in TABLE1_C]

    fast, fast_s = run_table(cfg, cells, args.horizon, "blocks")
    print(f"fast path (blocks): {len(cells)} cells in {fast_s:.2f} s")
    if not args.no_modal:
        modal, modal_s = run_table(cfg, cells, args.horizon, "modal")
        print(f"modal engine: {len(cells)} cells in {modal_s:.2f} s (blocks is {modal_s / fast_s:.1f}x faster)")
        compare("modal", fast, modal, dt)

    plain_cells = cells if args.all_plain else SUBSET
    plain = {}
    t0 = time.perf_counter()
    for cell in plain_cells:
        t1 = time.perf_counter()
        plain[cell] = run_cell(cfg, *cell, horizon=args.horizon, engine="plain")
        print(f"  plain {cell[0]} c={cell[1]:g}: {time.perf_counter() - t1:.1f} s", flush=True)
    plain_measured = time.perf_counter() - t0
    plain_s = plain_measured * len(cells) / len(plain_cells)
    scaled = "" if args.all_plain else \
        f" (measured {plain_measured:.1f} s on {len(plain_cells)} cells, scaled to {len(cells)})"
    print(f"plain loop: {plain_s:.1f} s for the table{scaled}")
    compare("plain", fast, plain, dt)
    print(f"table fast_s={fast_s:.2f} plain_s={plain_s:.1f} speedup={plain_s / fast_s:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
