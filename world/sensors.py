"""The world's sensors for every robot at once (numpy, scipy and a numba loop; no bus, no rerun).

- Range fan (part of G): ``rays`` rays at the centres of equal bins over the wide FOV, from the
  robot's centre; the distance to the first obstacle, grounded target, workspace boundary or other
  robot, clipped to the range ("no reflex" = range). Airborne targets (pymunk sensor shapes) and the
  robot itself are never reported. The same query through pymunk is :func:`pymunk_range_fan`
  (``segment_query_first`` with a ShapeFilter mask); the tests check that both agree.
- Wide FOV G: the sector of radius R_G and full angle ``fov`` ahead of the robot (the paper's half
  disc for fov = π). An object (obstacle or target, grounded or airborne) is *detected* when one of
  its sample points (vertices pulled 2 cm inward, edge midpoints for targets, centroid) lies in G with
  line of sight, or when a ray of the range fan ends on it.
- Accurate FOV S: the cone reduced to each target's height band (runtime/fov.py, Fig. 4). A target
  is *measurable* when its footprint meets the reduced FOV with line of sight: one of its sample
  points lies in the reduced FOV (exact test), or a vertex of the reduced FOV polygon lies in the
  footprint, and that point is in sight.
- Line of sight: the segment from the robot's centre to the point crosses no obstacle or grounded
  target other than the object itself (obstacles are taken as tall; robots and airborne targets do
  not occlude).
- Neighbours: every other robot whose centre is within R_G, all around.

How it stays fast: candidate (robot, object) and (robot, robot) pairs come from brute force while
the counts are small (the paper's 3 robots and 23 objects), else from k-d trees (scipy's cKDTree over
the static objects' centroids and over the robots, imported only then), and are culled by bounding
circles and angular intervals. An object whose possible occluders (other blocking objects of the same
robot, nearer than its far side and overlapping it in angle) are none is in sight outright; only the
others get sight lines, tested against those occluders' edges. The pass over the pairs is one
compiled loop per robot (world/kernels.py); tests/test_world_sensors.py checks the result against a
brute-force reference without any culling.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pymunk

from hysense.runtime import fov as fovmod
from hysense.runtime import geometry as geo
from hysense.runtime.scenario import Scenario
from hysense.runtime.sections import AccurateCfg, WideCfg
from hysense.world import kernels
from hysense.world.physics import SOLID

INSET = 0.02  # m, sample points at vertices are pulled this far toward the centroid


def fan_angles(wide: WideCfg) -> np.ndarray:
    """Ray angles in the robot frame: centres of ``rays`` equal bins over the wide FOV."""
    n = wide.rays
    return -wide.fov / 2 + (np.arange(n) + 0.5) * (wide.fov / n)


def sample_points(poly: np.ndarray, midpoints: bool) -> np.ndarray:
    """Points of a convex polygon used for detection: vertices pulled INSET toward the centroid,
    edge midpoints (optionally, pulled likewise) and the centroid."""
    c = geo.centroid(poly)
    pts = [poly]
    if midpoints:
        pts.append((poly + np.roll(poly, -1, axis=0)) / 2)
    p = np.vstack(pts)
    v = c - p
    n = np.hypot(v[:, 0], v[:, 1])
    step = np.minimum(INSET, 0.5 * n)
    p = p + v * (step / np.where(n > 0, n, 1.0))[:, None]
    return np.vstack([p, c[None]])


@dataclasses.dataclass
class SenseResult:
    """Everything the robots in ``robots`` sense at one instant (rows follow ``robots``).

    Per-robot sets are flat, sorted arrays with cut points: row i's detected objects are
    ``det_obj[det_cut[i]:det_cut[i + 1]]`` (object indices: obstacles 0..n_o−1, then targets); likewise
    ``mes_*`` (targets measurable in S) and ``nb_*`` (neighbour robot indices)."""

    robots: np.ndarray  # (A,) robot indices
    ranges: np.ndarray  # (A, n) m
    nb_cut: np.ndarray
    nb_idx: np.ndarray
    det_cut: np.ndarray
    det_obj: np.ndarray
    mes_cut: np.ndarray
    mes_obj: np.ndarray
    rays: int  # rays cast

    @staticmethod
    def _rows(cut: np.ndarray, flat: np.ndarray) -> list[np.ndarray]:
        return [flat[cut[i]:cut[i + 1]] for i in range(len(cut) - 1)]

    @property
    def neighbors(self) -> list[np.ndarray]:
        return self._rows(self.nb_cut, self.nb_idx)

    @property
    def detected(self) -> list[np.ndarray]:
        return self._rows(self.det_cut, self.det_obj)

    @property
    def measurable(self) -> list[np.ndarray]:
        return self._rows(self.mes_cut, self.mes_obj)


BRUTE_PAIRS = 1 << 14  # up to this many point pairs, every distance in numpy; beyond, k-d trees
_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # np.triu_indices(n, 1) per n, built once


def close_pairs(pts: np.ndarray, r: float) -> np.ndarray:
    """(P, 2) index pairs i < j of points within distance r of each other (what cKDTree.query_pairs
    gives, in some order)."""
    n = len(pts)
    if n * n > BRUTE_PAIRS:
        from scipy.spatial import cKDTree  # noqa: PLC0415 - only for large fleets: a 0.3 s import

        return cKDTree(pts).query_pairs(r, output_type="ndarray")
    ij = _TRIU.get(n)
    if ij is None:
        ij = _TRIU[n] = np.triu_indices(n, 1)
    i, j = ij
    d = pts[j] - pts[i]
    ok = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= r * r
    return np.stack([i[ok], j[ok]], axis=1)


def cross_pairs(a: np.ndarray, b: np.ndarray, r: float, b_tree: Callable[[], Any] | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(i, j, distance) of the pairs a[i], b[j] within distance r (what cKDTree.sparse_distance_matrix
    gives, in some order); ``b_tree`` gives b's cKDTree (e.g. a cached one) when the counts call for
    trees."""
    if len(a) * len(b) > BRUTE_PAIRS:
        from scipy.spatial import cKDTree  # noqa: PLC0415 - only for large scenes

        sdm = cKDTree(a).sparse_distance_matrix(b_tree() if b_tree is not None else cKDTree(b), r,
                                                output_type="ndarray")
        return sdm["i"].astype(np.int64), sdm["j"].astype(np.int64), sdm["v"]
    dx = a[:, None, 0] - b[None, :, 0]
    dy = a[:, None, 1] - b[None, :, 1]
    d2 = dx * dx + dy * dy  # as scipy sums the squares, so the distances agree to the bit
    i, j = np.nonzero(d2 <= r * r)
    return i.astype(np.int64), j.astype(np.int64), np.sqrt(d2[i, j])


