"""Gap repair on the bus: the Zenoh side of runtime/gaps.py (docs/PROTOCOL.md §5, "Lost messages").

- :class:`Fetcher` asks a sender for message k of a key: a non-blocking Zenoh ``get`` of
  ``KEY?k=K``; the reply is decoded and handed to the same handler the subscription uses, and its
  round trip, less the time the sender held the request (the reply's attachment), goes to the
  process's :class:`runtime.gaps.RoundTrip`.
- :class:`Sender` is one key's :class:`runtime.gaps.Outbox` behind a queryable: the node records each
  message it publishes (``sent``), and a request for a k not sent yet is answered the moment it is.
- :func:`serve` declares the queryable for one or many senders (a key expression with ``*``); a
  query without ``k`` gets ``latest()`` (e.g. ``coord/plan`` for a late joiner).

A reply is not subject to the bus's fault injection (runtime/faults.py acts on publications): a lost
reply would only mean another request once the retry deadline passes.

A query is a read (docs/SECURITY.md): a request carries no payload, and the payload of one that does
is never looked at; it is counted in ``bus.rejected`` under ``KEY (query payload)``. What a fetch
delivers is only ever a *reply* from the queryable of the message's sender, which the router's policy
lets no other process declare or answer for; a sender asked for a message it has not produced yet asks
in turn its own senders (agents/node.py), never the one who asked.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

import zenoh

from hysense.runtime import trace
from hysense.runtime.bus import Bus
from hysense.runtime.gaps import Outbox, RoundTrip
from hysense.runtime.messages import MessageError

log = logging.getLogger("hysense.repair")
M = TypeVar("M")


def _held_s(reply: zenoh.Sample) -> float:
    att = reply.attachment
    if att is None:
        return 0.0
    try:
        return int(att.to_bytes()) / 1e6
    except ValueError:
        return 0.0


class Fetcher:
    """Requests for missing messages, sent on ``bus`` (thread-safe, never blocks)."""

    def __init__(self, bus: Bus, timer: RoundTrip, timeout: float):
        self.bus = bus
        self.timer = timer
        self.timeout = timeout
        self.sent = 0
        self.replies = 0
        self._lock = threading.Lock()

    def fetch(self, key: str, k: int, decode: Callable[[bytes, str], M], deliver: Callable[[str, M], None]) -> None:
        """Ask for message ``k`` of ``key`` (a plain key); deliver the answer as ``deliver(key, msg)``.
        The request is ``KEY?k=K`` and nothing else: a query carries no data."""
        t0 = time.monotonic()
        what = trace.short(key) if trace.ENABLED else ""
        trace.event("fetch:" + what, k)

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok
            if ok is None:
                trace.event("fetch-failed:" + what, k)
                return
            trace.event("fetched:" + what, k)
            self.timer.observe(time.monotonic() - t0 - _held_s(ok))
            with self._lock:
                self.replies += 1
            try:
                msg = decode(ok.payload.to_bytes(), key)
            except MessageError as err:
                log.warning("fetched %s k=%d: %s", key, k, err)
                return
            try:
                deliver(key, msg)
            except Exception as exc:  # as a subscription handler's error: logged, the run goes on
                log.error("delivering fetched %s k=%d raised %s: %s", key, k, type(exc).__name__, exc)

        with self._lock:
            self.sent += 1
        try:
            self.bus.session.get(f"{key}?k={int(k)}", handler=on_reply, timeout=self.timeout)
        except Exception as exc:  # a closed session (shutdown): nothing to repair any more
            log.debug("fetch %s k=%d: %s", key, k, exc)


def _reply(query: zenoh.Query, key: str, payload: bytes, held_s: float) -> None:
    try:
        query.reply(key, payload, attachment=str(max(0, round(held_s * 1e6))).encode())
    except Exception as exc:
        log.debug("reply on %s: %s", key, exc)
    _let_go(query)


def _let_go(query: zenoh.Query) -> None:
    """Drop the query: its final reply goes out now (not when the GC gets to it)."""
    try:
        query.drop()
    except Exception as exc:
        log.debug("query drop: %s", exc)


class Sender:
    """The last ``keep`` messages published on ``key``, served by k (see :func:`serve`)."""

    def __init__(self, key: str, keep: int = 8, on_held: Callable[[int], object] | None = None):
        self.key = key
        self.box: Outbox[zenoh.Query] = Outbox(keep)
        # called (on Zenoh's thread) with k when a request for k is held: a request holds no data
        self.on_held = on_held
        self.asked = 0
        self.held = 0

    def sent(self, k: int, payload: bytes) -> None:
        """Message k was published: answer the requests held for it, let go the ones it supersedes."""
        answer, gone = self.box.sent(k, payload, time.monotonic())
        for q, held in answer:
            _reply(q, self.key, payload, held)
        for q in gone:
            _let_go(q)

    def ask(self, k: int, query: zenoh.Query) -> None:
        self.asked += 1
        out = self.box.ask(k, query, time.monotonic())
        if out is Outbox.HELD:
            self.held += 1
            for q in self.box.overflow():
                _let_go(q)
            if self.on_held is not None:
                self.on_held(k)
            return
        if isinstance(out, bytes):
            _reply(query, self.key, out, 0.0)
        else:
            _let_go(query)

    def close(self) -> None:
        for q in self.box.close():
            _let_go(q)


def serve(bus: Bus, key_expr: str, sender_of: Callable[[str], Sender | None],
          latest: Callable[[], bytes | None] | None = None) -> Any:
    """A queryable on ``key_expr``: ``KEY?k=K`` is answered by ``sender_of(KEY)`` (now, or when K
    is sent); a query without ``k`` gets ``latest()`` (no reply if None or no ``latest``). A query's
    payload is ignored and counted (``Bus.query_payload``). Keep the returned Zenoh queryable (it is
    undeclared with the session)."""

    def on_query(query: zenoh.Query) -> None:
        key = str(query.key_expr)
        bus.query_payload(key, query)
        text = query.parameters.get("k")
        if text is None:
            try:
                out = latest() if latest is not None else None
                if out is not None:
                    query.reply(key, out)
            finally:
                _let_go(query)
            return
        sender = sender_of(key)
        try:
            k = int(text)
        except ValueError:
            k = None
        if sender is None or k is None:
            _let_go(query)
            return
        if trace.ENABLED:
            trace.event("asked:" + trace.short(key), k)
        sender.ask(k, query)

    return bus.session.declare_queryable(key_expr, on_query)
