"""The nodes' resilience across the network lab (what must hold): the nodes' ordered, acknowledged, resent inputs across
the network lab, real node processes on emulated hosts, impairments on the controller->plant link
(the one that carries the boundary input; the acknowledgements on plant>controller are not impaired).

Every run is at real-time factor 1, so a wall-clock network delay is the same simulation time.
"""
from itertools import pairwise

import numpy as np
import pytest

import msg_schemas as ms
from netlab import NetworkSpec
from pbetc_core import load_config, simulate
from pbetc_core.lyapunov import PerformanceTracker, ProfileFunctionals
from pbetc_ros import PAPER_EXAMPLE_YAML
from pbetc_ros.orchestration import LoopHooks, LoopOptions, run_graph
from pbetc_ros.recorded import account_recorded, read_recorded

PAPER = str(PAPER_EXAMPLE_YAML)
TRIGGER_STATUS = ms.peer_status_name("/", "trigger")


def lab_run(tmp_path, domain_id, tracker, network, horizon, strategy, c=1.0, sensor_period=None, record=False,
            **extra):
    run = run_graph(tmp_path, PAPER, LoopOptions(strategy, horizon, 1.0, c=c, sensor_period=sensor_period,
                                                 domain_id=domain_id, network=network, record=record, extra=extra),
                    LoopHooks(after_start=lambda graph: tracker.note()))
    assert run["codes"] == {name: 0 for name in run["codes"]}, run["codes"]
    return run


def ideal_events(strategy, c, sensor_period, horizon):
    """pbetc_core's event times of the ideal loop (inputs acting at t_j)."""
    cfg = load_config(PAPER).override(**{"trigger.strategy": strategy, "trigger.c": c})
    return simulate(cfg.scenario(sensor_period=sensor_period, coarse=True), horizon=horizon).event_times


def key(r):
    return (r["epoch"], r["j"])


