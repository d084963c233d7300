"""LoopAccounting without DDS: an in-process networked loop (plant model, ActuatedTrigger, an actuation
delay, statuses) recorded as the messages the monitor receives, fed in the orderings the lab produces
(topics interleaved, acknowledgements late, messages repeated, a trigger killed and started again, a
monitor that joins late), against the trigger's own V, W and m and an independent recomputation."""
import random

import numpy as np
import pytest

from pbetc_core import ProfileFunctionals
from pbetc_core.accounting import LoopAccounting, TriggerReport, quantiles, union_of
from pbetc_core.actuation import ActuatedTrigger
from pbetc_core.lyapunov import PerformanceTracker
from pbetc_core.model import PlantModel
from tests.helpers import paper_scenario

DT = 0.001
STATUS_EVERY = 50  # samples between the statuses of plant and trigger


def trigger_report(act, epoch, j_offset=0):
    """What the trigger node's status says (pbetc_ros.trigger): V, W, m and the barrier at the last sample no
    acknowledgement can change, t = -1 while its first input is in flight."""
    settled = act.settled()
    if settled is not None:
        t, V, W, m, barrier = settled
        return TriggerReport(epoch, t, j_offset + act.updates - 1, act.barrier_start_t, V, W, m, barrier)
    t = act.pending.t if act.barrier_start_t is not None else -1.0
    return TriggerReport(epoch, t, j_offset + act.updates - 1, act.barrier_start_t)


def record_loop(horizon=3.0, lag=30, strategy="r-cetc", kill=None, restart=None):
    """The messages of a networked loop, in the order they were sent: ("sample", n, Samples),
    ("decision", n, (epoch, j, t_j)), ("ack", n, (epoch, j, t_a, U)), ("plant", n, (sim_time, held)),
    ("trigger", n, TriggerReport), ("lost", n, None) when the monitor would find the trigger gone.
    Update j >= 1 acts ``lag`` samples after its event; the trigger is killed at sample ``kill`` and a new
    one (a new epoch) starts at sample ``restart``. Also returns the trigger(s)."""
    sc = paper_scenario(strategy, 1.0)
    F, model = ProfileFunctionals(sc.design), PlantModel(sc.design.plant, sc.dt)
    u, held, held_key = np.array(sc.u0), 0.0, (0, 0)
    epoch, act = 1000, ActuatedTrigger(sc.make_trigger())
    out, due, triggers = [("ack", 0, (0, 0, 0.0, 0.0))], {}, {1000: act}
    for n in range(int(round(horizon / DT)) + 1):
        if n:
            u = model.step(u, held)
        s = F(n * DT, u)
        out.append(("sample", n, s))
        if kill is not None and n == kill:
            act = None
        if restart is not None and n == restart:
            epoch, act = 2000, ActuatedTrigger(sc.make_trigger(), held_U=held)
            triggers[epoch] = act
        if act is not None:
            decision = act.start(s) if act.start_t is None else act.process(s)
            if decision is not None:
                out.append(("decision", n, (epoch, decision.j, decision.t)))
                due[n + (0 if decision.j == 0 else lag)] = (epoch, decision.j, decision.U)
        if n in due:
            e, j, held = due.pop(n)
            held_key = (e, j)
            out.append(("ack", n, (e, j, n * DT, held)))
            if e == epoch and act is not None:
                act.acknowledge(j, n * DT)
        if n % STATUS_EVERY == 0:
            out.append(("plant", n, (n * DT, held_key)))
            if act is not None:
                out.append(("trigger", n, trigger_report(act, epoch)))
        if kill is not None and n == kill + 2 * STATUS_EVERY:
            out.append(("lost", n, None))
    out.append(("plant", n, (n * DT, held_key, True)))
    return sc, out, triggers


