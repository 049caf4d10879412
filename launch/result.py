"""``result.json`` of a run: the mission's figures from the truth, the coordinator's final state and
what the processes left in ``DIR/state`` (docs/INTERNALS.md lists its keys; README has them all).

W0 and W1 are counted by ``runtime.prior.w_count`` over the starting and final beliefs (with τ under
the stopping rules "classified" and "budget"); η, the classified, confirmed and wrong targets, the
score and its curve (the coordinator's ``CoordState.curve`` joined with the world's true classes)
and the lost measurements by launch/score.py. Measurements are counted
from the agents' persisted logs as well as from the coordinator, so that a reading of an agent that
died is not lost from the count.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from hysense.launch.supervisor import pid_alive
from hysense.runtime.agentlog import LOG_GLOB

if TYPE_CHECKING:
    from hysense.launch.run import RunOptions
    from hysense.runtime.scenario import Scenario

log = logging.getLogger("hysense.run")


class Launcher(Protocol):
    """What :func:`build_result` and :func:`score_record` read of a run's launcher (``launch.mission.Mission``,
    or whatever else drives a run and keeps the same account of it)."""

    @property
    def o(self) -> RunOptions: ...
    @property
    def s(self) -> Scenario: ...
    @property
    def out(self) -> Path: ...
    @property
    def t_wall0(self) -> float: ...  # time.monotonic() at the start
    @property
    def first_tick_wall(self) -> float | None: ...
    @property
    def done_wall(self) -> float | None: ...
    @property
    def done(self) -> Any: ...  # the coordinator's Done, None before it
    @property
    def sim_t(self) -> float: ...
    @property
    def tick_k(self) -> int: ...
    @property
    def stop_reason(self) -> str | None: ...
    @property
    def fail_reason(self) -> str | None: ...
    @property
    def events(self) -> list[dict]: ...
    @property
    def recorder_summary(self) -> dict[str, Any] | None: ...
    @property
    def fault_plan(self) -> Any: ...  # a launch.faults plan (its report()), None without faults
    @property
    def sup(self) -> Any: ...  # its ``children``: the processes' records


def build_result(m: Launcher, got: dict[str, Any], wall: float, rrd: Path | None) -> dict[str, Any]:
    from hysense.launch.score import (
        CURVE_COLUMNS,
        correct_and_wrong,
        entropy_bits,
        eta,
        gone_with_agents,
        lost_ids,
        score,
        score_curve,
        starting_beliefs,
        unreported_measurements,
        w_count,
    )

    s = m.s
    truth = got.get("truth")
    coord = got.get("coord")
    beliefs = {int(k): list(v) for k, v in (coord.beliefs.items() if coord else [])}
    tclasses = dict(truth.classes) if truth else {}
    wrong: int | None
    confirmed, wrong, classified = correct_and_wrong(beliefs, tclasses, s.coordinator.tau)
    start = starting_beliefs(s)
    final = {**start, **beliefs}  # a target the coordinator never heard of is where it started
    tau = s.coordinator.tau if s.mission.stop in ("classified", "budget") else None
    w0 = w_count(start, tclasses, tau)
    w1 = w_count(final, tclasses, tau)
    curve = score_curve(coord.curve, start, tclasses, s.coordinator.tau) if coord and truth else []
    if truth is None:  # without the truth nothing can be scored right or wrong
        w0, w1, wrong = 0, 0, None
    distance = sum(r.distance for r in truth.robots) if truth else 0.0
    damage: dict[str, dict[str, int]] = {}
    held: dict[tuple[int, int], int] = read_persisted_logs(m.out / "state", damage)  # id -> tick taken
    for lg in got["logs"].values():
        held.update((tuple(mm.id), mm.k) for mm in lg.measurements)
    fused = [tuple(x) for x in coord.fused] if coord else []
    done = m.done
    # the mission's last tick: Done's (the coordinator fuses nothing taken after it), and no later than
    # the truth's (the world reports as things stood at Done's k when it still can, else at its end)
    until = min(truth.k, done.k) if truth is not None and done is not None else (truth.k if truth else None)
    # went with an agent that died or stopped holding them: not lost by the runtime, named apart
    gone = gone_with_agents(truth.gone_holding, fused, until) if truth is not None and coord else set()
    lost = lost_ids(held, fused, until=until) - gone
    budget = s.mission.stop == "budget"
    completed = bool(done is not None and done.reason in ("goal", "budget") and m.fail_reason is None)
    if done is not None and done.reason == "time_limit":
        if budget:
            reason = f"the time limit of {s.world.time_limit:.0f} s passed before the budget was spent " \
                     f"({budget_text(s)}), {done.classified} targets classified"
        else:
            n_stop = done.measured if s.mission.stop == "measured" else done.classified
            reason = f"the time limit of {s.world.time_limit:.0f} s passed with {n_stop}/" \
                     f"{s.coordinator.goal} targets {s.mission.stop}"
    elif done is not None and done.reason not in ("goal", "budget"):
        reason = f"the coordinator ended the mission: {done.reason}"
    elif m.fail_reason:
        reason = m.fail_reason
    elif m.stop_reason:
        reason = m.stop_reason
    elif truth is None:
        reason = "the world did not answer the truth query"
    elif budget and done is not None and done.reason == "budget":
        reason = f"budget spent ({budget_text(s)}) at t = {done.t:.1f} s: {done.classified} targets classified"
    elif budget:
        reason = f"every target classified before the budget ({budget_text(s)}) was spent"
    else:
        reason = f"goal reached: {done.measured if s.mission.stop == 'measured' and done else classified} " \
                 f"targets {s.mission.stop}"
    accurate: dict[int, int] = {}  # target → accurate readings fused
    fused_set = set(fused)
    seen: set[tuple[int, int]] = set()
    for lg in got["logs"].values():
        for mm in lg.measurements:
            mid = tuple(mm.id)
            if mm.sensor == "accurate" and mid in fused_set and mid not in seen:
                seen.add(mid)
                accurate[mm.target] = accurate.get(mm.target, 0) + 1
    conds = dict(truth.conditions) if truth else {}
    per_target = [{"id": t.id, "prior": [round(x, 6) for x in start[t.id]],
                   "posterior": [round(x, 6) for x in final[t.id]], "true_class": tclasses.get(t.id),
                   "condition": conds.get(t.id), "condition_known": t.condition_known,
                   "survey_readings": len(t.survey or ()), "accurate_readings": accurate.get(t.id, 0)}
                  for t in s.targets]
    processes = [c.record() for c in m.sup.children]
    result: dict[str, Any] = {
        "run_id": m.o.run_id,
        "scenario": s.name,
        "scenario_file": s.source,
        "seed": s.seed,
        "robots": s.robots.count,
        "policy": s.mission.policy,
        "assignment": s.coordinator.assignment,
        "known_targets": "all" if s.prior.targets == "all" else s.prior.targets,
        "known_obstacles": "all" if s.prior.obstacles == "all" else s.prior.obstacles,
        # distributed: every role its own process over Zenoh; local: all in the launcher's (engine/)
        "engine": getattr(m, "engine", "distributed"),
        "mode": "realtime" if m.o.realtime > 0 else "lockstep",
        "realtime": m.o.realtime,
        "topology": m.o.mode,
        "sched": m.o.sched_policy,
        "completed": completed,
        "reason": reason,
        "ticks": (truth.k if truth else max(m.tick_k, 0)),
        "done_k": done.k if done is not None else None,  # the tick the coordinator's Done names
        "sim_time": round(truth.t if truth else m.sim_t, 3),
        "wall_time": round(wall, 3),
        "startup_wall": round(m.first_tick_wall - m.t_wall0, 3) if m.first_tick_wall else None,
        "mission_wall": round(m.done_wall - m.first_tick_wall, 3) if m.done_wall and m.first_tick_wall else None,
        "stop": s.mission.stop,
        "W0": w0,
        "W1": w1,
        "classified": classified,
        "measured": done.measured if done is not None else None,
        "goal": s.coordinator.goal,
        "wrong": wrong,
        # the score a user reads (launch/score.py): confirmed − mission.wrong_cost · wrong, at the mission's end
        "confirmed": confirmed if truth else None,
        "score": score(confirmed, wrong, s.mission.wrong_cost) if truth and wrong is not None else None,
        "wrong_cost": s.mission.wrong_cost,
        "budget": {"distance": s.mission.budget, "time": s.mission.budget_time} if s.mission.stop == "budget" else None,
        "entropy": round(sum(entropy_bits(b) for b in final.values()), 4),  # bits, summed over every target
        "curve_columns": list(CURVE_COLUMNS),
        "curve": curve,  # one row per tick at which a belief changed, and the mission's end (score_curve)
        "distance": round(distance, 3),
        "distance_per_robot": {str(r.id): round(r.distance, 3) for r in truth.robots} if truth else {},
        "eta": round(eta(w1, w0, distance), 6),
        "coverage": got.get("coverage"),  # share of the free workspace G has seen
        "coverage_grid": got.get("coverage_grid"),  # the coordinator's last Coverage
        "collisions": sum(truth.collisions.values()) if truth else None,
        "collisions_by_type": dict(truth.collisions) if truth else {},
        "measurements": {"wide": truth.measurements_wide if truth else 0,
                         "accurate": truth.measurements_accurate if truth else 0},
        # held by an agent, taken up to the mission's last tick, and not fused (after Done nothing is owed)
        "lost_measurements": len(lost) if coord else None,
        # which ones (robot, seq, tick taken), the first 20: what to look for in the logs
        "lost_sample": sorted([*i, held[i]] for i in lost)[:20] if coord else None,
        # taken by the world up to Done but never fused: in flight when a process was killed
        "unreported_measurements": unreported_measurements(truth.measurements_wide + truth.measurements_accurate,
                                                           fused, held, truth.k, gone) if truth and coord else None,
        # taken up to Done and sent to a robot whose agent died or stopped before it logged them, with
        # no incarnation back to be sent them again: lost with the process by the fault, not by the runtime
        "gone_with_agents": len(gone) if truth and coord else None,
        "gone_sample": sorted(gone)[:20] if truth and coord else None,
        "refusion_error": coord.refusion_error if coord else None,
        "ignored_commands": truth.ignored_commands if truth else None,
        "watchdog_stops": truth.watchdog_stops if truth else None,
        "held_ticks": truth.held_ticks if truth else None,  # lockstep ticks stepped after a step timeout
        "processes": processes,
        "trajectory_hash": truth.trajectory_hash if truth else None,
        "rrd": str(rrd) if rrd else None,
        "recorder": m.recorder_summary,
        "events": m.events,
        "beliefs": {str(k): [round(x, 6) for x in v] for k, v in sorted(beliefs.items())},
        "true_classes": {str(k): v for k, v in sorted(tclasses.items())},
        "targets": per_target,
    }
    result["rejected"] = read_rejected(m.out / "state")
    result["damaged_logs"] = damage  # agent logs with a cut tail or corrupt bytes: what each dropped
    if m.fault_plan is not None:
        result.update(m.fault_plan.report(m, result))
    orphans = [pid for c in m.sup.children for pid in c.pids if pid_alive(pid)]
    result["orphans"] = orphans
    lockstep = m.o.realtime <= 0
    result["invariants"] = {
        "mission_completed": completed,
        # lockstep: no tick was stepped on held commands, so the run is the seed's trajectory
        # (realtime runs are not repeatable by design: null)
        "deterministic": (truth is not None and result["held_ticks"] == 0) if lockstep else None,
        # every measurement taken up to Done was fused: none held by an agent and unfused (lost), none
        # taken by the world and never reported (unreported)
        "no_lost_measurements": result["lost_measurements"] == 0 and result["unreported_measurements"] == 0,
        "no_collisions": result["collisions"] == 0,
        "no_orphan_process": not orphans,
        "no_stale_command_applied": bool(truth is not None and getattr(truth, "stale_applied", 0) == 0),
        "beliefs_rebuilt_exactly": bool(coord is not None and coord.refusion_error < 1e-9),
        "faults_injected": not any(f.get("not_injected") for f in result.get("faults", [])),
    }
    return result


def score_record(m: Launcher, got: dict[str, Any]) -> Any:
    """The mission's score curve as a ``ScoreCurve`` record for the recording's Progress view (None
    without the truth or the coordinator's state): the rows :func:`build_result` puts in ``curve``."""
    from hysense.launch.score import score, score_curve, starting_beliefs
    from hysense.runtime.records import ScoreCurve, ScorePoint

    truth, coord = got.get("truth"), got.get("coord")
    if truth is None or coord is None:
        return None
    s = m.s
    rows = score_curve(coord.curve, starting_beliefs(s), dict(truth.classes), s.coordinator.tau)
    points = []
    for row in rows:  # [tick, distance, confirmed, wrong, entropy]
        k, confirmed, wrong = int(row[0]), int(row[2]), int(row[3])
        points.append(ScorePoint(k, k * s.world.dt, row[1], confirmed, wrong,
                                 score(confirmed, wrong, s.mission.wrong_cost), row[4]))
    return ScoreCurve(points)


def budget_text(s: Scenario) -> str:
    """The mission's budget in words: "150 m of team distance", "60 s", or both."""
    parts = []
    if s.mission.budget is not None:
        parts.append(f"{s.mission.budget:g} m of team distance")
    if s.mission.budget_time is not None:
        parts.append(f"{s.mission.budget_time:g} s of sim time")
    return " or ".join(parts)


# exit status of `hysense run` (README, "Exit status"; the CLI's help)
EXIT_OK = 0  # the mission completed and every invariant holds
EXIT_FAILED = 1  # the mission did not complete (the reason is on the summary line)
EXIT_USAGE = 2  # bad input: nothing was started
EXIT_INVARIANTS = 3  # the mission completed, but an invariant failed (named on the summary line)


def failed_invariants(result: dict[str, Any]) -> list[str]:
    """The invariants that are False (None: does not apply to this run, e.g. ``deterministic`` in realtime)."""
    return [k for k, v in (result.get("invariants") or {}).items() if v is False]


def exit_status(result: dict[str, Any]) -> int:
    """0, 1 or 3 (``EXIT_*``): a run that completed but broke an invariant does not pass for a good one."""
    if not result.get("completed"):
        return EXIT_FAILED
    return EXIT_INVARIANTS if failed_invariants(result) else EXIT_OK


def summary_line(result: dict[str, Any]) -> str:
    """The one line a run ends with: the outcome, the figures, and every count that says the run is
    not what it seems when it is not zero (held ticks, watchdog stops of live robots, lost and
    unreported measurements, those gone with an agent, faults not injected, failed invariants)."""
    line = (f"{'completed' if result['completed'] else 'FAILED'}: {result['reason']}; "
            f"W1={result['W1']} wrong={result['wrong']} D={result['distance']:.1f} m "
            f"η={result['eta']:.4f} (efficiency, targets per m){_score_part(result)} "
            f"collisions={result['collisions']} "
            f"sim {result['sim_time']:.1f} s in {result['wall_time']:.1f} s wall")
    for key, words in (("held_ticks", "held ticks (not the seed's trajectory)"),
                       ("watchdog_stops", "watchdog stops of live robots"),
                       ("lost_measurements", "lost measurements"),
                       ("unreported_measurements", "unreported measurements"),
                       ("gone_with_agents", "measurements gone with an agent that died or stopped holding them")):
        n = result.get(key)
        if n:
            line += f"; {n} {words}"
    missed = [f["spec"] for f in result.get("faults", []) if f.get("not_injected")]
    if missed:  # a fault that did not happen must not pass for one the fleet survived
        line += f"; faults NOT injected: {', '.join(missed)}"
    bad = failed_invariants(result)
    if bad and result.get("completed"):
        line += f"; invariants FAILED: {', '.join(bad)}"
    return line


def _score_part(result: dict[str, Any]) -> str:
    """The summary line's score of a budgeted mission (confirmed − wrong_cost · wrong), where it has one."""
    if result.get("stop") != "budget" or result.get("score") is None:
        return ""
    return f" score={result['score']:g} (confirmed {result.get('confirmed')} − wrong {result.get('wrong')})"


def write_result(path: Path, result: dict[str, Any]) -> None:
    """Write ``result.json`` atomically: a reader (or a crash) sees the old file or the new one, never
    half of one (a temporary file in the same directory, fsynced, then ``os.replace``)."""
    import os

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as fh:
            fh.write(json.dumps(result, indent=1, default=str))
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def read_rejected(state_dir: Path) -> dict[str, int]:
    """Bad messages refused by the nodes' subscribers, per key (DIR/state/rejected-*.json)."""
    total: dict[str, int] = {}
    for p in sorted(state_dir.glob("rejected-*.json")):
        try:
            counts = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        for key, n in counts.items():
            total[key] = total.get(key, 0) + int(n)
    return dict(sorted(total.items()))


def read_persisted_logs(state_dir: Path, damage: dict[str, dict[str, int]] | None = None
                        ) -> dict[tuple[int, int], int]:
    """Measurement ids in the agents' persisted logs (DIR/state/agent-*.msgpack: a stream of AgentLog
    records, docs/PROTOCOL.md), dead agents' included, each with the tick it was taken at. A file
    with a cut tail or corrupt bytes is read as far as it goes (runtime/agentlog.py), and what it
    dropped goes into ``damage`` by file name."""
    from hysense.runtime.agentlog import scan_agent_log

    ids: dict[tuple[int, int], int] = {}
    for p in sorted(state_dir.glob(LOG_GLOB)):
        try:
            scan = scan_agent_log(p.read_bytes())
        except OSError as exc:
            log.warning("reading %s: %s", p, exc)
            if damage is not None:
                damage[p.name] = {"unreadable": 1}
            continue
        if scan.dropped_bytes and damage is not None:
            damage[p.name] = scan.summary()
        for rec in scan.records:
            for mm in rec.measurements:
                ids[(int(mm.id[0]), int(mm.id[1]))] = int(mm.k)
    return ids