def test_jittered_reordering_input_link_the_plant_never_applies_an_older_input(tmp_path, domain_id, no_leftovers):
    """20 ms +- 15 ms (uniform, every datagram its own delay, so reordered) on controller>plant.

    P-STC with c = 0.01 asks for an update about every sample (10 ms), so a new input follows the
    acknowledgement of the previous one at once; with ``loop.resend_timeout`` 15 ms, below the mean
    one-way delay, the pending input is resent while its first copy is still in flight. Copies of
    input j (sent up to ~35 ms apart) and input j+1 are then on the link together with independent
    delays, so at the datagram level an older one can overtake a newer one. (Measured: Fast DDS's
    reliable reader delivers one writer's samples in sequence order, so the reordering is absorbed
    before the plant sees it, and stale is 0 in these runs; the plant sees the resends as repeats
    of the input it holds. A stale input needs two writers, e.g. a restarted trigger.)

    Fails if the plant applies an input older than or equal to the one it holds (the applied
    (epoch, j) sequence is not strictly increasing: a resend applied again, or an overtaken older
    input applied), if its outcome of an arrival (applied / stale / repeat) disagrees with the order
    rule replayed on its own log, if its counts disagree with its records, if it ends holding
    anything but the trigger's last input, if the trigger decides input j+1 before input j was
    applied, or if the run made too few closely spaced sends and repeats for reordering to be
    possible (then the test would test nothing).
    """
    horizon, resend = 8.0, 0.015
    net = NetworkSpec.parse(["controller>plant:delay=20ms~15ms,dist=uniform,reorder=yes"], seed=9)
    run = lab_run(tmp_path, domain_id, no_leftovers, net, horizon, "p-stc", c=0.01, sensor_period=0.01,
                  **{"loop.resend_timeout": resend})
    plant, trig = run["plant"], run["trigger"]
    log = plant["inputs"]
    # the lab did jitter the input link
    delay = run["network"]["final"]["links"]["controller>plant"]["delay_s"]
    assert delay["p50"] > 0.015 and delay["max"] > 0.030, delay  # (a busy machine makes it later, never earlier)
    # reordering was possible: many inputs, resends, and new inputs sent within the jitter range of the previous one
    sends = trig["sends"]
    close = sum(1 for a, b in pairwise(sends) if b["sent_wall"] - a["sent_wall"] < 0.030)
    assert trig["updates"] >= 50 and trig["resends"] > 0 and close >= 10 and plant["boundary_input_repeated"] > 0, \
        (trig["updates"], trig["resends"], close, plant["boundary_input_repeated"])
    # the plant's order rule, replayed on its own arrival log: newer applies, the held one repeats, older is stale
    held = (0, 0)
    for r in log:
        expect = "applied" if key(r) > held else ("repeat" if key(r) == held else "stale")
        assert r["outcome"] == expect, (r, held)
        if expect == "applied":
            held = key(r)
            assert r["applied_t"] is not None and r["U"] != 0.0, r
    applied = [key(r) for r in log if r["outcome"] == "applied"]
    assert all(a < b for a, b in pairwise(applied)), f"applied out of order: {applied}"
    stale = [r for r in log if r["outcome"] == "stale"]
    assert plant["boundary_input_stale"] == len(stale)
    assert plant["boundary_input_repeated"] == sum(1 for r in log if r["outcome"] == "repeat")
    assert (plant["held_epoch"], plant["held_j"]) == (trig["epoch"], trig["last_j"]) == applied[-1]
    # every decided input reached the plant (reliable), every applied one came from this trigger, and no input
    # was decided while the previous one was still pending (t_{j+1} >= the application time of U_j)
    assert {(trig["epoch"], s["j"]) for s in sends} == set(applied)
    early = [(a["j"], a["applied_t"], b["t_j"]) for a, b in pairwise(sends)
             if a["applied_t"] is None or b["t_j"] < a["applied_t"] - 1e-9]
    assert not early, f"decided before the previous input was applied (j, applied_t, next t_j): {early[:5]}"
    print(f"\nupdates {trig['updates']}, resends {trig['resends']}, received {plant['boundary_input_received']}, "
          f"stale {plant['boundary_input_stale']}, repeats {plant['boundary_input_repeated']}, close sends {close}, "
          f"link delay p50 {delay['p50'] * 1e3:.1f} ms max {delay['max'] * 1e3:.1f} ms")


def delay_parts(run):
    """Per update after U_0, where its actuation delay went (wall ms, one machine clock): sample t_j
    published -> trigger sent U_j -> plant received it -> applied at the plant's current sample."""
    plant, trig = run["plant"], run["trigger"]
    wall0 = plant["clock_started_wall"]
    got = {key(r): r for r in plant["inputs"] if r["outcome"] == "applied"}
    out = []
    for s in trig["sends"][1:]:
        r = got.get((s["epoch"], s["j"]))
        if r is None:
            out.append({"j": s["j"], "t_j": s["t_j"], "applied": None})
            continue
        out.append({"j": s["j"], "t_j": s["t_j"], "trigger": round((s["sent_wall"] - wall0 - s["t_j"]) * 1e3, 1),
                    "network": round((r["received_wall"] - s["sent_wall"]) * 1e3, 1),
                    "plant": round((r["applied_t"] - (r["received_wall"] - wall0)) * 1e3, 1)})
    return out


def recorded_streams(bag):
    """The bag's loop (pbetc_ros.recorded), its acknowledgements {(epoch, j): (applied at ns, U)}, decisions
    {(epoch, j): t_j ns} and the trigger's status values."""
    rec = read_recorded(bag)
    acks, decided, status = {}, {}, []
    for _, kind, p in rec.events:
        if kind == "ack":
            acks[(p[0], p[1])] = (round(p[2] * 1e9), p[3])
        elif kind == "decision":
            decided.setdefault((p[0], p[1]), round(p[2] * 1e9))
        elif kind == "status" and TRIGGER_STATUS in p:
            status.append(p[TRIGGER_STATUS]["values"])
    return rec, acks, decided, status


