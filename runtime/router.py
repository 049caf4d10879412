"""``python -m runtime.router --listen EP``: a Zenoh router as its own OS process (for the launcher).

Loopback by default, multicast scouting off. It prints ``ready EP`` on stdout once listening, runs until
SIGTERM/SIGINT, then closes the session and exits 0.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from runtime import sched
from runtime.bus import DEFAULT_ENDPOINT, start_router


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m runtime.router", description=__doc__)
    p.add_argument("--listen", default=DEFAULT_ENDPOINT, help=f"endpoint (default {DEFAULT_ENDPOINT})")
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
    try:
        session = start_router(a.listen, lease_ms=a.lease_ms, zenoh_config=a.zenoh_config)
    except Exception as exc:
        log.error("cannot start the router on %s: %s: %s", a.listen, type(exc).__name__, exc)
        return 3
    print(f"ready {a.listen}", flush=True)
    log.info("router %s listening on %s (scheduling %s)", session.zid(), a.listen, policy)
    while not stop.wait(0.5):
        pass
    session.close()
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
