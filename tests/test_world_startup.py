"""The world's start-up wait (WorldNode._wait_everyone): world.startup_timeout counts from the latest
process that appeared, so a fleet that starts slowly but steadily is waited for, and one that stalls
is not waited for forever. A stand-in bus (its live set and wait_live as runtime/bus.py has them)."""

from __future__ import annotations

import threading
import time
from types import SimpleNamespace

from hysense.runtime.bus import Peer
from hysense.world.node import WorldNode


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


def _world(n: int, bus: FakeBus) -> SimpleNamespace:
    w = SimpleNamespace(n=n, bus=bus, stopping=False, stop_event=threading.Event())
    w._everyone_here = lambda peers: WorldNode._everyone_here(w, peers)  # type: ignore[arg-type]
    return w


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
    assert WorldNode._wait_everyone(_world(5, bus), 0.4) is True  # type: ignore[arg-type]
    assert time.monotonic() - t0 >= 0.6
    t.join()


def test_a_fleet_that_stops_arriving_is_not_waited_for_longer_than_the_timeout_after_the_last() -> None:
    bus = FakeBus()
    t = _arrive(bus, [Peer("coordinator", "0", 1), Peer("agent", "0", 1)], gap=0.05)
    t0 = time.monotonic()
    assert WorldNode._wait_everyone(_world(3, bus), 0.3) is False  # type: ignore[arg-type]
    took = time.monotonic() - t0
    assert 0.35 <= took < 2.0, took  # the last one came at 0.1 s; then 0.3 s of nothing
    t.join()
