"""The progress line of ``hysense run``: pure functions of the scenario and what the coordinator's status
(while running) or the scored result (at the end) says, so the last refresh matches result.json."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hysense.runtime.messages import Status
    from hysense.runtime.scenario import Scenario


def share(s: Scenario, sim_t: float) -> str:
    """How far the mission is through its time limit, or through its time budget: "( 40 % of 900 s)"."""
    limit = s.world.time_limit
    if s.mission.stop == "budget" and s.mission.budget_time is not None:
        limit = s.mission.budget_time
    return f"({100.0 * min(sim_t, limit) / limit:3.0f} % of {limit:g} s)" if limit > 0 else ""


def _distance(s: Scenario, d: float) -> str:
    """Team distance, and of the distance budget where the mission has one."""
    text = f"{d:.1f} m"
    if s.mission.stop == "budget" and s.mission.budget is not None:
        text += f" of {s.mission.budget:g} m ({100.0 * min(d, s.mission.budget) / s.mission.budget:.0f} %)"
    return text


def running_line(s: Scenario, st: Status | None, sim_t: float, wall: float) -> str:
    """While the mission runs, from the coordinator's last Status (None before the first one). The
    coordinator does not know the truth, so η here assumes every classification is right."""
    goal = st.goal if st else s.coordinator.goal
    classified = st.classified if st else 0
    distance = st.distance if st else 0.0
    if s.mission.stop == "budget":
        cls = f"classified {classified}/{len(s.targets)}"
    elif s.mission.stop == "measured":
        cls = f"classified {classified} | measured {st.measured if st else 0}/{goal}"
    else:
        cls = f"classified {classified}/{goal}"
    eta = f"{classified / distance:.3f}" if distance > 0 else "-"
    return (f"sim {sim_t:7.1f} s {share(s, sim_t)} | {cls} | η≈{eta} (assuming correct) | "
            f"distance {_distance(s, distance)} | wall {wall:5.1f} s")


def final_line(s: Scenario, result: dict[str, Any]) -> str:
    """The last refresh, from the scored result: the counts, D, η and (on a budget mission) the score
    that result.json holds."""
    goal = s.coordinator.goal
    if s.mission.stop == "budget":
        cls = (f"confirmed {result.get('confirmed')} | wrong {result.get('wrong')} | "
               f"score {result.get('score')}")
    elif s.mission.stop == "measured":
        cls = f"classified {result.get('classified', 0)}/{goal} | measured {result.get('measured', 0)}/{goal}"
    else:
        cls = f"classified {result.get('classified', 0)}/{goal}"
    t = float(result.get("sim_time") or 0.0)
    eta = result.get("eta")
    eta_text = f" | η={eta:.3f}" if isinstance(eta, (int, float)) else ""
    return (f"sim {t:7.1f} s {share(s, t)} | {cls}{eta_text} | distance "
            f"{_distance(s, float(result.get('distance') or 0.0))} | wall {result.get('wall_time', 0.0):5.1f} s")
