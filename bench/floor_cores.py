"""The real shells with null cores, for ``bench.bench_floor``: ``python -m hysense.bench.floor_cores ROLE NODE-ARGS``.

ROLE is ``world``, ``coordinator`` or ``agent``; the node arguments are those of ``python -m hysense.world``
and the others (runtime/node.py). Each process is the real shell (``WorldNode``, ``CoordinatorNode``,
``AgentNode``: its subscriptions, joins, gap repair, liveliness, puts and queryables), with only its
pure core swapped for one that does no domain work:

- :class:`NullWorld`: senses once, at set-up (real scans, neighbours, sightings and measurements of
  the scenario's starts), then every tick hands out those Observations again with k and t of the
  tick; a step only advances k (no physics);
- :class:`NullCoordinator`: a report changes nothing but the robot's mode; every plan is the same:
  each target of the scenario with its polygon and a uniform belief, one assignment per robot;
- the agent's automaton (:func:`null_step`): every decision is the same command, (0.5, 0.1), in
  EXPLORE, with no tree; the agent's core around it (its known map, its log, its report) is real.

The world and the coordinator get theirs through the shells' ``make_sim`` and ``make_core``; run
from a checkout whose shells have no such hook (``bench_floor --shells DIR``), by the name the
shell's module constructs its core with.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence

import msgspec
import numpy as np

from hysense.agents import automaton
from hysense.coordinator.core import Coordinator
from hysense.coordinator.node import CoordinatorNode
from hysense.runtime.messages import Observation, Plan, PlanTarget, Report
from hysense.runtime.node import NodeArgs, parse_node_args
from hysense.runtime.scenario import Scenario
from hysense.world.node import WorldNode
from hysense.world.sim import WorldSim


class NullWorld(WorldSim):
    """A world that senses once and never moves: the shell's traffic without its work."""

    def __init__(self, scenario: Scenario, redeliver: bool = False):
        super().__init__(scenario, redeliver=False)
        self._obs = {o.robot: o for o in super().sense(range(len(scenario.starts)))}
        self._poses = super().poses()

    def sense(self, robots: Iterable[int] | None = None) -> list[Observation]:
        want = self._obs if robots is None else robots
        k, t = self.k, self.t
        return [msgspec.structs.replace(self._obs[r], k=k, t=t) for r in want if r in self._obs]

    def step(self, commands: Mapping[int, tuple[float, float]] | None = None) -> None:
        self.k += 1

    def poses(self) -> np.ndarray:
        return self._poses

    def ack(self, robot: int, k: int) -> None:
        pass


class NullCoordinator(Coordinator):
    """A coordinator that fuses nothing and plans the same every tick."""

    def __init__(self, scenario: Scenario, incarnation: int = 0):
        super().__init__(scenario, incarnation)
        sc = self.scenario
        n = len(sc.sensor_model.classes)
        self._targets = [PlanTarget(id=t.id, polygon=[(float(x), float(y)) for x, y in t.polygon],
                                    z_range=(float(t.z_range[0]), float(t.z_range[1])), belief=[1.0 / n] * n,
                                    value=1.0, entropy=1.0, classified=False, condition=None) for t in sc.targets]
        ids = [t.id for t in sc.targets]
        self._assign = {r: [ids[r % len(ids)]] for r in range(sc.robots.count)} if ids else {}
        self._modes: dict[int, str] = {}

    def on_report(self, rep: Report) -> bool:
        self.k = max(self.k, rep.k)
        self._modes[rep.robot] = rep.mode
        return False

    def make_plan(self, k: int) -> Plan:
        self.k = max(self.k, k)
        return Plan(k=k, version=1, incarnation=self.incarnation, assignments=self._assign, targets=self._targets,
                    obstacles_version=self.reg.map_version, robot_modes=dict(self._modes), classified=0,
                    goal=len(self._targets), coverage_version=self.coverage.version)

    def done(self, k: int) -> None:
        return None


def null_step(state: automaton.AgentState, inputs: automaton.Inputs,
              ctx: automaton.Context) -> tuple[automaton.AgentState, automaton.Decision]:
    """The automaton's step replaced: the same command every tick, in EXPLORE, no tree."""
    return state, automaton.Decision(v=0.5, w=0.1, mode="explore", goal=None, avoiding=False, rotating=False,
                                     tree_updated=False, events=())


class NullWorldNode(WorldNode):
    def make_sim(self, sc: Scenario) -> WorldSim:
        return NullWorld(sc)


class NullCoordinatorNode(CoordinatorNode):
    def make_core(self, sc: Scenario) -> Coordinator:
        return NullCoordinator(sc, self.incarnation)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    role = argv.pop(0) if argv else ""
    if role == "world":
        import hysense.world.node as wn

        if not hasattr(wn.WorldNode, "make_sim"):  # (a checkout whose shell has no hook: its module's name)
            wn.WorldSim = NullWorld  # type: ignore[misc]  # an older shell has no hook: replace its class
            return wn.WorldNode.main(argv)
        return NullWorldNode.main(argv)
    if role == "coordinator":
        import hysense.coordinator.node as cn

        args: NodeArgs = parse_node_args(argv, prog="python -m hysense.bench.floor_cores coordinator")
        if not hasattr(cn.CoordinatorNode, "make_core"):
            cn.Coordinator = NullCoordinator  # type: ignore[misc]  # an older shell has no hook: replace its class
            return cn.CoordinatorNode(args).run()
        return NullCoordinatorNode(args).run()
    if role == "agent":
        automaton.step = null_step  # (the agent's core calls automaton.step: its decision is all it skips)
        from hysense.agents.node import main as agent_main

        return agent_main(argv)
    print(f"python -m hysense.bench.floor_cores: role {role!r}: expected world, coordinator or agent", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
