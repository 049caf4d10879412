"""The lockstep participant (docs/INTERNALS.md "Lockstep") and the realtime pacer. No Zenoh here.

A node's shell feeds these from its Zenoh handlers and its loop, and hands what they release to its
pure core (``WorldSim``, ``Coordinator``, ``agents.automaton.step``):

- :class:`Peers`: who takes part. Liveliness tokens by (id, incarnation): a participant is live while
  a token of the newest incarnation seen for it is; a message from an older incarnation is refused
  (``current``); a newer incarnation is reported as such (its state starts afresh).
- :class:`Barrier`: the messages of step k, by (k, participant) (Command k at the world, Report k at
  the coordinator, Plan k−1 at an agent), from every participant live now and live at k (a late
  joiner, which did not take part in k, owes nothing for it), with gap repair (runtime/gaps.py)
  asking a sender for a lost message, and the step timeout as the last resort.
- :class:`Ticks`: the world's Ticks as a follower sees them: the newest, and who was live at each k
  (``Barrier.step_after`` picks the step to take next, never skipping one in lockstep).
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

from runtime.gaps import GapRepair

T = TypeVar("T")
P = TypeVar("P", bound=Hashable)

Among = Iterable[P] | Callable[[], Iterable[P] | None] | None


class Barrier(Generic[P, T]):
    """Step k's messages (k, participant) from its participants: those ``live()`` now and, given
    ``at``, live at k (thread-safe; ``offer`` and ``poke`` from Zenoh handlers, ``wait`` from the
    stepping thread).

    - The first message for a given (k, participant) is kept; later duplicates are ignored (a duplicated
      or re-sent message changes nothing).
    - Messages for future k are kept until their k is waited for.
    - ``wait(k)`` and ``release(k)`` drop everything older than k, and later offers for k' < k are
      refused (a straggler after its barrier timed out cannot leak into a later step). ``keep`` bounds how
      many distinct future k are held (the furthest ones are dropped first when exceeded).
    - ``live`` and ``at`` (a callable, or who was live at k; None from it: not known) are re-evaluated
      whenever the barrier is poked (``poke()``, e.g. from a liveliness handler), so a participant that
      dies during the wait stops being waited for at once.
    - With ``repair`` (runtime/gaps.py) a lost message is asked of its sender; ``timeout`` is the last
      resort for a participant that never answers (counted in ``timeouts``).
    """

    def __init__(self, live: Callable[[], Iterable[P]], timeout: float, stop: threading.Event | None = None,
                 repair: GapRepair[P] | None = None, keep: int = 64):
        self.live = live
        self.timeout = timeout
        self.stop = stop
        self.repair = repair
        self.keep = keep
        self.timeouts = 0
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
        """Wake waiters so that they re-evaluate who takes part (liveness changed)."""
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

    def owed(self, at: Among[P] = None) -> set[P]:
        """Who owes a message: live now, and live at the step if ``at`` says who was."""
        live = set(self.live())
        among = at() if callable(at) else at
        return live if among is None else live & set(among)

    def complete(self, k: int, at: Among[P] = None) -> bool:
        """Has every participant owed delivered k (nothing is waited for or released)?"""
        return self.owed(at) <= self.peek(k).keys()

    def wait(self, k: int, at: Among[P] = None) -> tuple[dict[P, T], set[P]]:
        """Wait until every participant owed (:meth:`owed`) has delivered k, or ``timeout`` passes.

        Returns (got, missing): ``got`` maps each participant of the *current* set that delivered to
        its message, ``missing`` is who did not. Messages from non-participants are left out of
        ``got``. Older k are dropped. Returns early when ``stop`` is set or the barrier is closed.
        With ``repair``, it is polled whenever something changes and when it asks to be: it
        requests the missing messages from their senders, whose answers are offered here like the
        published ones.
        """
        stop, repair = self.stop, self.repair
        deadline = time.monotonic() + self.timeout
        with self._cv:
            self._release(k)
        while True:
            with self._cv:
                gen = self._gen
            # evaluated without holding our lock: the callables may take other locks (the bus's
            # liveliness lock, whose handlers poke this barrier), and holding ours would invert the order
            want = self.owed(at)
            with self._cv:
                slot = self._by_k.get(k, {})
                missing = want - slot.keys()
                stopped = self._closed or (stop is not None and stop.is_set())
                if not missing or stopped or deadline - time.monotonic() <= 0:
                    if missing and not stopped:
                        self.timeouts += 1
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

    def step_after(self, last: int, newest: int) -> int:
        """The step to take after ``last`` (−1: none yet) when the world is at ``newest`` (> last):
        the next one, never skipping a step whose messages others wait on; the first is the earliest
        k held (a restarted follower starts where its participants are)."""
        if last >= 0:
            return last + 1
        first = self.earliest()
        return first if first is not None and first < newest else newest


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
