"""The lockstep participant of runtime/lockstep.py without any process or Zenoh: Peers (liveliness and
incarnations), Join (step k's messages, late joiners, gap repair, the step timeout), Ticks and
Sequencer (who acts), driven by direct calls and by threads standing in for Zenoh's handlers."""

from __future__ import annotations

import threading
import time

import pytest

from hysense.runtime.gaps import GapRepair, Outbox, RoundTrip
from hysense.runtime.join import Join
from hysense.runtime.lockstep import PLAN_LAG, Peers, Sequencer, Ticks


def test_peers_newest_incarnation_is_the_live_one_and_older_messages_are_refused() -> None:
    p: Peers[int] = Peers()
    assert p.update(0, 10, True)  # a first start is "newer"
    assert p.update(1, 5, True)
    assert p.live() == {0, 1}
    assert not p.update(0, 10, True)  # the same token again
    assert p.update(0, 11, True)  # robot 0 restarted: a new incarnation, its state starts afresh
    assert p.current(0, 11) and not p.current(0, 10)  # the old process's commands are refused
    p.update(0, 11, False)  # the new one dies while the old token lingers: robot 0 is not live
    assert p.live() == {1}
    p.update(0, 10, False)
    p.update(1, 5, False)
    assert p.live() == frozenset() and p.newest(0) == 11 and p.newest(7) is None
    assert p.current(7, 1)  # never seen: taken
    p.update(3, 1, False)  # a token vanishing that was never seen alive changes nothing
    assert p.live() == frozenset()


def test_a_token_not_seen_yet_is_not_a_death_so_a_step_still_waits_for_its_message() -> None:
    """The lockstep coordinator's rule: Report k is owed by every robot live in the world at tick k
    that this process has not seen go. Its own liveliness handler may not have run yet (under load it
    lags behind the world's, which ticks once *it* sees every token): a step that left those robots
    out would plan without their reports and part from the run's one trajectory."""
    peers: Peers[int] = Peers()
    assert peers.not_gone(range(3)) == {0, 1, 2}  # nothing seen yet: nobody has gone
    b: Join[int, str] = Join(lambda: peers.not_gone(range(3)) | peers.live(), timeout=30.0)
    world_live_at_0 = {0, 1, 2}  # Tick 0's robots_live
    b.offer(0, 2, "r2")
    assert not b.complete(0, at=world_live_at_0)  # robots 0 and 1 still owe Report 0, tokens or not
    threading.Timer(0.05, lambda: (b.offer(0, 0, "r0"), b.offer(0, 1, "r1"))).start()
    got, missing = b.wait(0, at=world_live_at_0)
    assert set(got) == {0, 1, 2} and not missing and b.timeouts == 0
    # a token seen and then gone: that robot is no longer waited for (its death ends the wait)
    peers.update(1, 1, True)
    peers.update(1, 1, False)
    assert peers.not_gone(range(3)) == {0, 2}
    b.offer(1, 0, "r0")
    b.offer(1, 2, "r2")
    assert b.complete(1, at=world_live_at_0)
    peers.update(1, 2, True)  # ... until a new incarnation appears
    assert peers.not_gone(range(3)) == {0, 1, 2}


def test_barrier_does_not_wait_for_a_late_joiner_and_waits_for_it_from_the_next_step() -> None:
    peers: Peers[int] = Peers()
    for r in (0, 1):
        peers.update(r, 1, True)
    b: Join[int, str] = Join(peers.live, timeout=30.0)
    observed_at_4 = sorted(peers.live())
    peers.update(2, 1, True)  # robot 2 joins during step 4: it got no Observation 4
    b.offer(4, 0, "c0")
    b.offer(4, 1, "c1")
    got, missing = b.wait(4, at=observed_at_4)
    assert got == {0: "c0", 1: "c1"} and not missing and b.timeouts == 0
    assert not b.complete(5, at=sorted(peers.live()))
    b.offer(5, 0, "c0")
    b.offer(5, 1, "c1")
    assert not b.complete(5, at=sorted(peers.live()))  # robot 2 owes Command 5
    b.offer(5, 2, "c2")
    assert b.complete(5, at=sorted(peers.live()))


