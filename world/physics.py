"""The world's physics: a pymunk space with boundaries, obstacles, targets and robots.

- Boundaries are four thick static boxes just outside the workspace [0, W] × [0, H].
- Obstacles and grounded targets are static polygons; airborne targets are static *sensor* polygons
  (they never collide; range and visibility queries exclude them by mask).
- Robots are dynamic discs of infinite moment. A robot is driven inside its ``velocity_func`` by a
  low-level controller (:func:`track_velocity`) that tracks the commanded (v_c, w_c) like a
  Pioneer 2DX's wheel controllers: first order with time constant ``tau_v``, accelerations limited to
  ``a_max``/``alpha_max``, speeds to ``v_max``/``w_max``. The velocity set is the unicycle's (4):
  v·(cos φ, sin φ) with φ the mean heading over the coming physics step (lateral slip removed), so
  a free robot integrates (4) with the midpoint rule; contacts then act through the solver. Velocities
  are never written between steps (a robot would sink into a wall).
- Collisions are counted once per contact *begin*, by pair type: ``robot-obstacle``, ``robot-robot``,
  ``robot-target`` (grounded targets) and ``robot-boundary`` (the workspace walls, their own type).
- Odometry: the true distance travelled by each body, summed over physics steps.

Pymunk's step integrates positions with the velocities left by the previous step's solver and then
calls ``velocity_func``: the controller's output at the end of one physics step drives the next.
Against the continuous-time controller this is an actuation delay of half a physics step (0.025 s
with the defaults); tests/test_world_physics.py checks the trajectory against (4) integrated finely.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
import pymunk
import pymunk.batch as pb
from pymunk._chipmunk_cffi import lib as _CP  # Chipmunk's C API, as pymunk's own setters call it

from hysense.runtime.scenario import Scenario
from hysense.runtime.sections import RobotsCfg

# shape categories (ShapeFilter bits) and collision types
CAT_ROBOT, CAT_OBSTACLE, CAT_TARGET, CAT_BOUNDARY, CAT_SENSOR = 1, 2, 4, 8, 16
SOLID = CAT_ROBOT | CAT_OBSTACLE | CAT_TARGET | CAT_BOUNDARY  # what a range ray may report
CT_ROBOT, CT_OBSTACLE, CT_TARGET, CT_BOUNDARY, CT_AIRBORNE = 1, 2, 3, 4, 5
PAIR_TYPES = ("robot-obstacle", "robot-robot", "robot-target", "robot-boundary")
_PAIR_INDEX = {CT_OBSTACLE: 0, CT_ROBOT: 1, CT_TARGET: 2, CT_BOUNDARY: 3}  # into PAIR_TYPES
WALL = 1.0  # m, thickness of the boundary boxes
SLOP = 0.005  # m, allowed overlap before the solver pushes bodies apart


@dataclasses.dataclass(frozen=True)
class Limits:
    """The low-level controller's limits (Pioneer 2DX-like): speeds, accelerations, time constant."""

    v_max: float
    w_max: float
    a_max: float
    alpha_max: float
    tau_v: float

    @classmethod
    def from_cfg(cls, r: RobotsCfg) -> Limits:
        return cls(r.v_max, r.w_max, r.a_max, r.alpha_max, r.tau_v)


