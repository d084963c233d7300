"""``pbetc design|simulate|table --feedback output``: the output-feedback paths of the core commands.

:mod:`pbetc_core.cli` parses the arguments and hands a config with ``trigger.feedback: output`` here.
"""
from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from .errors import ParameterError

if TYPE_CHECKING:  # the commands import what they use: the parser (pbetc --help) needs none of it
    from .config import Config
    from .simulate_output import OutputSimulationResult

__all__ = ["add_output_arguments", "output_overrides", "cmd_design_output", "cmd_simulate_output",
           "cmd_table_output"]


OBSERVER_CORNERS = ("auto", "P00", "P11")
"""pbetc_core.observer_kernels.CORNERS, spelled out so that ``pbetc --help`` does not import the kernels."""


def add_output_arguments(p: argparse.ArgumentParser) -> None:
    """--feedback, --measurement-period, --observer-rate, --observer-corner (override trigger.feedback,
    observer.*)."""
    p.add_argument("--feedback", choices=("state", "output"),
                   help="state: the trigger sees the profile (the paper, default); output: a boundary sensor and "
                        "an observer (overrides trigger.feedback, docs/observer.md)")
    p.add_argument("--measurement-period", type=float, metavar="S",
                   help="output feedback: seconds between measurements, a multiple of dt (overrides "
                        "observer.measurement_period; default dt)")
    p.add_argument("--observer-rate", type=float, metavar="NU",
                   help="output feedback: the observer's design rate nu >= 0 (overrides observer.rate)")
    p.add_argument("--observer-corner", choices=OBSERVER_CORNERS,
                   help="output feedback: the observer kernel's zero corner (overrides observer.corner): P00 "
                        "no boundary injection, closed loop proven; P11 a faster observer, closed loop measured, "
                        "not proven; auto: P00 Neumann, P11 Dirichlet (docs/observer.md)")


