"""The sweep's conditions, each a named set of ``hysense run`` options,
and its jobs: one (condition, seed) run each."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hysense.runtime import policies

# The cap of greedy-capped: at most this many accurate readings of one target (coordinator.max_reads),
# chosen on budget.toml's development seeds 100-119 among K = 1…4 by mean score (docs/RESULTS.md, "The
# baseline of record"), then fixed. A sweep's ``--set coordinator.max_reads=K`` comes after the condition's
# own, so it wins.
GREEDY_CAP = 1


def policy_condition(policy: str) -> dict[str, str]:
    """The condition of a policy's own name (each built-in policy but ``info``, whose is ``info-known``; a
    plug-in's when a sweep names it): the policy with every target and obstacle known, the paper's
    assignment and exploration (16)."""
    return {"policy": policy, "known-targets": "all", "known-obstacles": "all", "assignment": "paper"}


# name → the ``hysense run`` options that make it (launch/cli_run.py; "set" is one ``--set KEY=VALUE``). Every option
# is explicit, so that a scenario's own defaults cannot leak into a condition.
CONDITIONS: dict[str, dict[str, str]] = {
    # the paper's Table I (its row 3, two readings: info-flat and explore-only, below)
    "info-known": policy_condition("info"),
    "info-unknown": {
        "policy": "info",
        "known-targets": "none",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # every other built-in policy under its own name (runtime/policies.py)
    **{p.name: policy_condition(p.name) for p in policies.BUILTIN if p.name != "info"},
    # the distance race without the sink of re-reading hopeless targets: greedy-nearest, at most GREEDY_CAP
    # accurate readings of a target
    "greedy-capped": {
        "policy": "greedy-nearest",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
        "set": f"coordinator.max_reads={GREEDY_CAP}",
    },
    "info-hungarian": {
        "policy": "info",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "hungarian",
    },
    # exploring an unmapped workspace by the team's coverage grid (agents/frontier.py)
    "info-unknown-frontier": {"policy": "info", "known-targets": "none", "known-obstacles": "all",
                              "assignment": "paper", "explore": "frontier"},
    "info-blind": {"policy": "info", "known-targets": "none", "known-obstacles": "none", "assignment": "paper",
                   "explore": "frontier"},
    "info-blind-paper": {"policy": "info", "known-targets": "none", "known-obstacles": "none",
                         "assignment": "paper", "explore": "paper"},
}
ALIASES = {"random-known": "random-assignment"}  # old condition names → names
CONDITION_SETS: dict[str, tuple[str, ...]] = {
    "table1": ("info-known", "info-unknown", "info-flat", "explore-only", "random-assignment"),
    "all": tuple(CONDITIONS),
}


Table = dict[str, dict[str, Any]]


def with_policies(names: Sequence[str], table: Table) -> Table:
    """``table`` with a condition (``policy_condition``) for each of ``names`` that is no condition (nor an
    alias or set) but a policy of the registry (runtime/policies.py; a plug-in is not imported here)."""
    known = set(policies.names())
    out = dict(table)
    for n in (s.strip() for s in names):
        if n and n not in out and n not in ALIASES and n not in CONDITION_SETS and n in known:
            out[n] = policy_condition(n)
    return out


def resolve_conditions(spec: str, table: Table | None = None) -> list[str]:
    """``table1``, ``all`` or a comma-separated list of condition names (of ``table``: the conditions
    and a sweep's variants)."""
    table = CONDITIONS if table is None else table
    if spec in CONDITION_SETS:
        return list(CONDITION_SETS[spec])
    names = [ALIASES.get(s.strip(), s.strip()) for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in table]
    if bad or not names:
        raise ValueError(
            f"unknown condition {bad[0] if bad else spec!r}; expected table1, all or a comma-separated "
            f"list of {', '.join(table)} or of the policies {', '.join(policies.names())}"
        )
    return list(dict.fromkeys(names))


def parse_variant(spec: str, table: Table | None = None) -> tuple[str, dict[str, Any]]:
    """``NAME=CONDITION:KEY=VALUE[:KEY=VALUE…]``: a condition of the sweep's own, CONDITION with these
    scenario overrides (after the condition's own), e.g. ``cap1=greedy-nearest:coordinator.max_reads=1``.
    Raises ValueError naming what is wrong; the overrides themselves are checked with the scenario."""
    table = CONDITIONS if table is None else table
    name, sep, rest = spec.partition("=")
    base, *sets = rest.split(":")
    name, base = name.strip(), base.strip()
    if not sep or not name or not base:
        raise ValueError(f"{spec!r}: expected NAME=CONDITION:KEY=VALUE[:KEY=VALUE…]")
    if name in table or name in ALIASES or name in CONDITION_SETS or "," in name or "/" in name:
        raise ValueError(f"{spec!r}: {name!r} is taken (a condition or set) or has a ',' or '/'")
    if base not in table:
        raise ValueError(f"{spec!r}: unknown condition {base!r}; expected one of {', '.join(table)}")
    bad = [x for x in sets if "=" not in x]
    if not sets or bad:
        raise ValueError(f"{spec!r}: expected KEY=VALUE overrides after the condition, got {bad or 'none'}")
    o = dict(table[base])
    own = o.pop("set", ())
    o["set"] = [*([own] if isinstance(own, str) else own), *(x.strip() for x in sets)]
    return name, o


def _sets(o: dict[str, Any]) -> list[str]:
    v = o.get("set", ())
    return [v] if isinstance(v, str) else list(v)


def condition_overrides(name: str, extra: Sequence[str] = (), table: Table | None = None) -> list[str]:
    """The scenario overrides a condition's run makes, with ``extra`` (a sweep's ``--set`` values) in the
    order ``hysense run`` applies them: every ``--set`` (the condition's first), then the named options."""
    o = (CONDITIONS if table is None else table)[name]
    out = _sets(o) + list(extra)
    out += [f'mission.policy="{o["policy"]}"', f'prior.targets="{o["known-targets"]}"',
           f'prior.obstacles="{o["known-obstacles"]}"', f'coordinator.assignment="{o["assignment"]}"',
           f'planner.explore="{o.get("explore", "paper")}"']
    return out


def condition_args(name: str, table: Table | None = None) -> list[str]:
    """The ``hysense run`` options of a condition (``--explore paper``, (16), unless it says otherwise;
    each of its ``set`` values a ``--set``)."""
    o = {"explore": "paper", **(CONDITIONS if table is None else table)[name]}
    args = [x for k, v in o.items() if k != "set" for x in (f"--{k}", v)]
    return args + [x for v in _sets(o) for x in ("--set", v)]


HARD_TIMEOUT = 3600.0  # s of wall time per run when --run-timeout is not given (hysense run has its own)


@dataclasses.dataclass(frozen=True)
class Job:
    condition: str
    seed: int
    run_dir: Path
    args: tuple[str, ...]  # the ``hysense run`` arguments (after ``run``), paths absolute
    timeout: float  # s of wall time before the sweep stops the run
    code: Path | None = None  # the code the run executes (a snapshot, see snapshot_code); None: this checkout
    code_id: str | None = None  # what that code is (git describe and content hash of the snapshot)


def build_jobs(
    scenario: str,
    seeds: Sequence[int],
    conditions: Sequence[str],
    out: Path,
    robots: int | None = None,
    overrides: Sequence[str] = (),
    run_timeout: float | None = None,
    record: bool = True,
    code: Path | None = None,
    code_id: str | None = None,
    table: Table | None = None,
) -> list[Job]:
    """Seed-major order, so that a sweep cut short still has paired seeds. Paths are made absolute
    (a run may execute in a code snapshot's directory). ``table``: the conditions and variants."""
    jobs = []
    scenario = str(Path(scenario).resolve())
    for seed in seeds:
        for c in conditions:
            run_dir = (out / "runs" / c / f"s{seed}").resolve()
            args = [scenario, "--seed", str(seed), "--quiet", "--out", str(run_dir), *condition_args(c, table)]
            if robots is not None:
                args += ["--robots", str(robots)]
            for o in overrides:
                args += ["--set", o]
            if run_timeout is not None:
                args += ["--timeout", str(run_timeout)]
            if not record:
                args += ["--no-record"]
            timeout = run_timeout + 120.0 if run_timeout is not None else HARD_TIMEOUT
            jobs.append(Job(c, seed, run_dir, tuple(args), timeout, code, code_id))
    return jobs
