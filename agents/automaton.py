"""The hybrid automaton of one robot (paper Fig. 2, IV-A): modes, transitions, and the controls.

Modes: EXPLORE (no assigned target) and EXPLOIT (targets assigned), and IDLE once the mission is over.
Transitions happen on events: targets assigned or released (the plan), new detections (the known map
changed), the mission goal reached (Done). Within either mode:

- with neighbours within ρ0 (an explorer counts every neighbour (7); an exploiter only exploiting ones,
  (11): explorers yield to exploiters, except an explorer nearer than ``rho_safe``) the robot drives by
  the potential field, (5)–(10);
- an exploiter whose accurate FOV meets an assigned target with line of sight holds still while it
  measures (``dwell``, not in the paper: moving on would only add distance);
- otherwise it follows its local tree: when the robot is within ε of the node being approached (or it
  has none, or the committed path got blocked by a new obstacle, or it has spent ``replan_period`` on
  it) the tree updates (``agents.tree.expand``); the controls are (21)–(22) toward the current node;
- whichever drives it, the speed passes the execution guard (``agents.guard``) last: a command whose
  braking path would take the robot into the margin of a known obstacle (or deeper into it) is
  slowed or stopped, and the tree regrows from where the robot is;
- if every direction is blocked (no reflex beyond l0) or no sample is feasible, the robot rotates in
  place (toward the more open side) and tries again on the next tick.

``step(state, inputs, ctx) -> (state, decision)`` is a pure function of its arguments: the known map,
the random stream and the caches are in ``ctx``; every change is in the returned state.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from hysense.agents import frontier as fr
from hysense.agents import policies
from hysense.agents.control import Gains, Limits, tracking_controls
from hysense.agents.geodesic import DetourCache
from hysense.agents.guard import guarded_speed
from hysense.agents.known_map import KnownMap
from hysense.agents.potential import Neighbour, field_controls, field_force, neighbours_in_range
from hysense.agents.sampler import rotate_direction
from hysense.agents.tree import Expansion, LocalTree, ValueFn, expand
from hysense.agents.value import ctarget_overlap, exploit_key, exploit_rho_t, explore_value, sat_axes
from hysense.runtime import coverage as cov
from hysense.runtime.fov import reduced_fov

if TYPE_CHECKING:
    from hysense.runtime.sections import AccurateCfg, PlannerCfg

EXPLORE, EXPLOIT, IDLE = "explore", "exploit", "idle"


@dataclasses.dataclass(frozen=True)
class TargetView:
    """An assigned target as the plan describes it."""

    id: int
    polygon: np.ndarray
    z_range: tuple[float, float]
    value: float  # V(j) as used in (17) (already 1 for the baselines)


@dataclasses.dataclass(frozen=True)
class Inputs:
    t: float
    pose: tuple[float, float, float]
    vel: tuple[float, float]
    scan_angles: np.ndarray
    scan_ranges: np.ndarray
    neighbours: Sequence[Neighbour] = ()
    assigned: Sequence[TargetView] = ()
    done: bool = False
    map_changed: bool = False
    coverage: fr.CoverageView | None = None  # the team's coverage grid (planner.explore = "frontier")


@dataclasses.dataclass
class Context:
    """What ``step`` reads besides state and inputs (the robot's own map, stream and caches)."""

    planner: PlannerCfg
    accurate: AccurateCfg
    gains: Gains
    limits: Limits
    dt: float
    radius: float
    km: KnownMap
    rng: np.random.Generator
    policy: str = "info"
    waypoints: np.ndarray | None = None  # lawnmower
    detours: DetourCache = dataclasses.field(default_factory=DetourCache)
    fov_vertices: int = 24
    robot: int = 0  # this robot's id (its own goal claims nothing against it)
    # realtime: how long the world may drive one command before its watchdog stops it (agents.guard);
    # None in lockstep, where the world waits for every command and one is driven for one tick
    realtime_hold: float | None = None
    wide: tuple[float, float] = (10.0, math.pi)  # the wide FOV G: (R_G, full angle), for the frontier value
    _free: tuple[object, np.ndarray] | None = None  # (grid spec, map version) → cells outside known obstacles
    # per band: (reduced FOV, its r_far, its separating axes); per polygon object: its bounding disc
    _fovs: dict[tuple[float, float], tuple[np.ndarray | None, float, np.ndarray | None]] = \
        dataclasses.field(default_factory=dict)
    _discs: dict[int, tuple[np.ndarray, float, float, float]] = dataclasses.field(default_factory=dict)

    def _reduced(self, z_range: tuple[float, float]) -> tuple[np.ndarray | None, float, np.ndarray | None]:
        key = (float(z_range[0]), float(z_range[1]))
        if key not in self._fovs:
            rf = reduced_fov(self.accurate, key, self.fov_vertices)
            if rf.empty:
                self._fovs[key] = (None, math.inf, None)
            else:
                poly = np.asarray(rf.polygon_local, dtype=float)
                self._fovs[key] = (poly, float(rf.r_far), sat_axes(poly))
        return self._fovs[key]

    def fov_axes(self, z_range: tuple[float, float]) -> np.ndarray | None:
        """``sat_axes`` of ``fov(z_range)`` (kept with it)."""
        return self._reduced(z_range)[2]

    def disc(self, poly: np.ndarray) -> tuple[float, float, float]:
        """(cx, cy, extent): the vertex mean of ``poly`` and its largest distance to a vertex; kept for
        a read-only polygon (the agent's plan polygons are), by identity (the entry holds it)."""
        hit = self._discs.get(id(poly))
        if hit is not None and hit[0] is poly:
            return hit[1], hit[2], hit[3]
        cx, cy = float(poly[:, 0].mean()), float(poly[:, 1].mean())
        extent = float(np.hypot(poly[:, 0] - cx, poly[:, 1] - cy).max())
        if not poly.flags.writeable:
            if len(self._discs) > 1024:
                self._discs.clear()
            self._discs[id(poly)] = (poly, cx, cy, extent)
        return cx, cy, extent

    def fov(self, z_range: tuple[float, float]) -> np.ndarray | None:
        """The accurate FOV reduced to ``z_range`` (robot frame), None if the band is out of reach."""
        return self._reduced(z_range)[0]

    def fov_reach(self, z_range: tuple[float, float]) -> float:
        """r_far of the reduced FOV: no point of it is farther from the robot's centre."""
        return self._reduced(z_range)[1]

    def free_cells(self, spec: cov.GridSpec) -> np.ndarray:
        """The coverage cells outside every obstacle of the known map (kept per map version)."""
        key = (spec, self.km.version)
        if self._free is None or self._free[0] != key:
            self._free = (key, cov.free_cells(spec, list(self.km.polygons.values())))
        return self._free[1]


@dataclasses.dataclass
class AgentState:
    mode: str = EXPLORE
    tree: LocalTree = dataclasses.field(default_factory=LocalTree)
    assigned: tuple[int, ...] = ()
    avoiding: bool = False
    rotating: bool = False
    measuring: bool = False
    waypoint: int = 0  # lawnmower: waypoints passed so far (waypoint_index maps it onto the sweep)
    guarded: bool = False  # the execution guard lowered the last command's speed
    last_expansion: Expansion | None = None


@dataclasses.dataclass(frozen=True)
class Decision:
    v: float
    w: float
    mode: str
    goal: tuple[float, float] | None
    avoiding: bool
    rotating: bool
    tree_updated: bool
    events: tuple[str, ...]


def waypoint_index(n: int, i: int) -> int:
    """The i-th waypoint of a sweep over n waypoints that goes back and forth (0 … n−1 … 0 …)."""
    if n <= 1:
        return 0
    p = i % (2 * n - 2)
    return p if p < n else 2 * n - 2 - p


def _value_fn(state: AgentState, inputs: Inputs, ctx: Context) -> ValueFn:
    pose = inputs.pose
    km = ctx.km
    if policies.ordering(ctx.policy) == "lawnmower" and ctx.waypoints is not None and len(ctx.waypoints):
        j = waypoint_index(len(ctx.waypoints), state.waypoint)
        wp = ctx.waypoints[j]
        field = ctx.detours.get(km, ("wp", j), wp[None], reach=0.5)

        def lawn(end: np.ndarray, xy: np.ndarray) -> np.ndarray:
            return -(np.hypot(xy[:, 0] - wp[0], xy[:, 1] - wp[1]) + field(xy))

        return lawn
    if state.mode == EXPLOIT and inputs.assigned:
        pl = ctx.planner
        targets = []
        for tv in inputs.assigned:
            targets.append((ctx.fov(tv.z_range), tv.polygon,
                            ctx.detours.get(km, ("t", tv.id), tv.polygon, reach=1.0), ctx.fov_reach(tv.z_range)))
        values = np.array([tv.value for tv in inputs.assigned])

        def exploit(end: np.ndarray, xy: np.ndarray) -> np.ndarray:
            rho_i = np.hypot(xy[:, 0] - pose[0], xy[:, 1] - pose[1])
            rho_t = exploit_rho_t(targets, end)
            return exploit_key(rho_i, rho_t, values, k1=pl.k1, k2=pl.k2, e=pl.e_r, f=pl.f_r)

        return exploit

    if ctx.planner.explore == "frontier" and inputs.coverage is not None:
        frontier = _frontier_fn(inputs, ctx)
        if frontier is not None:
            return frontier

    def explore(end: np.ndarray, xy: np.ndarray) -> np.ndarray:
        return explore_value(xy, pose)  # (16)

    return explore


def _frontier_fn(inputs: Inputs, ctx: Context) -> ValueFn | None:
    """The frontier value of agents.frontier, or None when no open cell is left ((16) then)."""
    view = inputs.coverage
    assert view is not None
    radius, fov = ctx.wide
    open_ = fr.open_cells(view, ctx.robot, radius, ctx.free_cells(view.spec))
    if not open_.any():
        return None
    pose = inputs.pose
    km = ctx.km
    obstacles = cov.Occluders.of(list(km.polygons.values()))
    eps = float(ctx.planner.epsilon)

    def frontier(end: np.ndarray, xy: np.ndarray) -> np.ndarray:
        g = fr.gains(view, open_, pose, end, radius, fov, obstacles)
        if (g > 0).any():
            return fr.frontier_value(g, xy, pose, eps)
        cell = fr.nearest_open(view, open_, pose)
        assert cell is not None
        f = view.spec.centres()[cell]
        field = ctx.detours.get(km, ("frontier", cell), f[None], reach=0.5 * view.spec.cell)
        return -(np.hypot(xy[:, 0] - f[0], xy[:, 1] - f[1]) + field(xy))

    return frontier


def _advance_waypoint(state: AgentState, inputs: Inputs, ctx: Context) -> None:
    wps = ctx.waypoints
    if policies.ordering(ctx.policy) != "lawnmower" or wps is None or len(wps) == 0:
        return
    reach = max(2.0 * ctx.planner.epsilon, 1.5)
    for _ in range(len(wps)):
        wp = wps[waypoint_index(len(wps), state.waypoint)]
        near = math.hypot(wp[0] - inputs.pose[0], wp[1] - inputs.pose[1]) <= reach
        blocked = ctx.km.clearance(wp) < 0
        if not (near or blocked):
            return
        state.waypoint += 1
        state.tree = LocalTree()


def _in_view(inputs: Inputs, ctx: Context) -> bool:
    """Does the accurate FOV, reduced to its band, meet an assigned target at the robot's pose, with a
    line of sight past the known obstacles?"""
    x, y = float(inputs.pose[0]), float(inputs.pose[1])
    for tv in inputs.assigned:
        # no point of the reduced FOV is farther than its reach from the robot: a target whose every
        # vertex is farther than that (plus its own extent) cannot meet it; skip the exact test
        poly = tv.polygon
        cx, cy, extent = ctx.disc(poly)
        if math.hypot(cx - x, cy - y) - extent > ctx.fov_reach(tv.z_range):
            continue
        if ctarget_overlap(ctx.fov(tv.z_range), poly, inputs.pose, ctx.fov_axes(tv.z_range)) \
                and ctx.km.line_of_sight(inputs.pose, poly, ("target", tv.id)):
            return True
    return False


def _guard(s: AgentState, events: list[str], inputs: Inputs, ctx: Context, v: float, w: float) -> float:
    """The command's speed through the execution guard (``agents.guard``). When it is lowered the
    committed path is dropped, so that the tree regrows from where the robot actually is."""
    # lockstep: one tick, then the guard's own stop; realtime: the watchdog's hold and stop (agents.guard)
    hold, keep_turn = (ctx.dt, True) if ctx.realtime_hold is None else (ctx.realtime_hold, False)
    safe = guarded_speed(inputs.pose, inputs.vel, v, w, ctx.km, ctx.limits, hold, keep_turn=keep_turn)
    lowered = safe != v
    if lowered:
        if not s.guarded:
            events.append("guard: slowed near an obstacle")
        s.tree = LocalTree()
    s.guarded = lowered
    return safe


def step(state: AgentState, inputs: Inputs, ctx: Context) -> tuple[AgentState, Decision]:
    """One tick of the automaton (see the module doc)."""
    s = dataclasses.replace(state)
    events: list[str] = []
    pose = inputs.pose
    xy = (float(pose[0]), float(pose[1]))
    pl = ctx.planner
    if inputs.done:
        if s.mode != IDLE:
            events.append("goal reached")
        s.mode = IDLE
        s.tree = LocalTree()
        return s, Decision(0.0, 0.0, IDLE, None, False, False, False, tuple(events))
    # ---- mode transitions on assignments (the plan)
    ids = tuple(sorted(tv.id for tv in inputs.assigned)) if policies.ordering(ctx.policy) != "lawnmower" else ()
    if ids != s.assigned:
        gained = set(ids) - set(s.assigned)
        lost = set(s.assigned) - set(ids)
        if gained:
            events.append(f"assigned {sorted(gained)}")
        if lost:
            events.append(f"released {sorted(lost)}")
        s.assigned = ids
        s.tree = LocalTree()
    mode = EXPLOIT if ids else EXPLORE
    if mode != s.mode:
        events.append(f"{s.mode} -> {mode}")
        s.mode = mode
        s.tree = LocalTree()
    # ---- new detections: the committed path must still be clear
    if inputs.map_changed:
        events.append("map changed")
        rest = s.tree.remaining_path(xy)
        if rest is not None and not ctx.km.polyline_free(rest):
            events.append("path blocked")
            s.tree = LocalTree()
    _advance_waypoint(s, inputs, ctx)
    # ---- potential field among neighbours, (7)/(11)
    exploiting = s.mode == EXPLOIT
    near = neighbours_in_range(xy, inputs.neighbours, ctx.radius, pl.rho0, exploiting, pl.rho_safe)
    if near:
        if not s.avoiding:
            events.append("avoid")
        s.avoiding = True
        obstacles = ctx.km.polygons_near(xy, ctx.radius, pl.rho0)
        goal = s.tree.goal
        force = field_force(xy, near, obstacles, ctx.radius, pl.eta1, pl.rho0, kappa=pl.kappa, goal=goal)
        v, w = field_controls(pose[2], inputs.vel[0], force, ctx.dt, ctx.limits.w_max, ctx.limits.v_max, pl.k)
        v = _guard(s, events, inputs, ctx, float(v), float(w))
        return s, Decision(v, w, s.mode, goal, True, False, False, tuple(events))
    if s.avoiding:
        s.avoiding = False
        s.tree = LocalTree()  # regrow from where the field left the robot
    # ---- measuring: hold still while an assigned target is in the accurate FOV (PlannerCfg.dwell)
    if exploiting and pl.dwell and _in_view(inputs, ctx):
        if not s.measuring:
            events.append("measuring")
        s.measuring = True
        s.tree = LocalTree()
        return s, Decision(0.0, 0.0, s.mode, None, False, False, False, tuple(events))
    s.measuring = False
    # ---- the local tree
    updated = False
    stale = s.tree.goal is not None and inputs.t - s.tree.committed_at > pl.replan_period
    if s.tree.due(xy, pl.epsilon) or stale:
        exp = expand(pose, inputs.vel, inputs.scan_angles, inputs.scan_ranges, ctx.km,
                     _value_fn(s, inputs, ctx), ctx.rng, cfg=pl, gains=ctx.gains, lim=ctx.limits)
        s.last_expansion = exp
        keep_old = exp.best is None and stale and not s.tree.due(xy, pl.epsilon)
        if not keep_old:
            tree = dataclasses.replace(s.tree, nodes=list(s.tree.nodes))
            tree.commit(pose, exp, inputs.t)
            s.tree = tree
        updated = True
    goal = s.tree.goal
    if goal is None:
        sign = rotate_direction(inputs.scan_angles, inputs.scan_ranges)
        if not s.rotating:
            events.append("rotate in place")
        s.rotating = True
        return s, Decision(0.0, sign * 0.5 * ctx.limits.w_max, s.mode, None, False, True, updated, tuple(events))
    s.rotating = False
    v_c, w_c = tracking_controls(np.float64(pose[0]), np.float64(pose[1]), np.float64(pose[2]),
                                 np.float64(inputs.vel[0]), np.float64(inputs.vel[1]),
                                 np.float64(goal[0]), np.float64(goal[1]), ctx.gains, ctx.limits)
    v = _guard(s, events, inputs, ctx, float(v_c), float(w_c))
    return s, Decision(v, float(w_c), s.mode, goal, False, False, updated, tuple(events))
