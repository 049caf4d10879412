"""The table of roles: who may put, subscribe to, query, serve and hold a liveliness token on which key.

:data:`TABLE` is the one statement of least privilege in hysense. ``launch.secure`` turns it into the
router's ``access_control`` policy, docs/SECURITY.md shows it (``markdown()`` renders it; a test checks
that the page holds exactly that text), and tests/test_policy.py enumerates every role × key × verb
against a real router. Keys are relative to ``hs/{run}/``; ``{i}`` is a robot id.

Who: ``world``, ``coordinator``, ``launch`` (the launcher, which scores the run), ``agent`` (every
agent), ``agent:i`` (agent i on the keys of robot i only), ``bridge`` (the ROS 2 bridge of ``--ros2``,
an observer: it reads what it republishes and puts nothing on ``hs/``; its ROS keys are in
:func:`ros_rights`, with those of ``ros``, a ROS 2 client that may read the ROS keys and put
nothing). The rogue publisher of the ``garbage``
fault authenticates and may do nothing at all. The recorder is no subject: it reads the capture files
the processes write, not the bus.

Verbs:

- ``put``: publish on the key;
- ``subscribe``: declare a subscriber and receive the puts (both directions are filtered: the router
  refuses the declaration and never forwards a put to a subject that may not read it);
- ``query``: send a query and receive the replies;
- ``serve``: declare a queryable, receive the queries and reply (gap repair ``KEY?k=K`` included);
- ``liveliness``: declare a liveliness token (the key names role and id: ``alive/{role}/{id}/*``);
  every subject may watch and query the tokens (``alive/**``) but the rogue.
"""

from __future__ import annotations

from typing import Any

PUT, SUBSCRIBE, QUERY, SERVE, LIVELINESS = "put", "subscribe", "query", "serve", "liveliness"
VERBS = (PUT, SUBSCRIBE, QUERY, SERVE, LIVELINESS)
ROLES = ("world", "coordinator", "agent", "launch", "rogue", "bridge", "ros")
_AGENTS = ("agent",)

# key → verb → who. Anything not named here is refused (the policy's default is deny).
TABLE: tuple[tuple[str, dict[str, tuple[str, ...]]], ...] = (
    ("world/tick", {PUT: ("world",), SUBSCRIBE: ("coordinator", "launch")}),
    ("world/truth", {SERVE: ("world",), QUERY: ("launch",)}),
    ("robot/{i}/obs", {PUT: ("world",), SERVE: ("world",), SUBSCRIBE: ("agent:i", "bridge"), QUERY: ("agent:i",)}),
    ("robot/{i}/cmd", {PUT: ("agent:i",), SERVE: ("agent:i",), SUBSCRIBE: ("world",), QUERY: ("world",)}),
    ("robot/{i}/report", {PUT: ("agent:i",), SERVE: ("agent:i",), SUBSCRIBE: ("coordinator", "bridge"),
                          QUERY: ("coordinator",)}),
    ("robot/{i}/log", {SERVE: ("agent:i",), QUERY: ("coordinator", "launch")}),
    ("coord/plan", {PUT: ("coordinator",), SERVE: ("coordinator",), SUBSCRIBE: ("agent", "launch", "bridge"),
                    QUERY: ("agent", "launch")}),
    ("coord/map", {PUT: ("coordinator",), SERVE: ("coordinator",), SUBSCRIBE: ("agent", "bridge"),
                   QUERY: ("agent", "bridge")}),
    ("coord/coverage", {PUT: ("coordinator",), SERVE: ("coordinator",), SUBSCRIBE: ("agent", "bridge"),
                        QUERY: ("agent", "launch", "bridge")}),
    ("coord/done", {PUT: ("coordinator",), SERVE: ("coordinator",),
                    SUBSCRIBE: ("world", "agent", "launch", "bridge"), QUERY: ("world", "agent", "launch")}),
    ("coord/status", {PUT: ("coordinator",), SUBSCRIBE: ("launch",)}),
    ("coord/state", {SERVE: ("coordinator",), QUERY: ("launch",)}),
    ("control", {PUT: ("launch",), SUBSCRIBE: ("world", "coordinator", "agent")}),
)
# liveliness tokens: each subject but the rogue on its own alive/{role}/{id}/* only; the bridge holds
# none but watches them (it reports a process lost or joined)
TOKEN_ROLES = ("world", "coordinator", "agent", "launch")
WATCH_ROLES = (*TOKEN_ROLES, "bridge")

# zenoh 1.10's access-control message kinds (zenoh_config::AclMessage) and flows
INGRESS, EGRESS = "ingress", "egress"
_AS_ZENOH: dict[str, list[tuple[str, str]]] = {  # verb → (flow, message) the subject needs
    PUT: [(INGRESS, "put")],
    SUBSCRIBE: [(INGRESS, "declare_subscriber"), (EGRESS, "put")],
    QUERY: [(INGRESS, "query"), (EGRESS, "reply")],
    SERVE: [(INGRESS, "declare_queryable"), (INGRESS, "reply"), (EGRESS, "query")],
}
# what every subject but the rogue receives so that routing works: the declarations of others (a
# client learns where subscribers and queryables are), liveliness watching and queries
_ROUTING = [(EGRESS, m) for m in ("declare_subscriber", "declare_queryable", "liveliness_token",
                                  "declare_liveliness_subscriber", "liveliness_query")]


def allowed(who: tuple[str, ...], role: str, node_id: str, i: str | None) -> bool:
    """Does (role, id) count among ``who`` for a key of robot ``i`` (None: not a robot's key)?"""
    for w in who:
        if w == role:
            return True
        if w == "agent:i" and role == "agent" and i is not None and node_id == i:
            return True
    return False


