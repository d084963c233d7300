"""``pbetc``: design, simulate and reproduce the paper from the command line."""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path

from .config import Config, load_config
from .design import DesignWarning
from .expr import ExpressionError
from .simulate import DEFAULT_ENGINE, ENGINES
from .triggers import STRATEGIES
from .validation import ParameterError

EPILOG = """examples:
  pbetc demo                           the ROS 2 loop (plant, trigger, monitor, recorder) on the paper's example
  pbetc analyze DIR/bag --plot figs    communication and V/W from a recorded bag
  pbetc design                         derived parameters of the paper's example
  pbetc simulate --strategy p-cetc     P-CETC on the paper's example, 500 s
  pbetc table                          the paper's Table 1 beside the paper's values
  pbetc figures --out figs             PNG versions of the Section 4 figures
Configs are ROS 2 parameter files; the built-in default is the paper's Section 4 example
(also shipped as pbetc_ros/config/paper_example.yaml)."""


class Progress:
    """A one-line progress indicator on a terminal; silent otherwise."""

    def __init__(self, stream=sys.stderr, enabled: bool | None = None):
        self.stream = stream
        self.enabled = stream.isatty() if enabled is None else enabled
        self.last = 0.0

    def __call__(self, label: str, fraction: float) -> None:
        now = time.monotonic()
        if not self.enabled or (now - self.last < 0.2 and fraction < 1):
            return
        self.last = now
        self.stream.write(f"\r  {label}: {fraction:6.1%}")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\r" + " " * 60 + "\r")
            self.stream.flush()


