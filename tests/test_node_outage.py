"""Node.through_outage (runtime/node.py): every participant vanished at once is waited through while
our own token is gone, then for a short while; a fleet really gone is not waited for forever."""

from __future__ import annotations

import threading
import time

from hysense.runtime.bus import Peer
from hysense.runtime.node import Node

ME = Peer("coordinator", "0", 1)
AGENTS = [Peer("agent", str(i), 1) for i in range(3)]


class Script:
    """A bus whose live peers follow a script of (seconds from start, peers)."""

    def __init__(self, steps: list[tuple[float, list[Peer]]]):
        self.t0 = time.monotonic()
        self.steps = steps

    def live(self) -> list[Peer]:
        now = time.monotonic() - self.t0
        peers: list[Peer] = []
        for at, who in self.steps:
            if now >= at:
                peers = who
        return sorted(peers)


def node(bus: Script, resume: float) -> Node:
    n = object.__new__(Node)  # no process, no bus of its own: only what through_outage reads
    n.role, n.node_id, n.incarnation = ME.role, ME.id, ME.incarnation
    n.stop_event = threading.Event()
    n.bus = bus  # type: ignore[assignment]
    n.RESUME_WAIT = resume  # type: ignore[misc]
    return n


def all_agents(peers: list[Peer]) -> bool:
    return set(AGENTS) <= set(peers)


def test_an_outage_is_waited_through_however_long_our_own_token_is_gone() -> None:
    # our token is gone for 0.6 s (three times the resume wait), the agents come back 0.1 s after it
    bus = Script([(0.0, []), (0.6, [ME]), (0.7, [ME, *AGENTS])])
    t0 = time.monotonic()
    assert node(bus, resume=0.2).through_outage(all_agents)
    assert time.monotonic() - t0 >= 0.7


def test_our_own_token_vanishing_late_restarts_the_wait() -> None:
    # our token's vanishing is seen after the others' (0.1 s into the wait), it is back at 0.5 s and
    # the agents at 0.6 s: a wait that ended 0.2 s after it began would have given them up
    bus = Script([(0.0, [ME]), (0.1, []), (0.5, [ME]), (0.6, [ME, *AGENTS])])
    assert node(bus, resume=0.2).through_outage(all_agents)


def test_a_fleet_really_gone_is_given_up_after_the_resume_wait() -> None:
    bus = Script([(0.0, [ME])])
    t0 = time.monotonic()
    assert not node(bus, resume=0.2).through_outage(all_agents)
    assert 0.2 <= time.monotonic() - t0 < 5.0
    stopped = node(Script([(0.0, [])]), resume=0.2)
    stopped.stop_event.set()
    assert not stopped.through_outage(all_agents)  # stopping ends the wait, our token gone or not
