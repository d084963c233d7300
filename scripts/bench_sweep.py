#!/usr/bin/env python3
"""Sweep throughput: the same cells on 1 and 2 local pool workers and on a 2-worker Dask LocalCluster, in one run.

The cells mix the strategies (CETC, PETC, STC with the Table 1 convention, the seven c of Table 1, and a
growing initial-condition scale so that every cell differs); the issue's size is 500 cells of 500 s.
Rates are cells per wall second of the whole ``run_sweep`` call (pool or cluster start-up included) and,
in brackets, over the compute window (first cell started to last cell finished). Memory per worker is the
largest peak RSS a worker process reported. The three tables must be equal (checked).

Goals (issue 10): 2 local workers >= 1.8x one worker; Dask within 15% of the local pool.
Last line: ``sweep cells=N horizon=T pool1=<c/s> pool2=<c/s> dask2=<c/s> scaling=<x> dask_vs_pool=<x>``.
Run it under ``flock /tmp/pbetc-heavy.lock`` (it loads both cores).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pbetc_core.paper import TABLE1_C  # noqa: E402
from pbetc_core.sweep import SweepSummary, parse_spec, run_sweep  # noqa: E402

NOT_DETERMINISTIC = ["run_id", "attempt", "worker", "started_at", "finished_at", "wall_s", "cell_wall_s",
                     "peak_rss_mb"]


def spec_text(cells: int, horizon: float) -> str:
    """``cells`` zipped cells: family cycles cetc/petc/stc, c cycles Table 1's values, u0 scale grows."""
    families = [("cetc", "petc", "stc")[i % 3] for i in range(cells)]
    cs = [TABLE1_C[(i // 3) % len(TABLE1_C)] for i in range(cells)]
    scales = [round(1.0 + 0.01 * (i // (3 * len(TABLE1_C))), 6) for i in range(cells)]
    return (f"name: bench\nhorizon: {horizon}\naxes:\n  family: {families}\n  trigger.c: {cs}\n"
            f"  u0_scale: {scales}\nzip: [[family, trigger.c, u0_scale]]\n").replace("'", "")


def window_rate(df: object) -> float:
    """Cells per second from the first cell's start to the last cell's finish."""
    return len(df) / float(df["finished_at"].max() - df["started_at"].min())  # type: ignore[index, arg-type]


def measure(label: str, spec_yaml: str, **executor: object) -> tuple[SweepSummary, object]:
    import pandas as pd

    spec = parse_spec(spec_yaml)
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as out:
        s = run_sweep(spec, out, **executor)  # type: ignore[arg-type]
        df = pd.read_parquet(s.table)
    rss = df.groupby("worker")["peak_rss_mb"].max()
    print(f"{label:24s} {s.computed} cells in {s.wall_s:7.1f} s: {s.rate:6.3f} cells/s "
          f"[{window_rate(df):6.3f} over the compute window]; {len(rss)} worker processes, "
          f"peak RSS per worker {rss.min():.0f}-{rss.max():.0f} MiB; errors {s.errors}", flush=True)
    return s, df


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=500, help="cells of the sweep (default 500)")
    ap.add_argument("--horizon", type=float, default=500.0, help="simulated seconds per cell (default 500)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="run the three configurations this many times, interleaved; report the best of each")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    text = spec_text(args.cells, args.horizon)
    print(f"sweep of {args.cells} cells (CETC/PETC/STC x Table 1's c, zipped), horizon {args.horizon:g} s, "
          "blocks engine (the default)")
    t0 = time.perf_counter()
    runs: dict[str, list[tuple[SweepSummary, object]]] = {"pool1": [], "pool2": [], "dask2": []}
    for _ in range(max(1, args.repeat)):  # interleaved, so that load from elsewhere hits all three alike
        runs["pool1"].append(measure("local pool, 1 worker", text, workers=1))
        runs["pool2"].append(measure("local pool, 2 workers", text, workers=2))
        runs["dask2"].append(measure("Dask LocalCluster, 2", text, workers=2, dask=True))
    (pool1, df1), (pool2, df2), (dask2, df3) = (max(runs[k], key=lambda r: r[0].rate) for k in runs)
    window = {k: max(window_rate(df) for _, df in runs[k]) for k in runs}
    if args.repeat > 1:
        print(f"best of {args.repeat}: pool1 {pool1.rate:.3f}, pool2 {pool2.rate:.3f}, dask2 {dask2.rate:.3f} cells/s")
    print(f"over the compute window (start-up excluded, best): pool1 {window['pool1']:.3f}, "
          f"pool2 {window['pool2']:.3f}, dask2 {window['dask2']:.3f} cells/s: "
          f"scaling {window['pool2'] / window['pool1']:.2f}x, Dask vs pool {window['dask2'] / window['pool2']:.2f}")
    same = all(a.drop(columns=NOT_DETERMINISTIC).equals(b.drop(columns=NOT_DETERMINISTIC))  # type: ignore[attr-defined]
               for a, b in ((df1, df2), (df1, df3)))
    scaling = pool2.rate / pool1.rate
    overhead = dask2.rate / pool2.rate
    print(f"tables equal across the three runs: {same}")
    print(f"scaling 2 vs 1 local workers: {scaling:.2f}x (goal >= 1.8x: {'met' if scaling >= 1.8 else 'MISSED'})")
    print(f"Dask vs local pool (2 workers): {overhead:.2f} (goal >= 0.85: {'met' if overhead >= 0.85 else 'MISSED'})")
    print(f"total {time.perf_counter() - t0:.0f} s")
    print(f"sweep cells={args.cells} horizon={args.horizon:g} pool1={pool1.rate:.3f} pool2={pool2.rate:.3f} "
          f"dask2={dask2.rate:.3f} scaling={scaling:.2f} dask_vs_pool={overhead:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
