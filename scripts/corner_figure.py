#!/usr/bin/env python3
"""||u(T)|| of output feedback over state feedback's, per Table 1 cell, for several observer designs.

Reads the JSON files of ``pbetc table --feedback output --json FILE`` (one per observer design: corner
and rate, as each file records them) and draws one line per file over the 21 cells, with the 2x line of
the goal; prints per file how many cells are within it and the largest ratio of updates.

    pbetc table --feedback output --horizon 60 --json default.json
    pbetc table --feedback output --horizon 60 --observer-corner P11 --observer-rate 2 --json p11-2.json
    python scripts/corner_figure.py default.json p11-2.json --out docs/figures/output_norm_ratio.png
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FormatStrFormatter  # noqa: E402

GOAL = 2.0


def ratios(rows: list[dict]) -> tuple[list[str], list[float], list[float]]:
    """Cell labels, ||u(T)|| ratios and update ratios (output over state)."""
    labels = [f"{r['strategy'].upper()} {r['c']:g}" for r in rows]
    norm = [r["output"]["norm_u_final"] / r["state"]["norm_u_final"] for r in rows]
    upd = [r["output"]["updates"] / r["state"]["updates"] for r in rows]
    return labels, norm, upd


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("tables", nargs="+", type=Path, help="JSON files of pbetc table --feedback output")
    ap.add_argument("--out", type=Path, default=Path("output_norm_ratio.png"))
    args = ap.parse_args()
    fig, ax = plt.subplots(figsize=(10, 5))
    labels: list[str] = []
    for path in args.tables:
        try:
            doc = json.loads(path.read_text())
            labels, norm, upd = ratios(doc["rows"])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError) as exc:
            raise SystemExit(f"corner_figure: {path} is not a pbetc table --feedback output JSON: {exc}") from None
        name = f"corner {doc.get('observer_corner', 'auto')}, nu = {doc['observer_rate']:g}"
        within = sum(r <= GOAL for r in norm)
        print(f"{name}: ||u(T)|| within {GOAL:g}x of state feedback in {within} of {len(norm)} cells "
              f"(largest {max(norm):.2f}x); updates at most {max(upd):.2f}x")
        ax.semilogy(range(len(norm)), norm, marker="o", label=f"{name} ({within}/{len(norm)} within {GOAL:g}x)")
    ax.axhline(GOAL, color="k", linestyle="--", linewidth=1, label=f"goal: {GOAL:g}x")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("||u(T)|| output / state feedback")
    ax.set_title(f"Output feedback against state feedback at T = {doc['horizon_s']:g} s, per Table 1 cell")
    ax.legend(fontsize=8, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.tick_params(axis="y", which="minor", labelsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
