"""The scenario's schema: one frozen dataclass per TOML section (``[world]``, ``[robots]``,
``[sensors.wide]``, ``[sensors.accurate]``, ``[sensor_model]``, ``[planner]``, ``[coordinator]``,
``[mission]``, ``[prior]``, ``[generate]``) and per map table (``[[obstacles]]``, ``[[targets]]``).

Each field's default is the value a file that omits the key gets; its comment gives the unit and the
paper's equation where there is one. runtime/scenario.py reads a file into these and assembles them
into a :class:`~hysense.runtime.scenario.Scenario`; docs/SCENARIO.md documents every key.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from hysense.runtime.scenario_checks import GROUND_CLEARANCE


@dataclasses.dataclass(frozen=True)
class WorldCfg:
    size: tuple[float, float] = (50.0, 50.0)  # m, workspace [0, W] × [0, H]
    dt: float = 0.1  # s, one tick (control period, Δt of (9))
    substeps: int = 2  # physics steps per tick
    time_limit: float = 900.0  # s of sim time
    seed: int = 0
    step_timeout: float = 2.0  # s of wall time a lockstep barrier waits before holding
    command_timeout: float = 0.3  # s of sim time a robot drives on one command before its watchdog stops it
    startup_timeout: float = 60.0  # s of wall time the world waits for every participant


@dataclasses.dataclass(frozen=True)
class RobotsCfg:
    count: int = 3
    radius: float = 0.3  # m, disc footprint of the platform A (Pioneer 2DX ≈ 0.44 × 0.38 m)
    mass: float = 9.0  # kg
    v_max: float = 1.0  # m/s
    w_max: float = 1.5  # rad/s
    a_max: float = 1.0  # m/s², linear acceleration limit of the low-level controller
    alpha_max: float = 4.0  # rad/s², angular acceleration limit
    tau_v: float = 0.2  # s, time constant of the first-order velocity tracking
    starts: str | tuple[tuple[float, float, float], ...] = "random"  # "random" or [[x, y, θ], …]
    start_clearance: float = 1.5  # m from obstacles, targets and other robots for random starts


@dataclasses.dataclass(frozen=True)
class WideCfg:
    """G: a half disc of radius ``range`` ahead of the robot, with a range fan of ``rays`` rays."""

    range: float = 10.0  # m, R_G
    fov: float = math.pi  # rad, full angle (π = the paper's half circle)
    rays: int = 16  # n of (12)
    interval: float = 1.0  # s, at most one wide measurement per (robot, target) per interval
    min_baseline: float = 0.0  # m, not in the paper: a new wide reading of a target only once the robot has
    # moved this far (straight line) from where it took its last counted wide reading of that target (0: interval
    # only); readings of a static scene from the same place are not independent evidence


@dataclasses.dataclass(frozen=True)
class AccurateCfg:
    """S: a cone with apex ``apex_height`` above the robot's centre, axis along the heading tilted
    ``elevation`` above the horizontal, half angle ``half_angle``, reach ``range`` from the apex."""

    apex_height: float = 1.0  # m
    apex_forward: float = 0.0  # m, apex offset ahead of the robot centre
    elevation: float = 0.0  # rad, axis above the horizontal (negative looks down)
    half_angle: float = 0.45  # rad
    range: float = 7.0  # m, slant distance from the apex
    interval: float = 1.0  # s, at most one accurate measurement per (robot, target) per interval
    min_baseline: float = 0.0  # m, not in the paper: a new accurate reading of a target only once the robot
    # has moved this far (straight line) from where it took its last reading of that target (0: interval only)


@dataclasses.dataclass(frozen=True)
class SensorModelCfg:
    """(1): X → Z ← λ. ``wide[λ][x][z]`` and ``accurate[λ][x][z]`` are p(z | x, λ)."""

    classes: tuple[str, ...] = ("clutter", "mine_a", "mine_b")
    prior: tuple[float, ...] = (1 / 3, 1 / 3, 1 / 3)
    conditions: tuple[str, ...] = ("good", "poor")
    condition_prior: tuple[float, ...] = (0.7, 0.3)
    wide: tuple[tuple[tuple[float, ...], ...], ...] = (
        ((0.50, 0.25, 0.25), (0.25, 0.50, 0.25), (0.25, 0.25, 0.50)),
        ((0.45, 0.275, 0.275), (0.275, 0.45, 0.275), (0.275, 0.275, 0.45)),
    )
    accurate: tuple[tuple[tuple[float, ...], ...], ...] = (
        ((0.92, 0.04, 0.04), (0.03, 0.90, 0.07), (0.03, 0.07, 0.90)),
        ((0.80, 0.10, 0.10), (0.06, 0.75, 0.19), (0.06, 0.19, 0.75)),
    )


@dataclasses.dataclass(frozen=True)
class PlannerCfg:
    """Parameters of the agent: (5)–(22). Letters are the paper's; where the paper reuses a letter
    for a different constant, the second use has a suffix (``a_w`` for (21), ``e_r``/``f_r`` for (17)).
    Keys without a letter in the paper (margin, kappa, sim_dt, min_step, replan_period) are this
    implementation's and say so."""

    a: float = 0.6  # (13) σ1 = a·v_max/(v + b·v_max), rad: orientation spread of the milestone sampler
    b: float = 0.5  # (13) speed offset (× v_max): σ1 is a/b = 1.2 rad at rest, 0.4 rad at v_max
    c: float = 3.0  # (15) σ2 = c·v/(v + d·v_max), m: spread of the sample distance |l| + l0 of (2)
    d: float = 0.5  # (15) speed offset (× v_max): σ2 is 0 at rest, 2 m at v_max
    a_w: float = 1.5  # (21) heading gain w_c = a·γ, 1/s (saturated at robots.w_max)
    e: float = 1.0  # (22) numerator, m/s; e/f is the upper bound of v_c (also capped at robots.v_max)
    f: float = 1.0  # (22) v_c = e/(f + h·|γ|/(l + m·ρ))
    h: float = 2.0  # (22) heading-error weight: slows down while turning
    l: float = 0.5  # (22) offset of the distance term, m
    m: float = 1.0  # (22) distance weight: faster toward far milestones
    g: float = 1.0  # centrifugal limit |v·w| ≤ g, m/s² (the paper's g after (22))
    k1: float = 1.0  # (17) weight of the targets term
    k2: float = 0.3  # (17) weight of the distance term (scaled down while every sample is beyond the targets'
    # influence, so that far targets still pull: agents/value.py)
    e_r: float = 25.0  # (17) e: target j's influence distance is √e·V(j) by (19): 5 m per bit
    f_r: float = 16.0  # (17) f: the distance term's scale, √f = 4 m
    eta1: float = 4.0  # (5) repulsion scale η1, m: the force outweighs the unit tracking pull within ρ ≈ 1.2 m
    rho0: float = 2.0  # (5) influence distance ρ0 between C-obstacles, m: the potential field takes over
    k: float = 0.3  # (10) speed gain of the field's force, v_c = v + k‖F‖·cos(∠F − θ)
    rho_safe: float = 0.6  # m, not in the paper: an explorer nearer than this (C-space distance) counts in an
    # exploiter's field too, (11) otherwise ignores explorers; 0 is the paper's strict priority
    kappa: float = 0.5  # not in the paper: tangential share of the neighbour repulsion (both veer right,
    # so a head-on pair passes instead of stalling); 0 is the paper's field (6)
    l0: float = 1.0  # (14) safety distance, m: reflexes at or below it get zero weight; (2) offset
    epsilon: float = 0.6  # tree update when the robot is within ε of the new root, m
    samples: int = 24  # milestones sampled per tree update
    horizon: float = 8.0  # s, forward-simulation horizon: a milestone not reached by then is infeasible
    sim_dt: float = 0.2  # s, not in the paper: control period of the forward simulation (zero-order hold)
    min_step: float = 0.8  # m, not in the paper: milestones closer than this are not added
    replan_period: float = 3.0  # s, not in the paper: at most this long on one milestone before regrowing
    margin: float = 0.1  # m, not in the paper: added to the robot radius when inflating the known map
    # EXPLORE's milestone value: "paper" is (16), R(q) = ρ_i(q); "frontier" is the unseen area G would see
    # from q, less what the other robots' goals will see, per metre (agents/frontier.py)
    explore: Literal["paper", "frontier"] = "paper"
    dwell: bool = True  # not in the paper: in EXPLOIT, hold still while the accurate FOV meets an assigned
    # target (measurements keep coming at the sensor's interval; moving on would only add distance)


