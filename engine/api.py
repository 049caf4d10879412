"""The library API: a mission in this process, stepped a tick at a time or run to its end, read
between ticks (in the spirit of PettingZoo's parallel API: one call is one tick of every robot).

    from hysense.engine.api import Mission

    m = Mission.from_file("scenarios/paper.toml", seed=0, robots=3)
    while not m.over:
        step = m.step()           # Observation k → Command k and Report k of every robot, Plan k
    m.poses()                     # {robot: (x, y, θ)}
    m.beliefs()                   # {target: [P(class 0), …]}, the coordinator's
    m.score()                     # confirmed, wrong, classified, score (against the truth)
    m.result()                    # the figures of result.json

Stepped without ``actions`` a mission is exactly ``hysense run --engine local`` (and so a distributed
lockstep run) of the same scenario, seed and overrides: the same trajectory hash. ``actions`` lets a
caller drive robots itself: (v, w) for those robots replaces their agents' commands at that tick
(the agents still act and report; the run is then the caller's, not the seed's).
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hysense.engine.local import LocalEngine, TickOutput
from hysense.runtime.scenario import Scenario, load_scenario


class Mission:
    """One mission of ``scenario`` (the full scenario, with truth) in this process. ``out``: a
    directory for the agents' measurement logs and :meth:`result` (default: a temporary one)."""

    def __init__(self, scenario: Scenario, out: str | Path | None = None):
        self.scenario = scenario
        self.out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="hysense-mission-"))
        (self.out / "state").mkdir(parents=True, exist_ok=True)
        self.t_wall0 = time.monotonic()
        self.engine = LocalEngine(scenario, self.out)

    @classmethod
    def from_file(cls, path: str | Path, seed: int | None = None, robots: int | None = None,
                  overrides: Sequence[str] = (), out: str | Path | None = None) -> Mission:
        """A mission of the scenario file ``path`` with ``overrides`` (``KEY=VALUE`` as ``--set`` takes
        them, e.g. ``'mission.policy="greedy-nearest"'``), ``seed`` and ``robots`` (robots.count)."""
        ov = list(overrides) + ([f"robots.count={int(robots)}"] if robots is not None else [])
        return cls(load_scenario(path, seed=seed, overrides=ov), out)

    # ------------------------------------------------------------------ stepping

    @property
    def k(self) -> int:
        """The tick the next :meth:`step` takes."""
        return self.engine.k

    @property
    def over(self) -> bool:
        """Done came (the goal, the budget, the time limit), or sim time ran out without one."""
        return self.engine.over

    def step(self, actions: Mapping[int, tuple[float, float]] | None = None) -> TickOutput:
        """One tick of every robot (``engine.local.LocalEngine.tick``); ``actions``: module docstring."""
        return self.engine.tick(actions)

    def run(self, max_ticks: int | None = None) -> int:
        """Step until the mission is over (or ``max_ticks`` more ticks); the ticks taken."""
        n = 0
        while not self.over and (max_ticks is None or n < max_ticks):
            self.step()
            n += 1
        return n

    # ------------------------------------------------------------------ reading

    def poses(self) -> dict[int, tuple[float, float, float]]:
        """Every robot's pose (x, y, θ) now, at the start of tick :attr:`k`."""
        return {r: (float(p[0]), float(p[1]), float(p[2])) for r, p in enumerate(self.engine.poses())}

    def beliefs(self) -> dict[int, list[float]]:
        """The coordinator's belief over the classes of every target it knows."""
        return {int(j): [float(x) for x in b] for j, b in self.engine.coordinator.reg.beliefs().items()}

    def modes(self) -> dict[int, str]:
        """Every robot's mode (explore, exploit, idle) as its last tick decided."""
        return {c.robot: c.last_decision.mode if c.last_decision is not None else "explore"
                for c in self.engine.agents}

    def score(self) -> dict[str, float]:
        """The score against the truth now: targets classified (max belief ≥ τ), confirmed (with the true
        class), wrong, and confirmed − mission.wrong_cost · wrong; the team's distance (m)."""
        from hysense.launch.score import correct_and_wrong, score

        sc = self.scenario
        truth = sc.true_classes()
        confirmed, wrong, classified = correct_and_wrong(self.beliefs(), truth, sc.coordinator.tau)
        return {"classified": classified, "confirmed": confirmed, "wrong": wrong,
                "score": score(confirmed, wrong, sc.mission.wrong_cost),
                "distance": float(self.engine.world.physics.distance.sum())}

    def result(self) -> dict[str, Any]:
        """The figures ``result.json`` holds (``launch.result.build_result``), as things stand: at Done
        once the mission is over."""
        from hysense.engine.run import collect, launcher_for
        from hysense.launch.result import build_result
        from hysense.launch.run import RunOptions, new_run_id

        sc = self.scenario
        opts = RunOptions(scenario=sc, out=self.out, run_id=new_run_id(sc.name, sc.seed), record=False,
                          progress=False)
        m = launcher_for(opts, self.engine, self.t_wall0)
        return build_result(m, collect(self.engine), time.monotonic() - self.t_wall0, None)

    def close(self) -> None:
        """Close the agents' logs (the mission can be read, not stepped, afterwards)."""
        self.engine.close()

    def __enter__(self) -> Mission:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
