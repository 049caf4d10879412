"""The world's start-up wait (world.fleet.wait_everyone): world.startup_timeout counts from the latest
process that appeared, so a fleet that starts slowly but steadily is waited for, and one that stalls
is not waited for forever. A stand-in bus (its live set and wait_live as runtime/bus.py has them)."""

from __future__ import annotations

import threading
import time

from hysense.runtime.bus import Peer
from hysense.world.fleet import everyone_here, wait_everyone


class FakeBus:
    def __init__(self) -> None:
        self._live: list[Peer] = []
        self._cv = threading.Condition()

    def add(self, peer: Peer) -> None:
        with self._cv:
            self._live.append(peer)
            self._cv.notify_all()

    def live(self) -> list[Peer]:
        with self._cv:
            return sorted(self._live)

    def wait_live(self, predicate, timeout: float, stop=None) -> bool:  # type: ignore[no-untyped-def]
        deadline = time.monotonic() + timeout
        with self._cv:
            while not predicate(sorted(self._live)):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.02))
            return True


def _arrive(bus: FakeBus, peers: list[Peer], gap: float) -> threading.Thread:
    def go() -> None:
        for p in peers:
            time.sleep(gap)
            bus.add(p)
    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_a_fleet_arriving_steadily_is_waited_for_beyond_the_timeout() -> None:
    bus = FakeBus()
    peers = [Peer("coordinator", "0", 1)] + [Peer("agent", str(i), 1) for i in range(5)]
    t0 = time.monotonic()
    t = _arrive(bus, peers, gap=0.12)  # 0.72 s in all, each one within 0.4 s of the one before
    assert wait_everyone(bus, 5, 0.4, threading.Event()) is True
    assert time.monotonic() - t0 >= 0.6
    t.join()


def test_a_fleet_that_stops_arriving_is_not_waited_for_longer_than_the_timeout_after_the_last() -> None:
    bus = FakeBus()
    t = _arrive(bus, [Peer("coordinator", "0", 1), Peer("agent", "0", 1)], gap=0.05)
    t0 = time.monotonic()
    assert wait_everyone(bus, 3, 0.3, threading.Event()) is False
    took = time.monotonic() - t0
    assert 0.35 <= took < 2.0, took  # the last one came at 0.1 s; then 0.3 s of nothing
    t.join()


def test_everyone_is_the_coordinator_and_an_agent_of_each_robot() -> None:
    agents = [Peer("agent", str(i), 1) for i in range(3)]
    assert everyone_here([Peer("coordinator", "0", 1), *agents], 3)
    assert not everyone_here(agents, 3)  # no coordinator
    assert not everyone_here([Peer("coordinator", "0", 1), *agents[:2]], 3)  # robot 2's agent missing
    assert everyone_here([Peer("coordinator", "0", 1), *agents, Peer("agent", "7", 1)], 3)  # (one more is fine)


def test_a_stop_ends_the_wait() -> None:
    stop = threading.Event()
    stop.set()
    assert wait_everyone(FakeBus(), 3, 30.0, stop) is False