def track_velocity(v: np.ndarray, w: np.ndarray, v_c: np.ndarray, w_c: np.ndarray, dt: float,
                   lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """One step dt of the low-level velocity controller: (v, w) → (v', w').

    The command is saturated to |v_c| ≤ v_max, |w_c| ≤ w_max; the first-order response
    v' = v + (v_c − v)(1 − e^{−dt/τ}) is rate-limited to |v' − v| ≤ a_max·dt (and likewise w with
    alpha_max). Vectorised over robots.
    """
    lo, hi = np.maximum, np.minimum  # np.clip's result, without its Python wrappers
    vc = hi(lo(v_c, -lim.v_max), lim.v_max)
    wc = hi(lo(w_c, -lim.w_max), lim.w_max)
    g = 1.0 - math.exp(-dt / lim.tau_v)
    dv = hi(lo((vc - v) * g, -lim.a_max * dt), lim.a_max * dt)
    dw = hi(lo((wc - w) * g, -lim.alpha_max * dt), lim.alpha_max * dt)
    return v + dv, w + dw


class Physics:
    """The pymunk space of one scenario, stepped with the low-level controller of every robot."""

    def __init__(self, scenario: Scenario, starts: Sequence[Sequence[float]] | None = None):
        self.scenario = scenario
        self.lim = Limits.from_cfg(scenario.robots)
        self.size = (float(scenario.world.size[0]), float(scenario.world.size[1]))
        starts = scenario.starts if starts is None else starts
        self.n = len(starts)
        self.radius = scenario.robots.radius
        s = self.space = pymunk.Space()
        s.collision_slop = SLOP
        s.iterations = 10
        sb = s.static_body
        w, h = self.size
        t = WALL
        walls = [(-t, -t, w + t, 0.0), (-t, h, w + t, h + t), (-t, 0.0, 0.0, h), (w, 0.0, w + t, h)]
        for x0, y0, x1, y1 in walls:
            self._static(pymunk.Poly(sb, [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]), CAT_BOUNDARY, CT_BOUNDARY)
        for o in scenario.obstacles:
            self._static(pymunk.Poly(sb, list(o.polygon)), CAT_OBSTACLE, CT_OBSTACLE)
        for tg in scenario.targets:
            shape = pymunk.Poly(sb, list(tg.polygon))
            if tg.grounded:
                self._static(shape, CAT_TARGET, CT_TARGET)
            else:
                shape.sensor = True
                self._static(shape, CAT_SENSOR, CT_AIRBORNE)
        # controller state and the per-body velocity handed to velocity_func (plain lists: cheap to read)
        self.v = np.zeros(self.n)
        self.w = np.zeros(self.n)
        self.v_cmd = np.zeros(self.n)
        self.w_cmd = np.zeros(self.n)
        self._vx = [0.0] * self.n
        self._vy = [0.0] * self.n
        self._w = [0.0] * self.n
        self.bodies: list[pymunk.Body] = []
        self._robot_of_shape: dict[pymunk.Shape, int] = {}
        for i, pose in enumerate(starts):
            b = pymunk.Body(scenario.robots.mass, float("inf"))
            b.position = (float(pose[0]), float(pose[1]))
            b.angle = float(pose[2])
            c = pymunk.Circle(b, self.radius)
            c.friction = 0.0
            c.elasticity = 0.0
            c.collision_type = CT_ROBOT
            c.filter = pymunk.ShapeFilter(group=i + 1, categories=CAT_ROBOT)
            b.velocity_func = self._velocity_func(i)
            s.add(b, c)
            self.bodies.append(b)
            self._robot_of_shape[c] = i
        self.pair_counts = np.zeros(len(PAIR_TYPES), dtype=np.int64)  # collisions per pair type
        self.robot_counts = np.zeros((self.n, len(PAIR_TYPES)), dtype=np.int64)  # per robot and pair type
        # contacts begun since the caller last took them: (robot, pair type, other robot or None, (x, y))
        self.contacts: list[tuple[int, str, int | None, tuple[float, float]]] = []
        for ct in (CT_OBSTACLE, CT_ROBOT, CT_TARGET, CT_BOUNDARY):
            s.on_collision(CT_ROBOT, ct, begin=self._on_begin)
        self.distance = np.zeros(self.n)
        self._h = 0.0
        self._fields = pb.BodyFields.BODY_ID | pb.BodyFields.ANGLE | pb.BodyFields.POSITION \
            | pb.BodyFields.VELOCITY | pb.BodyFields.ANGULAR_VELOCITY
        self._buf = pb.Buffer()
        self._layout = pb.get_body_layout(self._fields)
        lay = self._layout
        self._cols = np.array([lay[pb.BodyFields.POSITION][0], lay[pb.BodyFields.POSITION][0] + 1,
                               lay[pb.BodyFields.ANGLE][0], lay[pb.BodyFields.VELOCITY][0],
                               lay[pb.BodyFields.VELOCITY][0] + 1, lay[pb.BodyFields.ANGULAR_VELOCITY][0]])
        ids = {b.id: i for i, b in enumerate(self.bodies)}
        self._order = self._read_ids(ids)
        self._state = self._read()

    # ------------------------------------------------------------------ construction helpers
    def _static(self, shape: pymunk.Shape, category: int, ctype: int) -> None:
        shape.friction = 0.0
        shape.elasticity = 0.0
        shape.collision_type = ctype
        shape.filter = pymunk.ShapeFilter(categories=category)
        self.space.add(shape)

    def _velocity_func(self, i: int) -> Callable[[pymunk.Body, object, float, float], None]:  # pymunk's callback
        vx, vy, ww = self._vx, self._vy, self._w
        # what the body.velocity and body.angular_velocity setters call, without pymunk's __setattr__
        # mixin and the property (called for every robot at every physics step)
        set_v, set_w = _CP.cpBodySetVelocity, _CP.cpBodySetAngularVelocity

        def velocity_func(body: pymunk.Body, gravity: object, damping: float, dt: float) -> None:
            cb = body._body
            set_v(cb, (vx[i], vy[i]))
            set_w(cb, ww[i])

        return velocity_func

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        a, b = arbiter.shapes
        ra = self._robot_of_shape.get(a)
        rb = self._robot_of_shape.get(b)
        if ra is None:
            ra, rb, a, b = rb, ra, b, a
        if ra is None:
            return
        pair = _PAIR_INDEX[b.collision_type]
        self.pair_counts[pair] += 1
        self.robot_counts[ra, pair] += 1
        if rb is not None:
            self.robot_counts[rb, pair] += 1
        p = arbiter.contact_point_set.points
        assert a.body is not None  # a robot's shape is attached to the robot's body
        where = tuple(p[0].point_a) if p else tuple(a.body.position)
        if len(self.contacts) < 1000:  # bounded when nobody takes them (offline use)
            self.contacts.append((ra, PAIR_TYPES[pair], rb, (float(where[0]), float(where[1]))))

    def take_contacts(self) -> list[tuple[int, str, int | None, tuple[float, float]]]:
        """The contacts begun since the last call (for the world's event log), oldest first."""
        out, self.contacts = self.contacts, []
        return out

    @property
    def collisions(self) -> dict[str, int]:
        """Collisions so far by pair type (each counted once per contact begin)."""
        return dict(zip(PAIR_TYPES, self.pair_counts.tolist(), strict=True))

    @property
    def robot_collisions(self) -> list[dict[str, int]]:
        """Per robot: its collisions so far by pair type (a robot–robot contact counts for both)."""
        return [dict(zip(PAIR_TYPES, row, strict=True)) for row in self.robot_counts.tolist()]

    def _read_ids(self, ids: dict[int, int]) -> np.ndarray:
        """Record index of each robot in pymunk.batch's output (which also lists the static body)."""
        self._buf.clear()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, self._buf)
        raw = np.frombuffer(self._buf.int_buf(), dtype=np.uintp)
        rec = np.full(self.n, -1, dtype=np.int64)
        for r, x in enumerate(raw.tolist()):
            i = ids.get(int(x))
            if i is not None:
                rec[i] = r
        if np.any(rec < 0):
            raise RuntimeError("pymunk.batch did not list every robot")
        return rec

    def _read(self) -> np.ndarray:
        """(n, 6) array per robot: x, y, angle (unwrapped), vx, vy, w — via pymunk.batch."""
        self._buf.clear()
        pb.get_space_bodies(self.space, self._fields, self._buf)
        f = np.frombuffer(self._buf.float_buf(), dtype=np.float64).reshape(-1, self._layout.float_stride)
        return f[self._order][:, self._cols]

    # ------------------------------------------------------------------ stepping
    def set_commands(self, v_c: np.ndarray, w_c: np.ndarray) -> None:
        """Velocity references (m/s, rad/s) for every robot, held until changed."""
        self.v_cmd = np.asarray(v_c, dtype=float).copy()
        self.w_cmd = np.asarray(w_c, dtype=float).copy()

    def step(self, dt: float, substeps: int) -> None:
        """Advance by dt in ``substeps`` physics steps: each step updates the controller, hands the
        unicycle velocity of (4), v·(cos φ, sin φ) and w, to ``velocity_func`` (φ: the heading at the
        middle of the coming step), lets pymunk solve the contacts; then adds the odometry."""
        h = self._h = dt / substeps
        st = self._state
        for _ in range(substeps):
            # heading at velocity_func time: the coming step first integrates the current angular
            # velocity (exact: with an infinite moment no contact changes it)
            th = st[:, 2] + st[:, 5] * h
            self.v, self.w = track_velocity(self.v, self.w, self.v_cmd, self.w_cmd, h, self.lim)
            phi = th + self.w * (h / 2)
            self._vx[:] = (self.v * np.cos(phi)).tolist()
            self._vy[:] = (self.v * np.sin(phi)).tolist()
            self._w[:] = self.w.tolist()
            self.space.step(h)
            new = self._read()
            self.distance += np.hypot(new[:, 0] - st[:, 0], new[:, 1] - st[:, 1])
            st = new
        self._state = st

    # ------------------------------------------------------------------ state
    def poses(self) -> np.ndarray:
        """(n, 3): x, y, θ with θ wrapped to (−π, π]."""
        st = self._state
        th = -((-st[:, 2] + math.pi) % (2 * math.pi) - math.pi)
        return np.stack([st[:, 0], st[:, 1], th], axis=1)

    def velocities(self) -> np.ndarray:
        """(n, 2): the body's speed along its direction of travel (the unicycle's heading over the
        coming step; m/s, negative when reversing) and its angular velocity (rad/s)."""
        st = self._state
        phi = st[:, 2] + st[:, 5] * (self._h / 2)  # the mean heading of the coming step (see step)
        return np.stack([st[:, 3] * np.cos(phi) + st[:, 4] * np.sin(phi), st[:, 5]], axis=1)
