"""The world's sensors, vectorised over robots (pure numpy/scipy; no bus, no rerun).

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

How it stays fast: candidate (robot, object) pairs come from every distance at once in numpy while
the counts are small (the paper's 3 robots and 23 objects), else from k-d trees (scipy's cKDTree over
the static objects' centroids and over the robots, imported only then), and are culled by bounding circles and angular
intervals. An object whose possible occluders (other blocking objects of the same robot, nearer than
its far side and overlapping it in angle) are none is in sight outright; only the others get sight
lines, tested against those occluders' edges. Everything runs on flat numpy arrays, with no Python
loop over robots; tests/test_world_sensors.py checks the result against a brute-force reference
without any culling.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pymunk

from runtime import fov as fovmod
from runtime import geometry as geo
from runtime.scenario import AccurateCfg, Scenario, WideCfg
from world.physics import SOLID

INSET = 0.02  # m, sample points at vertices are pulled this far toward the centroid


def fan_angles(wide: WideCfg) -> np.ndarray:
    """Ray angles in the robot frame: centres of ``rays`` equal bins over the wide FOV."""
    n = wide.rays
    return -wide.fov / 2 + (np.arange(n) + 0.5) * (wide.fov / n)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CSR expansion: for counts c_i, the owner i and the local index 0..c_i−1 of each of Σc items."""
    counts = np.asarray(counts, dtype=np.int64)
    rep = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    return rep, np.arange(len(rep)) - starts[rep]


