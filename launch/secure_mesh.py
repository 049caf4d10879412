"""Credentials and access control for a mesh of routers, one per host (``hysense fleet --secure``).

``make_mesh_credentials(dir, run_id, robots, hosts)`` makes one CA for the fleet (``DIR/ca.pem``; its
key signs every certificate and is then deleted: a new host means new credentials) and writes one
directory per host, ``DIR/{host}/`` (0700, every file 0600, launch/certs.py), holding exactly what that
host needs and nothing of the others' secrets:

- ``ca.pem``: the fleet's CA, which every link is checked against (mutual TLS);
- ``{role}-{id}.pem`` / ``.key`` / ``.json5`` for each process the host runs (as ``launch.secure``
  writes them: its certificate, key, and TLS configuration with its user name and password);
- ``router-{host}.pem`` / ``.key``: its router's certificate, for the addresses the router is reached
  by (the fleet file's ``listen`` host and ``address``), which also authenticates it to the routers
  it connects to;
- ``router.json5``: its router's configuration: a fixed Zenoh id, TLS with mutual authentication,
  its own user name (``router-{host}``) and password (to authenticate where it connects), the path of
  its dictionary, the ``access_control`` policy and the filter that drops queries with a payload;
- ``usrpwd.txt``: the dictionary of that router only: its own processes and the other routers.

How a neighbour router is named in a policy. Zenoh's user/password check is one way: a router that
*accepts* a neighbour's link knows the neighbour's user name; the router that *opened* the link knows
only its Zenoh id and its certificate. So a router's policy names each neighbour twice: as its
certificate's common name with its user name, and as its certificate's common name with its Zenoh id
(random, written only in the routers' files). A subject matches only when every field matches.

The policy of the router on host H: every process of H as the table of roles says (launch/policy.py);
every neighbour router may send in and receive what the processes that are *not* on H may (the union
of their rights: it relays their subscriptions, queries, puts and replies). So a process on H cannot
forge another process's messages (its router refuses them, as on one host), and a router on another
host, even a compromised one, cannot forge the messages of H's own processes to H (a robot host cannot
pose as the world or the coordinator to the base station).

A fleet is secure or open as a whole: a secure router listens on ``tls/`` only and connects with TLS
only, so an open neighbour can neither join it nor be joined (``hysense fleet --check`` names a host
whose mode differs).
"""

from __future__ import annotations

import json
import secrets
from pathlib import Path
from typing import Any

from hysense.launch import certs, policy
from hysense.launch.certs import private_dir, write_private
from hysense.launch.secure import (
    NO_QUERY_PAYLOAD,
    process_config,
    subject,
    subjects,
    tls_router,
    username,
)
from hysense.runtime import keys

ROUTER_CONFIG = "router.json5"
HOST_DICTIONARY = "usrpwd.txt"


def router_user(host: str) -> str:
    return f"router-{host}"


def _zid() -> str:
    """A random Zenoh id: 128 bits of hexadecimal without a leading zero (zenoh refuses one)."""
    return f"{secrets.randbelow(15) + 1:x}{secrets.token_hex(15)}"


def mesh_policy(run_id: str, here: str, hosts: dict[str, list[tuple[str, str]]],
                zids: dict[str, str], robots: int) -> dict[str, Any]:
    """The ``access_control`` section of the router on host ``here`` (see the module docstring)."""
    p = keys.prefix(run_id)
    subs = [subject(username(r, i)) for r, i in hosts[here]]
    grants = {username(r, i): policy.rights(p, r, i, robots) for r, i in hosts[here]}
    union: dict[tuple[str, str], list[str]] = {}
    for host, procs in hosts.items():
        if host == here:
            continue
        for role, nid in procs:
            for fm, exprs in policy.rights(p, role, nid, robots).items():
                union.setdefault(fm, []).extend(e for e in exprs if e not in union.get(fm, []))
    for h in hosts:
        if h == here:
            continue
        me = router_user(h)
        subs += [{"id": me, "cert_common_names": [me], "usernames": [me]},
                 {"id": f"{me}:zid", "cert_common_names": [me], "zids": [zids[h]]}]
        grants[me] = grants[f"{me}:zid"] = union
    return policy.acl(p, subs, grants)