def test_fifty_ms_input_delay_actuation_delay_and_the_triggers_m_use_the_held_input(
        tmp_path, domain_id, no_leftovers):
    """50 ms fixed delay on controller>plant, R-CETC (an event every ~0.15 s here, each delay clean).

    No input crossed the link faster than 50 ms (trigger's send -> plant's receipt, one wall clock), none was
    sent before its sample's wall time, and no update acted earlier than 50 ms after its event while the
    plant kept up with the wall clock (the monitor's actuation delay: application time from the plant's
    acknowledgement minus t_j; the plant holds its clock at t = 0 until U_0 arrives, so U_0 acts from t = 0
    by design; a plant behind the wall clock shortens it by its lag, and how often that happens is the
    machine's load). Lateness is the machine's load (the trigger's reaction, the userspace
    switch on shared cores), earliness would be a bug: the typical delay is a latency and is measured in
    ``scripts/bench_network.py`` (its delay cells), not asserted here. The sensor period is 10 ms: the
    plant applies an input at its latest sample, and the trigger keeps up with the stream beside another
    job (at 5 ms it fell 0.8-1.7 s behind beside the suite's other worker, and the run had too few updates);
    a failure message splits each delay into trigger, network and plant.

    The trigger's m and W, as its status reports them (every 0.1 s, at samples no acknowledgement can
    change any more), equal the monitor's accounting of the bag (pbetc_core.accounting, each input acting
    from the plant's acknowledged application time), and
    differ from the recomputation with ideal updates at t_j: the old input acted during the delay, and
    m shows it (-rho d^2 with d = U_{j-1} - int k u in (ggl), hence Gamma (mgw) too).

    Fails if the plant applies inputs other than on arrival, if the acknowledgement stamps are not the
    application times, if the trigger integrates m as if U_j acted from t_j (or from its own receipt of
    the acknowledgement), if the trigger lags the stream, or if the lab's delay is off.
    """
    horizon, sp = 4.0, 0.01  # 100 samples a second: a trigger that keeps up beside another job
    net = NetworkSpec.parse(["controller>plant:delay=50ms"], seed=2)
    run = lab_run(tmp_path, domain_id, no_leftovers, net, horizon, "r-cetc", sensor_period=sp, record=True,
                  **{"loop.telemetry_period": 0.1, "telemetry.rate": 0.0})
    trig, mon = run["trigger"], run["monitor"]
    # updates after U_0 decided early enough to be applied before the plant's clock stops at the horizon
    records = [r for r in mon["actuation"] if r["j"] > 0 and r["t_j"] < horizon - 0.1]
    assert len(records) >= 5 and all(r["delay_s"] is not None for r in records), mon["actuation"]
    delays = np.array([r["delay_s"] for r in records])
    parts = delay_parts(run)
    print("where the delays went:", parts)
    # the acknowledgement measures the link: no input crossed it (trigger's send -> plant's receipt, one
    # wall clock) in less than the 50 ms it holds them (the trigger stamps its send before publish(), so a
    # preempted or slow publish only lengthens it; 1 ms for the switch's timer); the same updates (one
    # decided in the last 50 ms lands after the plant's clock stopped at the horizon)
    kept = [p for p in parts if p.get("network") is not None and p["t_j"] < horizon - 0.1]
    network = np.array([p["network"] for p in kept]) / 1e3
    assert len(network) >= len(delays) - 1 and np.all(network >= 0.049), \
        f"sent -> received {np.round(network * 1e3, 2).tolist()} ms; where the delays went: {parts}"
    # the monitor's delay is the plant's own: application (its sample when U_j arrived) minus t_j, the sum of
    # the parts; a monitor that let U_j act from t_j (or from the trigger's send) would differ
    part = {p["j"]: p for p in kept}
    for r in records:
        if r["j"] in part:
            q = part[r["j"]]
            assert r["delay_s"] * 1e3 == pytest.approx(q["trigger"] + q["network"] + q["plant"], abs=0.2), (r, q)
    # the trigger sent no U_j before the wall time of its sample t_j (real-time pacing never runs ahead of the
    # wall clock, it only falls behind): so every delay is at least the link's 50 ms less the plant's lag when
    # U_j arrived ("plant" < 0 in the parts: the samples it had not reached yet are time the input did not have
    # to wait), whatever the machine's load
    assert all(p["trigger"] >= -0.1 for p in kept), f"sent before its sample's wall time: {parts}"
    # and where the plant kept up (at most a sample behind), it adds the trigger's reaction (up to 300 ms beside
    # a second job) to the link's 50 ms (less the 1 ms of stamping): never shorter. How many updates found the
    # plant keeping up is the machine's load (2 of 9 beside a CPU hog on 2 cores), so one is enough
    on_time = [r["delay_s"] for r in records if r["j"] in part and -part[r["j"]]["plant"] <= sp * 1e3]
    assert len(on_time) >= 1 and min(on_time) >= 0.049, \
        f"actuation delays {np.round(delays * 1e3, 2).tolist()} ms; where they went: {parts}"
    assert mon["actuation"][0]["delay_s"] == pytest.approx(0.0, abs=1e-12)

    rec, acks, decided, status = recorded_streams(run["bag"])
    p_ns = rec.profile_ns
    cfg = load_config(PAPER).override(**{"trigger.strategy": "r-cetc"})
    design = cfg.scenario(sensor_period=sp, coarse=True).design
    where = {int(t): i for i, t in enumerate(p_ns)}
    assert len(p_ns) == int(round(horizon / sp)) + 1 and np.all(np.diff(p_ns) == round(sp * 1e9)), "profiles lost"
    epoch = trig["epoch"]
    mine = sorted(k for k in acks if k[0] == epoch)
    assert [j for _, j in mine] == list(range(trig["updates"])), mine
    # the acknowledged application, as the monitor accounts it: U_j acts from the sample the plant applied it at
    got = account_recorded(rec, design, cfg.effective_c, cfg.strategy.robust, sp)
    W_net, m_net = got.W, got.m
    # the ideal loop: U_j acts from t_j (the same inputs, the same profiles)
    update = np.zeros(len(p_ns), bool)
    for k in mine:
        update[where[decided[k]]] = True
    S = ProfileFunctionals(design)(p_ns / 1e9, rec.profiles)
    _, W_ideal, m_ideal = PerformanceTracker(design, cfg.effective_c).observe_all(S, update)

    settled = [v for v in status if v.get("epoch") == epoch and "m" in v and float(v["t"]) > 0]
    assert len(settled) >= 10, f"{len(settled)} settled trigger statuses"
    rel_net, rel_ideal = [], []
    first_delayed = acks[mine[1]][0] / 1e9
    for v in settled:
        i = int(np.argmin(np.abs(p_ns / 1e9 - float(v["t"]))))
        assert abs(p_ns[i] / 1e9 - float(v["t"])) < 1e-7, v["t"]
        rel_net.append(abs(float(v["m"]) - m_net[i]) / abs(m_net[i]))
        # W = barrier - V: its rounding is relative to the barrier (W is 0 where the barrier starts again)
        assert float(v["W"]) == pytest.approx(W_net[i], rel=1e-6, abs=1e-12 * (abs(m_net[i]) + abs(v["barrier"])))
        if float(v["t"]) > first_delayed:
            rel_ideal.append(abs(float(v["m"]) - m_ideal[i]) / abs(m_ideal[i]))
    assert max(rel_net) < 1e-6, f"trigger m vs the acknowledged-input recomputation: max rel {max(rel_net):.3g}"
    assert rel_ideal and max(rel_ideal) > 1e-2, \
        f"the trigger's m is indistinguishable from ideal updates at t_j: max rel {max(rel_ideal, default=0):.3g}"
    print(f"\nactuation delays (ms) {np.round(delays * 1e3, 2).tolist()}; trigger m vs acknowledged recompute max rel "
          f"{max(rel_net):.2e} over {len(rel_net)} statuses; vs ideal t_j max rel {max(rel_ideal):.3g}")


