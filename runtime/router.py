"""``python -m hysense.runtime.router --listen EP [--connect EP2 …]``: a Zenoh router as its own OS process.

Loopback by default, multicast scouting off. It prints ``ready EP`` on stdout once listening, runs until
SIGTERM/SIGINT, then closes the session and exits 0.

``--connect`` meshes it with other routers (one per host, as users of Zenoh and rmw_zenoh do): Zenoh's
own router-to-router routing carries the run between the clients of every meshed router; nothing of
ours relays. A router whose ``--connect`` endpoint is not up yet, or whose link is lost, keeps retrying
(every second at most). A link is declared lost after the *other* router's lease (``--lease-ms``, the
lease each side announces): a mesh across hosts uses a lease longer than the link cuts it should ride
out (launch/fleet.py). With ``--zenoh-config`` from ``launch.secure`` the router checks credentials and
applies the access-control policy on every link, its neighbours' included (docs/SECURITY.md).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from hysense.runtime import sched
from hysense.runtime.zconfig import DEFAULT_ENDPOINT, start_router


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hysense node router", description=__doc__)
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_ENDPOINT})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to mesh with, repeatable")
    p.add_argument("--lease-ms", type=int, default=1000)
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE",
                   help="JSON5 zenoh config merged over the defaults (auth, TLS, access control)")
    p.add_argument("--log-level", default="INFO", type=str.upper)
    p.add_argument("--sched", choices=("batch", "inherit"), default="inherit",
                   help="CPU scheduling policy (runtime/sched.py; the launcher passes batch for lockstep)")
    a = p.parse_args(argv)
    policy = sched.apply(a.sched)  # before Zenoh starts its threads
    logging.basicConfig(level=a.log_level, stream=sys.stderr,
                        format="%(asctime)s router %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger("hysense.router")
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    listen = a.listen or [DEFAULT_ENDPOINT]
    try:
        session = start_router(listen, lease_ms=a.lease_ms, zenoh_config=a.zenoh_config, connect=a.connect)
    except Exception as exc:
        log.error("cannot start the router on %s: %s: %s", listen, type(exc).__name__, exc)
        return 3
    print(f"ready {' '.join(listen)}", flush=True)
    log.info("router %s listening on %s, meshing with %s (scheduling %s)", session.zid(), listen,
             a.connect or "no other router", policy)
    while not stop.wait(0.5):
        pass
    session.close()
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
