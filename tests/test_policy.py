"""The table of roles (launch/policy.py) against a real router: every role × every key × put, subscribe,
query, serve and liveliness, allowed and refused exactly as the table says, and docs/SECURITY.md shows
the table the policy is generated from.

The router runs the generated policy of ``launch.secure`` with one more subject, ``audit-0`` (a
certificate of the run's CA), which may do everything: the test's instrument to send to and observe
every subject. The policy of the real subjects is the one the run uses, unchanged.

Refusals are bounded by markers, not by sleeping: each subject does its forbidden and allowed actions
and then one more it is allowed (its marker); an allowed one is waited for (bounded), and by the time
the marker and every allowed message sent after the forbidden ones are through, a forbidden one let
through would be visible (Zenoh does not promise order across keys, so this bound is a practical one,
backed by a wildcard subscription that must see nothing beyond the table). The rogue may do nothing at
all, so it has no marker: its checks run first and are bounded by the other subjects'.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from hysense.launch import certs, policy
from hysense.launch.secure import DICTIONARY, ROUTER_FILE, make_credentials, process_config, subject, subjects, username
from hysense.runtime import keys
from tests.helpers import run_id, wait_until
from tests.test_secure import WAIT, SecureNet, secure_router

pytestmark = pytest.mark.timeout(240)

ROBOTS = 2
NONE = zenoh.ConsolidationMode.NONE  # every reply (another queryable's must not hide the one we look for)
KEYS = [k for k, _, _ in policy.rows(ROBOTS)]
SUBJECTS = subjects(ROBOTS)
# a marker per verb: something the subject may do that the audit session sees (None: the rogue)
MARK_PUT = {"world": "world/tick", "coordinator": "coord/status", "agent": "robot/{id}/cmd", "launch": "control"}
MARK_SUB = {"world": "robot/0/cmd", "coordinator": "world/tick", "agent": "coord/plan", "launch": "coord/done"}
MARK_SERVE = {"world": "world/truth", "coordinator": "coord/state", "agent": "robot/{id}/log"}


def put(bus: object, key: str, payload: bytes) -> None:
    """A reliable put (the default, DROP, may lose one under load: a refusal would be inferred)."""
    bus.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)  # type: ignore[attr-defined]


def _mark(table: dict[str, str], role: str, nid: str) -> str | None:
    m = table.get(role)
    return m.replace("{id}", nid) if m else None


def add_audit(cred: Path, run: str) -> None:
    """Give ``cred``'s router one more subject, ``audit-0``, allowed everything on the run's keys."""
    cert = certs.x509.load_pem_x509_certificate((cred / certs.CA_CERT).read_bytes())
    key = certs.serialization.load_pem_private_key((cred / certs.CA_KEY).read_bytes(), None)
    certs.issue(cred, (cert, key), "audit-0")
    certs.write_private(cred / "audit-0.json5", process_config(cred, "audit-0", "audit-password"))
    certs.write_private(cred / DICTIONARY, (cred / DICTIONARY).read_text() + "audit-0:audit-password\n")
    cfg = json.loads((cred / ROUTER_FILE).read_text())
    acl = cfg["access_control"]
    acl["subjects"].append(subject("audit-0"))
    every = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
             "declare_liveliness_subscriber", "liveliness_query"]
    acl["rules"].append({"id": "audit", "permission": "allow", "flows": ["ingress", "egress"], "messages": every,
                         "key_exprs": [f"{keys.prefix(run)}/**"]})
    acl["policies"].append({"id": "audit", "rules": ["audit"], "subjects": ["audit-0"]})
    certs.write_private(cred / ROUTER_FILE, json.dumps(cfg))


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureNet]:
    tmp = tmp_path_factory.mktemp("policy")
    run = run_id("pol")
    cred = make_credentials(tmp / "secure", run, ROBOTS, keep_ca_key=True)
    add_audit(cred, run)
    with secure_router(tmp, ROBOTS, cred=cred, run=run) as n:
        yield n


class Seen:
    def __init__(self) -> None:
        self.items: set[tuple[str, bytes]] = set()
        self.cv = threading.Condition()

    def add(self, key: str, payload: bytes) -> None:
        with self.cv:
            self.items.add((key, payload))
            self.cv.notify_all()

    def wait(self, item: tuple[str, bytes], timeout: float = WAIT) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: item in self.items, timeout)


def expected(role: str, nid: str, verb: str) -> set[str]:
    return {k for k in KEYS if policy.may(role, nid, verb, k, ROBOTS)}


def _order(subs: list[tuple[str, str]]) -> list[tuple[str, str]]:
    return sorted(subs, key=lambda s: s[0] != "rogue")  # the rogue first: the others' markers bound it


# ---------------------------------------------------------------- the doc and the oracle


def test_security_md_shows_the_table_the_policy_is_made_from() -> None:
    text = (Path(__file__).resolve().parent.parent / "docs" / "SECURITY.md").read_text()
    assert policy.markdown() in text


def test_the_table_says_what_the_issue_asks() -> None:
    assert not policy.may("agent", "0", policy.QUERY, "world/truth", ROBOTS)  # only the launcher scores
    assert policy.may("launch", "0", policy.QUERY, "world/truth", ROBOTS)
    assert not policy.may("agent", "0", policy.QUERY, "robot/1/log", ROBOTS)  # nor other robots' logs
    assert policy.may("coordinator", "0", policy.QUERY, "robot/1/log", ROBOTS)  # the coordinator reads logs
    assert not policy.may("agent", "0", policy.PUT, "robot/1/cmd", ROBOTS)
    assert not policy.may("agent", "0", policy.SUBSCRIBE, "robot/1/obs", ROBOTS)
    assert all(not policy.may("rogue", "0", v, k, ROBOTS) for v in policy.VERBS for k in KEYS)


# ---------------------------------------------------------------- against the router


def test_put(net: SecureNet) -> None:
    audit = net.bus("audit", 0)
    seen = Seen()
    audit.session.declare_subscriber(net.k("**"), lambda s: seen.add(str(s.key_expr), s.payload.to_bytes()))
    got: dict[str, set[str]] = {}
    for role, nid in _order(SUBJECTS):
        who = username(role, nid)
        s = net.bus(role, nid, inc=2)
        mark = _mark(MARK_PUT, role, nid)
        if mark:
            assert wait_until(lambda s=s, mark=mark: (put(s, net.k(mark), b"probe"),
                                                       seen.wait((net.k(mark), b"probe"), 0.05))[1], WAIT)
        for k in KEYS:
            put(s, net.k(k), f"{who}|{k}".encode())
        if mark:
            put(s, net.k(mark), f"{who}|mark".encode())
            assert seen.wait((net.k(mark), f"{who}|mark".encode()))
    for role, nid in SUBJECTS:
        who = username(role, nid)
        for k in expected(role, nid, policy.PUT):
            seen.wait((net.k(k), f"{who}|{k}".encode()))
        got = {k for k in KEYS if (net.k(k), f"{who}|{k}".encode()) in seen.items}
        assert got == expected(role, nid, policy.PUT), who


seen_run: list[str] = []


def test_subscribe(net: SecureNet) -> None:
    audit = net.bus("audit", 0, inc=3)
    seen_run[:] = [net.run]
    checks: list[tuple] = []
    for role, nid in _order(SUBJECTS):
        who = username(role, nid)
        s = net.bus(role, nid, inc=3)
        seen = Seen()

        def keep(tag: str | None, seen: Seen = seen) -> zenoh.handlers.Callback:
            return lambda x: seen.add(tag or str(x.key_expr), x.payload.to_bytes())

        mark = _mark(MARK_SUB, role, nid)
        wide = s.session.declare_subscriber(net.k("**"), lambda x, seen=seen: seen.add("wide:" + str(x.key_expr), b""))
        subs = [s.session.declare_subscriber(net.k(k), keep(None)) for k in KEYS]
        # every key it may subscribe to delivers (the router knows those declarations) ...
        for k in sorted(expected(role, nid, policy.SUBSCRIBE)):
            assert wait_until(lambda k=k, seen=seen: (put(audit, net.k(k), b"probe"),
                                                       seen.wait((net.k(k), b"probe"), 0.05))[1], WAIT), (who, k)
        # ... then a put on every key, and the marker after them, on the same session
        for k in KEYS:
            put(audit, net.k(k), f"audit|{k}".encode())
        if mark:
            put(audit, net.k(mark), b"end")
            assert seen.wait((net.k(mark), b"end"))
        checks.append((who, role, nid, seen, mark, [*subs, wide]))
        if mark:
            check(*checks.pop())
    for c in checks:  # the rogue's, once every other subject's markers are through
        check(*c)


def check(who: str, role: str, nid: str, seen: Seen, mark: str | None, subs: list) -> None:
    for k in expected(role, nid, policy.SUBSCRIBE):
        seen.wait((f"hs/{seen_run[0]}/{k}", f"audit|{k}".encode()))
    got = {k for k in KEYS if (f"hs/{seen_run[0]}/{k}", f"audit|{k}".encode()) in seen.items}
    assert got == expected(role, nid, policy.SUBSCRIBE), who
    # a wildcard subscription gets no more than the table lets through
    assert {i[0][5:] for i in seen.items if i[0].startswith("wide:")} <= \
        {f"hs/{seen_run[0]}/{k}" for k in [*got, *([mark] if mark else [])]}, who
    # (the subscribers stay until the session closes: an undeclaration racing the next subject's
    # declarations would make the audit session's writer-side filter drop a put)


def test_query(net: SecureNet) -> None:
    audit = net.bus("audit", 0, inc=4)
    everything = audit.session.declare_queryable(net.k("**"), lambda q: q.reply(q.key_expr, b"audit"))
    launcher = net.bus("launch", 0, inc=4)
    assert wait_until(lambda: any(r.ok for r in launcher.session.get(net.k("world/truth"), timeout=1.0)), WAIT)
    for role, nid in _order(SUBJECTS):
        s = net.bus(role, nid, inc=4)
        pending = {k: s.session.get(net.k(k), timeout=3.0, consolidation=NONE) for k in KEYS}  # (all at once)
        got = {k for k, rx in pending.items() if any(r.ok is not None for r in rx)}
        assert got == expected(role, nid, policy.QUERY), username(role, nid)
    everything.undeclare()


def test_serve(net: SecureNet) -> None:
    audit = net.bus("audit", 0, inc=5)
    seen = Seen()
    audit.session.declare_subscriber(net.k("control"), lambda s: seen.add("control", s.payload.to_bytes()))
    later: list[tuple] = []
    for role, nid in _order(SUBJECTS):
        who = username(role, nid)
        s = net.bus(role, nid, inc=5)
        mark = _mark(MARK_SERVE, role, nid)
        qs = [s.session.declare_queryable(net.k(k), lambda q, who=who: q.reply(q.key_expr, who.encode()))
              for k in sorted(KEYS, key=lambda k: k == mark)]  # the marker's key last, as in test_subscribe
        if mark:  # its last declaration answers: every earlier one is known to the router
            assert wait_until(lambda mark=mark: any(r.ok for r in audit.session.get(net.k(mark), timeout=1.0,
                                                                                   consolidation=NONE)), WAIT)
        elif role == "launch":  # no queryable of its own: its put after the declarations marks them
            assert wait_until(lambda s=s: (put(s, net.k("control"), b"served"),
                                           seen.wait(("control", b"served"), 0.05))[1], WAIT)
        else:  # the rogue: asked once the others are through
            later.append((who, role, nid, qs))
            continue
        ask(audit, net, who, role, nid, qs)
    for c in later:
        ask(audit, net, *c)


def ask(audit: object, net: SecureNet, who: str, role: str, nid: str, qs: list) -> None:
    pending = {k: audit.session.get(net.k(k), timeout=3.0, consolidation=NONE)  # type: ignore[attr-defined]
               for k in KEYS}
    got = {k for k, rx in pending.items() if any(r.ok is not None and r.ok.payload.to_bytes() == who.encode()
                                                  for r in rx)}
    assert got == expected(role, nid, policy.SERVE), who  # (the queryables stay, as in test_subscribe)


def test_liveliness(net: SecureNet) -> None:
    audit = net.bus("audit", 0, inc=6)
    tokens: set[str] = set()
    cv = threading.Condition()

    def on_token(s: zenoh.Sample) -> None:
        with cv:
            (tokens.add if s.kind == zenoh.SampleKind.PUT else tokens.discard)(str(s.key_expr))
            cv.notify_all()

    audit.session.liveliness().declare_subscriber(net.k("alive/**"), on_token, history=True)
    mine = audit.session.liveliness().declare_token(net.k("alive/audit/0/6"))
    rogue: list[tuple[int, list]] = []
    for n, (role, nid) in enumerate(_order(SUBJECTS)):
        s = net.bus(role, nid, inc=6)
        inc = 100 + n
        held = [s.session.liveliness().declare_token(keys.alive(net.run, r, i, inc)) for r, i in SUBJECTS]
        own = keys.alive(net.run, role, nid, inc)
        if role in policy.TOKEN_ROLES:  # its marker: one more token of its own, declared last
            mark = keys.alive(net.run, role, nid, inc + 1000)
            held.append(s.session.liveliness().declare_token(mark))
            with cv:
                assert cv.wait_for(lambda mark=mark: mark in tokens, WAIT)
            with cv:
                got = {t for t in tokens if t.endswith(f"/{inc}")}
            assert got == {own}, username(role, nid)
        else:
            rogue.append((inc, held))
        # and it may watch the others' tokens (the rogue may not)
        watched = [r for r in s.session.liveliness().get(net.k("alive/**"), timeout=3.0) if r.ok is not None]
        assert (net.k("alive/audit/0/6") in {str(r.ok.key_expr) for r in watched}) == (role in policy.TOKEN_ROLES)
        if role in policy.TOKEN_ROLES:
            for t in held:
                t.undeclare()
    for inc, held in rogue:  # once every other subject's marker is through
        with cv:
            assert not any(t.endswith(f"/{inc}") for t in tokens)
        for t in held:
            t.undeclare()
    mine.undeclare()
