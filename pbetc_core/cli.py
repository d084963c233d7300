"""``pbetc``: design, simulate and reproduce the paper from the command line.

The core registers ``design``, ``simulate``, ``table``, ``figures``, ``sweep`` and ``sweep-plot``; other
packages add theirs through the ``pbetc.commands`` entry-point group (a callable
taking the argparse sub-parsers), so the core never imports them: ``pbetc_ros``
adds ``demo``, ``run``, ``analyze``, ``replay`` and ``bag``. A command returns its
exit code; a :class:`~pbetc_core.errors.PbetcError` anywhere (a bad parameter or spec,
a corrupt store, a missing extra, an unreadable bag, a lab that cannot run) is printed
as one line ``pbetc: error: ...`` and exits with the error's ``exit_code`` (2: the input
cannot be used; 1: the machine cannot run it), and every warning raised while a
command runs is printed once, after it.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import warnings
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from .engines import DEFAULT_ENGINE, ENGINES
from .errors import PbetcError
from .output_cli import add_output_arguments, cmd_design_output, cmd_simulate_output, cmd_table_output, output_overrides
from .strategy import STRATEGIES

if TYPE_CHECKING:  # imported by the commands that use them: --help needs none of numpy, scipy, yaml or tqdm
    from .config import Config
    from .simulate import SimulationResult

__all__ = ["main", "build_parser", "register", "add_config_arguments", "add_quiet_argument", "COMMAND_GROUP"]

COMMAND_GROUP = "pbetc.commands"
"""Entry-point group of command providers: ``name = "module:register"``, ``register(subparsers)``."""

EPILOG = """examples:
  pbetc demo                           the ROS 2 loop (plant, trigger, monitor, recorder) on the paper's example
  pbetc analyze DIR/bag --plot figs    communication and V/W from a recorded bag
  pbetc design                         derived parameters of the paper's example
  pbetc simulate --strategy p-cetc     P-CETC on the paper's example, 500 s
  pbetc simulate --feedback output     the same on a boundary sensor and an observer (docs/observer.md)
  pbetc table                          the paper's Table 1 beside the paper's values
  pbetc figures --out figs             PNG versions of the Section 4 figures
  pbetc sweep SPEC --out DIR           a design-space sweep on every core (or --dask), resumable
Configs are ROS 2 parameter files; the built-in default is the paper's Section 4 example
(also shipped as pbetc_ros/config/paper_example.yaml)."""


def _config(args: argparse.Namespace) -> Config:
    """The config file (or the paper example) with the command line's --strategy / --c / --robust."""
    from .config import load_config

    return load_config(args.config).override(strategy=getattr(args, "strategy", None), c=getattr(args, "c", None),
                                             robust=True if getattr(args, "robust", False) else None,
                                             **output_overrides(args))


def cmd_design(args: argparse.Namespace) -> int:
    from .output import write_json

    cfg = _config(args)
    if cfg.feedback == "output":
        return cmd_design_output(args, cfg)
    design = cfg.design()
    d = design.as_dict()
    if args.json:
        write_json(args.json, d)
    print(f"design for {cfg.source} (strategy {design.strategy}, kernels {d['kernels']})")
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
    design.check(args.allow_design_violations)
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from .output import Progress, write_json
    from .simulate import simulate

    cfg = _config(args)
    if cfg.feedback == "output":
        return cmd_simulate_output(args, cfg)
    scenario = cfg.scenario(sensor_period=args.sensor_period, allow_violations=args.allow_design_violations)
    progress = Progress(enabled=False if args.quiet else None)
    label = str(scenario.strategy)
    res = simulate(scenario, horizon=args.horizon, engine=args.engine, progress=lambda f: progress(label, f))
    progress.done()
    out = res.as_dict()
    out["tau"] = scenario.design.tau
    if args.json:
        write_json(args.json, out)
    print(f"{res.strategy}{' (robust)' if res.robust else ''} c={res.c:g} horizon {res.horizon_s:g} s, "
          f"dt {res.dt:g} s, sensor period {res.sensor_period:g} s")
    print(f"  updates {res.updates} (including t = 0)   avg dwell {res.avg_dwell_s:.4f} s   "
          f"min dwell {res.min_dwell_s:.4f} s   (tau = {scenario.design.tau:.4f} s)")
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