@dataclasses.dataclass(frozen=True)
class CoordinatorCfg:
    tau: float = 0.95  # a target is classified when max_x b(x) ≥ τ
    goal: int = 6  # targets to classify
    assignment: Literal["paper", "hungarian"] = "paper"
    # bits per metre traded against distance by the Hungarian rule (the paper's rule gives every target
    # to its nearest robot whatever β). 0.08 measured best for η in the offline mission model
    # (bench/bench_coordinator.py, then with the paper's rule capped at two targets per robot)
    beta: float = 0.08
    hysteresis: float = 0.05  # bits: a new assignment must beat the current one by this much
    max_per_robot: int = 2  # targets assigned to one robot at once by the Hungarian rule (the paper's rule
    # gives every target to its nearest robot, with no such limit: §IV-A)
    # policy info-tau (ours): pairs are ranked by the expected score rise / (route + tau_offset) m, so a target at
    # hand is not infinite; tau_wide: count the wide readings a visit's route brings (false: accurate ones only)
    tau_offset: float = 2.0
    tau_wide: bool = True
    tau_secondary: bool = True  # info-tau: targets worth reading that nobody holds go to their nearest robot too
    v_min: float = 0.05  # bits: policy info-gain (ours) skips a reading worth less than this
    gain_offset: float = 2.0  # m: info-gain ranks pairs by V / (distance + this), so a target at hand is not
    # infinite; info-voi's rate λ is the best G / (distance + this)
    coverage_cell: float = 5.0  # m, side of a cell of the coverage grid (about half the wide FOV's range)
    # not in the paper: at most this many accurate readings of one target are sought; a target that has had
    # them is passed over by assignment under every policy (None: unlimited). Readings taken anyway (a robot
    # passing by) are still fused
    max_reads: int | None = None


