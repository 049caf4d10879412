"""Joins: how a shell's inputs of one step are put together, declared once (no Zenoh here).

A :class:`Join` holds the messages of a role's senders by (k, participant) and releases them by one
of two policies, in the spirit of ROS 2 ``message_filters`` (which declares "exact time" and "latest"
joins instead of hand-writing them per node):

- ``exact`` (lockstep): :meth:`Join.wait` ``(k)`` returns step k's message of every participant owed
  one: live now (``live()``) and, given ``at``, live at k (a late joiner, which did not take part in
  k, owes nothing for it). A lost message is asked of its sender (gap repair, runtime/gaps.py) and
  the step timeout is the last resort. Who acts on a complete step is the caller's (or a
  :class:`runtime.lockstep.Sequencer`'s) business; :meth:`Join.complete` says whether it is.
- ``latest`` (realtime): :meth:`Join.latest` returns each participant's newest message, whatever its
  k; nobody waits.

Either way each message is held once: :meth:`Join.drain` hands every message not drained yet to a
consumer that must see all of them (the coordinator merges every report, late or not), in (k,
participant) order, and keeps only the fact that it came, which is what a later ``wait`` counts.

The shells declare theirs: the world joins ``Command k`` of its agents (exact; realtime: latest),
the coordinator ``Report k`` of its agents (exact, drained into the core; realtime: drained), an
agent ``Plan k−1`` of its coordinator (exact; realtime: latest), the plan carrying the known map
and the coverage grid it was made with, so one message is the whole input.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable, Hashable, Iterable
from typing import Generic, Literal, TypeVar

from hysense.runtime.gaps import GapRepair

T = TypeVar("T")
P = TypeVar("P", bound=Hashable)

Among = Iterable[P] | Callable[[], Iterable[P] | None] | None
Policy = Literal["exact", "latest"]


class _Taken(enum.Enum):
    TAKEN = "taken"


_TAKEN = _Taken.TAKEN  # a drained message's place: it came (a wait counts it), its payload is gone


class Join(Generic[P, T]):
    """Step k's messages (k, participant) from its participants (thread-safe; ``offer`` and ``poke``
    from Zenoh handlers, ``wait``, ``drain`` and ``latest`` from the stepping thread).

    - ``held``: every message is kept once, in one place, until :meth:`drain` hands it out; a wait
      sees only that it came (``got`` maps it to None).
    - The first message for a given (k, participant) is kept; a later one replaces it only if
      ``supersedes(old, new)`` says so (a new incarnation's), other duplicates are ignored (a
      duplicated or re-sent message changes nothing).
    - Messages for future k are kept until their k is waited for.
    - ``wait(k)`` and ``release(k)`` drop every *drained* message older than k, and later offers for
      k' < k are refused for waits (a straggler after its step timed out cannot leak into a later
      step); a ``held`` join still keeps them for :meth:`drain` (nothing is lost). ``keep`` bounds
      how many distinct future k are held (the furthest ones are dropped first when exceeded).
    - ``live`` and ``at`` (a callable, or who was live at k; None from it: not known) are re-evaluated
      whenever the join is poked (``poke()``, e.g. from a liveliness handler), so a participant that
      dies during the wait stops being waited for at once.
    - With ``repair`` (runtime/gaps.py) a lost message is asked of its sender; ``timeout`` is the last
      resort for a participant that never answers (counted in ``timeouts``).
    """

    def __init__(self, live: Callable[[], Iterable[P]], timeout: float, stop: threading.Event | None = None,
                 repair: GapRepair[P] | None = None, keep: int = 64, policy: Policy = "exact",
                 held: bool = False, supersedes: Callable[[T, T], bool] | None = None):
        if policy not in ("exact", "latest"):
            raise ValueError(f"Join policy {policy!r}: expected 'exact' or 'latest'")
        self.live = live
        self.timeout = timeout
        self.stop = stop
        self.repair = repair
        self.keep = keep
        self.policy: Policy = policy
        self.held = held
        self.supersedes = supersedes
        self.timeouts = 0
        self._by_k: dict[int, dict[P, T | _Taken]] = {}
        self._undrained: dict[tuple[int, P], T] = {}  # what drain() has not handed out yet
        self._latest: dict[P, tuple[int, T]] = {}  # each participant's newest message (by k)
        self._floor = -(2**63)
        self._cv = threading.Condition()
        self._closed = False
        self._gen = 0  # bumped by every offer and poke: a waiter re-evaluates when it changes
        self.refused_old = 0  # offers for a k older than the floor
        self.duplicates = 0

    def offer(self, k: int, participant: P, msg: T) -> bool:
        """Record ``msg`` as participant's message for k. False if it is a duplicate, or k is already
        gone (a ``held`` join still keeps it to drain: then True)."""
        with self._cv:
            newest = self._latest.get(participant)
            if newest is None or k >= newest[0]:
                self._latest[participant] = (k, msg)
            if self.policy == "latest" or k < self._floor:
                if k < self._floor:
                    self.refused_old += 1
                return self._hold(k, participant, msg)
            slot = self._by_k.get(k)
            if slot is None:
                if len(self._by_k) >= self.keep:
                    furthest = max(self._by_k)
                    if k > furthest:
                        return self._hold(k, participant, msg)
                    del self._by_k[furthest]
                slot = self._by_k[k] = {}
            if participant in slot:
                old = slot[participant]
                if old is _TAKEN:
                    old = self._undrained.get((k, participant), _TAKEN)
                if old is _TAKEN or self.supersedes is None or not self.supersedes(old, msg):
                    self.duplicates += 1
                    return False
            slot[participant] = msg if not self.held else _TAKEN
            if self.held:
                self._undrained[(k, participant)] = msg
            self._gen += 1
            self._cv.notify_all()
            return True

    def _hold(self, k: int, participant: P, msg: T) -> bool:
        """(Lock held.) Keep a message that no wait counts, for :meth:`drain` (``held`` joins only)."""
        if not self.held:
            return False
        old = self._undrained.get((k, participant))
        if old is not None and (self.supersedes is None or not self.supersedes(old, msg)):
            self.duplicates += 1
            return False
        self._undrained[(k, participant)] = msg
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
        """Forget the steps before k and refuse later offers for them (a ``held`` join keeps them to drain)."""
        with self._cv:
            self._release(k)

    def _release(self, k: int) -> None:
        if k > self._floor:
            self._floor = k
            for old in [j for j in self._by_k if j < k]:
                del self._by_k[old]

    def drain(self, upto: int | None = None) -> list[T]:
        """(``held``.) Every message not drained yet (with ``upto``: of k ≤ upto; the later ones stay),
        in (k, participant) order (not in order of arrival, which depends on timing), each handed out
        once; a ``wait`` still counts them."""
        with self._cv:
            if upto is None:
                items, self._undrained = self._undrained, {}
            else:
                items = {key: m for key, m in self._undrained.items() if key[0] <= upto}
                for key in items:
                    del self._undrained[key]
        return [items[key] for key in sorted(items, key=_order)]

    def latest(self) -> dict[P, T]:
        """Each participant's newest message (the largest k offered), whatever was released."""
        with self._cv:
            return {p: m for p, (_, m) in self._latest.items()}

    def forget(self, participant: P) -> None:
        """Drop ``participant``'s newest message from :meth:`latest` (a new incarnation starts afresh)."""
        with self._cv:
            self._latest.pop(participant, None)

    def earliest(self) -> int | None:
        """The smallest k that holds any message, or None."""
        with self._cv:
            return min(self._by_k) if self._by_k else None

    def peek(self, k: int) -> dict[P, T | None]:
        """Who delivered k so far, and what (a drained message reads as None: it came and was taken)."""
        with self._cv:
            return {p: (None if m is _TAKEN else m) for p, m in self._by_k.get(k, {}).items()}

    def owed(self, at: Among[P] = None) -> set[P]:
        """Who owes a message: live now, and live at the step if ``at`` says who was."""
        live = set(self.live())
        among = at() if callable(at) else at
        return live if among is None else live & set(among)

    def complete(self, k: int, at: Among[P] = None) -> bool:
        """Has every participant owed delivered k (nothing is waited for or released)?"""
        return self.owed(at) <= self.peek(k).keys()

    def wait(self, k: int, at: Among[P] = None) -> tuple[dict[P, T | None], set[P]]:
        """(``exact``.) Wait until every participant owed (:meth:`owed`) has delivered k, or ``timeout``
        passes.

        Returns (got, missing): ``got`` maps each participant of the *current* set that delivered to
        its message (None if it was drained), ``missing`` is who did not. Messages from
        non-participants are left out of ``got``. Older k are dropped. Returns early when ``stop`` is
        set or the join is closed. With ``repair``, it is polled whenever something changes and when
        it asks to be: it requests the missing messages from their senders, whose answers are
        offered here like the published ones.
        """
        stop, repair = self.stop, self.repair
        deadline = time.monotonic() + self.timeout
        with self._cv:
            self._release(k)
        while True:
            with self._cv:
                gen = self._gen
            # evaluated without holding our lock: the callables may take other locks (the bus's
            # liveliness lock, whose handlers poke this join), and holding ours would invert the order
            want = self.owed(at)
            with self._cv:
                slot = self._by_k.get(k, {})
                missing = want - slot.keys()
                stopped = self._closed or (stop is not None and stop.is_set())
                if not missing or stopped or deadline - time.monotonic() <= 0:
                    if missing and not stopped:
                        self.timeouts += 1
                    got = {p: slot[p] for p in want if p in slot}
                    return {p: (None if m is _TAKEN else m) for p, m in got.items()}, missing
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

    def step_after(self, last: int, newest: int, lag: int | None = None) -> int:
        """The step to take after ``last`` (−1: none yet) when the world is at ``newest`` (> last):
        the next one, never skipping a step whose messages others wait on; the first is the earliest
        k held (a restarted follower starts where its participants are). With ``lag``: the others
        wait on this follower only while it is at most ``lag`` steps behind the newest, so one further
        behind (after a long outage) goes to the newest at once, instead of trailing for good."""
        if last >= 0:
            return newest if lag is not None and newest - last > lag else last + 1
        first = self.earliest()
        return first if first is not None and first < newest else newest


def _order(key: tuple[int, object]) -> tuple[int, str, object]:
    """(k, participant) in a total order (participants of one join are of one type; str for a mix)."""
    k, p = key
    return (k, type(p).__name__, p)