def _plot_run(res: SimulationResult, path: str) -> None:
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
    for a, title in zip(ax.flat, ["V and barrier", "||u||", "dwell times [s]", "cumulative updates"], strict=True):
        a.set(title=title, xlabel="t [s]")
        a.grid(alpha=0.3)
    ax[0, 0].legend()
    fig.suptitle(f"{res.strategy} c={res.c:g}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def cmd_table(args: argparse.Namespace) -> int:
    from .output import Progress, write_json
    from .report import format_table, table1

    cfg = _config(args)
    if cfg.feedback == "output":
        return cmd_table_output(args, cfg)
    progress = Progress(enabled=False if args.quiet else None)
    rows = table1(cfg, horizon=args.horizon, engine=args.engine, allow_violations=args.allow_design_violations,
                  progress=progress)
    progress.done()
    if args.json:
        write_json(args.json, {"horizon_s": args.horizon, "config": cfg.source,
                               "avg_dwell_definition": "mean of inter-event intervals", "rows": rows})
    print(f"Table 1: average dwell times over {args.horizon:g} s ({cfg.source})")
    print(format_table(rows))
    bad = [r for r in rows if r["invariant_violations"]]
    return 1 if bad else 0


def cmd_figures(args: argparse.Namespace) -> int:
    from .output import Progress
    from .report import figures

    cfg = _config(args)
    progress = Progress(enabled=False if args.quiet else None)
    paths = figures(cfg, Path(args.out), horizon=args.horizon, allow_violations=args.allow_design_violations,
                    progress=progress)
    progress.done()
    for p in paths:
        print(f"wrote {p}")
    return 0


def add_config_arguments(p: argparse.ArgumentParser, strategy: bool = True, allow_violations: bool = True) -> None:
    """--config, --allow-design-violations and (``strategy``) --strategy, --c: shared by the commands."""
    p.add_argument("--config", metavar="FILE", help="ROS 2 parameter file (default: the paper's example)")
    if allow_violations:
        p.add_argument("--allow-design-violations", action="store_true",
                       help="run even when a design condition misses by more than 1%%")
    if strategy:
        p.add_argument("--strategy", choices=STRATEGIES, help="trigger (overrides trigger.strategy)")
        p.add_argument("--c", type=float, metavar="C", help="performance-barrier weight c >= 0 (overrides trigger.c)")


def add_quiet_argument(p: argparse.ArgumentParser) -> None:
    """--quiet: no live status line (:class:`~pbetc_core.output.Progress`; it is off anyway off a terminal)."""
    p.add_argument("--quiet", action="store_true", help="no live status line (off anyway when not on a terminal)")


if TYPE_CHECKING:
    SubParsers = argparse._SubParsersAction[argparse.ArgumentParser]
else:
    SubParsers = argparse._SubParsersAction
"""What ``add_subparsers()`` returns: command providers add their parsers to it."""


def register(sub: SubParsers) -> None:
    """The core's commands: design, simulate, table, figures, sweep, sweep-plot."""
    p = sub.add_parser("design", help="derived event-trigger parameters and their conditions")
    add_config_arguments(p)
    add_output_arguments(p)
    p.add_argument("--json", metavar="FILE", help="write every parameter and condition as JSON")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("simulate", help="closed-loop simulation under one trigger")
    add_config_arguments(p)
    p.add_argument("--robust", action="store_true", help="the max{0, W} variant (mgwd), (ggld)")
    add_output_arguments(p)
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    p.add_argument("--sensor-period", type=float, metavar="S",
                   help="how often the trigger sees a profile sample, a multiple of dt (default dt)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE,
                   help="blocks: exact inter-event blocks (default; with --feedback output it runs modal); "
                        "modal: exact block propagation; plain: step-by-step reference")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON (undefined values are null)")
    p.add_argument("--plot", metavar="FILE.png", help="write V, ||u||, dwell times and updates as a PNG")
    add_quiet_argument(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("table", help="the paper's Table 1 with the paper's values")
    add_config_arguments(p, strategy=False)
    add_output_arguments(p)
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE, help=argparse.SUPPRESS)
    p.add_argument("--json", metavar="FILE", help="write rows as JSON")
    add_quiet_argument(p)
    p.set_defaults(func=cmd_table)

    p = sub.add_parser("figures", help="PNG versions of the Section 4 figures")
    add_config_arguments(p, strategy=False)
    p.add_argument("--out", default="figures", metavar="DIR", help="output folder (default ./figures)")
    p.add_argument("--horizon", type=float, default=500.0, metavar="T", help="simulated seconds (default 500)")
    add_quiet_argument(p)
    p.set_defaults(func=cmd_figures)

    from .sweep.cli import register as register_sweep
    register_sweep(sub)


def _register_plugins(sub: SubParsers) -> list[str]:
    """Commands of the installed packages in :data:`COMMAND_GROUP`; returns notes on those that failed to load."""
    from importlib.metadata import entry_points  # imports email, zipfile and csv: only when plugins are asked for

    notes = []
    for ep in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        try:
            ep.load()(sub)
        except ImportError as exc:
            notes.append(f"commands of {ep.name!r} unavailable: {exc}")
    return notes


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``pbetc`` parser with every command; given the command line ``argv``, a core command's parser
    leaves out the other packages' commands (reading the entry points imports importlib.metadata and
    scans every installed distribution)."""
    parser = argparse.ArgumentParser(
        prog="pbetc", description="Performance-barrier event-triggered boundary control of reaction-diffusion PDEs.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    register(sub)
    command = next((a for a in argv if not a.startswith("-")), None) if argv is not None else None
    if command not in sub.choices:
        notes = _register_plugins(sub)
        if notes:
            parser.epilog = f"{EPILOG}\n" + "\n".join(f"note: {n}" for n in notes)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command in ``argv`` (the process's arguments if None) and return its exit code.

    Ctrl-C ends a command after its teardown with ``pbetc: interrupted`` and 130. Further Ctrl-C from then on
    are ignored: they would only cut those last lines off with a traceback. As the process's own command
    (``argv`` None) that lasts until the process exits; called with ``argv``, the SIGINT handler in place
    before is put back on return."""
    own_process = argv is None
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            try:
                code = int(args.func(args))
            except PbetcError as exc:
                _print_warnings(caught)
                print(f"pbetc: error: {exc}", file=sys.stderr)
                return exc.exit_code
            _print_warnings(caught)
            return code
        except KeyboardInterrupt:
            previous = _ignore_interrupts()
            try:
                _print_warnings(caught)
                print("pbetc: interrupted", file=sys.stderr)
            finally:
                if previous is not None and not own_process:
                    signal.signal(signal.SIGINT, previous)
            return 130