def feed(sc, messages, accounting=None, finish=True):
    """Feed messages to a LoopAccounting as the monitor does (drain after each), then (``finish``) process what
    is left, as at the end of a bag; returns it and every value it computed per sample (a sample processed
    again keeps its last values)."""
    acc = accounting or LoopAccounting(sc.design, sc.c, sc.strategy.robust, sc.sensor_period)
    values, lost = {}, False
    for kind, _, payload in messages:
        if kind == "sample":
            acc.add_samples(payload)
        elif kind == "decision":
            acc.decision(*payload)
        elif kind == "ack":
            acc.acknowledgement(*payload)
        elif kind == "plant":
            acc.plant_status(payload[0], payload[1], finished=len(payload) > 2)
        elif kind == "trigger":
            lost = False
            acc.trigger_status(payload)
        elif kind == "lost":
            lost = True
        processed = acc.drain(trigger_lost=lost)
        if lost and acc.trigger_lost():
            processed = acc.drain(trigger_lost=True) or processed
        keep(values, processed)
    if finish:
        keep(values, acc.finish())
    return acc, values


def keep(values, processed):
    if processed is not None:
        for i, t in enumerate(processed.t):
            values[round(t / DT)] = (processed.V[i], processed.W[i], processed.m[i])


def reanchored(triggers):
    """The samples where a trigger anchored its barrier again after a late update (pbetc_core.actuation)."""
    return {round(t / DT) for act in triggers.values() for t in act.reanchors}


def reference(sc, messages, starts=()):
    """V, W, m recomputed independently: PerformanceTracker with every acknowledged input applied at its sample,
    a new barrier at each sample index in ``starts``."""
    samples = [p for k, _, p in messages if k == "sample"]
    applied = {}
    for k, _, p in messages:
        if k == "ack":
            applied[round(p[2] / DT)] = max(applied.get(round(p[2] / DT), ((-1, -1), 0.0)), ((p[0], p[1]), p[3]))
    tracker = PerformanceTracker(sc.design, sc.c, sc.strategy.robust)
    out, held = {}, 0.0
    for n, s in enumerate(samples):
        if n in starts:
            tracker.restart()
        got = applied.get(n)
        U = got[1] if got else None
        if tracker.samples == 0:
            U = held if U is None else U
        out[n] = tracker.observe(s, applied=U)
        held = tracker.state.U
    return out


def interleave(messages, seed, delay=None):
    """Each topic in its own order (as one DDS writer delivers it), topics interleaved at random; ``delay``:
    {kind: samples} held back."""
    rng = random.Random(seed)
    delay = delay or {}
    keyed = [(n + delay.get(kind, 0) + rng.uniform(0, 20), i, (kind, n, p)) for i, (kind, n, p) in enumerate(messages)]
    by_kind = {}
    for key, i, m in keyed:
        by_kind.setdefault(m[0], []).append((key, i, m))
    merged = []
    for rows in by_kind.values():  # keep each topic's own order: its times, sorted, reassigned in sequence
        times = sorted(k for k, _, _ in rows)
        merged += [(times[q], i, m) for q, (_, i, m) in enumerate(rows)]
    return [m for _, _, m in sorted(merged)]


def comparable(summary):
    """A summary with its floats to 1e-9 (processing in longer or shorter blocks rounds differently), without
    the cross-check's errors (compared in whatever blocks the samples were processed)."""
    out = {}
    for k, v in summary.items():
        if k.startswith("crosscheck_max") or k == "pending":
            continue
        out[k] = pytest.approx(v, rel=1e-9, abs=1e-12) if isinstance(v, float) else v
    return out


@pytest.fixture(scope="module")
def loop():
    return record_loop()


def test_in_order_the_accounting_is_the_triggers_arithmetic(loop):
    sc, messages, triggers = loop
    acc, values = feed(sc, messages)
    s = acc.summary()
    samples = sum(1 for k, _, _ in messages if k == "sample")
    assert s["processed"] == samples and s["pending"] == 0 and s["skipped"] == 0
    act = triggers[1000]
    acked = sorted(p[1] for k, _, p in messages if k == "ack" and p[0] == 1000)
    assert s["updates"] == act.updates >= 5 and s["epochs"] == 1 and s["acknowledged"] == len(acked) + 1
    # the trigger's own V and W at its statuses (m re-integrated after each acknowledgement) and an
    # independent recomputation of every sample
    assert s["crosscheck_compared"] >= 20 and s["crosscheck_max_rel_V"] < 1e-9 and s["crosscheck_max_rel_W"] < 1e-9
    assert s["reanchors"] == len(reanchored(triggers))
    ref = reference(sc, messages, starts={0} | reanchored(triggers))
    worst = max(abs(values[n][0] - ref[n][0]) / abs(ref[n][0]) for n in ref)
    assert worst < 1e-9
    # the update's delay is the lag; the loop was open from each event to its application
    assert s["actuation_delay_p50_s"] == pytest.approx(0.030) and s["actuation_delay_max_s"] == pytest.approx(0.030)
    never = [t for j, (t, _) in enumerate(act.trigger.events) if j not in acked]
    assert len(never) == s["inputs_never_applied"] <= 1  # one decided less than 30 ms before the end
    assert s["open_loop_s"] == pytest.approx(0.030 * (len(acked) - 1) + sum(3.0 - t for t in never))
    assert s["trigger_outages"] == 0 and s["seeded_from_trigger"] is False
    assert s["barrier_respected"] == (s["barrier_violations"] == 0)