@dataclasses.dataclass(frozen=True)
class MissionCfg:
    policy: str = "info"  # a name of runtime/policies.py's registry (built-in or plug-in)
    # "measured": the paper's rule (§IV-A): stop once coordinator.goal distinct targets have had an accurate
    # measurement; "classified": ours, once that many have max_x b(x) ≥ τ; "budget": ours, once the team has
    # spent its budget of distance or time, or every target the coordinator knows is classified
    stop: Literal["measured", "classified", "budget"] = "classified"
    budget: float | None = None  # m of team distance (the robots' summed odometry), read with stop = "budget"
    budget_time: float | None = None  # s of sim time, read with stop = "budget"
    wrong_cost: float = 1.0  # score = confirmed − wrong_cost · wrong (launch/score.py)


@dataclasses.dataclass(frozen=True)
class PriorCfg:
    """Table I's columns (which targets and obstacles are known a priori) and prior knowledge of the
    targets known: a cursory survey's wide readings, and whether their conditions λ are known."""

    targets: str | tuple[int, ...] = "all"  # "all", "none" or a list of target ids
    obstacles: str | tuple[int, ...] = "all"
    survey_passes: tuple[int, int] | None = None  # [LO, HI]: each target gets a seeded number of survey readings
    conditions: Literal["known", "hidden"] = "hidden"  # λ of every target known a priori, or observed when measured


@dataclasses.dataclass(frozen=True)
class GenerateCfg:
    """Draw a whole map from the seed instead of ``[[obstacles]]``/``[[targets]]``."""

    obstacles: int = 11
    targets: int = 12
    airborne: float = 0.4  # fraction of targets that are airborne
    obstacle_size: tuple[float, float] = (2.0, 5.0)  # m, circumradius range
    target_size: tuple[float, float] = (0.5, 1.0)  # m, circumradius range
    clearance: float = 2.5  # m between any two objects and from the boundary
    grounded_z: tuple[float, float] = (0.0, 1.0)
    airborne_z: tuple[float, float] = (2.5, 3.5)


@dataclasses.dataclass(frozen=True)
class Obstacle:
    id: int
    polygon: tuple[tuple[float, float], ...]


@dataclasses.dataclass(frozen=True)
class Target:
    id: int
    polygon: tuple[tuple[float, float], ...]
    z_range: tuple[float, float]  # m, height band; grounded when z_range[0] < robot height
    true_class: int | None = None  # None in the public view; drawn from the prior if unset
    prior: tuple[float, ...] | None = None  # p(x) of this target before any reading (None: the model's prior)
    condition: int | None = None  # λ at the target: drawn from the seed if unset; public only when known
    condition_known: bool = False  # λ known a priori (a [[targets]] condition, or prior.conditions = "known")
    survey: tuple[int, ...] | None = None  # the wide readings z of the cursory survey before t = 0 (public)

    @property
    def grounded(self) -> bool:
        return self.z_range[0] < GROUND_CLEARANCE