def _ignore_interrupts() -> signal.Handlers | Callable[[int, FrameType | None], Any] | int | None:
    """Ignore SIGINT (main thread only) and return the handler it replaces. A SIGINT taken before the
    handler is swapped raises once more and is taken here too; once it is ignored, pending ones are dropped."""
    if threading.current_thread() is not threading.main_thread():
        return None
    while True:
        try:
            return signal.signal(signal.SIGINT, signal.SIG_IGN)
        except KeyboardInterrupt:
            continue


def _print_warnings(caught: list[warnings.WarningMessage]) -> None:
    """Every warning once: design conditions by their text, others (numpy, ...) with category and place.
    Deprecation notices raised inside third-party packages (a dependency's own imports) are left out, as
    Python's default filters do: they are addressed to that package's authors, not to a pbetc user."""
    from .design import DesignWarning

    seen = set()
    while caught:  # taken off the list: an interrupted print goes on where it stopped
        w = caught.pop(0)
        if issubclass(w.category, (DeprecationWarning, PendingDeprecationWarning)) and (
                "site-packages" in w.filename or "dist-packages" in w.filename):
            continue
        if issubclass(w.category, DesignWarning):
            text = str(w.message)
        else:
            text = f"{w.category.__name__}: {w.message} ({Path(w.filename).name}:{w.lineno})"
        if text not in seen:
            seen.add(text)
            print(f"pbetc: warning: {text}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