def rows(robots: int) -> list[tuple[str, dict[str, tuple[str, ...]], str | None]]:
    """The table with ``{i}`` expanded to the robot ids: (key, verb → who, robot id or None)."""
    out: list[tuple[str, dict[str, tuple[str, ...]], str | None]] = []
    for key, verbs in TABLE:
        if "{i}" in key:
            out += [(key.replace("{i}", str(i)), verbs, str(i)) for i in range(robots)]
        else:
            out.append((key, verbs, None))
    return out


def may(role: str, node_id: str, verb: str, key: str, robots: int) -> bool:
    """Does the table let (role, id) do ``verb`` on the relative ``key``? (the test's oracle)"""
    if verb == LIVELINESS:
        return role in TOKEN_ROLES and key.startswith(f"alive/{role}/{node_id}/")
    for k, verbs, i in rows(robots):
        if k == key:
            return allowed(verbs.get(verb, ()), role, node_id, i)
    return False


def rights(prefix: str, role: str, node_id: str, robots: int) -> dict[tuple[str, str], list[str]]:
    """(flow, zenoh message kind) → the absolute key expressions (role, id) may use them on."""
    out: dict[tuple[str, str], list[str]] = {}

    def add(fm: tuple[str, str], ke: str) -> None:
        exprs = out.setdefault(fm, [])
        if ke not in exprs:
            exprs.append(ke)

    for key, verbs in TABLE:
        for verb, who in verbs.items():
            if "{i}" not in key:
                ids: list[str | None] = [None] if allowed(who, role, node_id, None) else []
            elif allowed(who, role, node_id, None):  # every robot's key: one wildcard rule (a wildcard
                ids = ["*"]                               # declaration, robot/*/cmd, needs it)
            else:  # agent i: its own robot's keys only
                ids = [str(i) for i in range(robots) if allowed(who, role, node_id, str(i))]
            for i in ids:
                for fm in _AS_ZENOH[verb]:
                    add(fm, f"{prefix}/{key if i is None else key.replace('{i}', i)}")
    if role in TOKEN_ROLES:
        add((INGRESS, "liveliness_token"), f"{prefix}/alive/{role}/{node_id}/*")
    if role in WATCH_ROLES:
        for m in ("declare_liveliness_subscriber", "liveliness_query"):
            add((INGRESS, m), f"{prefix}/alive/**")
        for fm in _ROUTING:
            add(fm, f"{prefix}/**")
    return out


def ros_rights(role: str, domain: int) -> dict[tuple[str, str], list[str]]:
    """The ROS 2 side of ``--ros2``: (flow, message) → key expressions on ROS domain ``domain``'s keys.

    The bridge puts only on ROS data keys ``D/**``, declares its graph tokens on ``@ros2_lv/D/**`` and,
    for its TRANSIENT_LOCAL publishers (zenoh-ext AdvancedPublisher), serves their caches and holds
    their detection tokens under ``D/**/@adv/**``. The ROS client (``ros``) reads those keys and
    declares its graph and detection tokens; it may put and serve nothing, so nothing it sends becomes
    any process's input. Both receive what the ROS keys carry. Other roles get nothing here."""
    data, graph, adv = f"{int(domain)}/**", f"@ros2_lv/{int(domain)}/**", f"{int(domain)}/**/@adv/**"
    ros = [data, graph, adv]
    read = ("declare_subscriber", "declare_liveliness_subscriber", "query", "liveliness_query")
    receive = ("put", "reply", "query", "declare_subscriber", "declare_queryable", "liveliness_token",
               "declare_liveliness_subscriber", "liveliness_query")
    if role not in ("bridge", "ros"):
        return {}
    out: dict[tuple[str, str], list[str]] = {(INGRESS, m): list(ros) for m in read}
    out.update({(EGRESS, m): list(ros) for m in receive})
    out[(INGRESS, "liveliness_token")] = [graph, adv]
    if role == "bridge":
        out[(INGRESS, "put")] = [data, adv]
        out[(INGRESS, "declare_queryable")] = [adv]
        out[(INGRESS, "reply")] = [data, adv]  # a cache's reply carries the sample's own key (D/TOPIC/…)
    return out


def acl(prefix: str, subjects: list[dict[str, Any]], grants: dict[str, dict[tuple[str, str], list[str]]]
        ) -> dict[str, Any]:
    """The ``access_control`` section: default deny; ``subjects`` as zenoh takes them (each with an
    ``id``), ``grants``: subject id → (flow, message) → key expressions."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for sid, g in grants.items():
        own = []
        for (flow, message), exprs in sorted(g.items()):
            rid = f"{sid}:{flow}:{message}"
            rules.append({"id": rid, "permission": "allow", "flows": [flow], "messages": [message],
                          "key_exprs": list(exprs)})
            own.append(rid)
        if own:
            policies.append({"id": f"{sid}:policy", "rules": own, "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _who(who: tuple[str, ...]) -> str:
    return ", ".join("agent i" if w == "agent:i" else "every agent" if w == "agent" else w for w in who) or "—"


def markdown() -> str:
    """The table as docs/SECURITY.md shows it (a test checks the page holds exactly this text)."""
    lines = ["| key (under `hs/{run}/`) | put | subscribe | query | serve (queryable, reply) |",
             "|---|---|---|---|---|"]
    for key, verbs in TABLE:
        lines.append(f"| `{key.replace('{i}', 'i')}` | " + " | ".join(_who(verbs.get(v, ())) for v in VERBS[:4]) + " |")
    lines.append("| `alive/{role}/{id}/*` | liveliness token: its own only (" + ", ".join(TOKEN_ROLES)
                 + "); every one of them and the bridge may watch and query `alive/**` | | | |")
    return "\n".join(lines) + "\n"
