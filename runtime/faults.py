"""Bus-layer fault injection: drop, delay and duplicate messages on the publishing side.

A node started with ``--fault SPEC`` (repeatable) passes the specs to its bus. The bus kinds are

- ``drop:KEYPATTERN:P``       each message on a matching key is dropped with probability P;
- ``delay:KEYPATTERN:MS``     each message is sent MS milliseconds late (a timer thread: the publishing
                              thread is never blocked, and other keys are not held up);
- ``duplicate:KEYPATTERN:P``  each message is sent a second time with probability P.

KEYPATTERN is a Zenoh key expression relative to ``hs/{run}/`` (``robot/*/report``, ``coord/**``).
Other kinds (``kill:agent:1@30``, ``stop:…``, ``garbage:…``) belong to the launcher: the bus does not
apply them, but checks them like its own (``parse_spec``, the one parser of every kind, which the
launcher uses too), so that a node refuses what the launcher would.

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
import math
import re
import threading
import time
import zlib
from collections.abc import Callable, Iterable

import numpy as np
import zenoh

from hysense.runtime import keys

BUS_KINDS = ("drop", "delay", "duplicate")
log = logging.getLogger("hysense.faults")

Send = Callable[[bytes], None]


class FaultSpecError(ValueError):
    """A fault spec that cannot be applied (names the spec and what was expected)."""


# every kind of fault spec; the launcher injects the signal kinds and starts the garbage publisher, the
# nodes' buses apply the bus kinds. Both parse every spec with :func:`parse_spec`, so that a spec one
# side would refuse is refused by the other too, before anything starts.
SIGNAL_KINDS = ("kill", "stop")
ALL_KINDS = (*SIGNAL_KINDS, *BUS_KINDS, "garbage")
ROLES = ("world", "coordinator", "agent", "router")
MAX_DELAY_MS = 60_000.0  # a delay longer than a minute is no link's: a typo (s for ms) or a unit mix-up
MAX_GARBAGE_RATE = 10_000.0  # puts per second of the rogue publisher: beyond this it only loads the machine
MAX_TIME_S = 1e7  # sim seconds of a kill or stop; wall seconds a stop lasts
_NUMBER = re.compile(r"^[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?$")


def number(text: str, what: str, lo: float, hi: float) -> float:
    """``text`` as a finite number in [lo, hi]; ValueError naming ``what`` otherwise (nan, inf, 1.2.3, x)."""
    t = text.strip()
    if not _NUMBER.match(t):
        raise ValueError(f"{what} {text!r} is not a number: expected a decimal number in [{lo:g}, {hi:g}]")
    x = float(t)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise ValueError(f"{what} {text!r} is out of range: expected a number in [{lo:g}, {hi:g}]")
    return x


@dataclasses.dataclass(frozen=True)
class FaultSpec:
    """One parsed fault spec of any kind (module docstring; launch/faults.py for the launcher's)."""

    spec: str
    kind: str
    role: str | None = None  # kill, stop
    node_id: str | None = None  # kill, stop: "0" but for an agent's robot id
    at: float | None = None  # kill, stop: sim time
    duration: float | None = None  # stop: wall seconds stopped
    key: str | None = None  # bus kinds, garbage: pattern relative to hs/{run}/
    value: float | None = None  # drop, duplicate: probability; delay: ms; garbage: puts per second


_SIG_FORM = {"kill": "kill:ROLE[:ID]@T", "stop": "stop:ROLE[:ID]@T+D"}
_UNIT = {"drop": "P", "duplicate": "P", "delay": "MS", "garbage": "RATE"}


def parse_spec(spec: str, robots: int | None = None) -> FaultSpec:
    """Parse and check one fault spec of any kind; FaultSpecError (one line naming the spec and what
    was expected) for a malformed one. With ``robots``, a robot id must exist and a key pattern must
    touch a key that messages are put on (``keys.check_fault_pattern``)."""
    text = spec.strip()
    kind = text.split(":", 1)[0].strip()
    if kind not in ALL_KINDS:
        raise FaultSpecError(f"fault {spec!r}: unknown kind {kind!r}; expected one of {', '.join(ALL_KINDS)}")
    try:
        if kind in SIGNAL_KINDS:
            return _parse_signal(spec, text, kind, robots)
        return _parse_keyed(spec, text, kind, robots)
    except FaultSpecError:
        raise
    except ValueError as exc:
        raise FaultSpecError(f"fault {spec!r}: {exc}") from None


def _parse_signal(spec: str, text: str, kind: str, robots: int | None) -> FaultSpec:
    form = _SIG_FORM[kind]
    head, at_sep, when = text.partition("@")
    parts = head.split(":")
    if not at_sep or len(parts) not in (2, 3) or parts[1] not in ROLES:
        raise ValueError(f"expected {form} with ROLE one of {', '.join(ROLES)} and T in sim seconds")
    role = parts[1]
    nid = parts[2] if len(parts) == 3 else None
    if nid is not None and not nid.isdigit():
        raise ValueError(f"the id {nid!r} is not a whole number: expected {form}")
    t_text, plus, d_text = when.partition("+")
    at = number(t_text, "the time T", 0.0, MAX_TIME_S)
    duration = None
    if kind == "stop":
        if not plus:
            raise ValueError(f"expected {form} (D: wall seconds stopped)")
        duration = number(d_text, "the duration D", 0.0, MAX_TIME_S)
    elif plus:
        raise ValueError("kill takes no +D: expected kill:ROLE[:ID]@T")
    if role == "agent":
        nid = str(int(nid)) if nid is not None else "0"
        if robots is not None and int(nid) >= robots:
            raise ValueError(f"robot {nid} does not exist: expected a robot id 0..{robots - 1} ({robots} robots)")
    elif nid is not None and int(nid) != 0:
        raise ValueError(f"there is one {role}: expected no id, or 0")
    return FaultSpec(spec, kind, role, nid or "0", at, duration)


def _parse_keyed(spec: str, text: str, kind: str, robots: int | None) -> FaultSpec:
    _, _, rest = text.partition(":")
    pattern, sep, value_text = rest.rpartition(":")
    if not sep or not pattern:
        raise ValueError(f"expected {kind}:KEYPATTERN:{_UNIT[kind]}")
    if kind in ("drop", "duplicate"):
        value = number(value_text, "the probability", 0.0, 1.0)
    elif kind == "delay":
        value = number(value_text, "the delay (ms)", 0.0, MAX_DELAY_MS)
    else:
        value = number(value_text, "the rate (puts/s)", 0.0, MAX_GARBAGE_RATE)
    try:
        zenoh.KeyExpr(f"{keys.ROOT}/run/{pattern}")
    except Exception as exc:  # zenoh raises ZError for an invalid key expression
        raise ValueError(f"{pattern!r} is not a key expression ({exc})") from None
    if robots is not None:
        keys.check_fault_pattern(pattern, robots)
    return FaultSpec(spec, kind, key=pattern, value=value)


@dataclasses.dataclass(frozen=True)
class FaultRule:
    kind: str  # "drop" | "delay" | "duplicate"
    pattern: str  # key expression relative to hs/{run}/
    value: float  # probability for drop/duplicate, milliseconds for delay

    @property
    def spec(self) -> str:
        return f"{self.kind}:{self.pattern}:{self.value:g}"


def parse_fault(spec: str, robots: int | None = None) -> FaultRule | None:
    """Parse one ``--fault`` spec (any kind: :func:`parse_spec` checks it). Returns the bus's rule, or
    None for the launcher's kinds (``kill:``, ``stop:``, ``garbage:``)."""
    f = parse_spec(spec, robots)
    if f.kind not in BUS_KINDS:
        return None
    assert f.key is not None and f.value is not None
    return FaultRule(f.kind, f.key, f.value)


def parse_faults(specs: Iterable[str], robots: int | None = None) -> list[FaultRule]:
    """Parse every spec among ``specs`` (all are checked); the bus's rules, launcher kinds skipped."""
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