def _json_default(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def _write_json(path: str, payload: dict) -> None:
    Path(path).write_text(json.dumps(payload, indent=2, default=_json_default, allow_nan=False) + "\n")


def _finite(payload):
    """JSON has no NaN/Inf: replace them by null."""
    if isinstance(payload, dict):
        return {k: _finite(v) for k, v in payload.items()}
    if isinstance(payload, (list, tuple)):
        return [_finite(v) for v in payload]
    if isinstance(payload, float) and not math.isfinite(payload):
        return None
    return payload


def _config(args) -> Config:
    cfg = load_config(args.config)
    overrides = {}
    if getattr(args, "strategy", None):
        overrides["trigger.strategy"] = args.strategy
    if getattr(args, "c", None) is not None:
        overrides["trigger.c"] = args.c
    return cfg.override(**overrides)


def cmd_design(args) -> int:
    cfg = _config(args)
    design = cfg.design(allow_violations=args.allow_design_violations)
    d = design.as_dict()
    if args.json:
        _write_json(args.json, _finite(d))
    print(f"design for {cfg.source} (strategy {cfg['trigger.strategy']}, kernels {d['kernels']})")
    order = ["alpha1", "alpha2", "beta1", "beta2", "rho1", "a", "tau", "rho", "wp", "L_tilde", "K_tilde",
             "L1_norm2", "b", "two_b_over_B", "b_star", "M", "k_norm", "H_coefficient", "B", "B_min", "kappa",
             "eta", "gamma", "sigma", "m0", "h"]
    for key in order:
        mark = "  (chosen automatically)" if key in d["chosen"] else ""
        print(f"  {key:14s} {d[key]:.6g}{mark}")
    print("conditions:")
    for name, cond in d["conditions"].items():
        state = "ok  " if cond["ok"] else "MISS"
        extra = f", misses by {cond['relative_violation']:.3%}" if not cond["ok"] else ""
        print(f"  [{state}] {name:15s} margin {cond['margin']:+.6g}{extra}: {cond['statement']}")
    return 0


def cmd_simulate(args) -> int:
    from .simulate import simulate

    cfg = _config(args)
    plant = cfg.plant()
    design = cfg.design(plant, allow_violations=args.allow_design_violations)
    progress = Progress()
    strategy = cfg["trigger.strategy"]
    res = simulate(design, cfg.initial_profile(plant), strategy=strategy, c=cfg.effective_c,
                   robust=args.robust or cfg["trigger.robust"], horizon=args.horizon, dt=cfg["plant.dt"],
                   sensor_period=args.sensor_period, engine=args.engine,
                   progress=lambda f: progress(strategy, f))
    progress.done()
    out = res.as_dict()
    out["tau"] = design.tau
    if args.json:
        _write_json(args.json, _finite(out))
    print(f"{res.strategy}{' (robust)' if res.robust else ''} c={res.c:g} horizon {res.horizon_s:g} s, "
          f"dt {res.dt:g} s, sensor period {res.sensor_period:g} s")
    print(f"  updates {res.updates} (including t = 0)   avg dwell {res.avg_dwell_s:.4f} s   "
          f"min dwell {res.min_dwell_s:.4f} s   (tau = {design.tau:.4f} s)")
    print(f"  barrier respected: {res.barrier_respected}")
    if res.invariant_violation_counts:
        print("  INVARIANT VIOLATIONS: " + ", ".join(f"{k} x{v}" for k, v in res.invariant_violation_counts.items()))
        for v in res.invariant_violations[:5]:
            print(f"    t={v['t']:.4f} {v['condition']}: value {v['value']:.3g}")
    else:
        print("  invariants: m > 0, Gamma <= 0, V <= barrier, dwell >= bound all held")
    if args.plot:
        _plot_run(res, args.plot)
        print(f"  plot written to {args.plot}")
    return 1 if res.invariant_violation_counts else 0


def _plot_run(res, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tr = res.traces
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    ax[0, 0].semilogy(tr["t"], tr["V"], label="V")
    ax[0, 0].semilogy(tr["t"], tr["barrier"], "k--", label="barrier")
    ax[0, 1].semilogy(tr["t"], np.maximum(tr["norm_u"], 1e-300))
    ax[1, 0].semilogy(res.event_times[1:], res.dwell_times, ".", ms=3)
    ax[1, 1].step(res.event_times, np.arange(1, res.updates + 1), where="post")
    for a, title in zip(ax.flat, ["V and barrier", "||u||", "dwell times [s]", "cumulative updates"]):
        a.set(title=title, xlabel="t [s]")
        a.grid(alpha=0.3)
    ax[0, 0].legend()
    fig.suptitle(f"{res.strategy} c={res.c:g}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_table(args) -> int:
    from .report import format_table, table1

    cfg = _config(args)
    cfg.override(**{"trigger.strategy": "p-petc"}).design(allow_violations=args.allow_design_violations)  # warn once
    progress = Progress()
    rows = table1(cfg, horizon=args.horizon, engine=args.engine, allow_violations=args.allow_design_violations,
                  progress=progress)
    progress.done()
    if args.json:
        _write_json(args.json, _finite({"horizon_s": args.horizon, "config": cfg.source,
                                        "avg_dwell_definition": "mean of inter-event intervals", "rows": rows}))
    print(f"Table 1: average dwell times over {args.horizon:g} s ({cfg.source})")
    print(format_table(rows))
    bad = [r for r in rows if r["invariant_violations"]]
    return 1 if bad else 0


def cmd_figures(args) -> int:
    from .report import figures

    cfg = _config(args)
    progress = Progress()
    paths = figures(cfg, Path(args.out), horizon=args.horizon, allow_violations=args.allow_design_violations,
                    progress=progress)
    progress.done()
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_demo(args) -> int:
    try:
        from pbetc_ros.demo import demo
    except ImportError as exc:
        raise ParameterError(f"the ROS demo needs rclpy (pip install 'pbetc[ros]'): {exc}") from None
    try:
        return demo(args)
    except (RuntimeError, TimeoutError) as exc:
        print(f"pbetc: error: {exc}", file=sys.stderr)
        return 1


def cmd_run(args) -> int:
    try:
        import importlib
        module = importlib.import_module(f"pbetc_ros.{args.node}")
    except ImportError as exc:
        raise ParameterError(f"the ROS nodes need rclpy (pip install 'pbetc[ros]'): {exc}") from None
    sys.argv = [f"pbetc_ros/{args.node}", *args.ros_args]
    return module.main()


def _bag_module():
    try:
        from pbetc_ros import bag
    except ImportError as exc:
        raise ParameterError(f"bag tools need the ROS extras (pip install 'pbetc[ros]'): {exc}") from None
    return bag


def cmd_analyze(args) -> int:
    bag = _bag_module()
    try:
        result = bag.analyze_bag(args.bag)
        plots = bag.plot_analysis(result, Path(args.plot)) if args.plot else []
    except bag.BagError as exc:
        print(f"pbetc: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(args.json, _finite(result))
    print(f"bag {args.bag}: {result.get('horizon_s') or 0:g} s of simulation time, sensor period "
          f"{result.get('sensor_period_s') or float('nan'):g} s")
    for name, t in result["topics"].items():
        rate = t.get("rate_hz")
        rate_text = f"{rate:10.3f} Hz" if isinstance(rate, float) and math.isfinite(rate) else " " * 13
        print(f"  {name:24s} {t['count']:8d} msgs {rate_text} (sim)  {t['bytes']:12d} bytes")
    num = lambda key, fmt: format(result[key], fmt) if isinstance(result.get(key), (int, float)) else "n/a"
    print(f"  updates {result['updates']}   dwell min/mean/max {num('min_dwell_s', '.4f')} / "
          f"{num('avg_dwell_s', '.4f')} / {num('max_dwell_s', '.4f')} s")
    print(f"  reduction factor {num('reduction_factor', '.1f')}x against a periodic controller at the sensor rate")
    held = result.get("barrier_respected")
    print(f"  barrier (V and W recomputed offline): {'respected' if held else 'VIOLATED' if held is False else 'n/a'}"
          + (f" ({result['barrier_note']})" if result.get("barrier_note") else ""))
    for p in plots:
        print(f"  wrote {p}")
    return 0


def cmd_replay(args) -> int:
    bag = _bag_module()
    from pbetc_ros.replay import replay
    try:
        sent = replay(args.bag, rate=args.rate, topics=args.topics, wait_for=args.wait_for)
    except (bag.BagError, TimeoutError) as exc:
        print(f"pbetc: error: {exc}", file=sys.stderr)
        return 2
    except ValueError as exc:
        raise ParameterError(str(exc)) from None
    for topic, n in sent.items():
        print(f"  {topic:24s} {n:8d} messages")
    return 0


def cmd_bag_repair(args) -> int:
    bag = _bag_module()
    try:
        report = bag.repair_bag(args.bag, Path(args.out) if args.out else None)
    except bag.BagError as exc:
        print(f"pbetc: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(_finite(report), indent=2, default=str))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pbetc", description="Performance-barrier event-triggered boundary control of reaction-diffusion PDEs.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def common(p, strategy=True):
        p.add_argument("--config", metavar="FILE", help="ROS 2 parameter file (default: the paper's example)")
        p.add_argument("--allow-design-violations", action="store_true",
                       help="run even when a design condition misses by more than 1%%")
        if strategy:
            p.add_argument("--strategy", choices=STRATEGIES, help="trigger (overrides trigger.strategy)")
            p.add_argument("--c", type=float, metavar="C", help="performance-barrier weight c >= 0 (overrides trigger.c)")

    p = sub.add_parser("design", help="derived event-trigger parameters and their conditions")
    common(p)
    p.add_argument("--json", metavar="FILE", help="write every parameter and condition as JSON")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("simulate", help="closed-loop simulation under one trigger")
    common(p)
    p.add_argument("--robust", action="store_true", help="the max{0, W} variant (mgwd), (ggld)")
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    p.add_argument("--sensor-period", type=float, metavar="S",
                   help="how often the trigger sees a profile sample, a multiple of dt (default dt)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help="blocks: exact inter-event blocks (default); modal: exact block propagation; "
                        "plain: step-by-step reference")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="write V, ||u||, dwell times and updates as a PNG")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("table", help="the paper's Table 1 with the paper's values")
    common(p, strategy=False)
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE, help=argparse.SUPPRESS)
    p.add_argument("--json", metavar="FILE", help="write rows as JSON")
    p.set_defaults(func=cmd_table)

    p = sub.add_parser("demo", help="plant, trigger and monitor as ROS 2 processes over DDS (the main job)")
    p.add_argument("--config", metavar="FILE", help="ROS 2 parameter file (default: pbetc_ros/config/paper_example.yaml)")
    p.add_argument("--strategy", choices=STRATEGIES, help="trigger (overrides trigger.strategy)")
    p.add_argument("--c", type=float, metavar="C", help="performance-barrier weight (overrides trigger.c)")
    p.add_argument("--horizon", type=float, default=60.0, metavar="T", help="simulated seconds (default 60)")
    p.add_argument("--real-time-factor", type=float, default=2.0, metavar="R",
                   help="simulated seconds per wall second (default 2)")
    p.add_argument("--sensor-period", type=float, metavar="S", help="profile period (default dt; h for PETC)")
    p.add_argument("--compare-regular", action="store_true", help="also run the regular (c = 0) trigger")
    p.add_argument("--no-record", action="store_true", help="do not record the traffic to DIR/bag")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="bag chunk compression")
    p.add_argument("--profile-every", type=int, default=1, metavar="N",
                   help="record every N-th profile message (default 1: all)")
    p.add_argument("--out", metavar="DIR", help="folder for logs and summaries (default: a new temp folder)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("run", help="run one ROS node (like `ros2 run pbetc_ros NODE`)")
    p.add_argument("node", choices=("plant", "trigger", "monitor", "recorder"))
    p.add_argument("ros_args", nargs=argparse.REMAINDER, help="--ros-args --params-file FILE -p name:=value ...")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("analyze", help="communication, dwell times and V/W from a recorded bag (no ROS graph)")
    p.add_argument("bag", metavar="BAG", help="bag folder (or its .mcap file)")
    p.add_argument("--json", metavar="FILE", help="write the analysis as JSON")
    p.add_argument("--plot", metavar="DIR", help="write V vs barrier, ||u||, dwell times and updates as PNGs")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("replay", help="republish a bag with its original timing and QoS (like ros2 bag play)")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--wait-for", nargs="*", default=[], metavar="NODE",
                   help="wait until these pbetc nodes see the replayed profile before starting")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("bag", help="bag maintenance")
    bag_sub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    q = bag_sub.add_parser("repair", help="recover every complete chunk of a bag whose recorder was killed")
    q.add_argument("bag", metavar="BAG")
    q.add_argument("--out", metavar="DIR", help="write the repaired bag here (default: repair in place)")
    q.set_defaults(func=cmd_bag_repair)

    p = sub.add_parser("figures", help="PNG versions of the Section 4 figures")
    common(p, strategy=False)
    p.add_argument("--out", default="figures", metavar="DIR", help="output folder (default ./figures)")
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    p.set_defaults(func=cmd_figures)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DesignWarning)
        try:
            code = args.func(args)
        except (ParameterError, ExpressionError) as exc:
            _print_warnings(caught)
            print(f"pbetc: error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("pbetc: interrupted", file=sys.stderr)
            return 130
    _print_warnings(caught)
    return code


def _print_warnings(caught) -> None:
    seen = set()
    for w in caught:
        text = str(w.message)
        if issubclass(w.category, DesignWarning) and text not in seen:
            seen.add(text)
            print(f"pbetc: warning: {text}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
