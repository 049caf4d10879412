"""runtime/join.py beyond the lockstep wait (tests/test_lockstep.py): the ``held`` join that keeps each
message once and drains it in (k, participant) order, the ``latest`` policy, superseding by a newer
incarnation, and stragglers kept to drain. No Zenoh."""

from __future__ import annotations

import threading

import pytest

from hysense.runtime.join import Join


def test_held_join_drains_each_message_once_in_k_then_participant_order_whatever_the_arrival() -> None:
    j: Join[int, str] = Join(lambda: {0, 1, 2}, 1.0, held=True)
    for k, p in ((4, 2), (3, 1), (4, 0), (3, 2), (3, 0)):  # arrival order scrambled
        assert j.offer(k, p, f"{k}/{p}")
    assert j.drain() == ["3/0", "3/1", "3/2", "4/0", "4/2"]
    assert j.drain() == []  # handed out once
    # a wait still counts what was drained (the join keeps that it came, not the message)
    got, missing = j.wait(3)
    assert missing == set() and got == {0: None, 1: None, 2: None}
    assert j.complete(4, at={0, 2}) and not j.complete(4)


def test_a_drain_up_to_k_leaves_later_steps_whole_so_their_merge_order_does_not_hang_on_timing() -> None:
    """The lockstep coordinator drains up to the step it planned: reports of the next tick that come
    before that Tick (the world sends the observations first) stay, and go out with the rest of their
    tick, in robot order, however they were split in arrival."""
    j: Join[int, str] = Join(lambda: {0, 1, 2}, 1.0, held=True)
    for k, p in ((3, 0), (3, 1), (3, 2), (4, 2)):  # robot 2's Report 4 is in before Tick 4
        j.offer(k, p, f"{k}/{p}")
    assert j.drain(upto=3) == ["3/0", "3/1", "3/2"]
    assert j.drain(upto=3) == []
    for p in (1, 0):
        j.offer(4, p, f"4/{p}")
    assert j.drain(upto=4) == ["4/0", "4/1", "4/2"]  # not 4/2 first
    j.offer(2, 1, "2/1 late")  # a straggler of a step gone goes out with the next drain
    assert j.drain(upto=4) == ["2/1 late"] and j.drain() == []


def test_held_join_keeps_a_straggler_for_drain_but_not_for_the_step_it_missed() -> None:
    j: Join[int, str] = Join(lambda: {0, 1}, 0.02, held=True)
    j.offer(5, 0, "5/0")
    _, missing = j.wait(5)  # robot 1's message is late: the step goes on without it
    assert missing == {1}
    j.release(6)
    assert j.offer(5, 1, "5/1")  # held: nothing is lost
    assert not j.complete(5)  # ... but it does not count for a step already gone
    assert j.drain() == ["5/0", "5/1"]
    # a step gone keeps no record of who came, so a re-sent straggler is handed out again (the
    # coordinator's merge is idempotent by measurement id)
    assert j.offer(5, 1, "5/1 again") and j.drain() == ["5/1 again"]


def test_an_unheld_exact_join_refuses_a_straggler_and_never_holds_for_drain() -> None:
    j: Join[int, str] = Join(lambda: {0}, 0.0)
    j.offer(2, 0, "2")
    j.release(3)
    assert not j.offer(2, 0, "late")
    assert j.refused_old == 1
    assert j.drain() == []


def test_supersedes_replaces_a_predecessors_message_for_the_same_step_only_when_it_says_so() -> None:
    newer = lambda old, new: new[0] > old[0]  # noqa: E731 - (incarnation, text)
    j: Join[int, tuple[int, str]] = Join(lambda: {7}, 1.0, held=True, supersedes=newer)
    assert j.offer(10, 7, (1, "old incarnation"))
    assert not j.offer(10, 7, (1, "a re-sent copy"))  # same incarnation: a duplicate
    assert j.offer(10, 7, (2, "new incarnation"))
    assert not j.offer(10, 7, (1, "the old one again"))
    assert j.duplicates == 2
    assert j.drain() == [(2, "new incarnation")]


def test_latest_policy_gives_each_participants_newest_message_and_forget_starts_one_afresh() -> None:
    j: Join[int, str] = Join(lambda: {0, 1}, 0.0, policy="latest")
    for k, p, m in ((1, 0, "a1"), (3, 0, "a3"), (2, 0, "a2 (older, came late)"), (1, 1, "b1")):
        j.offer(k, p, m)
    assert j.latest() == {0: "a3", 1: "b1"}
    assert j.earliest() is None  # nothing is held per step: nobody waits in realtime
    j.forget(1)
    assert j.latest() == {0: "a3"}


def test_latest_also_follows_an_exact_join_across_released_steps() -> None:
    """The world's zero-order hold: a robot's newest command stays after its step was released."""
    j: Join[int, str] = Join(lambda: {0, 1}, 0.02)
    j.offer(0, 0, "c0/0")
    j.offer(0, 1, "c0/1")
    j.wait(0)
    j.offer(1, 0, "c1/0")
    _, missing = j.wait(1)  # robot 1's command does not come: it is held
    assert missing == {1}
    assert j.latest() == {0: "c1/0", 1: "c0/1"}


def test_a_held_latest_join_drains_every_message_as_the_realtime_coordinator_merges_them() -> None:
    j: Join[int, str] = Join(lambda: {0, 1}, 0.0, policy="latest", held=True)
    threads = [threading.Thread(target=lambda p=p: [j.offer(k, p, f"{k}/{p}") for k in range(50)]) for p in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    out = j.drain()
    assert out == [f"{k}/{p}" for k in range(50) for p in (0, 1)]
    assert j.latest() == {0: "49/0", 1: "49/1"}


def test_an_unknown_policy_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="'nearest'"):
        Join(lambda: (), 0.0, policy="nearest")  # type: ignore[arg-type]
