"""``hysense run --secure``: per-process Zenoh credentials and the router's access-control policy.

``make_credentials(dir, run_id, robots)`` writes, with mode 0600 in a 0700 directory:

- ``{role}-{id}.json5`` for every process of the run (``world-0``, ``coordinator-0``, ``agent-0`` …
  ``agent-{N-1}``, ``launch-0``, ``rogue-0``): a Zenoh configuration fragment holding that process's
  user name and a random password (``transport/auth/usrpwd``), passed to it as ``--zenoh-config``;
- ``usrpwd.txt``: the router's dictionary (``user:password`` lines);
- ``router-0.json5``: the router's configuration: the dictionary (so that a session without valid
  credentials cannot open a transport at all) and an ``access_control`` section, default deny.

The policy (docs/SECURITY.md) follows the data flow of DESIGN §2. The router filters what a subject
sends in (``ingress``) and what it sends out to a subject (``egress``):

- every subject may declare subscribers, liveliness subscribers, queries and liveliness queries on
  ``hs/{run}/**`` (ingress) and receive puts, replies, queries, and declarations on ``hs/{run}/**``
  (egress), so that it gets what it subscribes to and its queries find their queryables;
- put (ingress) only where the issue says: agent i on ``robot/i/cmd`` and ``robot/i/report``; the
  world on ``world/tick`` and ``robot/*/obs``; the coordinator on ``coord/**``; the launcher on
  ``control``;
- declare a queryable and reply (ingress) only on one's own keys: agent i on ``robot/i/log``,
  ``robot/i/cmd`` and ``robot/i/report``, the world on ``world/truth`` and ``robot/*/obs``, the
  coordinator on ``coord/**``;
- a liveliness token (ingress) only on one's own ``alive/{role}/{id}/*``;
- the rogue publisher of the ``garbage`` fault gets the read rights and nothing else: every put it
  makes is dropped at the router.

Nothing here imports zenoh: the files are plain JSON (a subset of JSON5).

For fleets started by hand on several hosts (docs/SECURITY.md): ``python -m launch.secure DIR --run RUN
--robots N`` writes the same files and prints which file goes to which process. For a mesh of routers,
one per host (``hysense fleet``), ``make_mesh_credentials`` writes one directory per host (launch/secure_mesh.py).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from pathlib import Path
from typing import Any

from runtime import keys

# message kinds of zenoh 1.10's access control (zenoh_config::AclMessage)
PUT = "put"
DELETE = "delete"
DECLARE_SUBSCRIBER = "declare_subscriber"
QUERY = "query"
REPLY = "reply"
DECLARE_QUERYABLE = "declare_queryable"
LIVELINESS_TOKEN = "liveliness_token"
DECLARE_LIVELINESS_SUBSCRIBER = "declare_liveliness_subscriber"
LIVELINESS_QUERY = "liveliness_query"

INGRESS = "ingress"
EGRESS = "egress"

DICTIONARY = "usrpwd.txt"
ROUTER_FILE = "router-0.json5"


def subjects(robots: int, ros2: bool = False) -> list[tuple[str, str]]:
    """(role, id) of every process that gets credentials, in a fixed order; with ``ros2`` also the ROS 2
    bridge (``bridge-0``) and one ROS 2 client (``ros-0``, for rmw_zenoh_cpp nodes on the ROS side)."""
    if robots < 1:
        raise ValueError(f"robots: expected at least 1, got {robots}")
    return [("world", "0"), ("coordinator", "0"), *[("agent", str(i)) for i in range(robots)],
            ("launch", "0"), ("rogue", "0"), *([("bridge", "0"), ("ros", "0")] if ros2 else [])]


def username(role: str, node_id: str) -> str:
    return f"{role}-{node_id}"


def grants(run_id: str, role: str, node_id: str) -> dict[str, list[str]]:
    """What (role, id) may send in beyond the common read rights: message kind → key expressions."""
    p = keys.prefix(run_id)
    if role == "agent":
        i = int(node_id)
        # (cmd and report are served by k for gap repair: runtime/repair.py)
        served = [keys.log(run_id, i), keys.cmd(run_id, i), keys.report(run_id, i)]
        return {PUT: [keys.cmd(run_id, i), keys.report(run_id, i)], REPLY: served, DECLARE_QUERYABLE: served,
                LIVELINESS_TOKEN: [f"{p}/alive/agent/{i}/*"]}
    if role == "world":
        served = [keys.truth(run_id), keys.obs(run_id, "*")]
        return {PUT: [keys.tick(run_id), keys.obs(run_id, "*")], REPLY: served, DECLARE_QUERYABLE: served,
                LIVELINESS_TOKEN: [f"{p}/alive/world/{node_id}/*"]}
    if role == "coordinator":
        return {PUT: [f"{p}/coord/**"], REPLY: [f"{p}/coord/**"], DECLARE_QUERYABLE: [f"{p}/coord/**"],
                LIVELINESS_TOKEN: [f"{p}/alive/coordinator/{node_id}/*"]}
    if role == "launch":
        return {PUT: [keys.control(run_id)], LIVELINESS_TOKEN: [f"{p}/alive/launch/{node_id}/*"]}
    if role == "rogue":
        return {}
    if role in ("bridge", "ros"):  # nothing on hs/: their ROS keys are in ros_rules
        return {}
    raise ValueError(f"role {role!r}: expected world, coordinator, agent, launch, rogue, bridge or ros")


def ros_rules(domain: int) -> list[tuple[str, str, list[str], list[str]]]:
    """The ROS 2 side (``--ros2``): (subject, flow, messages, key expressions) on domain ``domain``'s keys.

    The bridge (``bridge-0``) reads hs/ as everyone does and may put only on ROS keys: data ``D/**``,
    liveliness tokens ``@ros2_lv/D/**`` (its node and entities), and, for its TRANSIENT_LOCAL publishers
    (zenoh-ext AdvancedPublisher), the ``D/**/@adv/**`` keys: their detection token, their cache's
    queryable and replies, their heartbeats. The ROS client (``ros-0``) reads the ROS keys and may declare
    its graph tokens and its subscribers' detection tokens; it may put nothing anywhere, so nothing it sends
    becomes any process's input. Each receives (egress) what the ROS keys carry."""
    data, graph, adv = f"{int(domain)}/**", f"@ros2_lv/{int(domain)}/**", f"{int(domain)}/**/@adv/**"
    ros = [data, graph, adv]
    read = [DECLARE_SUBSCRIBER, DECLARE_LIVELINESS_SUBSCRIBER, QUERY, LIVELINESS_QUERY]
    receive = [PUT, REPLY, QUERY, DECLARE_SUBSCRIBER, DECLARE_QUERYABLE, LIVELINESS_TOKEN,
               DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY]
    return [("bridge-0", INGRESS, read, ros), ("bridge-0", INGRESS, [PUT], [data, adv]),
            ("bridge-0", INGRESS, [LIVELINESS_TOKEN], [graph, adv]),
            ("bridge-0", INGRESS, [DECLARE_QUERYABLE, REPLY], [adv]), ("bridge-0", EGRESS, receive, ros),
            ("ros-0", INGRESS, read, ros), ("ros-0", INGRESS, [LIVELINESS_TOKEN], [graph, adv]),
            ("ros-0", EGRESS, receive, ros)]


def acl_policy(run_id: str, robots: int, ros_domain: int | None = None) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny, one subject per process (by user name);
    with ``ros_domain``, the ROS 2 bridge's and client's rights (:func:`ros_rules`)."""
    return _policy(run_id, subjects(robots, ros_domain is not None), ros_domain)


def _policy(run_id: str, subs: list[tuple[str, str]], ros_domain: int | None = None) -> dict[str, Any]:
    everything = [f"{keys.prefix(run_id)}/**"]
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": [INGRESS],
         "messages": [DECLARE_SUBSCRIBER, DECLARE_LIVELINESS_SUBSCRIBER, QUERY, LIVELINESS_QUERY],
         "key_exprs": everything},
        {"id": "receive", "permission": "allow", "flows": [EGRESS],
         "messages": [PUT, REPLY, QUERY, DECLARE_SUBSCRIBER, DECLARE_QUERYABLE, LIVELINESS_TOKEN,
                      DECLARE_LIVELINESS_SUBSCRIBER, LIVELINESS_QUERY],
         "key_exprs": everything},
    ]
    subject_list: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["read", "receive"],
                                       "subjects": [username(r, i) for r, i in subs if r != "ros"]}]
    for role, nid in subs:
        user = username(role, nid)
        subject_list.append({"id": user, "usernames": [user]})
        own: list[str] = []
        for kind, exprs in grants(run_id, role, nid).items():
            rid = f"{user}:{kind}"
            rules.append({"id": rid, "permission": "allow", "flows": [INGRESS], "messages": [kind],
                          "key_exprs": exprs})
            own.append(rid)
        if own:
            policies.append({"id": f"{user}:own", "rules": own, "subjects": [user]})
    if ros_domain is not None:
        for n, (user, flow, kinds, exprs) in enumerate(ros_rules(ros_domain)):
            rid = f"{user}:ros{n}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": kinds, "key_exprs": exprs})
            policies.append({"id": f"{rid}:own", "rules": [rid], "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subject_list,
            "policies": policies}


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path``, readable by the owner only (created 0600, never world-readable)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.chmod(path, 0o600)  # an existing file keeps its old mode through O_CREAT


def make_credentials(dir: str | Path, run_id: str, robots: int, ros_domain: int | None = None) -> Path:
    """Write every process's credentials, the router's dictionary and its policy into ``dir``; with
    ``ros_domain`` (``--ros2``) also the bridge's and a ROS 2 client's (``ros-0.json5``).

    Returns ``dir``. A second call for the same directory replaces every password.
    """
    keys.check_run_id(run_id)
    out = Path(dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    subs = subjects(robots, ros_domain is not None)
    passwords = {username(r, i): secrets.token_urlsafe(24) for r, i in subs}
    for (role, nid) in subs:
        user = username(role, nid)
        cfg = {"transport": {"auth": {"usrpwd": {"user": user, "password": passwords[user]}}}}
        _write_private(out / f"{user}.json5", json.dumps(cfg, indent=2) + "\n")
    _write_private(out / DICTIONARY, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    router_cfg = {  # the router only checks others: it needs the dictionary, no credentials of its own
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(out / DICTIONARY)}}},
        "access_control": acl_policy(run_id, robots, ros_domain),
    }
    _write_private(out / ROUTER_FILE, json.dumps(router_cfg, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m launch.secure",
                                 description="Write a run's Zenoh credentials and the router's access-control policy.")
    ap.add_argument("dir", type=Path, help="directory for the files (created 0700)")
    ap.add_argument("--run", required=True, help="run id: the policy covers hs/RUN/** only")
    ap.add_argument("--robots", type=int, required=True, help="number of agents (ids 0 … N-1)")
    a = ap.parse_args(argv)
    try:
        out = make_credentials(a.dir, a.run, a.robots)
    except ValueError as exc:
        print(f"launch.secure: {exc}", file=sys.stderr)
        return 2
    print(f"router:      python -m runtime.router --listen EP --zenoh-config {out / ROUTER_FILE}")
    for role, nid in subjects(a.robots):
        print(f"{role + ' ' + nid:14s} --zenoh-config {out / (username(role, nid) + '.json5')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
