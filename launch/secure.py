"""``hysense run --secure``: per-process identities, mutual TLS and the router's access-control policy.

``make_credentials(dir, run_id, robots)`` makes a CA for the run and writes, with mode 0600 in a 0700
directory (launch/certs.py: never through a symbolic link):

- ``ca.pem``: the run's CA (its key signs every certificate below and is then deleted);
- ``{role}-{id}.pem`` / ``.key``: the certificate of every process of the run (``world-0``,
  ``coordinator-0``, ``agent-0`` … ``agent-{N-1}``, ``launch-0``, ``rogue-0``), its identity the
  common name, and ``router-0.pem`` / ``.key`` for the router (also a server certificate, for the
  addresses it listens on);
- ``{role}-{id}.json5``: that process's Zenoh configuration fragment (``--zenoh-config``): TLS only
  (``transport/link/protocols``: no other link can be opened, listened on or connected to), with its
  certificate (``transport/link/tls``: the CA, ``connect_certificate``, ``connect_private_key``,
  ``enable_mtls``, ``verify_name_on_connect``) and, as a second factor, its user name and a random
  password (``transport/auth/usrpwd``);
- ``usrpwd.txt``: the router's dictionary (``user:password`` lines);
- ``router-0.json5``: the router's configuration: TLS only, with mutual authentication (a client without a
  certificate of this CA cannot open a link), the dictionary, the ``access_control`` policy (default
  deny; a subject is a certificate common name *and* the same user name) generated from the table of
  roles (launch/policy.py), and a ``low_pass_filter`` that drops every query carrying a payload or an
  attachment (a query is a read).

The endpoints of a secure run are ``tls/HOST:PORT``. Nothing here imports zenoh: the files are plain
JSON (a subset of JSON5).

For processes started by hand (docs/SECURITY.md): ``python -m hysense.launch.secure DIR --run RUN --robots N
[--router-name HOST …]`` writes the same files and prints which file goes to which process. For a mesh
of routers, one per host (``hysense fleet``), ``make_mesh_credentials`` writes one directory per host
(launch/secure_mesh.py).
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
from pathlib import Path
from typing import Any

from hysense.launch import certs, policy
from hysense.launch.certs import private_dir, write_private
from hysense.runtime import keys

DICTIONARY = "usrpwd.txt"
ROUTER_FILE = "router-0.json5"
ROUTER_ID = "router-0"
LOCAL_NAMES = ["127.0.0.1", "localhost", "::1"]


def subjects(robots: int, ros2: bool = False) -> list[tuple[str, str]]:
    """(role, id) of every process that gets credentials, in a fixed order; with ``ros2`` also the ROS 2
    bridge (``bridge-0``) and one ROS 2 client (``ros-0``, for rmw_zenoh_cpp nodes on the ROS side)."""
    if robots < 1:
        raise ValueError(f"robots: expected at least 1, got {robots}")
    return [("world", "0"), ("coordinator", "0"), *[("agent", str(i)) for i in range(robots)],
            ("launch", "0"), ("rogue", "0"), *([("bridge", "0"), ("ros", "0")] if ros2 else [])]


def username(role: str, node_id: str) -> str:
    return f"{role}-{node_id}"


def subject(identity: str) -> dict[str, Any]:
    """A policy subject: the certificate's common name and the user name, both ``identity``."""
    return {"id": identity, "cert_common_names": [identity], "usernames": [identity]}


