"""Checks of ``hysense run``'s inputs that are not the scenario's: endpoints and the run directory.

Each raises ValueError with one line saying what was expected, before anything is started.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def parse_endpoint(ep: str) -> tuple[str, str, int]:
    """``PROTO/HOST:PORT`` (``tcp/127.0.0.1:7447``, ``tcp/[::1]:7447``) as (proto, host, port);
    ValueError with what was expected for anything else."""
    form = f"expected PROTO/HOST:PORT with PROTO one of {', '.join(ENDPOINT_PROTOCOLS)}, e.g. tcp/127.0.0.1:7447"
    proto, slash, addr = ep.partition("/")
    host, colon, port = addr.rpartition(":")
    if not slash or proto not in ENDPOINT_PROTOCOLS or not colon:
        raise ValueError(f"{ep!r} is not an endpoint: {form}")
    bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not bare or any(c.isspace() or c in "/[]#?@" for c in bare) or (":" in bare and bare == host):
        raise ValueError(f"{ep!r}: {host!r} is not a host name or address: {form}")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"{ep!r}: the port {port!r} is not a number in 1..65535: {form}")
    return proto, bare, int(port)


def check_out_dir(out: Path) -> None:
    """Refuse a run directory that cannot be made or written (ValueError, one line): under a file,
    a file itself, or in a directory this user may not write."""
    for p in (out, out / "logs", out / "state", out / "rrd"):
        if p.exists() and not p.is_dir():
            raise ValueError(f"{p} exists and is not a directory")
    probe = out.absolute()
    while not probe.exists():
        if probe.is_symlink():  # a dangling link: nothing can be made through it
            raise ValueError(f"{probe} is a dangling symbolic link")
        probe = probe.parent
    if not probe.is_dir():
        raise ValueError(f"{probe} is not a directory, so {out} cannot be made under it")
    try:  # the real test, root's too (permissions do not stop root; a read-only or virtual file system does)
        if not os.access(probe, os.W_OK | os.X_OK):
            raise PermissionError("permission denied")
        fd, name = tempfile.mkstemp(dir=probe, prefix=".hysense-probe-")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        what = "written" if probe == out.absolute() else "made"
        raise ValueError(f"{probe} is not writable ({exc.strerror or exc}), so {out} cannot be {what}") from None
