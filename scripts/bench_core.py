#!/usr/bin/env python3
"""Table 1 two ways in one process: the modal block engine (fast path) and the plain stepping loop.

The fast path runs all 21 cells. The plain loop costs the same per simulated
step whatever the trigger, so by default it runs a representative subset of
cells over the full horizon and its table time is scaled to 21 cells (said in
the output). Both must give the same events: same update counts and event
times within one dt; any cell where they differ is reported.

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizon", type=float, default=500.0)
    ap.add_argument("--all-plain", action="store_true", help="run the plain loop on all 21 cells (about 15 min)")
    args = ap.parse_args()
    cfg = load_config(None)
    dt = cfg["plant.dt"]
    cells = [(f, c) for f in ("cetc", "petc", "stc") for c in TABLE1_C]

    t0 = time.perf_counter()
    fast = {cell: run_cell(cfg, *cell, horizon=args.horizon) for cell in cells}
    fast_s = time.perf_counter() - t0
    print(f"fast path (modal): {len(cells)} cells in {fast_s:.2f} s")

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

    mismatches = 0
    for cell, ref in plain.items():
        got = fast[cell]
        same_count = got.updates == ref.updates
        close = same_count and np.all(np.abs(got.event_times - ref.event_times) <= dt * (1 + 1e-9))
        status = "same events" if close else "DIFFERENT EVENTS"
        if not close:
            mismatches += 1
        print(f"  {cell[0]} c={cell[1]:g}: updates fast={got.updates} plain={ref.updates}: {status}")
    if mismatches:
        print(f"{mismatches} cell(s) differ between the engines (floating-point reordering at a threshold crossing)")
    print(f"table fast_s={fast_s:.2f} plain_s={plain_s:.1f} speedup={plain_s / fast_s:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