def acl_policy(run_id: str, robots: int, ros_domain: int | None = None) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, one subject per process; with
    ``ros_domain`` (``--ros2``) the bridge's and a ROS 2 client's rights too (policy.ros_rights)."""
    p = keys.prefix(run_id)
    subs = subjects(robots, ros_domain is not None)
    grants = {}
    for r, i in subs:
        g = policy.rights(p, r, i, robots)
        for fm, exprs in (policy.ros_rights(r, ros_domain) if ros_domain is not None else {}).items():
            g.setdefault(fm, []).extend(e for e in exprs if e not in g.get(fm, []))
        grants[username(r, i)] = g
    return policy.acl(p, [subject(username(r, i)) for r, i in subs], grants)


# a query is a read: the router drops any query with a payload or an attachment (zenoh counts both
# in the message's size), from any face, before it reaches a queryable
NO_QUERY_PAYLOAD = [{"id": "a query is a read", "flows": ["ingress"], "messages": ["query"],
                     "key_exprs": ["**"], "size_limit": 0}]


def tls_client(d: Path, identity: str) -> dict[str, Any]:
    """``transport/link/tls`` of a process that connects with ``d/{identity}.pem``."""
    return {"root_ca_certificate": str(d / certs.CA_CERT), "connect_certificate": str(d / f"{identity}.pem"),
            "connect_private_key": str(d / f"{identity}.key"), "enable_mtls": True,
            "verify_name_on_connect": True}


def tls_router(d: Path, identity: str) -> dict[str, Any]:
    """``transport/link/tls`` of a router: listens and (in a mesh) connects with ``d/{identity}.pem``."""
    return {**tls_client(d, identity), "listen_certificate": str(d / f"{identity}.pem"),
            "listen_private_key": str(d / f"{identity}.key")}


def process_config(d: Path, identity: str, password: str) -> str:
    cfg = {"transport": {"auth": {"usrpwd": {"user": identity, "password": password}},
                         "link": {"protocols": ["tls"], "tls": tls_client(d, identity)}}}
    return json.dumps(cfg, indent=2) + "\n"


def make_credentials(dir: str | Path, run_id: str, robots: int, router_names: list[str] | None = None,
                     keep_ca_key: bool = False, ros_domain: int | None = None) -> Path:
    """Write every process's certificate and configuration, the router's and its policy into ``dir``.

    ``router_names``: the addresses (or DNS names) the router is reached by, written into its
    certificate (default: loopback). The CA's key is deleted once every certificate is signed (no
    certificate can be added later) unless ``keep_ca_key``. Returns ``dir``. A second call for the
    same directory replaces every file: a new CA, new keys, new passwords. With ``ros_domain``
    (``--ros2``) the bridge's and a ROS 2 client's (``ros-0.json5``) are written too."""
    keys.check_run_id(run_id)
    out = private_dir(Path(dir).resolve())
    subs = subjects(robots, ros_domain is not None)
    ca = certs.make_ca(out, run_id)
    certs.issue(out, ca, ROUTER_ID, router_names or LOCAL_NAMES)
    passwords = {username(r, i): secrets.token_urlsafe(24) for r, i in subs}
    for role, nid in subs:
        user = username(role, nid)
        certs.issue(out, ca, user)
        write_private(out / f"{user}.json5", process_config(out, user, passwords[user]))
    write_private(out / DICTIONARY, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    router_cfg = {  # the router checks the others; it needs the dictionary, no password of its own
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(out / DICTIONARY)}},
                      "link": {"protocols": ["tls"], "tls": tls_router(out, ROUTER_ID)}},
        "access_control": acl_policy(run_id, robots, ros_domain),
        "low_pass_filter": NO_QUERY_PAYLOAD,
    }
    write_private(out / ROUTER_FILE, json.dumps(router_cfg, indent=2) + "\n")
    if not keep_ca_key:
        (out / certs.CA_KEY).unlink()
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hysense.launch.secure",
                                 description="Write a run's certificates, Zenoh credentials and the router's policy.")
    ap.add_argument("dir", type=Path, help="directory for the files (created 0700)")
    ap.add_argument("--run", required=True, help="run id: the policy covers hs/RUN/** only")
    ap.add_argument("--robots", type=int, required=True, help="number of agents (ids 0 … N-1)")
    ap.add_argument("--router-name", action="append", default=[], metavar="HOST",
                    help="an address or DNS name the router is reached by (repeat; default: loopback)")
    a = ap.parse_args(argv)
    try:
        out = make_credentials(a.dir, a.run, a.robots, a.router_name or None)
    except ValueError as exc:
        print(f"launch.secure: {exc}", file=sys.stderr)
        return 2
    print(f"router:      python -m hysense.runtime.router --listen tls/HOST:PORT --zenoh-config {out / ROUTER_FILE}")
    for role, nid in subjects(a.robots):
        print(f"{role + ' ' + nid:14s} --zenoh-config {out / (username(role, nid) + '.json5')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
