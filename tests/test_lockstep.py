"""Join (lockstep barrier) and Pacer (realtime clock) semantics, without Zenoh."""

from __future__ import annotations

import threading

import pytest

from hysense.runtime.gaps import GapRepair
from hysense.runtime.join import Join
from hysense.runtime.lockstep import Pacer


def wait(b: Join, k: int, participants, timeout: float, stop: threading.Event | None = None,
         repair: GapRepair | None = None) -> tuple[dict, set]:
    """``b.wait(k)`` with these participants (a set, or a callable re-evaluated at each poke)."""
    b.live = participants if callable(participants) else (lambda: participants)
    b.timeout, b.stop, b.repair = timeout, stop, repair
    return b.wait(k)


def test_gate_all_arrive_before_wait() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    for p in (0, 1, 2):
        assert g.offer(5, p, f"cmd{p}")
    got, missing = wait(g, 5, {0, 1, 2}, timeout=1.0)
    assert got == {0: "cmd0", 1: "cmd1", 2: "cmd2"}
    assert missing == set()


def test_gate_timeout_reports_missing_and_keeps_what_came() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    g.offer(3, 0, "a")
    got, missing = wait(g, 3, [0, 1], timeout=0.05)
    assert got == {0: "a"}
    assert missing == {1}


def test_gate_wakes_when_last_participant_arrives_from_another_thread() -> None:
    g: Join[int, int] = Join(lambda: (), 0.0)
    g.offer(1, "w", 10)
    t = threading.Timer(0.05, g.offer, args=(1, "c", 20))
    t.start()
    try:
        got, missing = wait(g, 1, {"w", "c"}, timeout=30.0)
    finally:
        t.join()
    assert got == {"w": 10, "c": 20} and missing == set()


def test_gate_duplicates_are_idempotent_first_wins() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    assert g.offer(2, 0, "first")
    assert not g.offer(2, 0, "second")
    assert g.duplicates == 1
    got, _ = wait(g, 2, {0}, timeout=0.1)
    assert got == {0: "first"}


def test_gate_keeps_future_k_and_drops_old_k() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    g.offer(7, 0, "early")  # arrives before the waiter reaches k = 7
    g.offer(4, 0, "k4")
    got4, _ = wait(g, 4, {0}, timeout=0.1)
    assert got4 == {0: "k4"}
    assert g.peek(7) == {0: "early"}
    got7, missing = wait(g, 7, {0}, timeout=0.1)
    assert got7 == {0: "early"} and not missing
    # k = 4 and everything below 7 is gone; a straggler for an old k is refused
    assert g.peek(4) == {}
    assert not g.offer(5, 1, "late")
    assert g.refused_old == 1


def test_gate_ignores_non_participants_in_result() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    g.offer(0, 9, "zombie")
    g.offer(0, 1, "ok")
    got, missing = wait(g, 0, {1}, timeout=0.1)
    assert got == {1: "ok"} and missing == set()


def test_gate_callable_participants_reevaluated_on_poke() -> None:
    """A participant that dies during the wait stops being waited for as soon as the gate is poked."""
    g: Join[int, str] = Join(lambda: (), 0.0)
    live = {0, 1}
    g.offer(0, 0, "a")

    def agent_1_dies() -> None:
        live.discard(1)
        g.poke()

    t = threading.Timer(0.05, agent_1_dies)
    t.start()
    try:
        got, missing = wait(g, 0, lambda: set(live), timeout=30.0)
    finally:
        t.join()
    assert got == {0: "a"} and missing == set()


def test_gate_stop_event_and_close_end_the_wait() -> None:
    g: Join[int, str] = Join(lambda: (), 0.0)
    stop = threading.Event()
    threading.Timer(0.05, stop.set).start()
    got, missing = wait(g, 0, {0}, timeout=30.0, stop=stop)
    assert got == {} and missing == {0}
    g2: Join[int, str] = Join(lambda: (), 0.0)
    t = threading.Timer(0.05, g2.close)
    t.start()
    got, missing = wait(g2, 0, {0}, timeout=30.0)
    t.join()
    assert missing == {0}


