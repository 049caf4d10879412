"""The lockstep participant (docs/INTERNALS.md "Lockstep") and the realtime pacer. No Zenoh here.

A node's shell feeds these, and its :class:`runtime.join.Join` (the messages of step k, by (k,
participant)), from its Zenoh handlers and its loop, and hands what they release to its pure core
(``WorldSim``, ``Coordinator``, ``agents.automaton.step``):

- :class:`Peers`: who takes part. Liveliness tokens by (id, incarnation): a participant is live while
  a token of the newest incarnation seen for it is; a message from an older incarnation is refused
  (``current``); a newer incarnation is reported as such (its state starts afresh).
- :class:`Ticks`: the world's Ticks as a follower sees them: the newest, and who was live at each k
  (``Join.step_after`` picks the step to take next, never skipping one in lockstep).
- :class:`Sequencer`: who acts. Items (an agent's observations) are acted on one at a time and in
  order; one whose inputs are all there is acted on by the thread that completed them (a Zenoh
  handler), otherwise by the node's loop.
- :class:`Pacer`: realtime, tick k is due at wall time t0 + k·dt/x, an absolute schedule that never
  drifts and reports lateness instead of skipping ticks.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Hashable, Iterable
from typing import Generic, TypeVar

PLAN_LAG = 2  # Observation k waits for Plan k−1 only while the newest plan is at least Plan k−2

T = TypeVar("T")
P = TypeVar("P", bound=Hashable)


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


class Peers(Generic[P]):
    """The participants of one role by id, from their liveliness tokens (thread-safe).

    ``update`` takes every token that appears or vanishes. A participant is live while a token of the
    newest incarnation seen for it is alive, so an older incarnation still holding a token (a killed
    process whose token has not timed out yet) does not count, and its messages are refused
    (``current``)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._alive: dict[P, set[int]] = {}
        self._newest: dict[P, int] = {}
        self._live: frozenset[P] = frozenset()

    def update(self, who: P, incarnation: int, alive: bool) -> bool:
        """A token of ``who`` appeared (``alive``) or vanished. True if it is an incarnation newer
        than any seen for ``who`` (the first one included): that participant starts afresh."""
        with self._lock:
            newer = alive and incarnation > self._newest.get(who, incarnation - 1)
            if alive:
                self._alive.setdefault(who, set()).add(incarnation)
                if newer:
                    self._newest[who] = incarnation
            elif who in self._alive:
                self._alive[who].discard(incarnation)
                if not self._alive[who]:
                    del self._alive[who]
            self._live = frozenset(p for p, incs in self._alive.items() if self._newest[p] in incs)
            return newer

    def live(self) -> frozenset[P]:
        return self._live

    def not_gone(self, expected: Iterable[P]) -> frozenset[P]:
        """``expected`` less those seen to go: the live ones, and those whose token has not been
        seen at all yet. Not seeing a token is not a death: under load a process's liveliness
        handler can run long after another process saw the token (the world ticks once *it* sees
        every one), and a lockstep step that left such a participant out would go on without its
        message and part from the run's one trajectory."""
        with self._lock:
            return frozenset(p for p in expected if p not in self._newest or p in self._live)

    def newest(self, who: P) -> int | None:
        """The newest incarnation seen for ``who`` (alive or not), or None."""
        with self._lock:
            return self._newest.get(who)

    def current(self, who: P, incarnation: int) -> bool:
        """Is a message from this incarnation of ``who`` to be taken (none newer seen)?"""
        with self._lock:
            newest = self._newest.get(who)
        return newest is None or incarnation >= newest


