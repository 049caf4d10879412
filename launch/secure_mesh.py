"""Credentials and access control for a mesh of routers, one per host (``hysense fleet --secure``).

``make_mesh_credentials(dir, run_id, robots, hosts)`` writes one directory per host, ``DIR/{host}/``
(0700, every file 0600), holding exactly what that host needs and nothing of the others' secrets:

- ``{role}-{id}.json5`` for each process the host runs (as ``launch.secure`` writes them);
- ``router.json5``: its router's configuration: a fixed Zenoh id, its own user name
  (``router-{host}``) and password (to authenticate where it connects), the path of its dictionary,
  and the ``access_control`` policy;
- ``usrpwd.txt``: the dictionary of that router only: its own processes and the other routers.

Why each router has a fixed id: Zenoh's user/password check is one way. A router that *accepts* a
neighbour's link knows the neighbour's user name; the router that *opened* the link knows only the
neighbour's Zenoh id. So a router's policy names each neighbour twice, as ``usernames: [router-X]``
and as ``zids: [X's id]``. The ids are random, written only in the routers' files; a session that
claims a connected router's id is refused by Zenoh (the id is taken), and each router listens where
only what should reach it can (the fleet file says where).

The policy of the router on host H: every process of H as ``launch.secure`` says (its own keys, the
read rights of all), and every neighbour router may read everything and put, reply, declare
queryables and liveliness tokens exactly where the processes that are *not* on H may. So a process
on H cannot forge another process's messages (its router refuses them, as on one host), and a router
on another host, even a compromised one, cannot forge the messages of H's own processes to H (a robot
host cannot pose as the world or the coordinator to the base station).
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

from launch.secure import INGRESS, _policy, _write_private, grants, subjects, username
from runtime import keys

ROUTER_CONFIG = "router.json5"
HOST_DICTIONARY = "usrpwd.txt"


def router_user(host: str) -> str:
    return f"router-{host}"


def _zid() -> str:
    """A random Zenoh id: 128 bits of hexadecimal without a leading zero (zenoh refuses one)."""
    return f"{secrets.randbelow(15) + 1:x}{secrets.token_hex(15)}"


def mesh_policy(run_id: str, here: str, hosts: dict[str, list[tuple[str, str]]],
                zids: dict[str, str]) -> dict[str, Any]:
    """The ``access_control`` section of the router on host ``here`` (see the module docstring)."""
    pol = _policy(run_id, hosts[here])
    union: dict[str, list[str]] = {}
    for host, procs in hosts.items():
        if host == here:
            continue
        for role, nid in procs:
            for kind, exprs in grants(run_id, role, nid).items():
                union.setdefault(kind, []).extend(e for e in exprs if e not in union.get(kind, []))
    neighbours = [h for h in hosts if h != here]
    if not neighbours:
        return pol
    ids = []
    for h in neighbours:
        pol["subjects"] += [{"id": router_user(h), "usernames": [router_user(h)]},
                            {"id": f"{router_user(h)}:zid", "zids": [zids[h]]}]
        ids += [router_user(h), f"{router_user(h)}:zid"]
    pol["policies"][0]["subjects"] += ids  # read and receive on hs/{run}/**
    # and what the routers relay from the read rights (subscriptions, queries of remote processes)
    rules = []
    for kind, exprs in sorted(union.items()):
        rid = f"mesh:{kind}"
        pol["rules"].append({"id": rid, "permission": "allow", "flows": [INGRESS], "messages": [kind],
                             "key_exprs": exprs})
        rules.append(rid)
    if rules:
        pol["policies"].append({"id": "mesh", "rules": rules, "subjects": ids})
    return pol


def make_mesh_credentials(dir: str | Path, run_id: str, robots: int,
                          hosts: dict[str, list[tuple[str, str]]]) -> Path:
    """Write ``DIR/{host}/`` for every host. ``hosts``: host name → the (role, id) of the processes it
    runs; together they must be every subject of ``launch.secure.subjects(robots)``, once each.
    Returns ``DIR``; a second call replaces every password and id."""
    keys.check_run_id(run_id)
    placed = [p for procs in hosts.values() for p in procs]
    want = subjects(robots)
    if sorted(placed) != sorted(want) or len(set(placed)) != len(placed):
        raise ValueError(f"hosts: expected each of {', '.join(username(r, i) for r, i in want)} on one host, "
                         f"got {', '.join(username(r, i) for r, i in placed)}")
    for host in hosts:
        keys.check_run_id(host)  # a host name stands in a user name and a path: the same characters
    out = Path(dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    zids = {h: _zid() for h in hosts}
    passwords = {username(r, i): secrets.token_urlsafe(24) for r, i in want}
    passwords.update({router_user(h): secrets.token_urlsafe(24) for h in hosts})
    for host, procs in hosts.items():
        d = out / host
        d.mkdir(exist_ok=True)
        os.chmod(d, 0o700)
        for role, nid in procs:
            user = username(role, nid)
            cfg = {"transport": {"auth": {"usrpwd": {"user": user, "password": passwords[user]}}}}
            _write_private(d / f"{user}.json5", json.dumps(cfg, indent=2) + "\n")
        users = [username(r, i) for r, i in procs] + [router_user(h) for h in hosts if h != host]
        _write_private(d / HOST_DICTIONARY, "".join(f"{u}:{passwords[u]}\n" for u in users))
        me = router_user(host)
        router_cfg = {
            "id": zids[host],
            "transport": {"auth": {"usrpwd": {"user": me, "password": passwords[me],
                                              "dictionary_file": str(d / HOST_DICTIONARY)}}},
            "access_control": mesh_policy(run_id, host, hosts, zids),
        }
        _write_private(d / ROUTER_CONFIG, json.dumps(router_cfg, indent=2) + "\n")
    return out


def localize_router_config(host_dir: Path, dest: Path) -> Path:
    """``host_dir/router.json5`` with its dictionary path pointing into ``host_dir`` as this host sees
    it (the directory was made on another host, or moved), written 0600 to ``dest``."""
    cfg = json.loads((host_dir / ROUTER_CONFIG).read_text())
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str((host_dir / HOST_DICTIONARY).resolve())
    dest.parent.mkdir(parents=True, exist_ok=True)
    os.chmod(dest.parent, 0o700)
    _write_private(dest, json.dumps(cfg, indent=2) + "\n")
    return dest

