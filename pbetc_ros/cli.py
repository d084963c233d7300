"""The ROS commands of ``pbetc``: demo, run, analyze, replay, bag, keygen.

Registered in the ``pbetc.commands`` entry-point group (see :mod:`pbetc_core.cli`).
This module imports no ROS package itself, so ``pbetc --help`` lists these commands
on a machine without rclpy; running one there says which extra to install. Errors of
the tree (:mod:`pbetc_core.errors`: a bad network spec, an unreadable bag, a lab that
cannot run) end a command in :func:`pbetc_core.cli.main` with one line and their exit code.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from types import ModuleType

from pbetc_core.cli import SubParsers, add_config_arguments, add_quiet_argument
from pbetc_core.errors import MissingExtra

__all__ = ["register", "NODES"]

NODES = ("plant", "trigger", "monitor", "recorder", "viz")
"""The node executables (``ros2 run pbetc_ros <node>``)."""


def _ros_module(name: str) -> ModuleType:
    """``pbetc_ros.<name>``, or a :class:`MissingExtra` saying the ROS extra is missing."""
    try:
        return importlib.import_module(f"pbetc_ros.{name}")
    except MissingExtra:
        raise
    except ImportError as exc:
        raise MissingExtra(f"this command needs the ROS extras (pip install 'pbetc[ros]'): {exc}") from None


def cmd_demo(args: argparse.Namespace) -> int:
    demo = _ros_module("demo")
    try:
        return int(demo.demo(args))
    except (RuntimeError, TimeoutError) as exc:  # a node that did not start or finish: one line, and where to look
        print(f"pbetc: error: {exc}", file=sys.stderr)
        for note in getattr(exc, "__notes__", ()):
            print(f"pbetc: {note}", file=sys.stderr)
        return 1


def add_network_arguments(p: argparse.ArgumentParser) -> None:
    """``--hosts``, ``--link SPEC`` (repeatable), ``--seed N``: the demo on emulated hosts of the network lab."""
    from netlab.spec import add_arguments

    g = p.add_argument_group("network lab (needs root)")
    g.add_argument("--hosts", action="store_true",
                   help="run plant, trigger, monitor and recorder on separate emulated hosts (network namespaces) "
                        "joined by an impairing switch; default real-time factor 1; network.* in --config too")
    g.add_argument("--place", action="append", default=None, metavar="KIND=HOST",
                   help="run node KIND (plant, trigger, monitor, recorder, relay) on lab host HOST (plant, "
                        "controller, monitor), repeatable; default: by feedback (state: monitor and recorder on "
                        "host monitor; output: on host plant, so the profile crosses no link)")
    add_arguments(g)  # type: ignore[arg-type]
    p.set_defaults(seed=None)  # None: the config's network.seed, else 0


def cmd_run(args: argparse.Namespace) -> int:
    module = _ros_module(args.node)
    return int(module.main([f"pbetc_ros/{args.node}", *args.ros_args]))


def cmd_analyze(args: argparse.Namespace) -> int:
    from pbetc_core.output import write_json

    analysis = _ros_module("analysis")
    # a BagError (unreadable bag) or a KeyFileError ends the command with one line
    result = analysis.analyze_bag(args.bag, key_file=args.key)
    plots = analysis.plot_analysis(result, Path(args.plot)) if args.plot else []
    if args.json:
        write_json(args.json, result)
    analysis.print_analysis(result, args.bag)
    for p in plots:
        print(f"  wrote {p}")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    replay = _ros_module("replay")
    try:
        outcome = replay.replay(args.bag, rate=args.rate, topics=args.topics, wait_for=args.wait_for,
                                lockstep=args.lockstep)
    except TimeoutError as exc:
        print(f"pbetc: error: {exc}", file=sys.stderr)
        return 2
    replay.print_outcome(outcome)
    return 130 if outcome.interrupted else 0


def cmd_keygen(args: argparse.Namespace) -> int:
    from msg_schemas.auth import generate_key  # needs no ROS

    key = generate_key(args.path)  # a KeyFileError (exists, cannot create) ends the command with one line
    print(f"wrote key {key.id} to {args.path} (mode 0600); give it to every node of the loop: "
          f"-p loop.key_file:={Path(args.path).resolve()} -p loop.run_id:=<the same fresh id per run>")
    return 0


def cmd_bag_repair(args: argparse.Namespace) -> int:
    from pbetc_core.output import strict_json

    bag = _ros_module("bag")
    report = bag.repair_bag(args.bag, Path(args.out) if args.out else None)
    print(json.dumps(strict_json(report), indent=2))
    return 0


def register(sub: SubParsers) -> None:
    """demo, run, analyze, replay, keygen, bag."""
    _register_demo(sub)
    _register_tools(sub)


def _register_demo(sub: SubParsers) -> None:
    p = sub.add_parser("demo", help="plant, trigger and monitor as ROS 2 processes over DDS (the main job)")
    add_config_arguments(p, allow_violations=False)
    p.add_argument("--horizon", type=float, default=60.0, metavar="T", help="simulated seconds (default 60)")
    p.add_argument("--real-time-factor", type=float, default=None, metavar="R",
                   help="simulated seconds per wall second (default 2; 1 with --hosts); with lockstep a cap, 0: none")
    p.add_argument("--pacing", choices=("lockstep", "realtime"), default=None,
                   help="lockstep (default; realtime with --hosts): the plant advances only as far as trigger, "
                   "monitor and recorder have processed, so the run equals the offline loop on any machine; "
                   "realtime: the plant follows the wall clock, whatever its peers do (network studies)")
    p.add_argument("--lockstep-lag", type=int, default=0, metavar="N",
                   help="lockstep: each update acts N samples after its event (default 0: at its event)")
    p.add_argument("--sensor-period", type=float, metavar="S", help="profile period (default dt; h for PETC)")
    p.add_argument("--compare-regular", action="store_true", help="also run the regular (c = 0) trigger")
    p.add_argument("--no-record", action="store_true", help="do not record the traffic to DIR/bag")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="bag chunk compression")
    p.add_argument("--profile-every", type=int, default=1, metavar="N",
                   help="record every N-th profile message (default 1: all)")
    p.add_argument("--out", metavar="DIR", help="folder for logs and summaries (default: a new temp folder)")
    p.add_argument("--unauthenticated", action="store_true",
                   help="no key for this run (default: a new key in DIR and a run id, docs/security.md)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON (undefined values are null)")
    p.add_argument("--foxglove", action="store_true",
                   help="also run the viz node: a Foxglove WebSocket server on 127.0.0.1 (the address is printed)")
    p.add_argument("--foxglove-port", type=int, default=8765, metavar="PORT",
                   help="port of the Foxglove server (default 8765; 0: any free port)")
    add_quiet_argument(p)
    add_network_arguments(p)
    p.set_defaults(func=cmd_demo)


def _register_tools(sub: SubParsers) -> None:
    p = sub.add_parser("run", help="run one ROS node (like `ros2 run pbetc_ros NODE`)")
    p.add_argument("node", choices=NODES)
    p.add_argument("ros_args", nargs=argparse.REMAINDER, help="--ros-args --params-file FILE -p name:=value ...")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("analyze", help="communication, dwell times and V/W from a recorded bag (no ROS graph)")
    p.add_argument("bag", metavar="BAG", help="bag folder (or its .mcap file)")
    p.add_argument("--json", metavar="FILE", help="write the analysis as JSON (undefined values are null)")
    p.add_argument("--plot", metavar="DIR", help="write V vs barrier, ||u||, dwell times and updates as PNGs")
    p.add_argument("--key", metavar="FILE", help="the loop's key file: verify every signed message (without it, "
                   "messages are told apart by the key id and run id the bag names, tags unchecked)")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("replay", help="republish a bag with its original timing and QoS (like ros2 bag play)")
    p.add_argument("bag", metavar="BAG")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="speed factor (default 1)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="only these topics")
    p.add_argument("--wait-for", nargs="*", default=[], metavar="NODE",
                   help="wait until these pbetc nodes see the replayed profile before starting")
    p.add_argument("--lockstep", type=int, metavar="N",
                   help="ignore the timing: publish a profile only when every --wait-for node (run with "
                        "loop.pacing:=lockstep) has processed the one N profiles back; a slow reader loses nothing")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("keygen", help="write a new secret key for a loop's authenticated traffic (mode 0600)")
    p.add_argument("path", metavar="PATH", help="the key file to create (never overwritten)")
    p.set_defaults(func=cmd_keygen)

    p = sub.add_parser("bag", help="bag maintenance")
    bag_sub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    q = bag_sub.add_parser("repair", help="recover every complete chunk of a bag whose recorder was killed")
    q.add_argument("bag", metavar="BAG")
    q.add_argument("--out", metavar="DIR", help="write the repaired bag here (default: repair in place)")
    q.set_defaults(func=cmd_bag_repair)
