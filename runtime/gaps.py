"""Gap repair for the lockstep protocol, the pure part (no Zenoh here; runtime/repair.py wires it).

A barrier waiting for the messages of tick k (the world's for ``Command k``, the coordinator's for
``Report k``) notices a lost one as soon as it can and asks its sender for it, instead of sitting out
world.step_timeout; an agent asked for a message it could not send yet asks in turn for what it
misses (agents/node.py ``_chase``):

- :class:`RoundTrip` measures the round trip of those requests (smoothed mean and mean deviation,
  as TCP does, RFC 6298) and gives the retry deadline, a small multiple of it, clamped to
  [``lo``, ``hi``]. The time a sender held a request before it could answer (the message did not
  exist yet) is taken out of the sample: it is the sender's work, not the link's.
- :class:`GapRepair` decides, each time the barrier wakes up, whom to ask: at once, a participant
  whose later message already arrived or that other evidence shows sent its k-message (``sent``);
  the only participant still missing once the retry deadline has passed since the others' last
  message; every missing one once as long has passed with no arrival at all; each asked again after
  a deadline that doubles per attempt. It never decides what the barrier returns: the step timeout
  stays the barrier's last resort for a participant that is really gone.
- :class:`Outbox` is the sender's side: the last few messages it sent, by k, and the requests for a k
  not produced yet, held (a long poll) and answered the moment it is sent. A request therefore costs
  one round trip of latency however early it was made (its CPU is another matter: see PATIENCE).

Nothing here changes what is delivered: a fetched message goes through the same handler as a
published one, and the barrier keeps the first copy of each (k, sender), so a run with lost messages
merges exactly what a run without them does.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Hashable, Iterable
from typing import Generic, TypeVar

P = TypeVar("P", bound=Hashable)
Q = TypeVar("Q")

# How many retry deadlines (RoundTrip.rto) to wait, once every other participant of k is in, before
# asking the last one: asking at once would ask on most fault-free ticks, for a message only late
# (bench/bench_gaps.py --counts measures how often each asks).
PATIENCE = 1.0


class RoundTrip:
    """Round-trip estimate and the retry deadline derived from it (thread-safe).

    ``srtt`` starts at ``initial``; each sample s updates ``srtt ← srtt + (s − srtt)/8`` and
    ``rttvar ← rttvar + (|s − srtt| − rttvar)/4``. ``rto()`` = clamp(srtt + ``var`` · rttvar, lo, hi);
    ``retry(n)`` = rto · 2ⁿ, at most ``hi``. TCP takes ``var`` = 4, for a timer whose expiry costs a
    resend of data and a cut of its window; here an early request costs one round trip and nothing
    else (the sender holds it until it can answer), so the deadline sits about one round trip out.
    """

    def __init__(self, initial: float = 0.002, lo: float = 0.001, hi: float = 0.25, var: float = 1.0):
        if not 0 < lo <= hi:
            raise ValueError("RoundTrip needs 0 < lo <= hi")
        self.lo, self.hi, self.var = lo, hi, var
        self.srtt = float(initial)
        self.rttvar = float(initial) / 2
        self.samples = 0
        self._lock = threading.Lock()

    def observe(self, sample: float) -> None:
        """One measured round trip in seconds (negative or non-finite samples are ignored)."""
        if not sample >= 0 or sample == float("inf"):
            return
        with self._lock:
            if self.samples == 0:
                self.srtt, self.rttvar = sample, sample / 2
            else:
                self.rttvar += (abs(sample - self.srtt) - self.rttvar) / 4
                self.srtt += (sample - self.srtt) / 8
            self.samples += 1

    def rto(self) -> float:
        with self._lock:
            return min(self.hi, max(self.lo, self.srtt + self.var * self.rttvar))

    def retry(self, attempt: int) -> float:
        """Deadline of the ``attempt``-th retry (0 = the first request) after the previous one."""
        return min(self.hi, self.rto() * (2 ** max(0, attempt)))


class GapRepair(Generic[P]):
    """Whom to ask for a missing message of tick k, and when (one barrier, whose waiting thread
    alone calls it: not thread-safe).

    ``fetch(participant, k)`` is called when a request is due; it must not block (runtime/repair.py
    sends the request and returns; the answer is offered to the barrier like a published message).
    ``sent(k)``, if given, names participants known to have sent their k-message by other evidence
    (the coordinator: the world's Tick k+1 shows that every agent sent Command k, which goes out just
    before Report k): a missing one among them is asked for at once, as one whose later message came.
    """

    def __init__(self, timer: RoundTrip, fetch: Callable[[P, int], object],
                 clock: Callable[[], float] = time.monotonic, patience: float | None = None,
                 sent: Callable[[int], Iterable[P]] | None = None):
        self.timer = timer
        self.sent = sent  # sent(k): who is known to have sent its k-message (other evidence than ours)
        self.patience = PATIENCE if patience is None else patience
        self.fetch = fetch
        self.clock = clock
        self.requests = 0  # fetches made
        self.k: int | None = None
        self._since = 0.0  # start of the wait for k, or its latest arrival
        self._seen = 0  # how many of k's messages had arrived at the previous poll
        self._asked: dict[P, tuple[int, float]] = {}  # participant -> (attempts so far, due time of the next)

    def begin(self, k: int, since: float | None = None) -> None:
        """The wait for k starts (``since``: when its input arrived, default now)."""
        self.k = k
        self._since = self.clock() if since is None else since
        self._seen = 0
        self._asked = {}

    def poll(self, k: int, want: Iterable[P], got: Iterable[P], ahead: Iterable[P] = ()) -> float | None:
        """Ask whom it is time to ask; return seconds until the next poll is due (None: no one missing).

        ``want``: the participants of k now; ``got``: who delivered k; ``ahead``: who delivered a
        later k (so its k-message is lost, not late)."""
        now = self.clock()
        if k != self.k:
            self.begin(k, now)
        got_set = set(got)
        missing = set(want) - got_set
        if len(got_set) > self._seen:  # an arrival since the previous poll: the quiet period restarts
            self._seen = len(got_set)
            self._since = now
        if not missing:
            return None
        rto = self.timer.rto()
        quiet = self.patience * rto if len(missing) == 1 else max(1.0, self.patience) * rto  # (one: the others are in)
        ahead_set = set(ahead) | (set(self.sent(k)) if self.sent is not None else set())
        wake = float("inf")
        for p in sorted(missing, key=repr):
            attempts, due = self._asked.get(p, (0, self._since + quiet))
            if p in ahead_set and attempts == 0:
                due = now
            if now >= due:
                self.fetch(p, k)
                self.requests += 1
                attempts += 1
                due = now + self.timer.retry(attempts)
                self._asked[p] = (attempts, due)
            wake = min(wake, due)
        return max(0.0, wake - now)


class Outbox(Generic[Q]):
    """The sender's last ``keep`` messages by k, and requests held until their k is sent (thread-safe).

    A request is an opaque handle (runtime/repair.py: a Zenoh query). ``ask`` answers at once from what
    was sent, or holds the request if k is newer than anything sent (it will be answered by ``sent``),
    or says the message is gone (k older than what is kept, or never sent and superseded). At most
    ``max_held`` requests are held; beyond that the oldest is let go unanswered.
    """

    HELD = object()  # ask(): the request is held

    def __init__(self, keep: int = 8, max_held: int = 64):
        self.keep = keep
        self.max_held = max_held
        self._sent: dict[int, bytes] = {}
        self._newest = -(2**63)
        self._held: list[tuple[int, Q, float]] = []  # (k, request, time it was held)
        self._lock = threading.Lock()

    @property
    def newest(self) -> int | None:
        with self._lock:
            return None if self._newest == -(2**63) else self._newest

    def get(self, k: int) -> bytes | None:
        """Message k as sent, if it is kept."""
        with self._lock:
            return self._sent.get(k)

    def ask(self, k: int, request: Q, now: float) -> bytes | None | object:
        """The payload of message k, or :attr:`HELD`, or None (gone: answer with nothing)."""
        with self._lock:
            hit = self._sent.get(k)
            if hit is not None:
                return hit
            if k <= self._newest:
                return None
            self._held.append((k, request, now))
            return self.HELD

    def overflow(self) -> list[Q]:
        """Held requests beyond ``max_held`` (the oldest), taken out: let them go unanswered."""
        with self._lock:
            extra = len(self._held) - self.max_held
            if extra <= 0:
                return []
            out, self._held = self._held[:extra], self._held[extra:]
        return [q for _, q, _ in out]

    def sent(self, k: int, payload: bytes, now: float) -> tuple[list[tuple[Q, float]], list[Q]]:
        """Record message k. Returns (requests to answer with it, with how long each was held;
        requests for an older k that will never be sent: let them go)."""
        with self._lock:
            self._sent[k] = payload
            if k > self._newest:
                self._newest = k
            while len(self._sent) > self.keep:
                del self._sent[min(self._sent)]
            answer = [(q, now - t) for j, q, t in self._held if j == k]
            gone = [q for j, q, _ in self._held if j < k]  # (held: never sent, and now superseded)
            self._held = [(j, q, t) for j, q, t in self._held if j > k]
        return answer, gone

    def close(self) -> list[Q]:
        """Every held request, taken out (shutdown)."""
        with self._lock:
            out, self._held = self._held, []
        return [q for _, q, _ in out]

    def held(self) -> int:
        with self._lock:
            return len(self._held)
