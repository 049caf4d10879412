"""Key expressions of a run: everything lives under ``hs/{run}/``.

Every key a process publishes, subscribes to, queries or declares as a liveliness token is built
here, so that a client in another language can read the whole key space from docs/PROTOCOL.md.
"""

from __future__ import annotations

import re

ROOT = "hs"
_RUN_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
ROLES = ("world", "coordinator", "agent", "launch", "router", "rogue")


def check_run_id(run: str) -> str:
    """Return ``run`` if it can stand in a key expression, else raise ValueError."""
    if not _RUN_RE.match(run):
        raise ValueError(f"run id {run!r}: expected 1-64 characters of [A-Za-z0-9_-]")
    return run


def prefix(run: str) -> str:
    return f"{ROOT}/{check_run_id(run)}"


def tick(run: str) -> str:
    return f"{prefix(run)}/world/tick"


def obs(run: str, robot: int | str) -> str:
    return f"{prefix(run)}/robot/{robot}/obs"


def cmd(run: str, robot: int | str) -> str:
    return f"{prefix(run)}/robot/{robot}/cmd"


def report(run: str, robot: int | str) -> str:
    return f"{prefix(run)}/robot/{robot}/report"


def log(run: str, robot: int | str) -> str:
    return f"{prefix(run)}/robot/{robot}/log"


def plan(run: str) -> str:
    return f"{prefix(run)}/coord/plan"


def known_map(run: str) -> str:
    return f"{prefix(run)}/coord/map"


def coverage(run: str) -> str:
    """Latched coverage grid of the coordinator (Coverage)."""
    return f"{prefix(run)}/coord/coverage"


def done(run: str) -> str:
    return f"{prefix(run)}/coord/done"


def status(run: str) -> str:
    """Coordinator's live metrics for the launcher's progress line (classified, eta so far)."""
    return f"{prefix(run)}/coord/status"


def coord_state(run: str) -> str:
    """Queryable of the coordinator: fused measurement ids and beliefs (CoordState)."""
    return f"{prefix(run)}/coord/state"


def truth(run: str) -> str:
    return f"{prefix(run)}/world/truth"


def control(run: str) -> str:
    return f"{prefix(run)}/control"


def alive(run: str, role: str, node_id: int | str, incarnation: int) -> str:
    return f"{prefix(run)}/alive/{role}/{node_id}/{incarnation}"


def alive_all(run: str) -> str:
    return f"{prefix(run)}/alive/**"


def parse_alive(run: str, key: str) -> tuple[str, str, int] | None:
    """``hs/{run}/alive/{role}/{id}/{inc}`` → (role, id, incarnation), or None if it is not one."""
    head = f"{prefix(run)}/alive/"
    if not key.startswith(head):
        return None
    parts = key[len(head):].split("/")
    if len(parts) != 3:
        return None
    role, node_id, inc = parts
    try:
        return role, node_id, int(inc)
    except ValueError:
        return None


def robot_of(run: str, key: str) -> int | None:
    """The robot id in ``hs/{run}/robot/{id}/...``, or None."""
    head = f"{prefix(run)}/robot/"
    if not key.startswith(head):
        return None
    try:
        return int(key[len(head):].split("/", 1)[0])
    except ValueError:
        return None


# the keys that messages are put on (docs/PROTOCOL.md §3), relative to hs/{run}/: what a bus fault
# (drop, delay, duplicate) or the garbage publisher can touch. Replies of queryables and liveliness
# tokens are not puts; ``{i}`` is a robot id.
PUT_KEYS = ("world/tick", "robot/{i}/obs", "robot/{i}/cmd", "robot/{i}/report", "coord/plan", "coord/map",
            "coord/coverage", "coord/done", "coord/status", "control")
_HEADS = ("world", "robot", "coord", "control")


def put_keys(robots: int) -> list[str]:
    """Every concrete key of :data:`PUT_KEYS` for robots 0 … robots−1, relative to ``hs/{run}/``."""
    return [k.format(i=i) for k in PUT_KEYS for i in (range(robots) if "{i}" in k else [0])]


def check_fault_pattern(pattern: str, robots: int) -> list[str]:
    """The concrete relative keys a fault's key pattern touches; ValueError (one line saying what was
    expected) when it touches none: written with the ``hs/{run}/`` prefix, naming a key, role or robot
    that does not exist, or matching only keys nothing puts on."""
    import zenoh

    expected = (f"expected a pattern relative to hs/{{run}}/ matching one of {', '.join(PUT_KEYS)} "
                f"(robot ids 0..{robots - 1})")
    parts = pattern.split("/")
    if parts[0] == ROOT:
        raise ValueError(f"{pattern!r} is written with the {ROOT}/{{run}}/ prefix; patterns are relative to it: "
                         f"write e.g. robot/*/report, not {ROOT}/**/robot/*/report")
    if parts[0] not in (*_HEADS, "*", "**") and "*" not in parts[0] and "$" not in parts[0]:
        raise ValueError(f"{pattern!r}: no key that messages are put on starts with {parts[0]!r}; {expected}")
    if parts[0] == "robot" and len(parts) > 1 and parts[1].isdigit() and int(parts[1]) >= robots:
        raise ValueError(f"{pattern!r}: robot {parts[1]} does not exist: expected a robot id 0..{robots - 1} "
                         f"({robots} robots) or *")
    try:
        ke = zenoh.KeyExpr(pattern)
    except Exception as exc:  # zenoh.ZError: not a key expression
        raise ValueError(f"{pattern!r} is not a key expression ({exc}); {expected}") from None
    hit = [k for k in put_keys(robots) if ke.intersects(zenoh.KeyExpr(k))]
    if not hit:
        raise ValueError(f"{pattern!r} matches no key that messages are put on; {expected}")
    return hit