def test_gate_bounds_future_entries() -> None:
    g: Join[int, int] = Join(lambda: (), 0.0, keep=3)
    for k in (10, 11, 12):
        assert g.offer(k, 0, k)
    assert not g.offer(13, 0, 13)  # further than everything held: refused
    assert g.offer(9, 0, 9)  # nearer: the furthest (12) makes room
    assert g.peek(12) == {} and g.peek(9) == {0: 9}


def test_gate_many_threads_offer_concurrently() -> None:
    g: Join[int, int] = Join(lambda: (), 0.0)
    n = 16

    def offer_all(p: int) -> None:
        for k in range(50):
            g.offer(k, p, k * 100 + p)

    threads = [threading.Thread(target=offer_all, args=(p,)) for p in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(50):
        got, missing = wait(g, k, range(n), timeout=1.0)
        assert not missing
        assert got == {p: k * 100 + p for p in range(n)}


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


def test_pacer_schedule_is_absolute() -> None:
    clk = FakeClock()
    pacer = Pacer(x=2.0, dt=0.1, clock=clk, sleep=clk.sleep)  # 0.05 s of wall time per tick
    for k in range(5):
        lag = pacer.wait(k)
        assert lag == pytest.approx(0.0, abs=1e-12)
        assert clk.now == pytest.approx(100.0 + 0.05 * k)


def test_pacer_never_drifts_and_reports_lag() -> None:
    clk = FakeClock()
    pacer = Pacer(x=1.0, dt=0.1, clock=clk, sleep=clk.sleep)
    pacer.wait(0)
    clk.now += 0.33  # the work of tick 0 overran by more than three periods
    assert pacer.wait(1) == pytest.approx(0.23)  # tick 1 was due at +0.1: late, no sleep
    assert pacer.wait(3) == pytest.approx(0.03)  # still late for tick 3 (due at +0.3)
    assert pacer.wait(4) == pytest.approx(0.0, abs=1e-12)  # tick 4 due at +0.4: sleeps to it
    assert clk.now == pytest.approx(100.4)
    assert pacer.max_lag == pytest.approx(0.23)
    assert pacer.late_ticks == 1  # only lags over half a period count as late


def test_pacer_stop_returns_at_once() -> None:
    stop = threading.Event()
    pacer = Pacer(x=1.0, dt=3600.0, stop=stop)
    pacer.start(0)
    threading.Timer(0.05, stop.set).start()
    assert pacer.wait(1) == 0.0  # would have slept an hour


def test_pacer_rejects_bad_rate() -> None:
    with pytest.raises(ValueError):
        Pacer(x=0.0, dt=0.1)
    with pytest.raises(ValueError):
        Pacer(x=1.0, dt=-1.0)


def test_participants_callable_may_take_a_lock_whose_holder_pokes_the_gate() -> None:
    """The bus runs liveliness handlers under its own lock, and they poke the gate; the gate's
    participants callable reads the live set under that same lock. No deadlock either way round."""
    import threading

    gate: Join[str, int] = Join(lambda: (), 0.0)
    bus_lock = threading.Lock()
    inside = threading.Event()
    live = {"a", "b"}

    def participants() -> set[str]:
        inside.set()  # the gate is evaluating us now...
        with bus_lock:  # ...and we need the bus's lock, held by a handler that is about to poke
            return set(live)

    def handler() -> None:
        with bus_lock:
            inside.wait(10.0)
            live.discard("b")
            gate.poke()

    gate.offer(1, "a", 1)
    t = threading.Thread(target=handler, daemon=True)
    t.start()
    got, missing = wait(gate, 1, participants, timeout=5.0)
    t.join(timeout=10.0)
    assert not t.is_alive(), "the handler is stuck in poke(): lock-order deadlock"
    assert got == {"a": 1} and missing == set()
