"""runtime/gaps.py: the retry deadline, whom a barrier asks for a lost message and when, the sender's
outbox; and runtime/lockstep.Join with a repair (a fake fetch that answers like a sender)."""

from __future__ import annotations

import threading

import pytest

from hysense.runtime.gaps import GapRepair, Outbox, RoundTrip
from hysense.runtime.join import Join


def wait(b: Join, k: int, participants, timeout: float, stop: threading.Event | None = None,
         repair: GapRepair | None = None) -> tuple[dict, set]:
    """``b.wait(k)`` with these participants (a set, or a callable re-evaluated at each poke)."""
    b.live = participants if callable(participants) else (lambda: participants)
    b.timeout, b.stop, b.repair = timeout, stop, repair
    return b.wait(k)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_round_trip_follows_the_samples_and_is_clamped() -> None:
    rt = RoundTrip(initial=0.002, lo=0.001, hi=0.25)
    for _ in range(50):
        rt.observe(0.004)
    assert rt.srtt == pytest.approx(0.004)
    assert rt.rto() == pytest.approx(0.004, rel=0.05)  # steady samples: deviation gone, one round trip
    jittery = RoundTrip(initial=0.002, lo=0.001, hi=0.25)
    for i in range(50):
        jittery.observe(0.002 if i % 2 else 0.006)
    assert jittery.rto() > jittery.srtt + 0.001  # jitter widens the deadline
    rt.observe(-1.0)
    rt.observe(float("nan"))
    assert rt.samples == 50  # nonsense ignored
    assert RoundTrip(lo=0.003).rto() >= 0.003
    slow = RoundTrip(hi=0.05)
    slow.observe(10.0)
    assert slow.rto() == 0.05
    assert [rt.retry(n) for n in range(3)] == pytest.approx([rt.rto(), 2 * rt.rto(), 4 * rt.rto()])
    assert slow.retry(5) == 0.05


def _repair(clock: Clock, rto: float = 0.01) -> tuple[GapRepair[int], list[tuple[int, int]]]:
    timer = RoundTrip(initial=rto, lo=rto, hi=1.0, var=0.0)
    asked: list[tuple[int, int]] = []
    return GapRepair(timer, lambda p, k: asked.append((p, k)), clock=clock), asked


def test_the_last_missing_participant_is_asked_one_deadline_after_the_others_came() -> None:
    clock = Clock()
    rep, asked = _repair(clock)
    assert rep.poll(7, {0, 1, 2}, set()) == pytest.approx(0.01)  # nobody yet: asked after a deadline of quiet
    clock.t += 0.005
    rep.poll(7, {0, 1, 2}, {0})
    clock.t += 0.005
    nap = rep.poll(7, {0, 1, 2}, {0, 2})  # only 1 missing now: one deadline after this arrival
    assert nap == pytest.approx(0.01) and asked == []
    clock.t += 0.009
    rep.poll(7, {0, 1, 2}, {0, 2})
    assert asked == []
    clock.t += 0.002
    nap = rep.poll(7, {0, 1, 2}, {0, 2})
    assert asked == [(1, 7)]
    assert nap == pytest.approx(0.02)  # the next request only after a doubled deadline
    clock.t += 0.01
    rep.poll(7, {0, 1, 2}, {0, 2})
    assert asked == [(1, 7)]
    clock.t += 0.011
    rep.poll(7, {0, 1, 2}, {0, 2})
    assert asked == [(1, 7), (1, 7)]
    assert rep.poll(7, {0, 1, 2}, {0, 1, 2}) is None  # all in: nothing pending


def test_a_later_message_of_the_same_sender_gets_its_lost_one_asked_for_at_once() -> None:
    clock = Clock()
    rep, asked = _repair(clock)
    rep.poll(3, {0, 1, 2}, set(), ahead={2})
    assert asked == [(2, 3)]


def test_other_evidence_that_a_message_was_sent_gets_it_asked_for_at_once() -> None:
    clock = Clock()
    timer = RoundTrip(initial=0.01, lo=0.01, hi=1.0, var=0.0)
    asked: list[tuple[int, int]] = []
    known: dict[int, set[int]] = {}
    rep: GapRepair[int] = GapRepair(timer, lambda p, k: asked.append((p, k)), clock=clock,
                                    sent=lambda k: known.get(k, set()))
    rep.poll(4, {0, 1, 2}, {0})
    assert asked == []
    known[4] = {0, 1, 2}  # e.g. the world's Tick 5: every agent sent its Command 4, and so its Report 4
    rep.poll(4, {0, 1, 2}, {0})
    assert sorted(asked) == [(1, 4), (2, 4)]


