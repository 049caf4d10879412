"""What the bus tests share: a bus on a test's router, an Inbox that collects what a handler gets, and a
wait until a publisher sees a matching subscriber."""

from __future__ import annotations

import threading

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.messages import Command
from tests.helpers import wait_until


def open_bus(run: str, ep: str, role: str = "agent", node_id: str = "0", inc: int = 1, **kw: object) -> Bus:
    return Bus(BusConfig(run, connect=[ep], **kw), role, node_id, inc)  # type: ignore[arg-type]


class Inbox:
    """Collects (key, msg) from a handler; wait(n) blocks (bounded) until n have arrived."""

    def __init__(self) -> None:
        self.items: list[tuple[str, object]] = []
        self._cv = threading.Condition()

    def __call__(self, key: str, msg: object) -> None:
        with self._cv:
            self.items.append((key, msg))
            self._cv.notify_all()

    def wait(self, n: int, timeout: float = 5.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: len(self.items) >= n, timeout)


def delivers(a: Bus, b: Bus, run: str) -> bool:
    """Does a Command that ``a`` puts on robot 0's key reach a subscriber on ``b``?"""
    inbox = Inbox()
    b.subscribe(keys.cmd(run, 0), Command, inbox)
    assert subscribed(a, keys.cmd(run, 0))
    a.put(keys.cmd(run, 0), Command(1, 0, 1, 0.0, 0.0))
    return inbox.wait(1)


def subscribed(pub_bus: Bus, key: str) -> bool:
    """Wait until a publisher on ``key`` sees a matching subscriber (no sleep-and-hope)."""
    pub = pub_bus.session.declare_publisher(key)
    try:
        return wait_until(lambda: pub.matching_status.matching, timeout=5.0)
    finally:
        pub.undeclare()
