"""Tick timeline for finding where a lockstep tick's wall time goes (``HYSENSE_TRACE=DIR``).

With the environment variable set, every node records ``(CLOCK_MONOTONIC ns, event, k)`` in memory
at a few points of each tick and writes them to ``DIR/{role}-{id}-{pid}.trace`` (one line per event:
``ns event k``) when it exits; ``python -m hysense.bench.timeline DIR`` lines the processes up (one machine:
one clock) and reports the median of each stretch of the tick. Unset, :func:`event` is one test of
a module constant. Events (see bench/timeline.py for the stretches built from them):

- world: ``sense`` (k: sensing starts), ``sensed``, ``published`` (every Observation k and Tick k
  sent), ``cmd/{r}`` (Command k of robot r arrived), ``cmds`` (the barrier let go), ``step``;
- agent: ``obs`` (Observation k decoded, on the Zenoh thread), ``plan`` (Plan k arrived), ``act``
  (acting on Observation k starts), ``cmd`` (Command k sent), ``report`` (Report k sent);
- coordinator: ``reports`` (every Report k is in), ``plan`` (Plan k sent);
- every node: ``peer+:ROLE/ID`` and ``peer-:ROLE/ID`` (a liveliness token appeared or vanished; k is
  its incarnation), ``fetch:WHAT`` / ``fetched:WHAT`` / ``fetch-failed:WHAT`` (a gap repair's request
  for message k of ``WHAT``, e.g. ``2/report``, and its answer or an error reply), ``asked:WHAT``
  (a request for our message k arrived).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

ENV = "HYSENSE_TRACE"
ENABLED = bool(os.environ.get(ENV))
MAX_EVENTS = 2_000_000  # about 100 MB at most; later events are dropped (counted)

_events: list[tuple[int, str, int]] = []
dropped = 0


def event(name: str, k: int) -> None:
    """Record ``name`` for tick ``k`` now (only with HYSENSE_TRACE set)."""
    global dropped
    if ENABLED:
        if len(_events) < MAX_EVENTS:
            _events.append((time.monotonic_ns(), name, k))
        else:
            dropped += 1


def short(key: str) -> str:
    """The last two levels of a key (``hs/RUN/robot/2/report`` → ``2/report``): an event's name."""
    return "/".join(key.rsplit("/", 2)[-2:])


def dump(role: str, node_id: str) -> Path | None:
    """Write this process's events to HYSENSE_TRACE's directory; the file, or None when off or empty."""
    where = os.environ.get(ENV)
    if not ENABLED or not where or not _events:
        return None
    d = Path(where)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{role}-{node_id}-{os.getpid()}.trace"
    with open(path, "w") as fh:
        fh.writelines(f"{t} {n} {k}\n" for t, n, k in _events)
        if dropped:
            fh.write(f"0 dropped {dropped}\n")
    return path
