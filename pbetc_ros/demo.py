"""``pbetc demo``: plant, trigger and monitor as separate processes on a private domain.

Runs the paper's example (or ``--config``) for ``--horizon`` simulated seconds,
stops the nodes cleanly and prints the communication summary. The demo
process itself is a small rclpy node that watches ``/diagnostics`` to know
when the plant has finished and the trigger and monitor have caught up.
"""
from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

from .launch import Graph, private_domain_id

DEMO_KEYS = ("strategy", "horizon_s", "updates", "boundary_input_sent", "boundary_input_received",
             "profile_messages", "lost_samples", "avg_dwell_s", "min_dwell_s", "reduction_factor",
             "barrier_respected", "actuation_delay_p50_s", "actuation_delay_p99_s")


class StatusWatcher:
    """Latest /diagnostics status per name, for waiting on events instead of sleeping."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        import msg_schemas as ms

        self.context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions

        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("pbetc_demo", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.latest: dict[str, dict] = {}
        self.node.create_subscription(ms.DIAGNOSTICS.msg_class(), ms.DIAGNOSTICS.name, self._on_status,
                                      ms.DIAGNOSTICS.qos_profile())
        self._decode = ms.decode_status

    def _on_status(self, msg) -> None:
        self.latest.update(self._decode(msg))

    def values(self, name: str) -> dict:
        return self.latest.get(name, {}).get("values", {})

    def wait(self, predicate, timeout: float, what: str, nodes=()) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            for n in nodes:
                if not n.alive():
                    raise RuntimeError(f"{n.name} exited with code {n.proc.returncode} while waiting for {what}; "
                                       f"its log:\n{n.output()[-4000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def run_graph(out: Path, params_file: str, *, strategy: str, c: float | None, horizon: float,
              real_time_factor: float, sensor_period: float | None = None, domain_id: int | None = None,
              progress=None, extra: dict | None = None, record: bool = False, compression: str = "zstd",
              profile_every: int = 1) -> dict:
    """Run one closed loop over DDS and return the per-node summaries and exit codes.

    ``record``: a recorder node writes every topic to ``out/bag`` (started first, stopped last).
    """
    params = {"trigger.strategy": strategy, "loop.horizon": float(horizon),
              "loop.real_time_factor": float(real_time_factor)}
    if c is not None:
        params["trigger.c"] = float(c)
    if sensor_period:
        params["loop.sensor_period"] = float(sensor_period)
    params.update(extra or {})
    graph = Graph(out, params_file, domain_id if domain_id is not None else private_domain_id(), params)
    watcher = StatusWatcher(graph.domain_id)
    try:
        peers = ["trigger", "monitor"]
        recorder = None
        if record:
            recorder = graph.start("recorder", **{"record.output": str(Path(out) / "bag"),
                                                  "record.compression": compression,
                                                  "record.profile_every": int(profile_every)})
            peers.append("recorder")
        monitor = graph.start("monitor")
        trigger = graph.start("trigger")
        plant = graph.start("plant", **{"loop.wait_for": peers})
        nodes = (monitor, trigger, plant) + ((recorder,) if recorder else ())
        watcher.wait(lambda: watcher.values("pbetc/plant").get("profile_messages_sent", 0) > 0, 60.0,
                     "the plant to start (discovery of trigger and monitor)", nodes)
        t0 = time.monotonic()
        wall = horizon / real_time_factor

        def finished():
            v = watcher.values("pbetc/plant")
            if progress:
                progress(min(1.0, float(v.get("sim_time", 0.0)) / horizon))
            return bool(v.get("finished"))

        watcher.wait(finished, wall * 3 + 60.0, "the plant to reach the horizon", nodes)
        sent = int(watcher.values("pbetc/plant")["profile_messages_sent"])

        def caught_up():
            tv, mv = watcher.values("pbetc/trigger"), watcher.values("pbetc/monitor")
            seen = tv.get("samples", 0) + tv.get("lost_samples", 0) + tv.get("rejected", 0)
            done = seen >= sent and mv.get("processed", 0) + mv.get("lost_samples", 0) >= tv.get("samples", 0)
            if recorder is not None:
                rv = watcher.values("pbetc/recorder")
                done = done and rv.get("received/pbetc/profile", 0) >= sent and \
                    rv.get("received/pbetc/boundary_input", 0) >= tv.get("boundary_input_sent", 0)
            return done

        try:
            watcher.wait(caught_up, 30.0, "the trigger and monitor to process every sample", nodes)
        except TimeoutError as exc:
            print(f"pbetc demo: warning: {exc}", file=sys.stderr)
        wall_s = time.monotonic() - t0
    finally:
        try:
            codes = graph.stop()
        finally:
            watcher.close()
    result = {"codes": codes, "wall_s": wall_s, "domain_id": graph.domain_id,
              **{name: node.summary() for name, node in graph.nodes.items()}}
    if record:
        result["bag"] = str(Path(out) / "bag")
    return result


def _message_sizes() -> dict:
    """Serialized CDR bytes of one message per topic (profile of the shipped grid size)."""
    import numpy as np
    from rclpy.serialization import serialize_message

    import msg_schemas as ms
    return {
        "profile": len(serialize_message(ms.encode_profile(1.0, np.zeros(201)))),
        "boundary_input": len(serialize_message(ms.encode_boundary_input(1.0, 0.5, 3))),
        "clock": len(serialize_message(ms.CLOCK.msg_class()(clock=ms.seconds_to_stamp(1.0)))),
    }


def summarize(run: dict, horizon: float) -> dict:
    """The demo summary; with a bag, every communication figure comes from the bag."""
    p, t, m = run.get("plant", {}), run.get("trigger", {}), run.get("monitor", {})
    if run.get("bag"):
        return _summarize_bag(run, horizon)
    sent_profiles = int(p.get("profile_messages_sent", 0))
    inputs = int(t.get("boundary_input_sent", 0))
    lost = int(t.get("lost_samples", 0)) + max(0, sent_profiles - int(t.get("samples", 0)) - int(t.get("lost_samples", 0))
                                               - int(t.get("rejected", 0)))
    sizes = _message_sizes()
    nodes = p.get("profile_bytes_sent", 0) // 8 // max(sent_profiles, 1) or 201
    profile_bytes = sizes["profile"] + 8 * (nodes - 201)
    out = {
        "strategy": t.get("strategy"), "c": t.get("c"), "horizon_s": horizon,
        "sensor_period_s": p.get("sensor_period"), "real_time_factor": p.get("real_time_factor"),
        "updates": int(t.get("updates", 0)), "boundary_input_sent": inputs,
        "boundary_input_received": int(p.get("boundary_input_received", 0)),
        "profile_messages": sent_profiles, "profile_received_by_trigger": int(t.get("samples", 0)),
        "lost_samples": lost, "rejected_samples": int(t.get("rejected", 0)),
        "avg_dwell_s": t.get("avg_dwell_s"), "min_dwell_s": t.get("min_dwell_s"),
        "reduction_factor": sent_profiles / inputs if inputs else math.nan,
        "barrier_respected": bool(m.get("barrier_respected", False)),
        "monitor_updates": m.get("updates"), "monitor_crosscheck_max_rel_V": m.get("crosscheck_max_rel_V"),
        "monitor_crosscheck_compared": m.get("crosscheck_compared"),
        "actuation_delay_p50_s": p.get("actuation_delay_p50_s"), "actuation_delay_p99_s": p.get("actuation_delay_p99_s"),
        "bytes": {"/pbetc/profile": sent_profiles * profile_bytes, "/pbetc/boundary_input": inputs * sizes["boundary_input"],
                  "/clock": int(p.get("clock_messages_sent", 0)) * sizes["clock"]},
        "exit_codes": run.get("codes"), "wall_s": run.get("wall_s"),
    }
    return out


def _summarize_bag(run: dict, horizon: float) -> dict:
    from .bag import analyze_bag

    out = summarize({k: v for k, v in run.items() if k != "bag"}, horizon)
    bag = analyze_bag(run["bag"])
    topics = bag["topics"]
    prof, inp = topics.get("/pbetc/profile", {}), topics.get("/pbetc/boundary_input", {})
    every = int(run.get("recorder", {}).get("profile_every", 1))
    out.update({
        "source": "bag", "bag": run["bag"],
        "updates": bag["updates"], "boundary_input_sent": int(run.get("trigger", {}).get("boundary_input_sent", 0)),
        "boundary_input_recorded": inp.get("count", 0), "profile_recorded": prof.get("count", 0),
        "profile_every": every, "avg_dwell_s": bag["avg_dwell_s"], "min_dwell_s": bag["min_dwell_s"],
        "reduction_factor": bag["reduction_factor"], "barrier_respected": bool(bag["barrier_respected"])
        if bag["barrier_respected"] is not None else out["barrier_respected"],
        "bytes": {name: v["bytes"] for name, v in topics.items()},
        "rates_hz_sim": {name: v["rate_hz"] for name, v in topics.items()},
        "recorded_counts": {name: v["count"] for name, v in topics.items()},
        "recorder_written": run.get("recorder", {}).get("written", {}),
    })
    return out


class _Fmt(dict):
    """Summary values for printing: missing or non-numeric values print as n/a."""

    def __getitem__(self, key):
        return _Value(self.get(key))


class _Value:
    def __init__(self, value):
        self.value = value

    def __format__(self, spec: str) -> str:
        v = self.value
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            try:
                return format(v, spec)
            except ValueError:
                return format(float(v), spec)
        return format("n/a" if v is None else str(v), ">" + "".join(ch for ch in spec if ch.isdigit()) if spec else "")

    def __str__(self) -> str:
        return "n/a" if self.value is None else str(self.value)


def print_summary(summary: dict, stream=sys.stdout) -> None:
    w, s = stream.write, _Fmt(summary)
    w(f"pbetc demo: {s['strategy']} c={s['c']:g}, {s['horizon_s']:g} s simulated at real-time factor "
      f"{s['real_time_factor']:g}, sensor period {s['sensor_period_s']:g} s ({s['wall_s']:.1f} s wall)\n")
    w(f"  profile messages       {s['profile_messages']:8d}  (trigger received {s['profile_received_by_trigger']}, "
      f"lost {s['lost_samples']}, rejected {s['rejected_samples']})\n")
    w(f"  boundary inputs        {s['boundary_input_sent']:8d}  sent, {s['boundary_input_received']} received by the plant\n")
    w(f"  control updates        {s['updates']:8d}  (monitor: {s['monitor_updates']}); avg dwell "
      f"{s['avg_dwell_s']:.4f} s, min {s['min_dwell_s']:.4f} s\n")
    w(f"  reduction factor       {s['reduction_factor']:8.1f}x  fewer boundary-input messages than a periodic "
      f"controller at the sensor rate\n")
    if "reduction_vs_regular" in summary:
        w(f"  vs regular trigger     {s['reduction_vs_regular']:8.1f}x  ({s['regular_updates']} updates under "
          f"{s['regular_strategy']})\n")
    if summary.get("source") == "bag":
        w(f"  from the bag {s['bag']}:\n")
        for topic, n in summary["recorded_counts"].items():
            rate = summary["rates_hz_sim"].get(topic)
            rate_text = f"{rate:10.2f} Hz (sim)" if rate is not None and rate == rate else " " * 19
            w(f"    {topic:24s} {n:8d} msgs {rate_text} {summary['bytes'][topic]:12d} bytes\n")
    else:
        for topic, n in summary["bytes"].items():
            w(f"  bytes {topic:22s} {n:10d}\n")
    ms_ = {k: (1e3 * summary[k] if isinstance(summary.get(k), (int, float)) else None)
           for k in ("actuation_delay_p50_s", "actuation_delay_p99_s")}
    w(f"  actuation delay        p50 {_Value(ms_['actuation_delay_p50_s']):.3f} ms, p99 "
      f"{_Value(ms_['actuation_delay_p99_s']):.3f} ms (simulation time)\n")
    w(f"  barrier respected      {s['barrier_respected']}  (monitor V vs trigger V: max relative difference "
      f"{s['monitor_crosscheck_max_rel_V']:.2e} over {s['monitor_crosscheck_compared']} status samples)\n")
    w(f"  node exit codes        {s['exit_codes']}\n")


def demo(args) -> int:
    from pbetc_core.cli import Progress, _finite, _write_json
    from pbetc_core.config import load_config

    from . import PAPER_EXAMPLE_YAML

    from pbetc_core.validation import ParameterError

    for ok, text in ((args.horizon > 0, f"--horizon > 0 (got {args.horizon!r})"),
                     (args.real_time_factor > 0, f"--real-time-factor > 0 (got {args.real_time_factor!r})"),
                     (args.profile_every >= 1, f"--profile-every >= 1 (got {args.profile_every!r})")):
        if not ok:
            raise ParameterError(f"violated: {text}")
    if args.out and not args.no_record and (Path(args.out) / "bag").exists() and any((Path(args.out) / "bag").iterdir()):
        raise ParameterError(f"{Path(args.out) / 'bag'} already holds a bag; choose another --out or remove it")
    params_file = str(args.config or PAPER_EXAMPLE_YAML)
    cfg = load_config(params_file)
    strategy = args.strategy or cfg["trigger.strategy"]
    cfg = cfg.override(**{"trigger.strategy": strategy, "trigger.c": args.c})
    cfg.design(allow_violations=False)  # fail here, with the CLI's message, before starting processes
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="pbetc-demo-"))
    progress = Progress()
    run = run_graph(out, params_file, strategy=strategy, c=args.c, horizon=args.horizon,
                    real_time_factor=args.real_time_factor, sensor_period=args.sensor_period,
                    progress=lambda f: progress(strategy, f), record=not args.no_record,
                    compression=args.compression, profile_every=args.profile_every)
    progress.done()
    summary = summarize(run, args.horizon)
    if args.compare_regular and strategy.startswith("p-"):
        regular = "r-" + strategy.split("-", 1)[1]
        run_r = run_graph(out / "regular", params_file, strategy=regular, c=0.0, horizon=args.horizon,
                          real_time_factor=args.real_time_factor, sensor_period=args.sensor_period,
                          progress=lambda f: progress(regular, f))
        progress.done()
        reg = summarize(run_r, args.horizon)
        summary.update(regular_strategy=regular, regular_updates=reg["updates"],
                       reduction_vs_regular=reg["updates"] / max(summary["updates"], 1))
    summary["out_dir"] = str(out)
    (out / "summary.json").write_text(json.dumps(_finite(summary), indent=2) + "\n")
    if args.json:
        _write_json(args.json, _finite(summary))
    print_summary(summary)
    print(f"  logs and node summaries in {out}")
    bad = [n for n, code in summary["exit_codes"].items() if code != 0]
    return 1 if bad or summary["lost_samples"] else 0
