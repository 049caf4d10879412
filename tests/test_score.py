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
