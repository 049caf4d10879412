"""The robots' agents as the world sees them (world/fleet.py) and what a tick applies (world.sim.drive),
driven by direct calls: which commands are taken, what an older incarnation's are, who is live, the
watchdog, a robot whose agent is gone, the counts the truth reports. No bus, no processes."""

from __future__ import annotations

from hysense.runtime.bus import Peer
from hysense.runtime.messages import Command
from hysense.world.fleet import Fleet, someone_live
from hysense.world.sim import drive


def cmd(k: int, robot: int, inc: int = 1, v: float = 0.5, w: float = 0.1) -> Command:
    return Command(k=k, robot=robot, incarnation=inc, v=v, w=w)


def fleet(n: int = 3, lockstep: bool = True) -> Fleet:
    f = Fleet(n, lockstep, timeout=0.05)
    for r in range(n):
        f.on_token(str(r), 1, True)
    return f


def test_drive_applies_the_newest_commands_through_the_watchdog_and_stops_the_gone() -> None:
    newest = {0: (10, 0.5, 0.1), 1: (4, 0.7, 0.0), 2: (10, 0.3, -0.2)}
    cmds, stopped = drive(10, newest, 5, {0, 1}, 4)
    assert cmds == {0: (0.5, 0.1), 1: (0.0, 0.0), 2: (0.0, 0.0), 3: (0.0, 0.0)}
    assert stopped == [1]  # robot 1's command is 6 ticks old; 2 is gone (stopped, not counted), 3 never commanded
    cmds, stopped = drive(10, newest, 6, {0, 1, 2}, 3)
    assert cmds == {0: (0.5, 0.1), 1: (0.7, 0.0), 2: (0.3, -0.2)} and stopped == []


def test_a_command_is_taken_only_on_its_own_robot_key_for_a_robot_of_the_scenario() -> None:
    f = fleet()
    assert f.on_command(1, cmd(0, 1))
    assert not f.on_command(2, cmd(0, 1))  # robot 1's command on robot 2's key
    assert not f.on_command(None, cmd(0, 1))  # on no robot's key
    assert not f.on_command(3, cmd(0, 3))  # no robot 3 in a fleet of three
    assert f.counts()["ignored_commands"] == 0  # (those are refused, not counted as stale)
    assert set(f.cmds.peek(0)) == {1}


def test_an_older_incarnation_is_refused_and_counted_and_a_new_one_starts_afresh() -> None:
    f = fleet()
    assert f.on_command(0, cmd(0, 0, inc=1))
    f.on_token("0", 2, True)  # robot 0's agent restarted
    assert 0 not in f.cmds.latest()  # its predecessor's newest command is forgotten
    assert not f.on_command(0, cmd(1, 0, inc=1))
    assert f.counts()["ignored_commands"] == 1
    assert f.on_command(0, cmd(1, 0, inc=2))
    assert f.cmds.latest()[0].incarnation == 2
    f.on_token("0", 1, False)  # the old token times out: the new one is still live
    assert f.live() == [0, 1, 2]
    f.on_token("x", 1, True)  # not a robot index: ignored
    assert f.live() == [0, 1, 2]


def test_live_is_the_robots_whose_newest_incarnation_holds_a_token() -> None:
    f = Fleet(0, True)  # before the scenario is loaded: no robot
    f.on_token("0", 1, True)
    assert f.live() == []
    f.n = 2
    f.on_token("1", 1, True)
    f.on_token("5", 1, True)  # beyond the scenario's robots
    assert f.live() == [0, 1]
    f.on_token("1", 1, False)
    assert f.live() == [0]


def test_applied_counts_the_live_robots_the_watchdog_stops() -> None:
    f = fleet()
    for r in range(3):
        f.on_command(r, cmd(0, r, v=0.1 * (r + 1)))
    f.on_command(0, cmd(8, 0))
    f.on_token("2", 1, False)  # robot 2's agent is gone
    cmds, stopped = f.applied(8, 5)
    assert cmds == {0: (0.5, 0.1), 1: (0.0, 0.0), 2: (0.0, 0.0)} and stopped == [1]
    f.held()
    assert f.counts() == {"ignored_commands": 0, "watchdog_stops": 1, "held_ticks": 1}
    assert f.summary() == "1 ticks held; 1 watchdog stops; 0 commands of an older incarnation ignored"


def test_realtime_takes_each_robots_newest_whatever_its_k() -> None:
    f = fleet(2, lockstep=False)
    f.on_command(0, cmd(5, 0, v=0.2))
    f.on_command(0, cmd(3, 0, v=0.9))  # an older one arriving late does not replace it
    f.on_command(1, cmd(4, 1, v=0.4))
    cmds, stopped = f.applied(6, 3)
    assert cmds == {0: (0.2, 0.1), 1: (0.4, 0.1)} and stopped == []


def test_token_events_are_handed_over_once() -> None:
    f = Fleet(2, True)
    f.on_token("0", 3, True)
    f.on_token("0", 3, False)
    assert f.take_events() == [("INFO", "agent 0 incarnation 3 joined"), ("WARN", "agent 0 incarnation 3 lost")]
    assert f.take_events() == []


def test_someone_live_is_an_agent_or_the_coordinator() -> None:
    assert not someone_live([Peer("world", "0", 1), Peer("launch", "0", 1), Peer("router", "0", 1)])
    assert someone_live([Peer("world", "0", 1), Peer("agent", "2", 1)])
    assert someone_live([Peer("coordinator", "0", 1)])