def test_barrier_timeout_holds_who_is_missing_and_a_death_ends_the_wait_at_once() -> None:
    peers: Peers[int] = Peers()
    for r in (0, 1):
        peers.update(r, 1, True)
    b: Join[int, str] = Join(peers.live, timeout=0.05)
    b.offer(0, 0, "c0")
    got, missing = b.wait(0)
    assert got == {0: "c0"} and missing == {1} and b.timeouts == 1
    # robot 1 dies while step 1 waits for it: the liveliness handler pokes, the wait ends without a timeout
    b.timeout = 30.0
    b.offer(1, 0, "c0")

    def dies() -> None:
        peers.update(1, 1, False)
        b.poke()

    t = threading.Timer(0.05, dies)
    t.start()
    t0 = time.monotonic()
    got, missing = b.wait(1)
    t.join()
    assert got == {0: "c0"} and not missing and b.timeouts == 1 and time.monotonic() - t0 < 10


def test_barrier_messages_of_a_new_incarnation_only() -> None:
    """A restarted agent: its old incarnation's late Command is refused by the shell's Peers check, the
    new one's is taken for the same k (the barrier keeps the first copy it is offered)."""
    peers: Peers[int] = Peers()
    peers.update(0, 1, True)
    b: Join[int, tuple[int, str]] = Join(peers.live, timeout=1.0)
    peers.update(0, 2, True)

    def on_cmd(k: int, robot: int, inc: int, what: str) -> None:  # as world/node.py's handler
        if peers.current(robot, inc):
            b.offer(k, robot, (inc, what))

    on_cmd(3, 0, 1, "old")
    on_cmd(3, 0, 2, "new")
    got, missing = b.wait(3)
    assert got == {0: (2, "new")} and not missing


class FakeTransport:
    """In-memory bus: a put is delivered to the subscribers on another thread (as Zenoh does), unless
    it is one of ``drop`` (key, k); a fetch asks the sender's Outbox (a request for a k not sent yet
    is held until it is)."""

    def __init__(self, drop: set[tuple[str, int]]):
        self.drop = drop
        self.subs: dict[str, list] = {}
        self.outboxes: dict[str, Outbox] = {}
        self.fetches: list[tuple[str, int]] = []

    def put(self, key: str, k: int, payload: bytes) -> None:
        box = self.outboxes.setdefault(key, Outbox())
        answer, _ = box.sent(k, payload, time.monotonic())
        for deliver, _held in answer:
            threading.Thread(target=deliver, args=(payload,)).start()
        if (key, k) in self.drop:
            return
        for h in self.subs.get(key, []):
            threading.Thread(target=h, args=(payload,)).start()

    def fetch(self, key: str, k: int, deliver) -> None:
        self.fetches.append((key, k))
        out = self.outboxes.setdefault(key, Outbox()).ask(k, deliver, time.monotonic())
        if isinstance(out, bytes):
            threading.Thread(target=deliver, args=(out,)).start()


def test_a_lost_command_is_fetched_from_its_sender_long_before_the_step_timeout() -> None:
    """Three agents answer Observation k with Command k through the fake bus; Command 2 of agent 1 is
    lost. The world's barrier asks agent 1 for it (gap repair) and steps on with every command, never
    holding a tick, and the timeout (30 s) is not what ended the wait."""
    net = FakeTransport(drop={("cmd/1", 2)})
    peers: Peers[int] = Peers()
    for r in range(3):
        peers.update(r, 1, True)
    timer = RoundTrip(initial=0.002, lo=0.002, hi=0.05)
    b: Join[int, bytes] = Join(peers.live, timeout=30.0)

    def offer(payload: bytes) -> None:
        b.offer(payload[0], payload[1], payload)

    b.repair = GapRepair(timer, lambda r, k: net.fetch(f"cmd/{r}", k, offer))
    net.subs["cmd/*"] = []
    for r in range(3):
        net.subs[f"cmd/{r}"] = [offer]
    t0 = time.monotonic()
    for k in range(5):
        for r in range(3):  # the agents act: Command k
            net.put(f"cmd/{r}", k, bytes([k, r]))
        got, missing = b.wait(k)
        assert not missing and sorted(got) == [0, 1, 2] and got[1] == bytes([k, 1])
    assert b.timeouts == 0 and time.monotonic() - t0 < 10
    assert ("cmd/1", 2) in net.fetches  # (others may be asked too on a loaded machine: a copy changes nothing)


