"""runtime/repair.py on a real Zenoh router: ``KEY?k=K`` is answered from what was sent, held until K is
sent (a long poll, with the time held in the attachment taken out of the round trip; the request's
payload reaches the sender), not answered
for a k that will never come; without k the queryable answers with the latest."""

from __future__ import annotations

import threading
import time

from hysense.runtime import keys
from hysense.runtime.bus import Bus, BusConfig
from hysense.runtime.gaps import RoundTrip
from hysense.runtime.messages import Command, decoder_of
from hysense.runtime.repair import Fetcher, Sender, serve
from tests.helpers import router, run_id, wait_until


def _cmd(k: int) -> bytes:
    return Command(k=k, robot=0, incarnation=1, v=0.1 * k, w=0.0).encode()


def test_fetch_is_answered_now_later_or_never() -> None:
    run = run_id("repair")
    with router() as ep:
        sender_bus = Bus(BusConfig(run, connect=[ep]), "agent", "0", 1)
        asker_bus = Bus(BusConfig(run, connect=[ep]), "world", "0", 1)
        try:
            key = keys.cmd(run, 0)
            out = Sender(key, keep=2)
            held: list[int] = []
            out.on_held = held.append
            serve(sender_bus, key, lambda k_: out if k_ == key else None, latest=lambda: _cmd(99))
            out.sent(1, _cmd(1))
            timer = RoundTrip(initial=0.5)
            fetcher = Fetcher(asker_bus, timer, timeout=5.0)
            got: list[Command] = []
            lock = threading.Lock()

            def deliver(k: str, m: Command) -> None:
                assert k == key
                with lock:
                    got.append(m)

            decode = decoder_of(Command)

            def reachable() -> bool:  # the queryable is known to the router (asking for a k that is there)
                fetcher.fetch(key, 1, decode, deliver)
                time.sleep(0.05)
                return bool(got)

            assert wait_until(reachable, timeout=10.0)
            assert got[0].k == 1
            got.clear()
            t0 = time.monotonic()
            fetcher.fetch(key, 2, decode, deliver)  # not sent yet: held
            assert wait_until(lambda: held == [2], timeout=5.0)
            time.sleep(0.3)
            assert got == []
            out.sent(2, _cmd(2))
            assert wait_until(lambda: len(got) == 1, timeout=5.0)
            assert got[0].k == 2 and time.monotonic() - t0 >= 0.3
            # the 0.3 s it was held are not round trip
            assert timer.srtt < 0.25, timer.srtt
            got.clear()
            fetcher.fetch(key, 0, decode, deliver)  # older than what is kept: no reply
            out.sent(3, _cmd(3))
            fetcher.fetch(key, 3, decode, deliver)
            assert wait_until(lambda: len(got) == 1, timeout=5.0)
            time.sleep(0.2)
            assert [m.k for m in got] == [3]
            replies = asker_bus.query(key, Command, timeout=5.0)  # no k: the latest
            assert [m.k for m in replies] == [99]
            # a request that carries data is answered as a plain one, its data unread and counted
            forged = asker_bus.session.get(f"{key}?k=3", payload=_cmd(77), timeout=5.0)
            assert [decode(r.ok.payload.to_bytes(), key).k for r in forged if r.ok is not None] == [3]
            assert sender_bus.rejected == {f"{key} (query payload)": 1}
            out.close()
        finally:
            asker_bus.close()
            sender_bus.close()