def test_any_interleaving_of_the_topics_gives_the_same_accounting(loop):
    sc, messages, _ = loop
    base = comparable(feed(sc, messages)[0].summary())
    for seed, delay in ((1, None), (2, {"ack": 200}), (3, {"trigger": 300, "decision": 100}),
                        (4, {"sample": 150}), (5, {"plant": 400, "ack": 60})):
        got = feed(sc, interleave(messages, seed, delay))[0].summary()
        # every status compared, before or after its sample (kept for 4096 samples)
        assert comparable(got) == base, (seed, delay)
        assert got["crosscheck_max_rel_V"] < 1e-9 and got["crosscheck_max_rel_W"] < 1e-9


def test_repeated_messages_count_once(loop):
    sc, messages, _ = loop
    base = feed(sc, messages)[0].summary()
    doubled = [m for m in messages for _ in range(2 if m[0] in ("sample", "ack", "decision", "trigger") else 1)]
    got = feed(sc, doubled)[0].summary()
    decisions = sum(1 for k, _, _ in messages if k == "decision")
    assert got["resends"] == decisions and base["resends"] == 0
    assert comparable({**got, "resends": 0}) == comparable(base)


def test_acknowledgements_later_than_everything_else_hold_the_samples_back(loop):
    """Samples wait for the plant's confirmation, which waits for the acknowledgement of what it holds; a status
    that came before that acknowledgement confirms once it arrives."""
    sc, messages, _ = loop
    acks = [m for m in messages if m[0] == "ack"]
    first = [m for m in messages if m[0] != "ack"]
    acc, _ = feed(sc, first, finish=False)
    held = acc.summary()
    assert held["processed"] == 0 and held["pending"] > 1000  # not even U_0's sample: its ack is missing
    acc, _ = feed(sc, acks, acc, finish=False)
    in_order = feed(sc, messages, finish=False)[0].summary()  # the samples after the last update, still in flight
    assert acc.summary()["pending"] == in_order["pending"] < 50 and acc.summary()["processed"] == in_order["processed"]
    acc.finish()
    assert comparable(acc.summary()) == comparable(feed(sc, messages)[0].summary())


def restarted_loop():
    return record_loop(horizon=4.0, lag=20, kill=1500, restart=2300)


def test_a_restarted_trigger_starts_a_new_barrier_and_the_outage_is_open_loop():
    sc, messages, triggers = restarted_loop()
    acc, values = feed(sc, messages)
    s = acc.summary()
    new = triggers[2000]
    assert s["epochs"] == 2 and new.barrier_start_t == pytest.approx(2.3)  # U_0 of epoch 2 acts at once
    assert [e for e, _ in acc._tally.epoch_starts] == [1000, 2000]
    ref = reference(sc, messages, starts={0, 2300} | reanchored(triggers))
    assert max(abs(values[n][0] - ref[n][0]) / abs(ref[n][0]) for n in ref) < 1e-9
    assert s["crosscheck_max_rel_V"] < 1e-9
    # lost at the sample processed when the monitor gave up on it (two status periods after the kill), until
    # the new epoch's barrier starts
    (start, end), = acc.outage_intervals(4.0)
    assert 1.5 < start <= 1.5 + 2 * STATUS_EVERY * DT + 1e-9 and end == pytest.approx(2.3)
    assert s["trigger_outages"] == 1 and s["trigger_outage_s"] == pytest.approx(end - start)
    assert s["open_loop_s"] >= s["trigger_outage_s"] and s["open_loop_longest_s"] >= end - start


