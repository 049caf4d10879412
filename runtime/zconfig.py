"""How a hysense process joins the run's Zenoh network: :class:`BusConfig`, the Zenoh configuration
built from it, and a router session (docs/INTERNALS.md).

Our defaults: loopback endpoints, multicast scouting off, a short scouting delay, a lease of about
1 s, and one worker thread for Zenoh's runtime (:data:`ZENOH_RUNTIME`). ``--zenoh-config FILE``
(JSON5) is merged over them: a key the file sets wins, and explicit ``connect``/``listen`` endpoints
win over the file's.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import zenoh

from hysense.runtime import keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclasses.dataclass(frozen=True)
class BusConfig:
    """How to join the run's Zenoh network.

    mode "client": every process is a client of the router at ``connect`` (the router relays).
    mode "peer": the process also listens on its own loopback port (``tcp/127.0.0.1:0`` unless
    ``listen`` says otherwise) and gossip is on, so peers that meet at the router mesh directly.
    ``zenoh_config`` is a JSON5 file merged over our defaults: a key it sets wins over ours (a key it
    sets to Zenoh's own default value is indistinguishable from an unset key, and ours wins).
    Explicit ``connect``/``listen`` endpoints win over the file's.
    """

    run_id: str
    connect: tuple[str, ...] | list[str] = ()
    listen: tuple[str, ...] | list[str] = ()
    mode: str = "client"
    zenoh_config: str | Path | None = None
    lease_ms: int = 1000
    keep_alive: int = 4
    connect_timeout_ms: int = 10_000  # a client waits this long for its router (-1: forever)
    faults: tuple[str, ...] | list[str] = ()  # --fault specs; non-bus kinds are ignored
    fault_seed: int = 0

    def __post_init__(self) -> None:
        keys.check_run_id(self.run_id)
        if self.mode not in ("client", "peer", "router"):
            raise ValueError(f"mode {self.mode!r}: expected client, peer or router")


def _set(cfg: zenoh.Config, key: str, value: Any) -> None:
    cfg.insert_json5(key, json.dumps(value))


def _user_set(user: zenoh.Config, base: zenoh.Config, key: str) -> bool:
    try:
        return user.get_json(key) != base.get_json(key)
    except Exception:  # a key this zenoh version does not know
        return False


def make_zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """Our defaults for ``cfg`` with the user's JSON5 file (if any) merged over them."""
    if cfg.mode == "client":
        listen = list(cfg.listen)
        connect = list(cfg.connect) or [DEFAULT_ENDPOINT]
    elif cfg.mode == "peer":
        listen = list(cfg.listen) or ["tcp/127.0.0.1:0"]
        connect = list(cfg.connect) or [DEFAULT_ENDPOINT]
    else:  # router
        listen = list(cfg.listen) or [DEFAULT_ENDPOINT]
        connect = list(cfg.connect)
    ours: dict[str, Any] = {
        "mode": cfg.mode,
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "scouting/gossip/enabled": cfg.mode != "client",
        "transport/link/tx/lease": int(cfg.lease_ms),
        "transport/link/tx/keep_alive": int(cfg.keep_alive),
    }
    if cfg.mode == "client":
        ours["connect/timeout_ms"] = int(cfg.connect_timeout_ms)
    # come back quickly after a router restart or a cut link to a meshed router (zenoh's default retry
    # starts at 1 s and backs off to 4 s); a router retries its connect endpoints for ever, in the background
    ours["connect/retry"] = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
    if cfg.zenoh_config is None:
        zc = zenoh.Config()
        for k, v in ours.items():
            _set(zc, k, v)
        _set(zc, "listen/endpoints", listen)
        _set(zc, "connect/endpoints", connect)
        return zc
    base = zenoh.Config()
    zc = zenoh.Config.from_file(str(cfg.zenoh_config))
    for k, v in ours.items():
        if not _user_set(zc, base, k):
            _set(zc, k, v)
    if cfg.listen or not _user_set(zc, base, "listen/endpoints"):
        _set(zc, "listen/endpoints", listen)
    if cfg.connect or not _user_set(zc, base, "connect/endpoints"):
        _set(zc, "connect/endpoints", connect)
    return zc


ZENOH_RUNTIME = "(rx: (handover: app), net: (handover: app), acc: (handover: app), app: (worker_threads: 1), " \
                "tx: (worker_threads: 1))"


def open_session(zc: zenoh.Config) -> zenoh.Session:
    """``zenoh.open`` with our runtime default (:data:`ZENOH_RUNTIME`) unless the environment has one."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    return zenoh.open(zc)


def start_router(listen_endpoint: str | Iterable[str] = DEFAULT_ENDPOINT, lease_ms: int = 1000,
                 zenoh_config: str | Path | None = None, connect: Iterable[str] = ()) -> zenoh.Session:
    """A Zenoh session in router mode on ``listen_endpoint`` (one or several), multicast off. Keep the
    reference. ``connect``: other routers to mesh with; zenoh's router-to-router routing (link state,
    gossip on) then carries every key between the clients of all meshed routers, and each router
    keeps retrying an endpoint it cannot reach or loses."""
    listen = [listen_endpoint] if isinstance(listen_endpoint, str) else list(listen_endpoint)
    cfg = BusConfig("router", listen=listen, connect=list(connect), mode="router", lease_ms=lease_ms,
                    zenoh_config=zenoh_config)
    return open_session(make_zenoh_config(cfg))


def endpoints(items: Iterable[str] | None) -> tuple[str, ...]:
    """Normalize a list of endpoints from the command line (comma-separated lists allowed)."""
    out: list[str] = []
    for it in items or ():
        out.extend(e.strip() for e in it.split(",") if e.strip())
    return tuple(out)