class Geometry:
    """The static scene in flat arrays and a k-d tree: obstacles (object indices 0..n_o−1) then targets."""

    def __init__(self, scenario: Scenario):
        self.size = (float(scenario.world.size[0]), float(scenario.world.size[1]))
        self.wide: WideCfg = scenario.wide
        self.acc: AccurateCfg = scenario.accurate
        self.robot_radius = float(scenario.robots.radius)
        self.angles = fan_angles(self.wide)
        polys = [geo.as_poly(o.polygon) for o in scenario.obstacles] + \
            [geo.as_poly(t.polygon) for t in scenario.targets]
        self.polys = polys
        self.n_obstacles = len(scenario.obstacles)
        m = self.m = len(polys)
        self.is_target = np.array([False] * self.n_obstacles + [True] * len(scenario.targets), dtype=bool)
        self.ids = np.array([o.id for o in scenario.obstacles] + [t.id for t in scenario.targets], dtype=np.int64)
        self.blocks = np.array([True] * self.n_obstacles + [t.grounded for t in scenario.targets], dtype=bool)
        bands = sorted({t.z_range for t in scenario.targets})
        self.bands = bands
        self.rfs = [fovmod.reduced_fov(self.acc, b) for b in bands]
        self.band = np.array([-1] * self.n_obstacles + [bands.index(t.z_range) for t in scenario.targets],
                             dtype=np.int64)
        self.centroid = np.array([geo.centroid(p) for p in polys]).reshape(m, 2)
        self.radius = np.array([np.hypot(*(p - c).T).max() for p, c in zip(polys, self.centroid, strict=True)])
        self.rmax = float(self.radius.max()) if m else 0.0
        nv = np.array([len(p) for p in polys], dtype=np.int64)
        self.edge_start = np.concatenate([[0], np.cumsum(nv)])[:-1] if m else np.zeros(0, dtype=np.int64)
        self.n_edges = nv
        self.edge_a = np.vstack(polys) if m else np.zeros((0, 2))
        self.edge_d = np.vstack([np.roll(p, -1, axis=0) - p for p in polys]) if m else np.zeros((0, 2))
        samples = [sample_points(p, midpoints=bool(self.is_target[i])) for i, p in enumerate(polys)]
        ns = np.array([len(s) for s in samples], dtype=np.int64)
        self.samp_start = np.concatenate([[0], np.cumsum(ns)])[:-1] if m else np.zeros(0, dtype=np.int64)
        self.n_samp = ns
        self.samp = np.vstack(samples) if m else np.zeros((0, 2))
        self.tree = None  # the objects' k-d tree, built the first time a large fleet needs it
        reach = [abs(rf.center[0]) + rf.radius for rf in self.rfs if not rf.empty]
        self.s_reach = max(reach) if reach else 0.0  # farthest a reduced FOV reaches from the centre
        self.search = max(self.wide.range, self.s_reach)
        # the reduced FOVs as flat arrays for kernels.sense: culling disc, polygon (padded), band
        n_vert = max([len(rf.polygon_local) for rf in self.rfs if not rf.empty], default=1)
        nb = max(len(self.rfs), 1)
        self.rf_cx = np.zeros(nb)
        self.rf_radius = np.zeros(nb)
        self.rf_poly = np.zeros((nb, n_vert, 2))
        self.rf_nv = np.zeros(nb, dtype=np.int64)
        self.rf_z = np.zeros((nb, 2))
        for b, rf in enumerate(self.rfs):
            self.rf_z[b] = rf.z_range
            if not rf.empty:
                self.rf_cx[b], self.rf_radius[b] = rf.center[0], rf.radius
                self.rf_poly[b, : len(rf.polygon_local)] = rf.polygon_local
                self.rf_nv[b] = len(rf.polygon_local)
        for name in ("centroid", "radius", "edge_a", "edge_d", "samp"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        for name in ("band", "edge_start", "n_edges", "samp_start", "n_samp"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.int64))
        self.blocks = np.ascontiguousarray(self.blocks, dtype=np.bool_)
        self.is_target = np.ascontiguousarray(self.is_target, dtype=np.bool_)
        acc = self.acc
        # kernels.sense's arguments that do not change between calls, in its order
        self._scene = (self.centroid, self.radius, self.blocks, self.is_target, self.band,
                       self.edge_start, self.n_edges, self.edge_a, self.edge_d, self.samp_start, self.n_samp,
                       self.samp, self.rf_cx, self.rf_radius, self.rf_poly, self.rf_nv, self.rf_z, self.s_reach,
                       acc.apex_forward, acc.apex_height, acc.range, math.cos(acc.elevation),
                       math.sin(acc.elevation), math.cos(acc.half_angle))

    # ------------------------------------------------------------------ the sensing pass
    def _objects_tree(self) -> Any:
        """The k-d tree of the objects' centroids, built the first time a large fleet needs it."""
        if self.tree is None:
            from scipy.spatial import cKDTree  # noqa: PLC0415 - only for large fleets

            self.tree = cKDTree(self.centroid)
        return self.tree

    def sense(self, poses: np.ndarray, robots: np.ndarray) -> SenseResult:
        """Sense for the robots ``robots`` (indices into ``poses``, (N, 3) of every robot).

        Candidate pairs come from brute force (small scenes) or k-d trees (large ones); the pass itself
        is world/kernels.py's compiled loop."""
        robots = np.ascontiguousarray(robots, dtype=np.int64)
        a_n = len(robots)
        n_rays = len(self.angles)
        R = self.wide.range
        if a_n == 0:
            none = np.zeros(0, dtype=np.int64)
            zero_cut = np.zeros(1, dtype=np.int64)
            return SenseResult(robots, np.full((0, n_rays), R), zero_cut, none, zero_cut, none, zero_cut, none, 0)
        poses = np.ascontiguousarray(poses, dtype=np.float64)
        pts = np.ascontiguousarray(poses[:, :2])
        o = pts[robots]
        reach = R + self.robot_radius
        if len(pts) * len(pts) > BRUTE_PAIRS:
            nb_pair_cut, nb_pair_idx = self._robot_pairs_tree(pts, robots, reach)
        else:
            nb_pair_cut, nb_pair_idx = kernels.robot_pairs(pts, robots, reach)
        if a_n * self.m > BRUTE_PAIRS:
            pair_cut, pj, pd = self._object_pairs_tree(o)
        else:
            pair_cut, pj, pd = kernels.object_pairs(o, self.centroid, self.radius, self.search, self.rmax)
        ranges, nb_cut, nb_idx, det_cut, det_obj, mes_cut, mes_obj = kernels.sense(
            poses, robots, self.angles, R, self.wide.fov / 2, self.size[0], self.size[1], self.robot_radius,
            nb_pair_cut, nb_pair_idx, pair_cut, pj, pd, *self._scene)
        return SenseResult(robots, ranges, nb_cut, nb_idx, det_cut, det_obj, mes_cut, mes_obj, a_n * n_rays)

    def warm_up(self) -> None:
        """Load (or, the first time on a machine, compile) the sensing kernels, so that the first
        tick does not pay for it: one pass for a robot at the workspace's centre (no randomness)."""
        self.sense(np.array([[self.size[0] / 2, self.size[1] / 2, 0.0]]), np.zeros(1, dtype=np.int64))

    def _robot_pairs_tree(self, pts: np.ndarray, robots: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """kernels.robot_pairs for large fleets, from close_pairs' k-d tree: CSR per robot of ``robots``."""
        a_n = len(robots)
        amap = np.full(len(pts), -1, dtype=np.int64)
        amap[robots] = np.arange(a_n)
        pr = close_pairs(pts, reach)
        ii = np.concatenate([pr[:, 0], pr[:, 1]])
        jj = np.concatenate([pr[:, 1], pr[:, 0]])
        ai = amap[ii]
        keep = ai >= 0
        ai, jj = ai[keep], jj[keep]
        order = np.lexsort((jj, ai))
        ai, jj = ai[order], jj[order]
        return np.searchsorted(ai, np.arange(a_n + 1)).astype(np.int64), np.ascontiguousarray(jj, dtype=np.int64)

    def _object_pairs_tree(self, o: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """kernels.object_pairs for large scenes, from cross_pairs' k-d trees."""
        pa, pj, pd = cross_pairs(o, self.centroid, self.search + self.rmax, self._objects_tree)
        keep = pd <= self.search + self.radius[pj]
        pa, pj, pd = pa[keep], pj[keep], pd[keep]
        order = np.lexsort((pj, pa))
        pa, pj, pd = pa[order], pj[order], pd[order]
        cut = np.searchsorted(pa, np.arange(len(o) + 1)).astype(np.int64)
        return cut, np.ascontiguousarray(pj, dtype=np.int64), np.ascontiguousarray(pd, dtype=np.float64)


def pymunk_range_fan(space: pymunk.Space, pose: np.ndarray, robot: int, angles: np.ndarray,
                     reach: float) -> np.ndarray:
    """The range fan of robot ``robot`` at ``pose`` through pymunk's ``segment_query_first`` with the
    world's ShapeFilter (own group excluded; only solid categories: no sensor shapes). Reference."""
    filt = pymunk.ShapeFilter(group=robot + 1, mask=SOLID)
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    out = np.full(len(angles), reach)
    for k, a in enumerate(angles):
        end = (x + reach * math.cos(th + a), y + reach * math.sin(th + a))
        info = space.segment_query_first((x, y), end, 0.0, filt)
        if info is not None:
            out[k] = min(reach, info.alpha * reach)
    return out