def test_a_trigger_lost_after_the_last_sample_is_no_outage(loop):
    """A trigger stopped at the end of a run, after the plant: nothing ran open loop."""
    sc, messages, _ = loop
    acc, _ = feed(sc, messages + [("lost", 3000, None), ("plant", 3000, (3.0, None, True))])
    assert acc.outages and acc.summary()["trigger_outages"] == 0 and acc.summary()["trigger_outage_s"] == 0.0


def test_an_epoch_start_learned_after_its_sample_replays_the_samples_from_the_outage():
    """The new trigger's first acknowledgement and its statuses (which say where its barrier starts) come after the
    plant confirmed that sample (its next acknowledgement came first, which confirms the plant's applications up to
    its status): the samples since the outage began are processed again, with the new barrier from its start."""
    sc, messages, triggers = restarted_loop()
    first_ack = next(m for m in messages if m[0] == "ack" and m[2][0] == 2000)
    statuses = [first_ack] + [m for m in messages if m[0] == "trigger" and m[2].epoch == 2000]
    late = [m for m in messages if m is not first_ack and not (m[0] == "trigger" and m[2].epoch == 2000)]
    # the plant's confirmation past the new start (held (2000, 1) acknowledged), then the trigger's statuses
    cut = next(i for i, m in enumerate(late) if m[0] == "plant" and m[2][1] == (2000, 1))
    acc, values = feed(sc, late[: cut + 1], finish=False)
    assert acc.summary()["processed"] > 2300 and acc.summary()["epochs"] == 1  # judged on the old barrier
    acc, again = feed(sc, statuses + late[cut + 1:], acc)
    values.update(again)
    s = acc.summary()
    assert s["epochs"] == 2 and s["late_epoch_starts"] == 0
    ref = reference(sc, messages, starts={0, 2300} | reanchored(triggers))
    assert max(abs(values[n][0] - ref[n][0]) / abs(ref[n][0]) for n in ref) < 1e-9
    whole = feed(sc, messages)[0].summary()
    for key in ("processed", "m_nonpositive", "state_barrier_violations", "barrier_violations",
                "worst_V_over_barrier", "trigger_outages"):
        assert s[key] == whole[key], key


def test_a_monitor_that_joins_late_seeds_from_the_triggers_status(loop):
    sc, messages, _ = loop
    join = 1234
    acc_whole, whole = feed(sc, messages)
    # what a monitor started at sample 1234 receives: the latched input and acknowledgement, then everything
    latched_ack = [m for m in messages if m[0] == "ack" and m[1] <= join][-1]
    latched_input = [m for m in messages if m[0] == "decision" and m[1] <= join][-1]
    later = [m for m in messages if m[1] > join]
    acc, values = feed(sc, [latched_input, latched_ack] + later)
    s = acc.summary()
    assert s["seeded_from_trigger"] is True and s["epochs"] == 1
    # the first status after the join that reports V, W, m and the barrier (none while an update is in flight)
    seeded_at = next(n for k, n, p in later if k == "trigger" and p.m is not None)
    assert min(values) == seeded_at and s["skipped"] == seeded_at - join - 1
    assert max(abs(values[n][0] - whole[n][0]) / abs(whole[n][0]) for n in values) < 1e-9
    assert s["processed"] == len(values) and s["barrier_respected"] == acc_whole.summary()["barrier_respected"]


def test_the_ideal_loop_applies_each_update_at_its_event():
    sc = paper_scenario("p-cetc", 1.0)
    F, model = ProfileFunctionals(sc.design), PlantModel(sc.design.plant, sc.dt)
    trig = sc.make_trigger()
    u = np.array(sc.u0)
    trig.start(F(0.0, u))
    rows, V = [F(0.0, u)], [float(trig.state.lyapunov(F(0.0, u).nw2[0], trig.state.m))]
    for n in range(1, 2001):
        u = model.step(u, trig.U)
        rows.append(F(n * DT, u))
        trig.process(rows[-1])
        V.append(float(trig.state.lyapunov(rows[-1].nw2[0], trig.state.m)))
    acc = LoopAccounting(sc.design, sc.c, False, DT, ideal=True)
    for j, (t, _) in enumerate(trig.events):
        acc.decision(1, j, t)
    for r in rows:
        acc.add_samples(r)
    got = acc.finish()
    np.testing.assert_allclose(got.V, V, rtol=1e-9)
    s = acc.summary()
    assert s["updates"] == len(trig.events) and s["open_loop_s"] == 0.0 and s["epochs"] == 1
    assert s["barrier_respected"] is True and s["actuation_delay_p50_s"] is None


