"""The offline mission model (coordinator/offline.py): missions end, are repeatable, and score like the
launcher."""

from __future__ import annotations

from pathlib import Path

import pytest

from hysense.coordinator.offline import configure, simulate
from hysense.runtime.scenario import load_scenario

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


@pytest.mark.parametrize("policy,rule", [("info", "paper"), ("info", "hungarian"), ("random", None),
                                         ("greedy-nearest", None)])
def test_offline_mission_reaches_the_goal_and_is_repeatable(policy: str, rule: str | None) -> None:
    sc = configure(load_scenario(PAPER, seed=3), policy, rule)
    a, b = simulate(sc), simulate(sc)
    assert a == b  # seeded: same scenario, same mission
    assert a.reason == "goal" and a.classified >= sc.coordinator.goal
    assert a.correct + a.wrong == a.classified and a.distance > 0
    assert a.eta == pytest.approx(a.correct / a.distance)


def test_offline_refuses_the_public_view() -> None:
    with pytest.raises(ValueError):
        simulate(load_scenario(PAPER, seed=0).public())


def test_offline_time_limit_ends_a_mission_that_cannot_reach_its_goal() -> None:
    sc = load_scenario(PAPER, seed=0, overrides=["world.time_limit=5", "coordinator.goal=12"])
    r = simulate(configure(sc, "lawnmower"))
    assert r.reason == "time_limit" and r.t == pytest.approx(5.0)