class Ticks:
    """The world's Ticks as a follower sees them: the newest k and who was live at each (thread-safe)."""

    def __init__(self, keep: int = 1024):
        self.keep = keep
        self._cv = threading.Condition()
        self._newest: int | None = None
        self._live_at: dict[int, frozenset[int]] = {}

    def offer(self, k: int, live: Iterable[int]) -> None:
        with self._cv:
            self._live_at[k] = frozenset(live)
            if len(self._live_at) > self.keep:
                for old in sorted(self._live_at)[:self.keep // 2]:
                    del self._live_at[old]
            if self._newest is None or k > self._newest:
                self._newest = k
                self._cv.notify_all()

    def live_at(self, k: int) -> frozenset[int] | None:
        """Who the world had live at tick k (None: that Tick did not come)."""
        with self._cv:
            return self._live_at.get(k)

    def wait_newer(self, after: int, timeout: float) -> int | None:
        """The newest k > ``after``, waiting up to ``timeout`` for one; None if there is none."""
        with self._cv:
            if self._newest is None or self._newest <= after:
                self._cv.wait(timeout)
            k = self._newest
        return k if k is not None and k > after else None


class Sequencer(Generic[T]):
    """Who acts: items (an agent's observations, by ``k_of``) acted on one at a time and in order.

    ``push`` (a Zenoh handler) acts on an item at once, on that thread, when nothing is being acted
    on, nothing older is queued and ``ready(k)`` holds; otherwise the item is queued. ``kick`` (the
    handler of an input an item waits for) acts on the oldest queued item if it is now ready. The
    node's loop ``take``s what is left (an item whose input did not come within its wait, every item
    when not ``direct()``) and calls ``done`` after acting. ``ready`` may take other locks: it is
    called without holding the sequencer's. A duplicate k (one of the last ``seen``) is dropped. An
    exception from ``act`` on a handler's thread is raised by the loop's next ``take``."""

    def __init__(self, k_of: Callable[[T], int], ready: Callable[[int], bool], act: Callable[[T], None],
                 direct: Callable[[], bool], seen: int = 16):
        self.k_of, self.ready, self.act, self.direct = k_of, ready, act, direct
        self._queue: collections.deque[T] = collections.deque()
        self._cv = threading.Condition()
        self._acting = False
        self._failure: BaseException | None = None
        self._seen: collections.deque[int] = collections.deque([-1], maxlen=seen)

    @property
    def newest(self) -> int:
        """The largest k pushed so far (−1: none)."""
        with self._cv:
            return max(self._seen)

    def push(self, item: T) -> bool:
        """An item arrived; False if it is a duplicate."""
        k = self.k_of(item)
        with self._cv:
            if k in self._seen:
                return False
            self._seen.append(k)
            self._queue.append(item)
            alone = not self._acting and len(self._queue) == 1 and self._failure is None
            if not (alone and self.direct()):  # older ones queued, or somebody acting: the loop's
                self._cv.notify_all()
                return True
        self.kick()  # acted on here if ready; if only its inputs are missing, by the handler bringing them
        return True

    def kick(self) -> None:
        """An input arrived: act here on the oldest queued item if it is now ready and nobody acts."""
        if not self.direct():
            return
        with self._cv:
            if self._acting or not self._queue or self._failure is not None:
                return
            k = self.k_of(self._queue[0])
        if not self.ready(k):
            return
        with self._cv:
            if self._acting or not self._queue or self.k_of(self._queue[0]) != k or self._failure is not None:
                return
            item = self._queue.popleft()
            self._acting = True
        self._act_here(item)

    def _act_here(self, item: T) -> None:
        try:
            self.act(item)
        except Exception as exc:
            self._failure = exc
        finally:
            with self._cv:
                self._acting = False
                # wake the loop only if it has work: a needless wake-up costs a context switch a tick
                if self._queue or self._failure is not None or not self.direct():
                    self._cv.notify_all()

    def take(self, timeout: float, newest: bool = False) -> tuple[T, list[T]] | None:
        """(The loop.) The oldest queued item and, with ``newest``, the newest instead with the older
        ones it skips; None if nothing came within ``timeout`` or somebody is acting. The caller
        acts, then calls :meth:`done`."""
        with self._cv:
            if self._failure is not None:
                raise RuntimeError("acting on an item failed") from self._failure
            if self._acting or not self._queue:
                self._cv.wait(timeout)
                return None
            item = self._queue.popleft()
            skipped: list[T] = []
            while newest and self._queue:
                skipped.append(item)
                item = self._queue.popleft()
            self._acting = True
            return item, skipped

    def done(self) -> None:
        with self._cv:
            self._acting = False
            self._cv.notify_all()

    def wake(self) -> None:
        """Let the loop decide now about a queued item (an input's source appeared or vanished)."""
        with self._cv:
            if self._queue:
                self._cv.notify_all()

    def idle(self, timeout: float) -> bool:
        """Wait until nothing is being acted on (teardown); False after ``timeout``."""
        with self._cv:
            return self._cv.wait_for(lambda: not self._acting, timeout=timeout)
