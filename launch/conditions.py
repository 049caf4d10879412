"""The sweep's conditions, each a named set of ``hysense run`` options (EVALUATION.md, "Baselines"),
and its jobs: one (condition, seed) run each."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

# The cap of greedy-capped: at most this many accurate readings of one target (coordinator.max_reads). To be
# chosen on development seeds only (``hysense sweep … --conditions greedy-nearest --set coordinator.max_reads=K``
# for each K: a sweep's --set comes after the condition's own options, so it wins).
GREEDY_CAP = 2

# name → the ``hysense run`` options that make it (launch/cli.py; "set" is one ``--set KEY=VALUE``). Every option
# is explicit, so that a scenario's own defaults cannot leak into a condition.
CONDITIONS: dict[str, dict[str, str]] = {
    # the paper's Table I
    "info-known": {"policy": "info", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "info-unknown": {
        "policy": "info",
        "known-targets": "none",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # the paper's row 3 ("the expected information value was not considered"), two readings
    "info-flat": {"policy": "info-flat", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "explore-only": {
        "policy": "explore-only",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # a random target anywhere on the map: discards distance as well as information (not the paper's row 3)
    "random-assignment": {
        "policy": "random-assignment",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    # beyond the paper (EVALUATION.md "Baselines to beat"), and the coordinator's better rule
    "lawnmower": {
        "policy": "lawnmower",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
    "greedy-nearest": {
        "policy": "greedy-nearest",
        "known-targets": "all",
        "known-obstacles": "all",
        "assignment": "paper",
    },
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
    "info-gain": {"policy": "info-gain", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    "info-voi": {"policy": "info-voi", "known-targets": "all", "known-obstacles": "all", "assignment": "paper"},
    # issue 17: exploring an unmapped workspace by the team's coverage grid (agents/frontier.py)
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


def resolve_conditions(spec: str) -> list[str]:
    """``table1``, ``all`` or a comma-separated list of condition names."""
    if spec in CONDITION_SETS:
        return list(CONDITION_SETS[spec])
    names = [ALIASES.get(s.strip(), s.strip()) for s in spec.split(",") if s.strip()]
    bad = [n for n in names if n not in CONDITIONS]
    if bad or not names:
        raise ValueError(
            f"unknown condition {bad[0] if bad else spec!r}; expected table1, all or a comma-separated "
            f"list of {', '.join(CONDITIONS)}"
        )
    return list(dict.fromkeys(names))


def condition_overrides(name: str, extra: Sequence[str] = ()) -> list[str]:
    """The scenario overrides a condition's run makes, with ``extra`` (a sweep's ``--set`` values) in the
    order ``hysense run`` applies them: every ``--set`` (the condition's first), then the named options."""
    o = CONDITIONS[name]
    out = ([o["set"]] if "set" in o else []) + list(extra)
    out += [f'mission.policy="{o["policy"]}"', f'prior.targets="{o["known-targets"]}"',
           f'prior.obstacles="{o["known-obstacles"]}"', f'coordinator.assignment="{o["assignment"]}"',
           f'planner.explore="{o.get("explore", "paper")}"']
    return out


def condition_args(name: str) -> list[str]:
    """The ``hysense run`` options of a condition (``--explore paper``, (16), unless it says otherwise)."""
    return [x for k, v in {"explore": "paper", **CONDITIONS[name]}.items() for x in (f"--{k}", v)]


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
) -> list[Job]:
    """Seed-major order, so that a sweep cut short still has paired seeds. Paths are made absolute
    (a run may execute in a code snapshot's directory)."""
    jobs = []
    scenario = str(Path(scenario).resolve())
    for seed in seeds:
        for c in conditions:
            run_dir = (out / "runs" / c / f"s{seed}").resolve()
            args = [scenario, "--seed", str(seed), "--quiet", "--out", str(run_dir), *condition_args(c)]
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
