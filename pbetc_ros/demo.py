"""``pbetc demo``: plant, trigger and monitor as separate processes on a private domain.

Runs the paper's example (or ``--config``) for ``--horizon`` simulated seconds
(:mod:`pbetc_ros.orchestration`), stops the nodes cleanly and prints the communication summary
(:mod:`pbetc_ros.report`). A node that crashed (no summary, or a non-zero exit code) is reported as
crashed with its exit code and the tail of its log, never as zeros.

With ``--hosts`` the nodes run on emulated hosts of the network lab (:mod:`pbetc_ros.lab`), and the
summary adds what the network and the loop did over it (``network``, ``loop_network``).
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from netlab import NetworkSpec
from netlab.spec import parse_link
from pbetc_core.config import load_config
from pbetc_core.output import Progress, write_json
from pbetc_core.validation import ParameterError

from . import PAPER_EXAMPLE_YAML
from .lab import LAB_HOSTS, network_from_config, parse_placement, placement_for, require_lab
from .orchestration import LoopHooks, LoopOptions, run_graph
from .report.network import print_network_summary
from .report.summary import DemoBagSummary, print_summary, summarize

__all__ = ["FOXGLOVE_LAYOUT", "demo", "demo_network"]

FOXGLOVE_LAYOUT = "docs/foxglove/pbetc_layout.json"
"""The Foxglove layout shipped in the repository (same panels for the live view and a demo bag)."""


def _announce_viz(values: dict[str, Any]) -> None:
    print(f"pbetc demo: Foxglove live view on ws://{values.get('host', '127.0.0.1')}:{values['port']} "
          f"(Foxglove: Open connection > Foxglove WebSocket; layout {FOXGLOVE_LAYOUT})", flush=True)


def _announce_network(network: NetworkSpec, rtf: float, placement: dict[str, str]) -> None:
    links = "; ".join(spec.format() for spec in network.links) or "every link ideal"
    hosts = " | ".join(f"{h}: {', '.join(k for k, on in placement.items() if on == h) or '-'}" for h in LAB_HOSTS)
    print(f"pbetc demo: on emulated hosts ({hosts}), "
          f"real-time factor {rtf:g}{' (the default for --hosts)' if rtf == 1.0 else ''}; network seed "
          f"{network.seed}: {links}", flush=True)


def demo_network(args: argparse.Namespace, params_file: str) -> NetworkSpec | None:
    """The lab's impairments for ``--hosts``: the config's ``network:`` mapping, with each ``--link``
    replacing that direction's spec and ``--seed`` the seed; None without ``--hosts``. Also resolves
    the real-time factor: 1 on the lab (wall delays are then simulation-time delays), else 2."""
    hosts = bool(getattr(args, "hosts", False))
    links, seed = list(getattr(args, "link", None) or []), getattr(args, "seed", None)
    if args.real_time_factor is None:
        args.real_time_factor = 1.0 if hosts else 2.0
    if getattr(args, "pacing", None) is None:
        args.pacing = "realtime" if hosts else "lockstep"
    if not hosts:
        if links or seed is not None or getattr(args, "place", None):
            raise ParameterError("--link, --seed and --place configure the network lab: they need --hosts")
        return None
    if getattr(args, "foxglove", False):
        raise ParameterError("--foxglove with --hosts: the viz node would listen inside the lab's monitor host, "
                             "which nothing outside the lab can reach; record the run and open the bag instead")
    base = network_from_config(params_file) or NetworkSpec()
    given = {spec.name: spec for spec in (parse_link(text) for text in links)}
    merged = [given.pop(spec.name, spec) for spec in base.links] + list(given.values())
    return NetworkSpec.parse([spec.format() for spec in merged], seed=base.seed if seed is None else seed,
                             hosts=LAB_HOSTS)


def _check(args: argparse.Namespace, params_file: str) -> None:
    """Refuse bad arguments before any process starts (ParameterError, the CLI's one-line message)."""
    for ok, text in ((args.horizon > 0, f"--horizon > 0 (got {args.horizon!r})"),
                     (args.real_time_factor > 0 or (args.pacing == "lockstep" and args.real_time_factor == 0),
                      f"--real-time-factor > 0 (0: uncapped, with --pacing lockstep only; got "
                      f"{args.real_time_factor!r})"),
                     (args.real_time_factor > 0 or not getattr(args, "hosts", False),
                      "--real-time-factor > 0 with --hosts (the lab lays its simulation-time faults out in wall "
                      "time: give lockstep a cap)"),
                     (args.lockstep_lag >= 0, f"--lockstep-lag >= 0 (got {args.lockstep_lag!r})"),
                     (args.profile_every >= 1, f"--profile-every >= 1 (got {args.profile_every!r})")):
        if not ok:
            raise ParameterError(f"violated: {text}")
    bag_dir = Path(args.out) / "bag" if args.out else None
    if bag_dir is not None and not args.no_record and bag_dir.exists() and any(bag_dir.iterdir()):
        raise ParameterError(f"{bag_dir} already holds a bag; choose another --out or remove it")


def _compare_regular(summary: DemoBagSummary, regular: str, out: Path, params_file: str, options: LoopOptions,
                     progress: Progress) -> None:
    """The regular (c = 0) trigger ``regular`` of the same family on the same loop: its updates beside ours."""
    run = run_graph(out / "regular", params_file,
                    LoopOptions(regular, options.horizon, options.real_time_factor, c=0.0,
                                sensor_period=options.sensor_period, pacing=options.pacing,
                                lockstep_lag=options.lockstep_lag, network=options.network,
                                placement=options.placement, authenticate=options.authenticate),
                    LoopHooks(live=lambda f, fields: progress(regular, f, **fields)))
    progress.done()
    reg = summarize(run, options.horizon)
    summary["regular_strategy"], summary["regular_updates"] = regular, reg["updates"]
    summary["reduction_vs_regular"] = (reg["updates"] / max(summary["updates"] or 0, 1)
                                       if reg["updates"] is not None else None)
    summary["crashed"].update({f"regular {k}": v for k, v in reg["crashed"].items()})


def demo(args: argparse.Namespace) -> int:
    params_file = str(args.config or PAPER_EXAMPLE_YAML)
    network = demo_network(args, params_file)
    if network is not None:
        require_lab()  # no root / no namespaces: one line (LabUnavailable), before anything runs
    _check(args, params_file)
    cfg = load_config(params_file).override(**{"trigger.strategy": args.strategy, "trigger.c": args.c})
    strategy = cfg.strategy
    cfg.scenario(sensor_period=args.sensor_period, coarse=True)  # fail here, with the CLI's message, before any process
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="pbetc-demo-"))
    overrides = parse_placement(getattr(args, "place", None) or []) if network is not None else None
    if network is not None:
        _announce_network(network, args.real_time_factor, placement_for(cfg.feedback, overrides))
    progress = Progress(enabled=False if args.quiet else None)
    options = LoopOptions(strategy.name, args.horizon, args.real_time_factor, c=args.c,
                          sensor_period=args.sensor_period, pacing=args.pacing, lockstep_lag=args.lockstep_lag,
                          record=not args.no_record, compression=args.compression,
                          profile_every=args.profile_every,
                          viz={"viz.port": args.foxglove_port} if args.foxglove else None, network=network,
                          placement=overrides, authenticate=not getattr(args, "unauthenticated", False))
    try:
        run = run_graph(out, params_file, options,
                        LoopHooks(live=lambda f, fields: progress(strategy.name, f, **fields),
                                  on_viz_ready=_announce_viz))
        progress.done()
        summary = summarize(run, args.horizon)
        if args.compare_regular and strategy.performance:
            _compare_regular(summary, strategy.regular().name, out, params_file, options, progress)
    except (RuntimeError, TimeoutError) as exc:  # a node that did not start or finish: where to look
        progress.done()
        # the exception's notes (what add_note keeps from Python 3.11 on; the attribute works on 3.10 too)
        exc.__notes__ = [*getattr(exc, "__notes__", []),  # type: ignore[union-attr]  # (typeshed: 3.11 only)
                         f"the nodes' logs and summaries are in {out}"]
        raise
    summary["out_dir"] = str(out)
    write_json(out / "summary.json", summary)
    if args.json:
        write_json(args.json, summary)
    print_summary(summary)
    if "network" in summary:
        print_network_summary(summary)
    print(f"  logs and node summaries in {out}")
    return 1 if summary["crashed"] or summary["lost_samples"] else 0
