"""Table 1 and the Section 4 figures, computed with :func:`pbetc_core.simulate.simulate`."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Callable

from .config import Config
from .paper import FIGURE_C, TABLE1_C, TABLE1_PAPER_AVG_DWELL_S
from .simulate import SimulationResult, simulate
from .strategy import Family, Strategy

__all__ = ["run_cell", "table1", "format_table", "figures"]


def run_cell(config: Config, family: Family | str, c: float, *, horizon: float, allow_violations: bool = False,
             engine: str = "modal", progress: Callable[[float], None] | None = None, robust: bool = False,
             sensor_period: float | None = None) -> SimulationResult:
    """One closed-loop run of Table 1: the regular trigger of ``family`` for c = 0, the performance-barrier one
    otherwise (Remark 5)."""
    strategy = Strategy.for_c(family, c, robust)
    cfg = config.override(**{"trigger.strategy": strategy.name, "trigger.c": c, "trigger.robust": robust})
    scenario = cfg.scenario(sensor_period=sensor_period, allow_violations=allow_violations)
    return simulate(scenario, horizon=horizon, engine=engine, progress=progress)


def _labelled(progress: Callable[[str, float], None] | None, label: str, index: int = 0,
              count: int = 1) -> Callable[[float], None] | None:
    """A per-run progress callback that reports run ``index`` of ``count`` under ``label``, as the overall fraction."""
    if progress is None:
        return None
    return lambda fraction: progress(label, (index + fraction) / count)


def table1(config: Config, *, horizon: float = 500.0, families: tuple[str, ...] = ("cetc", "petc", "stc"),
           cs: tuple[float, ...] = TABLE1_C, engine: str = "modal", allow_violations: bool = False,
           progress: Callable[[str, float], None] | None = None) -> list[dict[str, Any]]:
    """Rows {strategy, c, updates, avg_dwell_s, paper_avg_dwell_s, ...} of Table 1."""
    rows = []
    cells = [(family, c) for family in families for c in cs]
    for k, (family, c) in enumerate(cells):
        # one cell of Table 1: the line names the cell (k of N), the bar shows the whole table
        res = run_cell(config, family, c, horizon=horizon, engine=engine, allow_violations=allow_violations,
                       progress=_labelled(progress, f"cell {k + 1}/{len(cells)}: {family.upper()} c={c:g}",
                                          k, len(cells)))
        paper = dict(zip(TABLE1_C, TABLE1_PAPER_AVG_DWELL_S[family])).get(c)
        rows.append({
            "strategy": family, "c": c, "updates": res.updates, "avg_dwell_s": res.avg_dwell_s,
            "min_dwell_s": res.min_dwell_s, "paper_avg_dwell_s": paper,
            "relative_deviation": (res.avg_dwell_s - paper) / paper if paper else None,
            "paper_updates_at_most": (1 + math.floor(horizon / paper + 1e-9)) if paper else None,
            "barrier_respected": res.barrier_respected,
            "invariant_violations": res.invariant_violation_counts, "wall_s": res.wall_s,
        })
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """Plain-text Table 1 with the paper's values and the deviation."""
    lines = [f"{'strategy':8s} {'c':>7s} {'updates':>8s} {'avg dwell [s]':>14s} {'paper [s]':>10s} "
             f"{'deviation':>10s}  invariants"]
    for r in rows:
        paper = f"{r['paper_avg_dwell_s']:.4f}" if r["paper_avg_dwell_s"] else "-"
        dev = f"{r['relative_deviation']:+.2%}" if r["relative_deviation"] is not None else "-"
        bad = r["invariant_violations"]
        inv = ", ".join(f"{k}:{v}" for k, v in bad.items()) if bad else "ok"
        lines.append(f"{r['strategy'].upper():8s} {r['c']:7g} {r['updates']:8d} {r['avg_dwell_s']:14.4f} "
                     f"{paper:>10s} {dev:>10s}  {inv}")
    return "\n".join(lines)


def figures(config: Config, out: Path, *, horizon: float = 500.0, allow_violations: bool = False,
            progress: Callable[[str, float], None] | None = None) -> list[Path]:
    """PNG versions of the Section 4 figures: one 4-panel figure per family plus V for several c."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for family in ("cetc", "petc", "stc"):
        c = FIGURE_C[family]
        runs = {}
        for cc in (0.0, c):
            runs[cc] = run_cell(config, family, cc, horizon=horizon, allow_violations=allow_violations,
                                progress=_labelled(progress, f"{family} c={cc:g}"))
        fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
        name = family.upper()
        for cc, res in ((0.0, runs[0.0]), (c, runs[c])):
            tag = f"R-{name}" if cc == 0 else f"P-{name} (c={cc:g})"
            tr = res.traces
            ax[0, 0].semilogy(tr["t"], np.maximum(tr["V"], 1e-300), label=f"$V$ {tag}")
            ax[0, 1].semilogy(tr["t"], np.maximum(tr["norm_u"], 1e-300), label=tag)
            ax[1, 0].plot(res.event_times[1:], res.dwell_times, ".", ms=3, label=tag)
            ax[1, 1].step(res.event_times, np.arange(1, res.updates + 1), where="post", label=tag)
        tr = runs[c].traces
        ax[0, 0].semilogy(tr["t"], tr["barrier"], "k--", label=r"barrier $e^{-b^*t}V_0$")
        ax[0, 0].set(title="(a) Lyapunov function and performance barrier", xlabel="t [s]")
        ax[0, 1].set(title=r"(b) $\Vert u[t]\Vert$", xlabel="t [s]")
        ax[1, 0].set(title="(c) dwell times", xlabel="t [s]", ylabel="dwell [s]", yscale="log")
        ax[1, 1].set(title="(d) cumulative control updates", xlabel="t [s]")
        for a in ax.flat:
            a.grid(alpha=0.3)
            a.legend(fontsize=8)
        fig.suptitle(f"R-{name} vs P-{name}, paper example, {horizon:g} s")
        fig.tight_layout()
        path = out / f"fig_{family}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for cc in (0.0, 0.01, 1.0, 100.0):
        res = run_cell(config, "cetc", cc, horizon=min(horizon, 100.0), allow_violations=allow_violations)
        tr = res.traces
        ax[0].semilogy(tr["t"], tr["V"], label=f"c={cc:g}")
        if cc == 1.0:
            ax[1].plot(tr["t"], tr["V"], label=r"$V^p$")
            ax[1].plot(tr["t"], tr["W"], label=r"$W^p$")
            ax[0].semilogy(tr["t"], tr["barrier"], "k--", label="barrier")
    ax[0].set(title="V under P-CETC for several c (c = 0: R-CETC)", xlabel="t [s]")
    ax[1].set(title=r"P-CETC, c = 1: $V^p$ and the residual $W^p$", xlabel="t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    path = out / "fig_lyapunov_c.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written