def test_several_missing_are_all_asked_after_a_quiet_period_and_a_new_k_starts_afresh() -> None:
    clock = Clock()
    rep, asked = _repair(clock)
    rep.poll(5, {0, 1, 2}, {0})
    clock.t += 0.009
    rep.poll(5, {0, 1, 2}, {0})
    assert asked == []
    clock.t += 0.002
    rep.poll(5, {0, 1, 2}, {0})
    assert sorted(asked) == [(1, 5), (2, 5)]
    asked.clear()
    rep.poll(6, {0}, set())  # a single participant: it is "the others are in" from the start
    clock.t += 0.011
    rep.poll(6, {0}, set())
    assert asked == [(0, 6)]
    assert rep.requests == 3


def test_a_participant_that_leaves_is_no_longer_asked_for() -> None:
    clock = Clock()
    rep, asked = _repair(clock)
    rep.poll(1, {0, 1}, {0})
    clock.t += 0.05
    assert rep.poll(1, {0}, {0}) is None
    assert asked == []


def test_outbox_answers_from_what_was_sent_holds_what_is_to_come_and_lets_go_the_rest() -> None:
    box: Outbox[str] = Outbox(keep=2, max_held=2)
    assert box.newest is None
    assert box.ask(4, "q-early", now=1.0) is Outbox.HELD
    answer, gone = box.sent(3, b"m3", now=1.5)
    assert answer == [] and gone == []
    answer, gone = box.sent(4, b"m4", now=2.0)
    assert answer == [("q-early", 1.0)] and gone == []
    assert box.ask(3, "q", now=2.0) == b"m3"
    box.sent(5, b"m5", now=2.1)
    assert box.ask(3, "q", now=2.2) is None  # older than the two kept
    assert box.ask(9, "q9", now=2.3) is Outbox.HELD
    assert box.ask(7, "q7", now=2.3) is Outbox.HELD
    assert box.ask(8, "q8", now=2.3) is Outbox.HELD
    assert box.overflow() == ["q9"]  # at most two held: the oldest request goes
    answer, gone = box.sent(8, b"m8", now=2.5)
    assert answer == [("q8", pytest.approx(0.2))] and gone == ["q7"]  # 7 will never be sent now
    assert box.held() == 0
    assert box.ask(10, "q10", now=3.0) is Outbox.HELD
    assert box.close() == ["q10"] and box.held() == 0


def test_gate_with_repair_gets_a_lost_message_from_its_sender_long_before_the_timeout() -> None:
    """Participant 1's message for k = 2 is lost; the fake fetch answers it from an outbox, on another
    thread, as a Zenoh reply would: the wait ends with everything, far inside its 5 s timeout."""
    gate: Join[int, str] = Join(lambda: (), 0.0)
    box: Outbox[int] = Outbox()
    box.sent(2, b"from 1", now=0.0)

    def fetch(p: int, k: int) -> None:
        out = box.ask(k, 0, now=0.0)
        assert isinstance(out, bytes)
        threading.Timer(0.001, gate.offer, (k, p, out.decode())).start()

    repair: GapRepair[int] = GapRepair(RoundTrip(initial=0.002, lo=0.002, hi=0.05), fetch)
    gate.offer(2, 0, "from 0")
    gate.offer(2, 2, "from 2")
    import time

    t0 = time.monotonic()
    got, missing = wait(gate, 2, {0, 1, 2}, timeout=5.0, repair=repair)
    assert missing == set() and got == {0: "from 0", 1: "from 1", 2: "from 2"}
    assert time.monotonic() - t0 < 2.5  # (not a speed test: only "not the step timeout")
    assert repair.requests == 1


def test_gate_with_repair_still_times_out_for_a_participant_that_is_gone() -> None:
    gate: Join[int, str] = Join(lambda: (), 0.0)
    asked: list[tuple[int, int]] = []
    repair: GapRepair[int] = GapRepair(RoundTrip(initial=0.005, lo=0.005, hi=0.02),
                                       lambda p, k: asked.append((p, k)))
    gate.offer(0, 0, "a")
    got, missing = wait(gate, 0, {0, 1}, timeout=0.3, repair=repair)
    assert missing == {1} and got == {0: "a"}
    assert 2 <= len(asked) <= 40 and set(asked) == {(1, 0)}  # asked again and again, with a backoff