def test_step_after_never_skips_and_a_restarted_follower_starts_at_the_earliest_held() -> None:
    b: Join[int, bool] = Join(lambda: {0}, timeout=0.1)
    b.offer(7, 0, True)
    b.offer(8, 0, True)
    assert b.step_after(-1, 9) == 7  # a restarted coordinator: its agents are at Report 7
    assert b.step_after(-1, 5) == 5  # nothing held before the newest tick
    assert b.step_after(7, 9) == 8  # never skip a step
    # ... that others wait on: agents wait on a coordinator at most PLAN_LAG steps behind (in_step), so
    # one further behind (a long outage) goes to the newest tick, where they will wait on it again
    assert b.step_after(7, 7 + PLAN_LAG, lag=PLAN_LAG) == 8
    assert b.step_after(7, 8 + PLAN_LAG, lag=PLAN_LAG) == 8 + PLAN_LAG
    empty: Join[int, bool] = Join(lambda: {0}, timeout=0.1)
    assert empty.step_after(-1, 3) == 3


def test_ticks_who_was_live_and_the_newest() -> None:
    t = Ticks(keep=4)
    assert t.wait_newer(-1, 0.01) is None and t.live_at(0) is None
    t.offer(0, [0, 1])
    t.offer(2, [0])
    t.offer(1, [0, 1, 2])  # late: not the newest, but who was live at 1 is kept
    assert t.wait_newer(-1, 0.01) == 2 and t.wait_newer(2, 0.01) is None
    assert t.live_at(1) == {0, 1, 2} and t.live_at(2) == {0}
    for k in range(3, 8):
        t.offer(k, [k])
    assert t.live_at(0) is None and t.live_at(7) == {7}  # only the last few are kept
    threading.Timer(0.05, t.offer, args=(8, [])).start()
    assert t.wait_newer(7, 30.0) == 8


def _sequencer(ready: set[int], direct: bool = True):
    acted: list[tuple[int, str]] = []

    def act(k: int) -> None:
        acted.append((k, threading.current_thread().name))

    seq: Sequencer[int] = Sequencer(lambda k: k, lambda k: k in ready, act, lambda: direct)
    return seq, acted


def test_sequencer_acts_on_the_thread_that_completes_the_inputs_in_order() -> None:
    ready: set[int] = {0}
    seq, acted = _sequencer(ready)
    here = threading.current_thread().name
    assert seq.push(0)  # its plan is there: acted on here at once
    assert acted == [(0, here)]
    assert not seq.push(0)  # a duplicate (or a fetched copy): acted on once
    seq.push(1)  # its plan is missing: queued, nobody acts
    assert acted == [(0, here)] and seq.newest == 1
    ready.add(1)

    def plan_handler() -> None:
        seq.kick()

    t = threading.Thread(target=plan_handler, name="plan-handler")
    t.start()
    t.join()
    assert acted[-1] == (1, "plan-handler")
    assert seq.take(0.01) is None  # nothing left for the loop


def test_sequencer_leaves_to_the_loop_what_waits_behind_an_unready_one_and_keeps_the_order() -> None:
    ready: set[int] = set()
    seq, acted = _sequencer(ready)
    seq.push(3)
    seq.push(4)  # k = 3 is still queued: 4 may not overtake it, even once ready
    ready.add(4)
    seq.kick()
    assert acted == []
    taken = seq.take(0.01)
    assert taken == (3, [])  # the loop takes 3 (its plan did not come: it acts on the last one)
    assert seq.take(0.01) is None  # someone is acting
    seq.done()
    ready.add(3)
    assert seq.take(0.01) == (4, [])
    seq.done()
    assert acted == []  # the loop acted itself on both


def test_sequencer_realtime_takes_the_newest_and_a_failure_fails_the_loop() -> None:
    seq, acted = _sequencer(set(), direct=False)
    for k in (5, 6, 7):
        seq.push(k)
    assert seq.take(0.01, newest=True) == (7, [5, 6]) and acted == []
    seq.done()

    def boom(k: int) -> None:
        raise ValueError(f"bad {k}")

    bad: Sequencer[int] = Sequencer(lambda k: k, lambda k: True, boom, lambda: True)
    bad.push(0)  # acted on (and failed) on this thread: the loop raises it
    with pytest.raises(RuntimeError) as err:
        bad.take(0.01)
    assert isinstance(err.value.__cause__, ValueError)
    assert bad.idle(1.0)