def _half_width(radius: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Half the angle under which a disc of ``radius`` at ``dist`` is seen (π when inside it)."""
    # no division by zero (dist ≤ 0 divides by 1) and arcsin's argument is clipped: no errstate needed
    hw = np.arcsin(np.clip(radius / np.where(dist > 0, dist, 1.0), 0.0, 1.0))
    return np.where(dist > radius, hw, math.pi)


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
_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # np.triu_indices(n, 1) per n (11 µs to build)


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
        kmax = int(nv.max()) if m else 3
        self.padded = np.zeros((m, kmax, 2))  # vertices, the last one repeated up to kmax
        for i, p in enumerate(polys):
            self.padded[i, : len(p)] = p
            self.padded[i, len(p):] = p[-1]
        self.padded_d = np.roll(self.padded, -1, axis=1) - self.padded  # edges (zero-length padding)
        for i, p in enumerate(polys):
            self.padded_d[i, len(p) - 1] = p[0] - p[-1]
            self.padded_d[i, len(p):] = 0.0
        self.tree = None  # the objects' k-d tree, built the first time a large fleet needs it
        reach = [abs(rf.center[0]) + rf.radius for rf in self.rfs if not rf.empty]
        self.s_reach = max(reach) if reach else 0.0  # farthest a reduced FOV reaches from the centre
        self.search = max(self.wide.range, self.s_reach)

    # ------------------------------------------------------------------ the sensing pass
    def _objects_tree(self) -> Any:
        """The k-d tree of the objects' centroids, built the first time a large fleet needs it."""
        if self.tree is None:
            from scipy.spatial import cKDTree  # noqa: PLC0415 - only for large fleets

            self.tree = cKDTree(self.centroid)
        return self.tree

    def sense(self, poses: np.ndarray, robots: np.ndarray) -> SenseResult:
        """Sense for the robots ``robots`` (indices into ``poses``, (N, 3) of every robot)."""
        robots = np.asarray(robots, dtype=np.int64)
        a_n = len(robots)
        n_rays = len(self.angles)
        R = self.wide.range
        half_fov = self.wide.fov / 2
        o = poses[robots, :2]
        th = poses[robots, 2]
        ranges = np.full((a_n, n_rays), R)
        none = np.zeros(0, dtype=np.int64)
        zero_cut = np.zeros(a_n + 1, dtype=np.int64)
        if a_n == 0:
            return SenseResult(robots, ranges, zero_cut, none, zero_cut, none, zero_cut, none, 0)
        amap = np.full(len(poses), -1, dtype=np.int64)
        amap[robots] = np.arange(a_n)
        gam = th[:, None] + self.angles[None, :]
        dirx, diry = np.cos(gam).reshape(-1), np.sin(gam).reshape(-1)  # ray id = a * n_rays + k
        flat = ranges.reshape(-1)  # a view
        # boundary: exit distance from the box [0, W] × [0, H]
        w, h = self.size
        ox_r, oy_r = np.repeat(o[:, 0], n_rays), np.repeat(o[:, 1], n_rays)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(dirx > 1e-15, (w - ox_r) / dirx, np.where(dirx < -1e-15, -ox_r / dirx, np.inf))
            ty = np.where(diry > 1e-15, (h - oy_r) / diry, np.where(diry < -1e-15, -oy_r / diry, np.inf))
        np.minimum(flat, np.maximum(np.minimum(tx, ty), 0.0), out=flat)

        # ---- robots: neighbours (within R_G) and ray blockers (within R_G + radius)
        rr = self.robot_radius
        nb_cut, nb_idx = zero_cut, none
        if len(poses) > 1:
            pr = close_pairs(poses[:, :2], R + rr)
            ii = np.concatenate([pr[:, 0], pr[:, 1]])
            jj = np.concatenate([pr[:, 1], pr[:, 0]])
            ai = amap[ii]
            keep = ai >= 0
            ai, jj = ai[keep], jj[keep]
            order = np.lexsort((jj, ai))
            ai, jj = ai[order], jj[order]
            rel = poses[jj, :2] - o[ai]
            d = np.hypot(rel[:, 0], rel[:, 1])
            nb = d <= R
            nb_idx = jj[nb]
            nb_cut = np.searchsorted(ai[nb], np.arange(a_n + 1))
            # ray vs disc
            relang = np.arctan2(rel[:, 1], rel[:, 0]) - th[ai]
            hw = _half_width(np.full(len(d), rr), d)
            dd = np.abs(_wrap(self.angles[None, :] - relang[:, None]))  # (pairs, n)
            pp, kk = np.nonzero(dd <= hw[:, None])
            if len(pp):
                delta = dd[pp, kk]
                dist = d[pp]
                perp = dist * np.sin(delta)
                t = dist * np.cos(delta) - np.sqrt(np.maximum(rr * rr - perp * perp, 0.0))
                ok = t >= 0
                np.minimum.at(flat, (ai[pp] * n_rays + kk)[ok], t[ok])

        if self.m == 0:
            return SenseResult(robots, ranges, nb_cut, nb_idx, zero_cut, none, zero_cut, none, a_n * n_rays)

        # ---- candidate (robot, object) pairs within the sensing reach, sorted by robot then object
        pa, pj, pd = cross_pairs(o, self.centroid, self.search + self.rmax, self._objects_tree)
        keep = pd <= self.search + self.radius[pj]
        pa, pj, pd = pa[keep], pj[keep], pd[keep]
        order = np.lexsort((pj, pa))
        pa, pj, pd = pa[order], pj[order], pd[order]
        prad = self.radius[pj]
        rel = self.centroid[pj] - o[pa]
        pang = np.arctan2(rel[:, 1], rel[:, 0])  # world bearing of the object's centre
        prel = _wrap(pang - th[pa])
        phw = _half_width(prad, pd)
        front = (pd - prad <= R) & (np.abs(prel) <= half_fov + phw)

        # ---- rays vs blocking objects in front: nearest edge crossing per ray
        hit_obj = np.full(a_n * n_rays, -1, dtype=np.int64)
        fb = np.nonzero(front & self.blocks[pj])[0]
        if len(fb):
            dd = np.abs(_wrap(self.angles[None, :] - prel[fb, None]))
            q, kk = np.nonzero(dd <= phw[fb, None])
            p = fb[q]
            rep, loc = _expand(self.n_edges[pj[p]])
            p, kk = p[rep], kk[rep]
            e = self.edge_start[pj[p]] + loc
            rid = pa[p] * n_rays + kk
            t = _cross_t(o[pa[p]], np.stack([dirx[rid], diry[rid]], axis=1), self.edge_a[e], self.edge_d[e])
            ok = np.isfinite(t)
            ray_t, ray_id, ray_obj = t[ok], rid[ok], pj[p][ok]
            np.minimum.at(flat, ray_id, ray_t)
            won = ray_t <= flat[ray_id]
            hit_obj[ray_id[won]] = ray_obj[won]

        # ---- which pairs need sight lines at all: occluders nearer than the object, overlapping it in angle
        occ_cut, occ_pair = self._occluders(pa, pj, pd, prad, pang, phw)
        n_occ = occ_cut[1:] - occ_cut[:-1]

        # ---- wide FOV: objects whose bounding disc lies inside G with no possible occluder are detected
        # outright; the others by their sample points in G (with a sight line if something may occlude)
        det_a = [np.nonzero(hit_obj >= 0)[0] // n_rays]
        det_o = [hit_obj[hit_obj >= 0]]
        fg = np.nonzero(front)[0]
        whole = (pd[fg] + prad[fg] <= R) & (np.abs(prel[fg]) + phw[fg] <= half_fov) & (n_occ[fg] == 0)
        det_a.append(pa[fg[whole]])
        det_o.append(pj[fg[whole]])
        qpair: list[np.ndarray] = []
        qpts: list[np.ndarray] = []
        qkind: list[np.ndarray] = []
        rest = fg[~whole]
        if len(rest):
            rep, loc = _expand(self.n_samp[pj[rest]])
            p = rest[rep]
            pts = self.samp[self.samp_start[pj[p]] + loc]
            v = pts - o[pa[p]]
            ing = (np.hypot(v[:, 0], v[:, 1]) <= R) & \
                (np.abs(_wrap(np.arctan2(v[:, 1], v[:, 0]) - th[pa[p]])) <= half_fov)
            clear = ing & (n_occ[p] == 0)
            det_a.append(pa[p[clear]])
            det_o.append(pj[p[clear]])
            los = ing & (n_occ[p] > 0)
            qpair.append(p[los])
            qpts.append(pts[los])
            qkind.append(np.zeros(int(los.sum()), dtype=np.int8))

        # ---- accurate FOV: sample points in the reduced FOV (exact) and its vertices in the footprint
        mes_a: list[np.ndarray] = []
        mes_o: list[np.ndarray] = []
        tg = np.nonzero(self.is_target[pj] & (pd - prad <= self.s_reach))[0]
        if len(tg):
            bands = self.band[pj[tg]]
            for b, rf in enumerate(self.rfs):
                sel = tg[bands == b]
                if rf.empty or not len(sel):
                    continue
                c, s = np.cos(th[pa[sel]]), np.sin(th[pa[sel]])
                cx = o[pa[sel], 0] + c * rf.center[0]
                cy = o[pa[sel], 1] + s * rf.center[0]
                cen = self.centroid[pj[sel]]
                sel = sel[np.hypot(cen[:, 0] - cx, cen[:, 1] - cy) <= rf.radius + prad[sel]]
                if not len(sel):
                    continue
                rep, loc = _expand(self.n_samp[pj[sel]])
                p = sel[rep]
                pts = self.samp[self.samp_start[pj[p]] + loc]
                v = pts - o[pa[p]]
                c, s = np.cos(th[pa[p]]), np.sin(th[pa[p]])
                local = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)
                inside = fovmod.in_reduced_fov(self.acc, rf.z_range, local)
                # the reduced FOV's vertices in the footprint: only those within the target's disc
                c, s = np.cos(th[pa[sel]]), np.sin(th[pa[sel]])
                lx, ly = rf.polygon_local[:, 0], rf.polygon_local[:, 1]
                fx = o[pa[sel], 0][:, None] + c[:, None] * lx - s[:, None] * ly  # (S, nf)
                fy = o[pa[sel], 1][:, None] + s[:, None] * lx + c[:, None] * ly
                cen = self.centroid[pj[sel]]
                r2 = (prad[sel] * prad[sel])[:, None]
                si, vi = np.nonzero((fx - cen[:, :1]) ** 2 + (fy - cen[:, 1:]) ** 2 <= r2 + 1e-12)
                if len(si):
                    vx, vy = fx[si, vi], fy[si, vi]
                    poly = self.padded[pj[sel[si]]]  # (V, K, 2)
                    ed = self.padded_d[pj[sel[si]]]
                    cr = ed[:, :, 0] * (vy[:, None] - poly[:, :, 1]) - ed[:, :, 1] * (vx[:, None] - poly[:, :, 0])
                    inn = np.all(cr >= -1e-12, axis=1)
                    si, vx, vy = si[inn], vx[inn], vy[inn]
                cand_p = np.concatenate([p[inside], sel[si]])
                cand_pts = np.vstack([pts[inside], np.stack([vx, vy], axis=1)]) if len(si) else pts[inside]
                clear = n_occ[cand_p] == 0
                mes_a.append(pa[cand_p[clear]])
                mes_o.append(pj[cand_p[clear]])
                qpair.append(cand_p[~clear])
                qpts.append(cand_pts[~clear])
                qkind.append(np.ones(int((~clear).sum()), dtype=np.int8))

        # ---- sight lines, against the possible occluders of their pair only
        if qpair:
            qp = np.concatenate(qpair)
            if len(qp):
                pts = np.vstack(qpts)
                kind = np.concatenate(qkind)
                vis = ~self._blocked(o, pa, pj, qp, pts, occ_cut, occ_pair)
                g = vis & (kind == 0)
                det_a.append(pa[qp[g]])
                det_o.append(pj[qp[g]])
                sv = vis & (kind == 1)
                mes_a.append(pa[qp[sv]])
                mes_o.append(pj[qp[sv]])
        det_cut, det_obj = self._group(np.concatenate(det_a), np.concatenate(det_o), a_n)
        if mes_a:
            mes_cut, mes_obj = self._group(np.concatenate(mes_a), np.concatenate(mes_o), a_n)
        else:
            mes_cut, mes_obj = zero_cut, none
        return SenseResult(robots, ranges, nb_cut, nb_idx, det_cut, det_obj, mes_cut, mes_obj, a_n * n_rays)

    def _group(self, a: np.ndarray, obj: np.ndarray, a_n: int) -> tuple[np.ndarray, np.ndarray]:
        key = np.sort(a * self.m + obj)  # np.unique, without its overhead on a few dozen items
        if len(key) > 1:
            key = key[np.concatenate(([True], key[1:] != key[:-1]))]
        return np.searchsorted(key // self.m, np.arange(a_n + 1)), key % self.m

    def _occluders(self, pa: np.ndarray, pj: np.ndarray, pd: np.ndarray, prad: np.ndarray, pang: np.ndarray,
                   phw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each candidate pair (robot, object): the candidate pairs of the same robot whose object
        may hide part of it — it occludes, it is another object, its near side is nearer than the
        object's far side and their angular intervals overlap. CSR: (cut (P+1,), pair indices)."""
        occ = np.nonzero(self.blocks[pj])[0]  # sorted by robot, like every candidate pair
        n = len(pa)
        if not len(occ):
            return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
        oa = pa[occ]
        lo = np.searchsorted(oa, pa, side="left")
        hi = np.searchsorted(oa, pa, side="right")
        rep, loc = _expand(hi - lo)
        c = occ[lo[rep] + loc]
        ok = (pj[c] != pj[rep]) & (pd[c] - prad[c] < pd[rep] + prad[rep]) & \
            (np.abs(_wrap(pang[c] - pang[rep])) <= phw[c] + phw[rep])
        rep, c = rep[ok], c[ok]
        return np.searchsorted(rep, np.arange(n + 1)), c

    def _blocked(self, o: np.ndarray, pa: np.ndarray, pj: np.ndarray, qp: np.ndarray, pts: np.ndarray,
                 occ_cut: np.ndarray, occ_pair: np.ndarray) -> np.ndarray:
        """For each sight line (from pair qp's robot to point pts): does one of the pair's possible
        occluders cross it?"""
        blocked = np.zeros(len(qp), dtype=bool)
        rep, loc = _expand(occ_cut[qp + 1] - occ_cut[qp])
        c = occ_pair[occ_cut[qp[rep]] + loc]  # (sight line, occluder pair)
        r2, loc = _expand(self.n_edges[pj[c]])
        q = rep[r2]
        e = self.edge_start[pj[c[r2]]] + loc
        a = o[pa[qp[q]]]
        t = _cross_t(a, pts[q] - a, self.edge_a[e], self.edge_d[e])
        blocked[q[t < 1.0]] = True
        return blocked


def _cross_t(origin: np.ndarray, d: np.ndarray, ea: np.ndarray, ed: np.ndarray) -> np.ndarray:
    """Parameter t ≥ 0 where the ray origin + t·d crosses the segment ea + s·ed (s ∈ [0, 1]); inf where
    it does not (parallel lines included). Arrays of shape (n, 2)."""
    dx, dy = d[:, 0], d[:, 1]
    ex, ey = ed[:, 0], ed[:, 1]
    wx, wy = ea[:, 0] - origin[:, 0], ea[:, 1] - origin[:, 1]
    den = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wx * ey - wy * ex) / den
        s = (wx * dy - wy * dx) / den
    ok = (np.abs(den) > 1e-12) & (s >= 0.0) & (s <= 1.0) & (t >= 0.0)
    return np.where(ok, t, np.inf)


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
