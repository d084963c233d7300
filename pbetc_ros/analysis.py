"""Offline analysis of a pbetc bag (``pbetc analyze``): rates, events, dwell times, V/W vs barrier, plots.

Needs no ROS graph (only rclpy's deserializer). V, W and the barrier are recomputed from the
recorded profiles and input stamps with pbetc_core (``ProfileFunctionals``, ``PerformanceTracker``:
the same m rule as the trigger and the monitor) and the parameter file embedded in the bag.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

import msg_schemas as ms
from pbetc_core.config import Config
from pbetc_core.lyapunov import PerformanceTracker, ProfileFunctionals, Samples
from pbetc_core.model import Grid
from pbetc_core.simulate import dwell_statistics
from pbetc_core.validation import ParameterError

from .bag import CONFIG_KEY, PROFILE_EVERY_KEY, bag_info, decode, read_messages

__all__ = ["BagAnalysis", "TopicStats", "TelemetryAnalysis", "analyze_bag", "plot_analysis", "print_analysis",
           "NETWORK_KEY"]
_TRACE_POINTS = 5000
NETWORK_KEY = "pbetc/network"
"""custom_data key of a bag recorded in the network lab: the impairment spec, seed, hosts and real-time
factor as JSON (``pbetc_ros.lab.LabLoop.recorder_params``)."""


class TopicStats(TypedDict):
    type: str
    count: int
    bytes: int
    rate_hz: float | None  # in simulation time, from the stamps; None below two messages


class BagAnalysis(TypedDict, total=False):
    """What :func:`analyze_bag` returns (and ``--json`` writes; undefined values are null)."""

    path: str
    topics: dict[str, TopicStats]
    updates: int
    event_times: list[float]
    event_inputs: list[float]  # U_j at event_times
    avg_dwell_s: float
    min_dwell_s: float
    max_dwell_s: float
    sensor_period_s: float | None
    horizon_s: float | None
    reduction_factor: float | None
    profile_every: int
    rejected: dict[str, int]
    barrier_respected: bool | None
    barrier_note: str | None
    max_V_over_barrier: float | None
    max_V_over_barrier_t: float | None  # simulation time of the worst ratio
    network: dict[str, Any] | None  # the lab's spec and seed (custom_data NETWORK_KEY), None off the lab
    profile_gaps: int
    epochs: int  # trigger epochs whose inputs acted (a networked bag: V and W recomputed with the applied inputs)
    resends: int  # boundary-input messages that repeated an update already recorded
    traces: dict[str, Any]
    telemetry: TelemetryAnalysis
    strategy: str
    c: float


class TelemetryAnalysis(TypedDict):
    """The ``pbetc/telemetry/*`` series in the bag (msg_schemas/README.md, "Telemetry"), decimated for plots."""

    topics: dict[str, str]  # kind (lyapunov, trigger, input, profile) -> bag topic name
    counts: dict[str, int]
    rate_hz: dict[str, float | None]  # simulation time, from the stamps
    lyapunov: dict[str, list[float]]  # t, V, barrier, W (monitor)
    trigger: dict[str, list[float]]  # t, m, W, V (the trigger's status)
    input: dict[str, list[float]]  # t, U, updates, last_event_t
    profile: dict[str, Any]  # the last curve: t, x, u
    offline_compared: int  # telemetry stamps that match a recorded profile stamp
    max_rel_V_vs_offline: float | None  # telemetry V against V recomputed offline at those stamps


def _decimate(n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, _TRACE_POINTS)).round().astype(int)) if n else np.zeros(0, int)


def _rate(stamps_ns: list[int]) -> float | None:
    if len(stamps_ns) < 2 or max(stamps_ns) == min(stamps_ns):
        return None
    return (len(stamps_ns) - 1) / ((max(stamps_ns) - min(stamps_ns)) / 1e9)


def analyze_bag(bag_path: Path | str) -> BagAnalysis:
    """Offline analysis of a pbetc bag (no ROS graph): rates, events, dwell times, V/W vs barrier.

    V, W and the barrier are unavailable (None, with a reason in ``barrier_note``) without the
    config in custom_data[CONFIG_KEY] or when only every N-th profile was recorded
    (custom_data[PROFILE_EVERY_KEY] > 1).
    """
    info = bag_info(bag_path)
    custom = info["custom_data"]
    every = int(float(custom.get(PROFILE_EVERY_KEY, "1") or 1))
    stamps: dict[str, list[int]] = {}
    prof_ns: list[int] = []
    prof_u: list[np.ndarray] = []
    inputs: list[tuple[int, float, int]] = []
    seen: set[tuple[int, int]] = set()  # (epoch, j): a resend is the same update again
    resends = 0
    acks: dict[tuple[int, int], tuple[int, float]] = {}  # (epoch, j) -> (applied at, ns; U), from pbetc/applied_input
    rejected: dict[str, int] = {}
    telemetry = _TelemetryCollector()
    for msg in read_messages(bag_path):
        obj = decode(msg)
        topic = ms.topic_of(msg.topic)
        try:
            if topic is ms.CLOCK:
                stamps.setdefault(msg.topic, []).append(ms.stamp_to_nanoseconds(obj.clock))
                continue
            header = getattr(obj, "header", None)
            t_ns = ms.stamp_to_nanoseconds(header.stamp) if header is not None else msg.log_time_ns
            stamps.setdefault(msg.topic, []).append(t_ns)
            if topic is ms.PROFILE:
                _, u = ms.decode_profile(obj, int(obj.width))
                prof_ns.append(t_ns)
                prof_u.append(u)
            elif topic is ms.BOUNDARY_INPUT:
                inp = ms.decode_boundary_input(obj)
                if inp.key in seen:
                    resends += 1
                else:
                    seen.add(inp.key)
                    inputs.append((t_ns, inp.U, inp.j))
            elif topic is ms.APPLIED_INPUT:
                ack = ms.decode_boundary_input(obj)
                acks[ack.key] = (t_ns, ack.U)
            else:
                telemetry.add(msg.topic, obj)
        except ms.DecodeError as exc:
            rejected[f"{msg.topic}:{exc.reason}"] = rejected.get(f"{msg.topic}:{exc.reason}", 0) + 1
    topics: dict[str, TopicStats] = {
        name: {"type": t["type"], "count": t["count"], "bytes": t["bytes"], "rate_hz": _rate(stamps.get(name, []))}
        for name, t in info["topics"].items()}
    order = np.argsort(np.array(prof_ns, dtype=np.int64), kind="stable")
    p_ns = np.array(prof_ns, dtype=np.int64)[order]
    p_t = p_ns / 1e9
    inputs.sort()
    ev = [t / 1e9 for t, _, _ in inputs]
    period = float(np.median(np.diff(p_t))) if len(p_t) > 1 else None
    horizon = float(p_t[-1] - p_t[0]) if len(p_t) else None
    reduction: float | None
    if not inputs:
        reduction = None
    elif every > 1:
        reduction = len(p_t) * every / len(inputs)
    else:
        reduction = (round(horizon / period) + 1) / len(inputs) if period and horizon is not None else None
    profiles = np.stack([prof_u[i] for i in order]) if len(order) else np.zeros((0, 11))
    norm_u = np.sqrt(Grid(profiles.shape[1]).norm2(profiles)) if len(order) else np.zeros(0)
    result: BagAnalysis = {
        "path": info["path"], "topics": topics, "updates": len(inputs), "event_times": ev,
        "event_inputs": [U for _, U, _ in inputs],
        **dwell_statistics(ev),  # type: ignore[typeddict-item]
        "sensor_period_s": period, "horizon_s": horizon, "reduction_factor": reduction,
        "profile_every": every, "rejected": rejected, "barrier_respected": None, "barrier_note": None,
        "resends": resends,
        "profile_gaps": int(np.count_nonzero(np.diff(p_t) > 1.5 * period)) if period else 0,
        "network": _network(custom),
    }
    idx = _decimate(len(p_t))
    traces: dict[str, Any] = {"t": p_t[idx].tolist(), "norm_u": norm_u[idx].tolist(),
                              "V": None, "W": None, "barrier": None}
    reason = None
    if every > 1:
        reason = f"only every {every}-th profile was recorded; m cannot be integrated exactly"
    elif CONFIG_KEY not in custom:
        reason = f"custom_data has no {CONFIG_KEY!r}"
    elif not len(p_t):
        reason = "no profiles recorded"
    if reason is None:
        try:
            cfg = Config.from_yaml(custom[CONFIG_KEY], f"custom_data {CONFIG_KEY!r} of {info['path']}")
            design = cfg.design()
        except ParameterError as exc:
            reason = f"custom_data {CONFIG_KEY!r} is unusable: {exc}".splitlines()[0]
        else:
            F = ProfileFunctionals(design)
            strategy = cfg.strategy
            result["strategy"], result["c"] = strategy.name, float(cfg.effective_c)
            tracker = PerformanceTracker(design, cfg.effective_c, strategy.robust)
            S = F(p_t, profiles)
            updates = {t for t, _, _ in inputs}
            if acks:  # a networked loop: the inputs act from when the plant applied them, barriers per epoch
                starts = barrier_starts(acks)
                V, W = _recompute_networked(tracker, S, p_ns, acks, starts)
                result["epochs"] = len(starts)
            else:
                V, W, _ = tracker.observe_all(S, np.array([int(t) in updates for t in p_ns]))
            barrier = tracker.state.barrier(p_t)
            violated = bool(np.any(tracker.state.above_barrier(p_t, W)))
            traces.update(V=V[idx].tolist(), W=W[idx].tolist(), barrier=barrier[idx].tolist())
            telemetry.compare(p_ns, V)
            result["barrier_respected"] = not violated
            ratio = V[1:] / barrier[1:]
            worst = int(np.argmax(ratio)) + 1 if len(V) > 1 else None
            result["max_V_over_barrier"] = float(V[worst] / barrier[worst]) if worst is not None else None
            result["max_V_over_barrier_t"] = float(p_t[worst]) if worst is not None else None
            unmatched = len(updates - set(p_ns.tolist()))
            if strategy.robust:
                reason = "robust variant: W < 0 is allowed, barrier_respected is informational"
            elif unmatched:
                reason = f"{unmatched} input stamps match no recorded profile stamp"
            elif result["profile_gaps"]:
                reason = f"{result['profile_gaps']} gaps in the profile stamps: m integrated across them"
    result["barrier_note"] = reason
    result["traces"] = traces
    result["telemetry"] = telemetry.result(stamps)
    return result


class _TelemetryCollector:
    """Collects the telemetry series of a bag (any namespace) while analyze_bag reads it."""

    KINDS = {"lyapunov": ms.TELEMETRY_LYAPUNOV, "trigger": ms.TELEMETRY_TRIGGER, "input": ms.TELEMETRY_INPUT,
             "profile": ms.TELEMETRY_PROFILE}
    FIELDS = {"lyapunov": ("V", "barrier", "W"), "trigger": ("m", "W", "V"),
              "input": ("U", "updates", "last_event_t")}

    def __init__(self) -> None:
        self.topics: dict[str, str] = {}
        self.series: dict[str, list[tuple[float, float, float, float]]] = {k: [] for k in self.FIELDS}
        self.profiles = 0
        self.last_curve: tuple[float, np.ndarray, np.ndarray] | None = None
        self.compared = 0
        self.max_rel_V: float | None = None

    def add(self, topic: str, obj: Any) -> None:
        kind = next((k for k, t in self.KINDS.items() if t.matches(topic)), None)
        if kind is None:
            return
        self.topics.setdefault(kind, topic)
        if kind == "profile":
            self.profiles += 1
            curve = ms.decode_curve(obj)
            if self.last_curve is None or curve[0] >= self.last_curve[0]:
                self.last_curve = curve
        else:
            self.series[kind].append(ms.decode_vector(obj))

    def compare(self, p_ns: np.ndarray, V: np.ndarray) -> None:
        """Telemetry V against V recomputed offline at the same stamps (the profiles' ones)."""
        rows = self.series["lyapunov"]
        if not rows or not len(p_ns):
            return
        t_ns = np.array([round(r[0] * 1e9) for r in rows], dtype=np.int64)
        at = np.clip(np.searchsorted(p_ns, t_ns), 0, len(p_ns) - 1)
        same = p_ns[at] == t_ns
        if same.any():
            tel = np.array([r[1] for r in rows])[same]
            ref = V[at[same]]
            self.compared = int(same.sum())
            self.max_rel_V = float(np.max(np.abs(tel - ref) / np.maximum(np.abs(ref), 1e-300)))

    def result(self, stamps: dict[str, list[int]]) -> TelemetryAnalysis:
        out: dict[str, Any] = {}
        for kind, fields in self.FIELDS.items():
            rows = sorted(self.series[kind])
            idx = _decimate(len(rows))
            arr = np.array(rows, dtype=float).reshape(-1, 4)[idx]
            out[kind] = {"t": arr[:, 0].tolist(), **{f: arr[:, i + 1].tolist() for i, f in enumerate(fields)}}
        curve = self.last_curve
        return {"topics": dict(self.topics),
                "counts": {k: (self.profiles if k == "profile" else len(self.series[k])) for k in self.KINDS},
                "rate_hz": {k: _rate(stamps.get(self.topics[k], [])) if k in self.topics else None for k in self.KINDS},
                "lyapunov": out["lyapunov"], "trigger": out["trigger"], "input": out["input"],
                "profile": {"t": curve[0], "x": curve[1].tolist(), "u": curve[2].tolist()} if curve else {},
                "offline_compared": self.compared, "max_rel_V_vs_offline": self.max_rel_V}


def barrier_starts(acks: dict[tuple[int, int], tuple[int, float]]) -> dict[int, int]:
    """Trigger epoch -> the sample (ns) where its first input acted, where its barrier starts
    (:mod:`pbetc_core.actuation`); epoch 0 is the plant's own U = 0, no trigger's."""
    out: dict[int, int] = {}
    for (epoch, _), (t_ns, _) in acks.items():
        if epoch > 0:
            out[epoch] = min(out.get(epoch, t_ns), t_ns)
    return out


def _recompute_networked(tracker: PerformanceTracker, S: Samples, p_ns: np.ndarray,
                         acks: dict[tuple[int, int], tuple[int, float]],
                         barrier_start_ns: dict[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """V and W as the monitor computes them: m integrated with the input the plant applied from each
    acknowledged sample on (pbetc/applied_input), a new barrier where each trigger epoch's first input acted
    (``barrier_start_ns``, from :func:`barrier_starts`)."""
    applied = np.full(len(p_ns), np.nan)
    where = {int(t): i for i, t in enumerate(p_ns)}
    for key in sorted(acks):  # in order of (epoch, j): the newest application at a sample wins
        i = where.get(acks[key][0])
        if i is not None:
            applied[i] = acks[key][1]
    starts = sorted(i for t in barrier_start_ns.values() if (i := where.get(t)) is not None)
    bounds = [0, *[i for i in starts if i > 0], len(p_ns)]
    V, W = np.empty(len(p_ns)), np.empty(len(p_ns))
    held = 0.0
    for a, b in zip(bounds, bounds[1:]):
        tracker.restart()
        seg = applied[a:b].copy()
        if not np.isfinite(seg[0]):
            seg[0] = held
        V[a:b], W[a:b], _ = tracker.observe_all(S[a:b], applied=seg)
        held = tracker.state.U
    return V, W


def _network(custom: dict[str, str]) -> dict[str, Any] | None:
    import json

    text = custom.get(NETWORK_KEY)
    if not text:
        return None
    try:
        doc = json.loads(text)
    except ValueError:
        return {"unreadable": text}
    return doc if isinstance(doc, dict) else {"unreadable": text}


def print_analysis(result: BagAnalysis, bag: str) -> None:
    """The analysis as ``pbetc analyze`` prints it."""
    def num(key: str, fmt: str) -> str:
        value = result.get(key)
        return format(value, fmt) if isinstance(value, (int, float)) and math.isfinite(value) else "n/a"

    period = result.get("sensor_period_s")
    print(f"bag {bag}: {result.get('horizon_s') or 0:g} s of simulation time, sensor period "
          f"{period if period is not None else float('nan'):g} s")
    for name, t in result["topics"].items():
        rate = t.get("rate_hz")
        rate_text = f"{rate:10.3f} Hz" if isinstance(rate, float) and math.isfinite(rate) else " " * 13
        print(f"  {name:24s} {t['count']:8d} msgs {rate_text} (sim)  {t['bytes']:12d} bytes")
    print(f"  updates {result['updates']}   dwell min/mean/max {num('min_dwell_s', '.4f')} / "
          f"{num('avg_dwell_s', '.4f')} / {num('max_dwell_s', '.4f')} s")
    print(f"  reduction factor {num('reduction_factor', '.1f')}x against a periodic controller at the sensor rate")
    held = result.get("barrier_respected")
    print(f"  barrier (V and W recomputed offline): {'respected' if held else 'VIOLATED' if held is False else 'n/a'}"
          + (f" ({result['barrier_note']})" if result.get("barrier_note") else ""))
    if result.get("max_V_over_barrier") is not None:
        print(f"  worst V/barrier {num('max_V_over_barrier', '.6f')} at t = {num('max_V_over_barrier_t', '.3f')} s")
    net = result.get("network")
    if net is not None:
        links = "; ".join(net.get("links") or []) or "all ideal"
        print(f"  recorded in the network lab: seed {net.get('seed')}, links {links}, real-time factor "
              f"{net.get('real_time_factor')}, hosts {net.get('hosts')}")
    tel = result.get("telemetry")
    if tel and tel["topics"]:
        rates = ", ".join(f"{k} {tel['counts'][k]} at {r:.2f} Hz" if isinstance(r := tel["rate_hz"][k], float)
                          else f"{k} {tel['counts'][k]}" for k in _TelemetryCollector.KINDS if k in tel["topics"])
        print(f"  telemetry (sim time): {rates}")
        ly, inp = tel["lyapunov"], tel["input"]
        if ly["t"]:
            print(f"    last at t = {ly['t'][-1]:g} s: V = {ly['V'][-1]:.6g}, barrier = {ly['barrier'][-1]:.6g}, "
                  f"W = {ly['W'][-1]:.6g}" + (f", U = {inp['U'][-1]:.6g}, updates {inp['updates'][-1]:.0f}"
                                              if inp["t"] else ""))
        if tel["max_rel_V_vs_offline"] is not None:
            print(f"    telemetry V vs V recomputed offline: max relative difference "
                  f"{tel['max_rel_V_vs_offline']:.2e} over {tel['offline_compared']} stamps")


def plot_analysis(result: BagAnalysis, out_dir: Path | str) -> list[Path]:
    """PNGs of an analyze_bag result, with the event instants t_j marked: V vs the barrier (log y), ||u|| (log y),
    dwell times, cumulative updates and, when the bag has them, the telemetry series (telemetry.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tr, ev = result["traces"], result["event_times"]
    run = f"{result.get('strategy', '?')} c={result.get('c', float('nan')):g}" if "strategy" in result else ""
    written: list[Path] = []

    def events(ax: Any, label: bool = True) -> None:
        for i, t in enumerate(ev):
            ax.axvline(t, color="0.55", lw=0.8, ls=":", label="events $t_j$" if label and i == 0 else None)

    def save(fig: Any, name: str) -> None:
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    with plt.rc_context({"font.size": 11, "legend.fontsize": 9, "axes.grid": True, "grid.alpha": 0.3}):
        if tr.get("V") is not None:
            fig, ax = plt.subplots(figsize=(8, 4))
            ax.semilogy(tr["t"], tr["barrier"], "k--", label=r"barrier $e^{-b^* t}V(0)$")
            ax.semilogy(tr["t"], tr["V"], label=r"$V(t)$ (recomputed from the bag)")
            events(ax)
            ax.set(xlabel="t [s] (simulation time)", ylabel="V (log scale)",
                   title=f"Lyapunov function below the performance barrier {run}".rstrip())
            ax.legend(loc="best")
            save(fig, "v_barrier.png")
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.semilogy(tr["t"], np.maximum(tr["norm_u"], 1e-300), label=r"$\Vert u[t]\Vert$")
        events(ax)
        ax.set(xlabel="t [s] (simulation time)", ylabel=r"$\Vert u[t]\Vert_{L^2}$ (log scale)",
               title=f"L2 norm of the profile {run}".rstrip())
        ax.legend(loc="best")
        save(fig, "norm_u.png")
        fig, ax = plt.subplots(figsize=(8, 4))
        if len(ev) > 1:
            ax.plot(ev[1:], np.diff(ev), "o", ms=4, label=r"$t_{j+1} - t_j$ at $t_{j+1}$")
            ax.legend(loc="best")
        ax.set(xlabel="event time [s]", ylabel="dwell time [s]", title=f"Inter-event times {run}".rstrip())
        save(fig, "dwell.png")
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.step(ev, np.arange(1, len(ev) + 1), where="post", label="updates (t = 0 included)")
        ax.set(xlabel="t [s] (simulation time)", ylabel="updates", title=f"Cumulative input updates {run}".rstrip())
        ax.legend(loc="lower right")
        save(fig, "updates.png")
        tel = result.get("telemetry")
        if tel and tel["lyapunov"]["t"]:
            save(_telemetry_figure(plt, tel, ev, result.get("event_inputs", []), run, events), "telemetry.png")
    return written


def _telemetry_figure(plt: Any, tel: TelemetryAnalysis, ev: list[float], inputs: list[float], run: str,
                      events: Any) -> Any:
    """2 x 2: V vs barrier (log), W and the trigger's m (log), U(t) with the events, update count."""
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ly, trg, inp = tel["lyapunov"], tel["trigger"], tel["input"]
    rate = tel["rate_hz"].get("lyapunov")
    a = ax[0, 0]
    a.semilogy(ly["t"], ly["barrier"], "k--", label=r"barrier $e^{-b^* t}V_0$")
    a.semilogy(ly["t"], ly["V"], ".-", ms=3, label="V (monitor)")
    events(a)
    a.set(title="(a) V and the performance barrier", ylabel="V (log scale)")
    a.legend(loc="best")
    a = ax[0, 1]
    W = np.asarray(ly["W"])
    a.semilogy(ly["t"], np.where(W > 0, W, np.nan), ".-", ms=3, label="W (monitor; W(0) = 0 not drawn)")
    if trg["t"]:
        a.semilogy(trg["t"], trg["m"], "s", ms=4, label="m (trigger's status)")
    events(a, label=False)
    a.set(title="(b) residual W and dynamic variable m", ylabel="log scale")
    a.legend(loc="best")
    a = ax[1, 0]
    if inp["t"]:
        a.step(inp["t"], inp["U"], where="post", label="U(t) held (telemetry)")
    if ev and inputs:
        a.plot(ev, inputs, "o", ms=5, mfc="none", label=r"$U_j$ at $t_j$ (boundary input)")
    events(a)
    a.set(title="(c) boundary input U(t) and the event instants", xlabel="t [s] (simulation time)", ylabel="U")
    a.legend(loc="best")
    a = ax[1, 1]
    if inp["t"]:
        a.step(inp["t"], inp["updates"], where="post", label="updates (telemetry)")
    a.yaxis.get_major_locator().set_params(integer=True)
    a.set(title="(d) update count", xlabel="t [s] (simulation time)", ylabel="updates")
    a.legend(loc="lower right")
    fig.suptitle(f"pbetc telemetry from the bag {run}" + (f", {rate:.3g} Hz (simulation time)" if rate else ""))
    return fig