def output_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The dotted values the output arguments set."""
    out: dict[str, Any] = {}
    if getattr(args, "feedback", None):
        out["trigger.feedback"] = args.feedback
    if getattr(args, "observer_rate", None) is not None:
        out["observer.rate"] = args.observer_rate
    if getattr(args, "measurement_period", None) is not None:
        out["observer.measurement_period"] = args.measurement_period
    if getattr(args, "observer_corner", None):
        out["observer.corner"] = args.observer_corner
    return out


def cmd_design_output(args: argparse.Namespace, cfg: Config) -> int:
    from .output import write_json
    from .output_scenario import measurement_period_of, output_design

    design = output_design(cfg)
    d = design.as_dict()
    if args.json:
        write_json(args.json, d)
    obs = d["observer"]
    sensor = "y = u(0,t)" if design.plant.theta1 else "y = u_x(0,t)"
    print(f"output-feedback design for {cfg.source} (strategy {design.strategy}, kernels {d['kernels']}, "
          f"observer kernel {obs['kernel']})")
    print(f"observer (sensor at x = 0: {sensor}, measurement period {measurement_period_of(cfg):g} s):")
    rows = [("rate nu", obs["rate"]), ("p10 = P(0,0)", obs["p10"]), ("P(1,1)", obs["P11"]),
            ("target robin", obs["target_robin"]), ("target decay", obs["target_decay_rate"]),
            ("max |p1|", obs["p1_max_abs"]), ("||p1||", obs["p1_norm"]), ("||phi||", obs["phi_norm"]),
            ("vartheta", obs["vartheta"]), ("alpha3", obs["alpha3"]), ("beta3", obs["beta3"]),
            ("H_output", obs["H_output"]), ("split s", obs["split"])]
    for key, value in rows:
        print(f"  {key:14s} {value:.6g}")
    print(f"trigger on the estimate (Young split of d'^2 with the factor s = {obs['split']:g} and "
          f"s/(s - 3) for the output error):")
    for key in ["alpha1", "alpha2", "beta1", "beta2", "rho1", "a", "tau", "rho", "wp", "L_tilde", "b", "two_b_over_B",
                "b_star", "M", "k_norm", "H_coefficient", "B", "B_min", "kappa", "eta", "gamma", "sigma", "m0", "h"]:
        mark = "  (chosen automatically)" if key in d["chosen"] else ""
        print(f"  {key:14s} {d[key]:.6g}{mark}")
    print("conditions:")
    for name, cond in d["conditions"].items():
        state = "ok  " if cond["ok"] else "MISS"
        extra = f", misses by {cond['relative_violation']:.3%}" if not cond["ok"] else ""
        print(f"  [{state}] {name:15s} margin {cond['margin']:+.6g}{extra}: {cond['statement']}")
    print("what holds (docs/observer.md):")
    for name, text in d["guarantees"].items():
        print(f"  {name:12s} {text}")
    design.check(args.allow_design_violations)
    return 0


def cmd_simulate_output(args: argparse.Namespace, cfg: Config) -> int:
    from .output import Progress, write_json
    from .output_scenario import output_scenario
    from .simulate_output import simulate_output

    if args.sensor_period is not None:
        raise ParameterError("--sensor-period is the profile period of state feedback; with --feedback output "
                             "use --measurement-period")
    osc = output_scenario(cfg, allow_violations=args.allow_design_violations)
    progress = Progress(enabled=False if args.quiet else None)
    label = f"{osc.scenario.strategy} (output)"
    res = simulate_output(osc, horizon=args.horizon, engine=args.engine, progress=lambda f: progress(label, f))
    progress.done()
    out = res.as_dict()
    out["tau"] = osc.design.trigger.tau
    out["guarantees"] = osc.design.guarantees
    if args.json:
        write_json(args.json, out)
    s = res.summary()
    print(f"{res.strategy}{' (robust)' if res.robust else ''} c={res.c:g} output feedback, horizon "
          f"{res.horizon_s:g} s, dt {res.dt:g} s, measurement period {res.measurement_period:g} s, engine {res.engine}")
    if res.engine != res.engine_requested:
        print(f"  (engine {res.engine_requested} has no output-feedback path; ran {res.engine})")
    print(f"  updates {res.updates} (including t = 0)   avg dwell {res.avg_dwell_s:.4f} s   "
          f"min dwell {res.min_dwell_s:.4f} s   (tau = {osc.design.trigger.tau:.4f} s)")
    err = s["observer_error"]
    print(f"  ||u(T)|| {s['norm_u_final']:.4g} (true)   ||u^(T)|| {s['norm_u_hat_final']:.4g}   ||u - u^|| "
          f"{err['initial']:.3g} -> {err['final']:.3g}, decays at {err['decay_rate_fit']:.4f} 1/s "
          f"(target {err['target_decay_rate']:.4f})")
    print(f"  barrier V^ <= e^{{-b* t}} V^0 + chi respected: {res.barrier_respected}   m_min {s['m_min']:.3g}")
    tv = s["true_V_vs_barrier"]
    last = "never" if tv["last_time_above_s"] is None else f"last at t = {tv['last_time_above_s']:.2f} s"
    print(f"  true V vs the same barrier (measured, not guaranteed): above at "
          f"{tv['fraction_of_trace_samples_above']:.1%} of the trace samples, max ratio "
          f"{tv['max_ratio_V_true_to_barrier']:.3g}, {last}")
    if res.invariant_violation_counts:
        print("  INVARIANT VIOLATIONS: " + ", ".join(f"{k} x{v}" for k, v in res.invariant_violation_counts.items()))
        for v in res.invariant_violations[:5]:
            print(f"    t={v['t']:.4f} {v['condition']}: value {v['value']:.3g}")
    else:
        print("  invariants: m > 0, Gamma <= 0, V^ <= barrier, dwell >= bound all held")
    if args.plot:
        _plot_output_run(res, args.plot)
        print(f"  plot written to {args.plot}")
    return 1 if res.invariant_violation_counts else 0


def _plot_output_run(res: OutputSimulationResult, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tr = res.traces

    def positive(v: Any) -> Any:  # the estimate starts at 0: leave zeros off the log axis
        return np.where(v > 0, v, np.nan)

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    ax[0, 0].semilogy(tr["t"], positive(tr["V_hat"]), label="V^ (estimate)")
    ax[0, 0].semilogy(tr["t"], tr["V_true"], label="V (true state)")
    ax[0, 0].semilogy(tr["t"], tr["barrier"], "k--", label="barrier e^{-b* t} V^0 + chi")
    ax[0, 1].semilogy(tr["t"], positive(tr["norm_u"]), label="||u||")
    ax[0, 1].semilogy(tr["t"], positive(tr["norm_u_hat"]), label="||u^||")
    ax[0, 1].semilogy(tr["t"], positive(tr["norm_e"]), label="||u - u^||")
    ax[1, 0].semilogy(res.event_times[1:], res.dwell_times, ".", ms=3)
    ax[1, 1].step(res.event_times, np.arange(1, res.updates + 1), where="post")
    for a, title in zip(ax.flat, ["V and barrier", "norms", "dwell times [s]", "cumulative updates"], strict=True):
        a.set(title=title, xlabel="t [s]")
        a.grid(alpha=0.3)
    ax[0, 0].legend()
    ax[0, 1].legend()
    fig.suptitle(f"{res.strategy} c={res.c:g}, output feedback (measurement period {res.measurement_period:g} s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_table_output(args: argparse.Namespace, cfg: Config) -> int:
    from .output import Progress, write_json
    from .output_report import format_output_table, output_table
    from .output_scenario import measurement_period_of

    progress = Progress(enabled=False if args.quiet else None)
    engine = "modal" if args.engine == "blocks" else args.engine
    rows = output_table(cfg, horizon=args.horizon, engine=engine, allow_violations=args.allow_design_violations,
                        progress=progress)
    progress.done()
    period = measurement_period_of(cfg)
    if args.json:
        write_json(args.json, {"horizon_s": args.horizon, "config": cfg.source, "feedback": "output",
                               "observer_rate": cfg["observer.rate"], "observer_corner": cfg["observer.corner"],
                               "measurement_period": period,
                               "avg_dwell_definition": "mean of inter-event intervals", "rows": rows})
    print(f"Table 1 with output feedback: {args.horizon:g} s ({cfg.source}, observer rate {cfg['observer.rate']:g}, "
          f"corner {cfg['observer.corner']}, measurement period {period:g} s, engine {engine})")
    print(format_output_table(rows))
    bad = [r for r in rows if r["output"]["invariant_violations"] or r["state"]["invariant_violations"]]
    return 1 if bad else 0
