"""Key expressions of a run: everything lives under ``hs/{run}/`` (DESIGN §2).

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