def make_mesh_credentials(dir: str | Path, run_id: str, robots: int, hosts: dict[str, list[tuple[str, str]]],
                          names: dict[str, list[str]] | None = None) -> Path:
    """Write ``DIR/{host}/`` for every host. ``hosts``: host name → the (role, id) of the processes it
    runs; together they must be every subject of ``launch.secure.subjects(robots)``, once each.
    ``names``: host → the addresses its router is reached by (its certificate names them; default
    loopback). Returns ``DIR``; a second call replaces every key, password and id."""
    keys.check_run_id(run_id)
    placed = [p for procs in hosts.values() for p in procs]
    want = subjects(robots)
    if sorted(placed) != sorted(want) or len(set(placed)) != len(placed):
        raise ValueError(f"hosts: expected each of {', '.join(username(r, i) for r, i in want)} on one host, "
                         f"got {', '.join(username(r, i) for r, i in placed)}")
    for host in hosts:
        keys.check_run_id(host)  # a host name stands in a user name and a path: the same characters
    out = private_dir(Path(dir).resolve())
    ca = certs.make_ca(out, run_id)
    zids = {h: _zid() for h in hosts}
    passwords = {username(r, i): secrets.token_urlsafe(24) for r, i in want}
    passwords.update({router_user(h): secrets.token_urlsafe(24) for h in hosts})
    for host, procs in hosts.items():
        d = private_dir(out / host)
        write_private(d / certs.CA_CERT, (out / certs.CA_CERT).read_bytes())
        for role, nid in procs:
            user = username(role, nid)
            certs.issue(d, ca, user)
            write_private(d / f"{user}.json5", process_config(d, user, passwords[user]))
        users = [username(r, i) for r, i in procs] + [router_user(h) for h in hosts if h != host]
        write_private(d / HOST_DICTIONARY, "".join(f"{u}:{passwords[u]}\n" for u in users))
        me = router_user(host)
        certs.issue(d, ca, me, [*(names or {}).get(host, []), "127.0.0.1", "localhost", "::1"])
        router_cfg = {
            "id": zids[host],
            "transport": {"auth": {"usrpwd": {"user": me, "password": passwords[me],
                                              "dictionary_file": str(d / HOST_DICTIONARY)}},
                          "link": {"protocols": ["tls"], "tls": tls_router(d, me)}},
            "access_control": mesh_policy(run_id, host, hosts, zids, robots),
            "low_pass_filter": NO_QUERY_PAYLOAD,
        }
        write_private(d / ROUTER_CONFIG, json.dumps(router_cfg, indent=2) + "\n")
    (out / certs.CA_KEY).unlink()
    return out


def localize(host_dir: Path, dest_dir: Path) -> Path:
    """The host's files as this host sees them (the directory was made on another host, or moved):
    every ``.json5`` of ``host_dir`` rewritten 0600 into ``dest_dir`` with its paths pointing into
    ``host_dir``. Returns ``dest_dir``."""
    src = host_dir.resolve()
    private_dir(dest_dir)
    for f in sorted(src.glob("*.json5")):
        cfg = json.loads(f.read_text())
        tr = cfg.get("transport", {})
        usr = tr.get("auth", {}).get("usrpwd", {})
        if "dictionary_file" in usr:
            usr["dictionary_file"] = str(src / HOST_DICTIONARY)
        tls = tr.get("link", {}).get("tls", {})
        for k, v in list(tls.items()):
            if isinstance(v, str) and k.endswith(("_certificate", "_key")):
                tls[k] = str(src / Path(v).name)
        write_private(dest_dir / f.name, json.dumps(cfg, indent=2) + "\n")
    return dest_dir