def test_open_loop_is_the_union_of_event_to_application_intervals():
    sc = paper_scenario("p-cetc", 1.0)
    acc = LoopAccounting(sc.design, sc.c, False, DT)
    # j = 1 never arrives (superseded by j = 2), j = 2 arrives at 7.0 (an outage), j = 4 never: open until the end
    for j, t in enumerate([0.0, 5.0, 5.5, 10.0, 11.0]):
        acc.decision(9, j, t)
    for j, t_a in ((0, 0.005), (2, 7.0), (3, 10.001)):
        acc.acknowledgement(9, j, t_a, 1.0)
    s = acc.summary(end_t=12.0)
    assert s["open_loop_s"] == pytest.approx(0.005 + 2.0 + 0.001 + 1.0)
    assert s["open_loop_longest_s"] == pytest.approx(2.0) and s["open_loop_longest_from_t"] == 5.0
    assert s["inputs_never_applied"] == 1
    # an input of an older epoch does not close an event of the newer one
    older = LoopAccounting(sc.design, sc.c, False, DT)
    older.decision(9, 0, 0.0)
    older.acknowledgement(8, 0, 0.0, 1.0)
    assert older.summary(end_t=3.0)["open_loop_s"] == pytest.approx(3.0)


def test_quantiles_and_unions():
    assert quantiles([]) == {"n": 0, "p50": None, "p99": None, "max": None}
    q = quantiles([3.0, 1.0, 2.0])
    assert q["n"] == 3 and q["p50"] == 2.0 and q["max"] == 3.0 and 2.9 < q["p99"] < 3.0
    assert union_of([(0, 1), (0.5, 2), (3, 3.5)]) == (2.5, 2.0, 0)
    assert union_of([]) == (0.0, 0.0, None)


def test_a_trigger_heard_again_in_its_epoch_was_behind_not_gone(loop):
    """The monitor gives up on a trigger whose statuses stopped for a while (a busy machine), then hears it again
    in the same epoch: no outage and no open loop are charged, the samples since are processed again with its
    decisions, and the accounting equals the run without the pause; the pause is counted as a stall."""
    sc, messages, _ = loop
    base = feed(sc, messages)[0].summary()
    # statuses between samples 1000 and 1600 arrive late, all at once after the monitor gave up at 1400
    held = [m for m in messages if m[0] == "trigger" and 1000 <= m[1] < 1600]
    paused = []
    for m in messages:
        if m in held:
            continue
        paused.append(m)
        if m[0] == "sample" and m[1] == 1400:
            paused.append(("lost", 1400, None))
        if m[0] == "sample" and m[1] == 1600:
            paused.extend(held)
    acc, _ = feed(sc, paused)
    s = acc.summary()
    assert acc.trigger_stalls == s["trigger_stalls"] == 1
    assert s["trigger_outages"] == 0 and s["trigger_outage_s"] == 0.0 and s["open_loop_s"] == base["open_loop_s"]
    assert comparable({**s, "trigger_stalls": 0}) == comparable(base)


def test_the_worst_v_over_barrier_is_the_first_sample_that_reached_it():
    """V / barrier is 1 at every barrier start: ties that rounding would break (differently for the monitor and
    the bag) keep the first instant; a larger ratio beyond the tie replaces it."""
    from pbetc_core.accounting.verdicts import WORST_TIE, later_worst

    t = np.array([0.1, 0.2, 0.3])
    assert later_worst(np.array([0.5, 1.0, 1.0 + 1e-15]), t, 0.0) == (1.0, 0.2)  # the first of a tie in a batch
    assert later_worst(np.array([0.9, 1.0 + 1e-15, 0.7]), t, 1.0) is None  # a tie with an earlier batch's worst
    assert later_worst(np.array([0.9, 1.0 + 100 * WORST_TIE, 0.7]), t, 1.0) == (1.0 + 100 * WORST_TIE, 0.2)
    assert later_worst(np.array([-np.inf, 0.3, 0.2]), t, 0.0) == (0.3, 0.2)
    assert later_worst(np.array([]), t[:0], 0.0) is None
