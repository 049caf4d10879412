"""Barrier helpers for the lockstep protocol (DESIGN §3) and the realtime pacer. No Zenoh here.

:class:`Gate` collects messages keyed by (k, participant), e.g. ``Command k`` from agent 2, from
Zenoh handlers (``gate.offer(k, who, msg)`` is quick and thread-safe), and the node's loop calls
``gate.wait(k, participants, timeout)`` to get what arrived for k and who is still missing.
``participants`` may be a callable returning the current live set: it is re-evaluated whenever the
gate is poked (``gate.poke()``, e.g. from a ``bus.watch_alive`` handler), so a participant that dies
during the wait stops being waited for at once.

:class:`Pacer` is the realtime clock: tick k is due at wall time t0 + k·dt/x. It never drifts (the
schedule is absolute, not a chain of sleeps) and reports how late a tick is instead of catching up
by skipping.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable, Iterable
from typing import Generic, TypeVar

from runtime.gaps import GapRepair

T = TypeVar("T")
P = TypeVar("P", bound=Hashable)

Participants = Iterable[P] | Callable[[], Iterable[P]]


class Gate(Generic[P, T]):
    """Messages by (k, participant) with a condition variable.

    - The first message for a given (k, participant) is kept; later duplicates are ignored (a duplicated
      or re-sent message changes nothing).
    - Messages for future k are kept until their k is waited for.
    - ``wait(k, ...)`` and ``release(k)`` drop everything older than k, and later offers for k' < k are
      refused (a straggler after its barrier timed out cannot leak into a later step). ``keep`` bounds how
      many distinct future k are held (the furthest ones are dropped first when exceeded).
    """

    def __init__(self, keep: int = 64):
        self.keep = keep
        self._by_k: dict[int, dict[P, T]] = {}
        self._floor = -(2**63)
        self._cv = threading.Condition()
        self._closed = False
        self._gen = 0  # bumped by every offer and poke: a waiter re-evaluates when it changes
        self.refused_old = 0  # offers for a k older than the floor
        self.duplicates = 0

    def offer(self, k: int, participant: P, msg: T) -> bool:
        """Record ``msg`` as participant's message for k. False if k is already gone or it is a duplicate."""
        with self._cv:
            if k < self._floor:
                self.refused_old += 1
                return False
            slot = self._by_k.get(k)
            if slot is None:
                if len(self._by_k) >= self.keep:
                    furthest = max(self._by_k)
                    if k > furthest:
                        return False
                    del self._by_k[furthest]
                slot = self._by_k[k] = {}
            if participant in slot:
                self.duplicates += 1
                return False
            slot[participant] = msg
            self._gen += 1
            self._cv.notify_all()
            return True

    def poke(self) -> None:
        """Wake waiters so that they re-evaluate a callable ``participants`` (liveness changed)."""
        with self._cv:
            self._gen += 1
            self._cv.notify_all()

    def close(self) -> None:
        """Wake every waiter for good (shutdown): waits return at once with what they have."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()

    def release(self, k: int) -> None:
        """Forget everything before k and refuse later offers for it."""
        with self._cv:
            self._release(k)

    def _release(self, k: int) -> None:
        if k > self._floor:
            self._floor = k
            for old in [j for j in self._by_k if j < k]:
                del self._by_k[old]

    def earliest(self) -> int | None:
        """The smallest k that holds any message, or None."""
        with self._cv:
            return min(self._by_k) if self._by_k else None

    def peek(self, k: int) -> dict[P, T]:
        """What arrived for k so far (a copy)."""
        with self._cv:
            return dict(self._by_k.get(k, {}))

    def wait(self, k: int, participants: Participants, timeout: float,
             stop: threading.Event | None = None, repair: GapRepair[P] | None = None
             ) -> tuple[dict[P, T], set[P]]:
        """Wait until every participant has delivered k, or ``timeout`` seconds pass.

        Returns (got, missing): ``got`` maps each participant of the *current* set that delivered to
        its message, ``missing`` is who did not. Messages from non-participants are left out of
        ``got``. Older k are dropped. Returns early when ``stop`` is set or the gate is closed.
        With ``repair`` (runtime/gaps.py), it is polled whenever something changes and when it asks
        to be: it requests the missing messages from their senders, whose answers are offered here
        like the published ones; ``timeout`` stays the last resort.
        """
        current: Callable[[], Iterable[P]] = participants if callable(participants) else (
            lambda ps=frozenset(participants): ps)
        deadline = time.monotonic() + timeout
        with self._cv:
            self._release(k)
        while True:
            with self._cv:
                gen = self._gen
            # evaluated without holding the gate's lock: the callable may take other locks (the bus's
            # liveliness lock, whose handlers poke this gate), and holding ours would invert the order
            want = set(current())
            with self._cv:
                slot = self._by_k.get(k, {})
                missing = want - slot.keys()
                if not missing or self._closed or (stop is not None and stop.is_set()) \
                        or deadline - time.monotonic() <= 0:
                    return {p: slot[p] for p in want if p in slot}, missing
                have = set(slot)
                ahead = {p for p in missing if any(p in s for j, s in self._by_k.items() if j > k)} \
                    if repair is not None else set()
            # (outside the lock too: a request's answer may come back on another thread at once)
            nap = repair.poll(k, want, have, ahead) if repair is not None else None
            wake = deadline if nap is None else min(deadline, time.monotonic() + nap)
            with self._cv:
                # sleep until an offer or a poke changes something (or the deadline); with a stop
                # event, wake now and then to look at it (an Event cannot notify us)
                while self._gen == gen and not self._closed:
                    left = wake - time.monotonic()
                    if left <= 0 or (stop is not None and stop.is_set()):
                        break
                    self._cv.wait(left if stop is None else min(left, 0.05))


class Pacer:
    """Realtime pacing: tick k happens at wall time t0 + k·dt/x (``x`` = speed-up over real time).

    ``wait(k)`` sleeps until tick k is due and returns the lag in seconds: how long after the due
    time it returned (the sleep's overshoot when on time; a caller already late does not sleep).
    The schedule never drifts: lateness at one tick does not shift later ticks. ``t0`` is taken at
    the first ``wait`` (or ``start``).
    """

    def __init__(self, x: float, dt: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], object] | None = None, stop: threading.Event | None = None):
        if not x > 0 or not dt > 0:
            raise ValueError("Pacer needs x > 0 and dt > 0")
        self.x = x
        self.dt = dt
        self.period = dt / x
        self.clock = clock
        self._stop = stop
        self._sleep = sleep if sleep is not None else (stop.wait if stop is not None else time.sleep)
        self.t0: float | None = None
        self.k0 = 0
        self.max_lag = 0.0
        self.late_ticks = 0

    def start(self, k0: int = 0, t0: float | None = None) -> None:
        """Tick ``k0`` is due at ``t0`` (default: now)."""
        self.k0 = k0
        self.t0 = self.clock() if t0 is None else t0

    def due(self, k: int) -> float:
        if self.t0 is None:
            self.start(k)
        assert self.t0 is not None
        return self.t0 + (k - self.k0) * self.period

    def wait(self, k: int) -> float:
        """Sleep until tick k is due; return the lag (seconds late, 0 if on time)."""
        due = self.due(k)
        while True:
            if self._stop is not None and self._stop.is_set():
                return 0.0
            now = self.clock()
            left = due - now
            if left <= 0:
                lag = -left
                if lag > 0.5 * self.period:
                    self.late_ticks += 1
                self.max_lag = max(self.max_lag, lag)
                return lag
            self._sleep(left)
