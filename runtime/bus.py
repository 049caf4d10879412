"""The Zenoh bus of one process: session set-up, typed pub/sub, liveliness, queries, bus faults.

``Bus(BusConfig(run_id, ...), role, node_id, incarnation)`` opens one Zenoh session with our
defaults (runtime/zconfig.py: loopback endpoints, multicast scouting off, a lease of about 1 s) and
uses BLOCK congestion control for everything it publishes unless a call asks otherwise.

Threads: every handler given to :meth:`Bus.subscribe`, :meth:`Bus.watch_alive` and :meth:`Bus.serve`
runs on one of Zenoh's callback threads, holding the GIL. Handlers must be quick: copy what you need
into a ``queue.Queue`` (or a :class:`runtime.join.Join`) and return; a slow handler delays every
other message of the session. A handler that raises is logged (rate-limited) and does not stop the bus.

A payload that fails validation (``MessageError``) is counted in ``bus.rejected[key]``, logged at most
once per key per second, and never reaches the handler.

A query is a read: a queryable's handler is never given the query's payload (or attachment). One that
carries either is still answered as a plain query, and counted in ``bus.rejected`` under ``KEY (query
payload)`` (docs/SECURITY.md: under ``--secure`` the router drops such queries before they arrive).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple, TypeVar

import zenoh

from hysense.runtime import keys
from hysense.runtime.faults import FaultInjector, KeyFaults
from hysense.runtime.messages import Message, MessageError, decoder_of
from hysense.runtime.zconfig import BusConfig, make_zenoh_config, open_session

M = TypeVar("M", bound=Message)
log = logging.getLogger("hysense.bus")

_BLOCK = zenoh.CongestionControl.BLOCK
_DROP = zenoh.CongestionControl.DROP
_PUT = zenoh.SampleKind.PUT


# Zenoh's async runtime in two threads: one worker for the application pool, which also runs the
# rx, net and acceptor pools (handed over to it), and one for tx. A process of ours has one Python
# thread doing the work, and on two cores the default pools (two workers each) cost more in thread
# handoffs than they give: bench_scale, same sitting, lockstep RTF with 3 robots 19.9 / 18.6 → 22.5 /
# 21.7 (16 robots: 5.5 / 5.6 → 5.9 / 5.3, no clear change). tx keeps a thread of its own: with everything on one
# thread, a BLOCK put made on that thread (a router forwarding, a queryable replying) waits for a tx
# task that cannot run, and a router stalled that way after a restart under load (a kill:router
# fault test failed). ZENOH_RUNTIME set in the environment wins (zenoh reads it when the first
# session opens).


class Peer(NamedTuple):
    """A live process of the run, from its liveliness token ``alive/{role}/{id}/{incarnation}``."""

    role: str
    id: str
    incarnation: int


class RateLimitedLog:
    """At most one line per key per ``period`` seconds; suppressed lines are counted into the next."""

    def __init__(self, logger: logging.Logger, period: float = 1.0,
                 clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.period = period
        self.clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def __call__(self, level: int, key: str, msg: str, *args: Any) -> bool:
        """Log unless ``key`` logged less than ``period`` ago; True if this line was written."""
        now = self.clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.period:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            self._last[key] = now
            n = self._suppressed.pop(key, 0)
        if n:
            msg = f"{msg} ({n} more suppressed)"
        self.logger.log(level, msg, *args)
        return True


class Publisher:
    """A declared publisher for one key: ``put(msg)`` encodes and sends (faults applied)."""

    __slots__ = ("key", "_pub", "_faults", "_send")

    def __init__(self, key: str, pub: zenoh.Publisher, faults: KeyFaults | None):
        self.key = key
        self._pub = pub
        self._faults = faults
        self._send = pub.put

    def put(self, msg: Message | bytes) -> None:
        payload = msg if isinstance(msg, bytes) else msg.encode()
        if self._faults is None:
            self._send(payload)
        else:
            self._faults.apply(payload, self._send)

    def undeclare(self) -> None:
        try:
            self._pub.undeclare()
        except Exception as exc:
            log.debug("undeclare %s: %s", self.key, exc)


Handler = Callable[[str, Any], None]
AliveHandler = Callable[[Peer, bool], None]
ServeHandler = Callable[[], "Message | bytes | None"]


class Bus:
    """One process's Zenoh session (docs/INTERNALS.md): see the module docstring for threading."""

    def __init__(self, cfg: BusConfig, role: str, node_id: int | str = 0, incarnation: int = 0):
        self.cfg = cfg
        self.run = cfg.run_id
        self.role = role
        self.node_id = str(node_id)
        self.incarnation = int(incarnation)
        self.rejected: dict[str, int] = {}
        self.handler_errors: dict[str, int] = {}
        self.query_errors: dict[str, int] = {}  # error replies received, per queried key
        self._ratelog = RateLimitedLog(log)
        # Lock discipline: _lock guards publishers/entities and is never taken on a Zenoh callback
        # thread; _live_lock and _rej_lock are taken on callback threads and never held while calling
        # into Zenoh (except the alive handlers, which must not block).
        self._lock = threading.RLock()
        self._live_lock = threading.RLock()
        self._rej_lock = threading.Lock()
        self._closed = False
        self._faults = FaultInjector.from_specs(cfg.faults, cfg.run_id, cfg.fault_seed)
        self._publishers: dict[tuple[str, bool], Publisher] = {}
        self._entities: list[Any] = []  # subscribers and queryables: kept alive with the bus
        self._token: Any = None
        self._live: dict[Peer, None] = {}
        # grows with every change of the live set: what a cache of something derived from ``live()``
        # is keyed by (read it before calling live(): a result tagged with an older version is only
        # recomputed, never wrongly kept)
        self.live_version = 0
        self._alive_handlers: list[AliveHandler] = []
        self._live_cv = threading.Condition(self._live_lock)
        self.session = open_session(make_zenoh_config(cfg))
        try:
            self._alive_sub = self.session.liveliness().declare_subscriber(
                keys.alive_all(self.run), self._on_alive, history=True)
        except BaseException:
            # an open session that is never closed keeps the interpreter from exiting
            self.session.close()
            self._faults.close()
            raise

    # ------------------------------------------------------------------ publishing

    def publisher(self, key: str, block: bool = True) -> Publisher:
        """A declared publisher for ``key`` (cached: the same key gives the same publisher)."""
        with self._lock:
            pub = self._publishers.get((key, block))
            if pub is None:
                self._check_open()
                zp = self.session.declare_publisher(key, congestion_control=_BLOCK if block else _DROP)
                pub = self._publishers[(key, block)] = Publisher(key, zp, self._faults.for_key(key))
            return pub

    def put(self, key: str, msg: Message | bytes, block: bool = True) -> None:
        """Encode and publish ``msg`` on ``key`` (BLOCK congestion control unless ``block=False``)."""
        pub = self._publishers.get((key, block))
        if pub is None:
            pub = self.publisher(key, block)
        pub.put(msg)

    @property
    def faults(self) -> FaultInjector:
        return self._faults

    # ------------------------------------------------------------------ subscribing

    def subscribe(self, key: str, msg_type: type[M], handler: Callable[[str, M], object],
                  decode: Callable[[bytes, str], M] | None = None) -> Any:
        """Deliver every valid ``msg_type`` on ``key`` (a key expression) as ``handler(key, msg)`` (what it
        returns is dropped).

        Runs on Zenoh's thread, which receives for the whole session meanwhile: keep the handler quick
        (the longest one is an agent acting on an observation, a few ms; docs/INTERNALS.md, "Who acts").
        Returns the Zenoh subscriber (``undeclare()``).
        ``decode`` replaces ``msg_type.decode``; it must validate alike.
        """
        decode = decode or decoder_of(msg_type)
        fixed = key if "*" not in key and "$" not in key else None  # a plain key: no need to ask zenoh

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            if not payload and sample.kind != _PUT:  # only a DELETE carries no payload: kind is read only then
                return
            k = fixed or str(sample.key_expr)
            try:
                msg = decode(payload, k)
            except MessageError as err:
                self._reject(k, err)
                return
            try:
                handler(k, msg)
            except Exception as exc:
                with self._rej_lock:
                    self.handler_errors[k] = self.handler_errors.get(k, 0) + 1
                self._ratelog(logging.ERROR, "handler:" + k, "handler for %s raised %s: %s", k,
                              type(exc).__name__, str(exc))

        with self._lock:
            self._check_open()
            sub = self.session.declare_subscriber(key, on_sample)
            self._entities.append(sub)
        return sub

    def query_payload(self, key: str, query: zenoh.Query) -> bool:
        """Count a query on ``key`` that carries a payload or an attachment (True), which nothing reads."""
        if (query.payload is None or not query.payload.to_bytes()) and query.attachment is None:
            return False
        name = f"{key} (query payload)"
        with self._rej_lock:
            self.rejected[name] = self.rejected.get(name, 0) + 1
        self._ratelog(logging.WARNING, name, "a query on %s carried data: ignored (a query is a read)", key)
        return True

    def _reject(self, key: str, err: MessageError) -> None:
        with self._rej_lock:
            self.rejected[key] = self.rejected.get(key, 0) + 1
        self._ratelog(logging.WARNING, key, "rejected message: %s", str(err))

    # ------------------------------------------------------------------ liveliness

    def declare_alive(self) -> str:
        """Declare ``alive/{role}/{id}/{incarnation}``; the bus holds the token until close()."""
        key = keys.alive(self.run, self.role, self.node_id, self.incarnation)
        with self._lock:
            self._check_open()
            if self._token is None:
                self._token = self.session.liveliness().declare_token(key)
        return key

    def withdraw_alive(self) -> None:
        """Undeclare this process's token (before a clean shutdown, so others see it at once)."""
        with self._lock:
            tok, self._token = self._token, None
        if tok is not None:
            try:
                tok.undeclare()
            except Exception as exc:
                log.debug("undeclare token: %s", exc)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parsed = keys.parse_alive(self.run, str(sample.key_expr))
        if parsed is None:
            return
        peer = Peer(*parsed)
        alive = sample.kind == _PUT
        with self._live_lock:
            known = peer in self._live
            if alive == known:
                return
            if alive:
                self._live[peer] = None
            else:
                del self._live[peer]
            self.live_version += 1  # after the change, under the lock (see live_version)
            handlers = list(self._alive_handlers)
            self._live_cv.notify_all()
            for h in handlers:  # under the lock: a handler sees events in order, never twice
                try:
                    h(peer, alive)
                except Exception as exc:
                    self._ratelog(logging.ERROR, "alive-handler", "alive handler raised %s: %s",
                                  type(exc).__name__, str(exc))

    def watch_alive(self, handler: AliveHandler) -> None:
        """Call ``handler(peer, alive)`` on every token that appears or vanishes.

        Peers already known are replayed as ``alive=True`` first (the subscription uses history).
        Runs on Zenoh's thread: keep it quick.
        """
        with self._live_lock:
            self._alive_handlers.append(handler)
            for peer in list(self._live):
                handler(peer, True)

    def live(self, role: str | None = None) -> list[Peer]:
        """Live peers (this process included once it declared itself), sorted."""
        with self._live_lock:
            return sorted(p for p in self._live if role is None or p.role == role)

    def newest(self, role: str, node_id: int | str) -> Peer | None:
        """The live peer of (role, id) with the highest incarnation, if any."""
        nid = str(node_id)
        with self._live_lock:
            peers = [p for p in self._live if p.role == role and p.id == nid]
        return max(peers, key=lambda p: p.incarnation) if peers else None

    def wait_live(self, predicate: Callable[[list[Peer]], bool], timeout: float,
                  stop: threading.Event | None = None) -> bool:
        """Wait until ``predicate(live peers)`` holds; False on timeout (or when ``stop`` is set)."""
        deadline = time.monotonic() + timeout
        with self._live_cv:
            while not predicate(sorted(self._live)):
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()) or self._closed:
                    return False
                self._live_cv.wait(min(left, 0.1))
            return True

    # ------------------------------------------------------------------ queries

    def serve(self, key: str, handler: ServeHandler) -> Any:
        """A queryable on ``key``: ``handler() -> Message | bytes | None`` (the query's payload, if any,
        is counted by :meth:`query_payload` and never handed over).

        None sends no reply. A handler that raises sends an error reply with the exception's text.
        Runs on Zenoh's thread. Returns the Zenoh queryable.
        """

        def on_query(query: zenoh.Query) -> None:
            try:
                self.query_payload(key, query)
                try:
                    out = handler()
                except Exception as exc:
                    text = f"{type(exc).__name__}: {exc}"
                    del exc  # no reference to the query may outlive the call (see below)
                    self._ratelog(logging.ERROR, "serve:" + key, "queryable %s raised %s", key, text)
                    query.reply_err(text.encode())
                    return
                if out is not None:
                    query.reply(key, out if isinstance(out, bytes) else out.encode())
            finally:
                # the final reply goes out when the query is dropped: do it now, not when the GC
                # gets to it (else the asker waits for its timeout and gets an extra "Timeout" error)
                query.drop()

        with self._lock:
            self._check_open()
            q = self.session.declare_queryable(key, on_query)
            self._entities.append(q)
        return q

    def query(self, key: str, msg_type: type[M], timeout: float = 2.0) -> list[M]:
        """Ask every queryable matching ``key``; the decoded replies (bad ones counted, error replies
        logged). Blocks the calling thread up to ``timeout`` seconds: never call it from a handler.
        The query carries no payload: a query is a read."""
        return [m for _, m in self.query_keyed(key, msg_type, timeout)]

    def query_keyed(self, key: str, msg_type: type[M], timeout: float = 2.0) -> list[tuple[str, M]]:
        """Like :meth:`query`, with the key of each reply."""
        self._check_open()
        out: list[tuple[str, M]] = []
        for reply in self.session.get(key, timeout=timeout):
            if reply.ok is None:
                err = reply.err
                text = err.payload.to_bytes()[:200] if err is not None else b""
                with self._rej_lock:
                    self.query_errors[key] = self.query_errors.get(key, 0) + 1
                self._ratelog(logging.WARNING, "query:" + key, "query %s: error reply %r", key, text)
                continue
            k = str(reply.ok.key_expr)
            try:
                out.append((k, msg_type.decode(reply.ok.payload.to_bytes(), k)))
            except MessageError as err:
                self._reject(k, err)
        return out

    # ------------------------------------------------------------------ lifetime

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("bus is closed")

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Withdraw the token, undeclare everything, close the session. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        with self._live_cv:
            self._live_cv.notify_all()
        self._faults.close()
        self.withdraw_alive()
        for ent in [*self._entities, self._alive_sub]:
            try:
                ent.undeclare()
            except Exception as exc:
                log.debug("undeclare: %s", exc)
        for pub in self._publishers.values():
            pub.undeclare()
        self._entities.clear()
        self._publishers.clear()
        try:
            self.session.close()
        except Exception as exc:
            log.debug("session close: %s", exc)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


