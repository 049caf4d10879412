"""launch/score.py: the counts result.json reports beside η."""

from __future__ import annotations

from hysense.launch.score import lost_measurements


def test_lost_counts_held_and_unfused_measurements_of_the_mission_only() -> None:
    fused = [(0, 0), (0, 1), (1, 0)]
    # ids alone: every held measurement the coordinator lacks is lost
    assert lost_measurements([(0, 0), (0, 1), (1, 0), (1, 1)], fused) == 1
    # with the tick each was taken at: one taken after the mission's last tick (the world stepped past
    # Done before Done reached it) is owed to no one; one taken at that tick still is
    held = {(0, 0): 3, (0, 1): 9, (1, 0): 4, (1, 1): 10, (2, 0): 11}
    assert lost_measurements(held, fused, until=10) == 1  # (1, 1); (2, 0) came after Done
    assert lost_measurements(held, fused, until=11) == 2
    assert lost_measurements(held, fused) == 2  # no end tick known: all count
    assert lost_measurements(held, fused + [(1, 1)], until=10) == 0


def test_unreported_counts_the_missions_measurements_the_coordinator_lacks() -> None:
    from hysense.launch.score import unreported_measurements

    held = {(0, 0): 3, (0, 1): 9, (1, 0): 11}  # (1, 0) was taken after Done at tick 10
    # the world counts 3 up to tick 10; the coordinator fused two of them and the late one
    assert unreported_measurements(3, [(0, 0), (0, 1), (1, 0)], held, until=10) == 1
    assert unreported_measurements(2, [(0, 0), (0, 1), (1, 0)], held, until=10) == 0  # the late one is not counted
    assert unreported_measurements(3, [(0, 0), (9, 9)], held, until=10) == 1  # unknown tick: in time


def test_what_went_with_a_dead_agent_is_named_apart_from_lost_and_unreported() -> None:
    """A measurement sent to a robot whose agent died before logging it (no Command acknowledged it,
    no incarnation came back) is the fault's loss: counted as gone, not as lost or unreported; one of
    them the coordinator fused anyway (the agent had logged it) is no loss at all."""
    from hysense.launch.score import gone_with_agents, lost_ids, unreported_measurements

    holding = [(1, 4, 8), (1, 5, 9), (1, 6, 12)]  # (robot, seq, k); Done at k = 10
    fused = [(0, 0), (1, 4)]
    gone = gone_with_agents(holding, fused, until=10)
    assert gone == {(1, 5)}  # (1, 4) was fused; (1, 6) was taken after Done
    held = {(0, 0): 3, (1, 4): 8, (1, 5): 9}  # a stopped agent continued after the mission and logged (1, 5)
    assert lost_ids(held, fused, until=10) == {(1, 5)} and lost_ids(held, fused, until=10) - gone == set()
    # the world took 3 up to Done: (0, 0) and (1, 4) fused, (1, 5) gone with robot 1's agent
    assert unreported_measurements(3, fused, held, until=10) == 1
    assert unreported_measurements(3, fused, held, until=10, gone=gone) == 0
    assert unreported_measurements(4, fused, held, until=10, gone=gone) == 1  # another one is still unreported
    assert gone_with_agents(holding, fused, until=None) == {(1, 5), (1, 6)}