def test_input_link_down_for_one_second_over_an_event_the_resend_delivers_it(tmp_path, domain_id, no_leftovers):
    """100% loss (an outage) on controller>plant for 1 s starting just before an R-CETC event (t = 1.85 s
    in pbetc_core's ideal loop, sensor period 10 ms): an input first sent while the link is down (on the
    switch's clock, whichever event a busy machine moved there) is lost with every resend
    while the link is down; once it is back the plant applies that same input, from a resend (or the
    DDS repair), before the trigger's next event, and the trigger reports resends.

    The outage is not earlier in the run because the lab lays simulation-time outages out from the
    first /clock its status relay receives, which came up to ~0.7 s after the plant's clock started
    (an outage at 0.30 s let the event at 0.35 s through in one of four runs).

    Fails if the trigger does not resend (nor DDS repairs) a lost pending input, if it gives up on
    it or decides the next event while it is pending, or if the plant does not apply it soon after
    the link returns (within 0.6 s: resend timeout 0.25 s plus delivery).
    """
    horizon, sp, down, length = 4.0, 0.01, 1.80, 1.0
    ideal = ideal_events("r-cetc", 1.0, sp, horizon)
    assert any(down < t < down + 0.2 for t in ideal), ideal
    net = NetworkSpec.parse([f"controller>plant:outage={down:g}s+{length:g}s"], seed=3)
    run = lab_run(tmp_path, domain_id, no_leftovers, net, horizon, "r-cetc", sensor_period=sp)
    plant, trig = run["plant"], run["trigger"]
    up = down + length
    events = trig["event_times"]
    # (real time: a busy machine delays applications, which moves the events; any input first sent with the link
    # down on the switch's clock and 0.1 s left of the outage makes the case)
    final = run["network"]["final"]
    sim = [(s["sent_wall"] - final["time_zero"]) * final["rtf"] for s in trig["sends"]]  # the switch's timing
    inside = [s for s, t in zip(trig["sends"], sim, strict=True) if down <= t < up - 0.1]
    assert inside, f"no input sent during the outage [{down}, {up}): events {events[:12]}, sent at {sim[:12]}"
    sent = inside[0]
    j = sent["j"]
    assert sent["resends"] > 0 and trig["resends"] >= sent["resends"], (trig["resends"], sent)
    arrivals = [r for r in plant["inputs"] if key(r) == (trig["epoch"], j)]
    assert arrivals and arrivals[0]["outcome"] == "applied", arrivals
    assert all(r["outcome"] == "repeat" for r in arrivals[1:]), arrivals
    # (the outage is laid out in simulation time from the relay's first /clock, and a busy machine shifts where it
    # falls on the plant's clock by a tenth of a second or so: the input came late, soon after the link came back)
    t_a = arrivals[0]["applied_t"]
    assert max(events[j], up - 0.3) < t_a < up + 0.6, \
        f"input {j} applied at t = {t_a} s; the link was down over [{down}, {up})"
    nxt = events[j + 1] if len(events) > j + 1 else None
    assert nxt is None or t_a < nxt, f"input {j} applied at {t_a} s, after the next event at {nxt} s"
    drops = run["network"]["final"]["links"]["controller>plant"]["dropped"]
    assert drops["outage"]["datagrams"] > sent["resends"], drops
    print(f"\nevent {j} at t = {events[j]:.3f} s, link up at {up:.2f} s, applied at {t_a:.3f} s; "
          f"resends of it {sent['resends']}, arrivals {len(arrivals)} ({[r['outcome'] for r in arrivals]}), "
          f"next event {nxt}, events after it {len(events) - j - 1}")
