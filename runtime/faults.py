"""Bus-layer fault injection: drop, delay and duplicate messages on the publishing side.

A node started with ``--fault SPEC`` (repeatable) passes the specs to its bus. The bus kinds are

- ``drop:KEYPATTERN:P``       each message on a matching key is dropped with probability P;
- ``delay:KEYPATTERN:MS``     each message is sent MS milliseconds late (a timer thread: the publishing
                              thread is never blocked, and other keys are not held up);
- ``duplicate:KEYPATTERN:P``  each message is sent a second time with probability P.

KEYPATTERN is a Zenoh key expression relative to ``hs/{run}/`` (``robot/*/report``, ``coord/**``).
Other kinds (``kill:agent:1@30``, …) belong to the launcher and are ignored here, not rejected.

Decisions are drawn from one seeded stream *per key* (SeedSequence of the seed and a stable hash of
the key), so whether message n on a key is dropped does not depend on how threads interleave: a run
with the same seed loses the same messages. Several rules may match one key: each drop rule is drawn
in turn, each duplicate rule may add one copy, delays add up.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import logging
import threading
import time
import zlib
from collections.abc import Callable, Iterable

import numpy as np
import zenoh

from runtime import keys

BUS_KINDS = ("drop", "delay", "duplicate")
log = logging.getLogger("hysense.faults")

Send = Callable[[bytes], None]


class FaultSpecError(ValueError):
    """A bus fault spec that cannot be applied (names the spec and what was expected)."""


@dataclasses.dataclass(frozen=True)
class FaultRule:
    kind: str  # "drop" | "delay" | "duplicate"
    pattern: str  # key expression relative to hs/{run}/
    value: float  # probability for drop/duplicate, milliseconds for delay

    @property
    def spec(self) -> str:
        return f"{self.kind}:{self.pattern}:{self.value:g}"


def parse_fault(spec: str, robots: int | None = None) -> FaultRule | None:
    """Parse one ``--fault`` spec. Returns None for kinds that are not the bus's (e.g. ``kill:``).
    With ``robots``, a pattern that touches no key of the run is refused (``keys.check_fault_pattern``)."""
    kind, sep, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in BUS_KINDS:
        return None
    pattern, sep2, value_text = rest.rpartition(":")
    if not sep or not sep2 or not pattern:
        raise FaultSpecError(f"fault {spec!r}: expected {kind}:KEYPATTERN:VALUE")
    try:
        value = float(value_text)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: {value_text!r} is not a number") from None
    if kind in ("drop", "duplicate") and not 0.0 <= value <= 1.0:
        raise FaultSpecError(f"fault {spec!r}: probability must be in [0, 1]")
    if kind == "delay" and not 0.0 <= value <= 3_600_000.0:
        raise FaultSpecError(f"fault {spec!r}: delay must be in [0, 3600000] ms")
    try:
        zenoh.KeyExpr(f"{keys.ROOT}/run/{pattern}")
    except Exception as exc:  # zenoh raises ZError for an invalid key expression
        raise FaultSpecError(f"fault {spec!r}: {pattern!r} is not a key expression ({exc})") from None
    if robots is not None:
        try:
            keys.check_fault_pattern(pattern, robots)
        except ValueError as exc:
            raise FaultSpecError(f"fault {spec!r}: {exc}") from None
    return FaultRule(kind, pattern, value)


def parse_faults(specs: Iterable[str], robots: int | None = None) -> list[FaultRule]:
    """Parse every bus spec among ``specs``; launcher kinds are skipped."""
    rules = []
    for s in specs:
        r = parse_fault(s, robots)
        if r is not None:
            rules.append(r)
    return rules


class _Delayer:
    """One timer thread with a heap of (due, seq, send, payload): sends each payload when due."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Send, bytes]] = []
        self._cv = threading.Condition()
        self._seq = itertools.count()
        self._closed = False
        self._thread: threading.Thread | None = None

    def schedule(self, delay_s: float, send: Send, payload: bytes) -> None:
        with self._cv:
            if self._closed:
                return
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="hysense-fault-delay", daemon=True)
                self._thread.start()
            heapq.heappush(self._heap, (time.monotonic() + delay_s, next(self._seq), send, payload))
            self._cv.notify()

    def pending(self) -> int:
        with self._cv:
            return len(self._heap)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic())
                    self._cv.wait(timeout)
                if self._closed:
                    return
                _, _, send, payload = heapq.heappop(self._heap)
            try:
                send(payload)
            except Exception as exc:  # a closed session: nothing to deliver to any more
                log.debug("delayed send failed: %s", exc)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._heap.clear()
            self._cv.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)


@dataclasses.dataclass
class FaultStats:
    sent: int = 0  # messages offered on matching keys
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0


class KeyFaults:
    """The rules that match one concrete key, with that key's own random stream."""

    def __init__(self, key: str, rules: list[FaultRule], seed: int, delayer: _Delayer):
        self.key = key
        self.drops = [r.value for r in rules if r.kind == "drop"]
        self.dups = [r.value for r in rules if r.kind == "duplicate"]
        self.delay_s = sum(r.value for r in rules if r.kind == "delay") / 1000.0
        ss = np.random.SeedSequence([seed, zlib.crc32(key.encode())])
        self.rng = np.random.Generator(np.random.PCG64(ss))
        self.stats = FaultStats()
        self._lock = threading.Lock()
        self._delayer = delayer

    def apply(self, payload: bytes, send: Send) -> None:
        """Send ``payload`` through ``send`` as the rules say (0, 1 or more times, now or later)."""
        with self._lock:
            self.stats.sent += 1
            for p in self.drops:
                if self.rng.random() < p:
                    self.stats.dropped += 1
                    return
            copies = 1
            for p in self.dups:
                if self.rng.random() < p:
                    copies += 1
            self.stats.duplicated += copies - 1
            if self.delay_s > 0:
                self.stats.delayed += copies
        for _ in range(copies):
            if self.delay_s > 0:
                self._delayer.schedule(self.delay_s, send, payload)
            else:
                send(payload)


class FaultInjector:
    """Bus faults of one node. ``for_key(key)`` is resolved once per key (publishers cache it)."""

    def __init__(self, rules: Iterable[FaultRule], run: str, seed: int = 0):
        self.rules = list(rules)
        self.run = run
        self.seed = seed
        self._exprs = [(r, zenoh.KeyExpr(f"{keys.prefix(run)}/{r.pattern}")) for r in self.rules]
        self._by_key: dict[str, KeyFaults | None] = {}
        self._lock = threading.Lock()
        self._delayer = _Delayer()

    @classmethod
    def from_specs(cls, specs: Iterable[str], run: str, seed: int = 0) -> FaultInjector:
        return cls(parse_faults(specs), run, seed)

    def __bool__(self) -> bool:
        return bool(self.rules)

    def for_key(self, key: str) -> KeyFaults | None:
        """The faults that apply to messages published on ``key`` (None: send untouched)."""
        with self._lock:
            if key in self._by_key:
                return self._by_key[key]
            kx = zenoh.KeyExpr(key)
            matching = [r for r, ex in self._exprs if ex.includes(kx)]
            kf = KeyFaults(key, matching, self.seed, self._delayer) if matching else None
            self._by_key[key] = kf
            return kf

    def stats(self) -> dict[str, FaultStats]:
        with self._lock:
            return {k: v.stats for k, v in self._by_key.items() if v is not None}

    def pending(self) -> int:
        """Delayed messages not sent yet."""
        return self._delayer.pending()

    def close(self) -> None:
        """Stop the timer thread; delayed messages not yet sent are lost (as on a dying link)."""
        self._delayer.close()
