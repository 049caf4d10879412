"""The world's sensing pass compiled with numba: one loop per robot instead of ~250 numpy calls.

``world/sensors.py`` (``Geometry.sense``) states the sensor model; this module computes it. Every
expression here is the one the vectorised numpy pass used (same operands, same order, libm's
functions), so the results are the same to the bit: the ranges, and the detected, measurable and
neighbour sets (tests/test_world_sensors.py checks both against a brute-force reference and against
pymunk's segment queries; bench/bench_sense.py hashes every Observation).

Why compiled: with the paper's 3 robots a sensing pass is a few thousand floating-point operations,
which as array code are about 250 numpy calls, each with its Python and dispatch overhead, and the
pass runs at the start of every lockstep tick while every agent waits (BENCHMARKS.md, "Where a
lockstep tick goes", has its share of a tick). numba compiles these loops once per machine
(``cache=True``: the machine code is kept beside this file in ``__pycache__``; ``./dev`` builds it
after installing, and ``Geometry.warm_up`` loads it before a world declares itself live).

Inputs are C-contiguous float64 / int64 / bool arrays (the types ``Geometry.warm_up`` compiles for).
Candidate (robot, object) and (robot, robot) pairs come in CSR form, sorted by robot and then by
object (robot), so that every per-robot set comes out sorted; :func:`object_pairs` and
:func:`robot_pairs` build them by brute force for the scenes where that is cheaper than k-d trees.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

PI = math.pi
TWO_PI = 2 * math.pi
INF = math.inf


@njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    return (a + PI) % TWO_PI - PI


@njit(cache=True, inline="always")
def _half_width(radius: float, dist: float) -> float:
    """Half the angle under which a disc of ``radius`` at ``dist`` is seen (π when inside it)."""
    if dist <= radius:
        return PI
    x = radius / (dist if dist > 0.0 else 1.0)
    return math.asin(min(max(x, 0.0), 1.0))


@njit(cache=True, inline="always")
def _exit(x: float, d: float, size: float) -> float:
    """Distance along direction component ``d`` from ``x`` to the nearer end of [0, size] ahead (inf if none)."""
    if d > 1e-15:
        return (size - x) / d
    if d < -1e-15:
        return -x / d
    return INF


@njit(cache=True, inline="always")
def _cross_t(ox: float, oy: float, dx: float, dy: float, ax: float, ay: float, ex: float, ey: float) -> float:
    """Parameter t ≥ 0 where the ray o + t·d crosses the segment a + s·e (s ∈ [0, 1]); inf if it does not."""
    wx = ax - ox
    wy = ay - oy
    den = dx * ey - dy * ex
    if not abs(den) > 1e-12:
        return INF
    t = (wx * ey - wy * ex) / den
    s = (wx * dy - wy * dx) / den
    if s >= 0.0 and s <= 1.0 and t >= 0.0:
        return t
    return INF


@njit(cache=True, inline="always")
def _cone_f(u: float, rho2: float, a: float, se: float) -> float:
    n2 = rho2 + u * u
    if n2 > 0.0:
        return (a + u * se) / math.sqrt(n2)
    return -2.0  # the apex itself sees nothing


@njit(cache=True)
def cone_cos_max(px: float, py: float, z0: float, z1: float, apex_forward: float, apex_height: float,
                 reach_range: float, ce: float, se: float) -> float:
    """runtime.fov.cone_cos_max for one point (px, py) in the robot frame."""
    dx = px - apex_forward
    dy = py
    rho2 = dx * dx + dy * dy
    reach2 = reach_range * reach_range - rho2
    ok = reach2 >= 0.0
    reach = math.sqrt(reach2 if ok else 0.0)
    lo = max(z0 - apex_height, -reach)
    hi = min(z1 - apex_height, reach)
    if not (ok and lo <= hi):
        return -2.0
    a = dx * ce
    u_star = rho2 * se / a if a > 0.0 else lo
    u_star = min(max(u_star, lo), hi)
    return max(max(_cone_f(lo, rho2, a, se), _cone_f(hi, rho2, a, se)), _cone_f(u_star, rho2, a, se))


@njit(cache=True)
def object_pairs(o: np.ndarray, centroid: np.ndarray, radius: np.ndarray, reach: float, rmax: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR (cut, object, distance) of the objects whose bounding disc comes within ``reach`` of each
    robot centre ``o`` (A, 2), by brute force; what cross_pairs and its filter give, to the bit."""
    a_n = o.shape[0]
    m = centroid.shape[0]
    cut = np.zeros(a_n + 1, dtype=np.int64)
    obj = np.empty(a_n * m, dtype=np.int64)
    dist = np.empty(a_n * m)
    r1 = reach + rmax
    r2 = r1 * r1
    n = 0
    for a in range(a_n):
        for j in range(m):
            dx = o[a, 0] - centroid[j, 0]
            dy = o[a, 1] - centroid[j, 1]
            d2 = dx * dx + dy * dy
            if d2 <= r2:
                d = math.sqrt(d2)
                if d <= reach + radius[j]:
                    obj[n] = j
                    dist[n] = d
                    n += 1
        cut[a + 1] = n
    return cut, obj[:n].copy(), dist[:n].copy()


@njit(cache=True)
def robot_pairs(pts: np.ndarray, robots: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """CSR (cut, other robot) of the robots within distance ``r`` of each robot in ``robots``, by
    brute force; what close_pairs gives, to the bit (the squares do not depend on the order)."""
    a_n = robots.shape[0]
    n_all = pts.shape[0]
    cut = np.zeros(a_n + 1, dtype=np.int64)
    idx = np.empty(a_n * max(n_all - 1, 0), dtype=np.int64)
    rr = r * r
    n = 0
    for a in range(a_n):
        i = robots[a]
        for j in range(n_all):
            if j == i:
                continue
            lo, hi = (i, j) if i < j else (j, i)
            dx = pts[hi, 0] - pts[lo, 0]
            dy = pts[hi, 1] - pts[lo, 1]
            if dx * dx + dy * dy <= rr:
                idx[n] = j
                n += 1
        cut[a + 1] = n
    return cut, idx[:n].copy()


@njit(cache=True)
def _sight_blocked(ox: float, oy: float, px: float, py: float, occ: np.ndarray, n_occ: int, pj: np.ndarray,
                   edge_start: np.ndarray, n_edges: np.ndarray, edge_a: np.ndarray, edge_d: np.ndarray) -> bool:
    """Does one of the occluder pairs ``occ[:n_occ]`` cross the segment from o to p?"""
    dx = px - ox
    dy = py - oy
    for q in range(n_occ):
        j = pj[occ[q]]
        e0 = edge_start[j]
        for e in range(e0, e0 + n_edges[j]):
            if _cross_t(ox, oy, dx, dy, edge_a[e, 0], edge_a[e, 1], edge_d[e, 0], edge_d[e, 1]) < 1.0:
                return True
    return False


@njit(cache=True)
def sense(poses: np.ndarray, robots: np.ndarray, angles: np.ndarray, wide_range: float, half_fov: float,
          width: float, height: float, robot_radius: float,
          nb_pair_cut: np.ndarray, nb_pair_idx: np.ndarray,
          pair_cut: np.ndarray, pj: np.ndarray, pd: np.ndarray,
          centroid: np.ndarray, radius: np.ndarray, blocks: np.ndarray, is_target: np.ndarray, band: np.ndarray,
          edge_start: np.ndarray, n_edges: np.ndarray, edge_a: np.ndarray, edge_d: np.ndarray,
          samp_start: np.ndarray, n_samp: np.ndarray, samp: np.ndarray,
          rf_cx: np.ndarray, rf_radius: np.ndarray, rf_poly: np.ndarray, rf_nv: np.ndarray, rf_z: np.ndarray,
          s_reach: float, apex_forward: float, apex_height: float, acc_range: float, ce: float, se: float,
          cos_half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sensing pass of ``Geometry.sense`` (world/sensors.py) for the robots ``robots``.

    ``nb_pair_*``: CSR per robot of the other robots within R_G + radius (sorted); ``pair_*``: CSR
    per robot of the candidate objects (sorted) and their centre distances. ``rf_*``: per height band,
    the reduced FOV's culling disc (centre ahead, radius), polygon (padded to ``rf_nv`` vertices;
    0 when the band's FOV is empty) and height band. Returns (ranges (A, n), nb_cut, nb_idx, det_cut,
    det_obj, mes_cut, mes_obj), the SenseResult arrays.
    """
    a_n = robots.shape[0]
    n_rays = angles.shape[0]
    R = wide_range
    rr = robot_radius
    ranges = np.empty((a_n, n_rays))
    nb_cut = np.zeros(a_n + 1, dtype=np.int64)
    nb_idx = np.empty(nb_pair_idx.shape[0], dtype=np.int64)
    n_pairs = pj.shape[0]
    det = np.zeros(n_pairs, dtype=np.bool_)
    mes = np.zeros(n_pairs, dtype=np.bool_)
    # per-pair quantities and, per robot, the occluders of each of its pairs (scratch, reused)
    pang = np.empty(n_pairs)
    prel = np.empty(n_pairs)
    phw = np.empty(n_pairs)
    most = 0
    for a in range(a_n):
        most = max(most, pair_cut[a + 1] - pair_cut[a])
    occ = np.empty((most, most), dtype=np.int64)
    n_occ = np.zeros(most, dtype=np.int64)
    dirx = np.empty(n_rays)
    diry = np.empty(n_rays)
    best_t = np.empty(n_rays)
    best_p = np.empty(n_rays, dtype=np.int64)
    n_nb = 0
    for a in range(a_n):
        ri = robots[a]
        ox = poses[ri, 0]
        oy = poses[ri, 1]
        th = poses[ri, 2]
        row = ranges[a]
        # ---- boundary: exit distance from the box [0, W] × [0, H]
        for k in range(n_rays):
            g = th + angles[k]
            cx = math.cos(g)
            sy = math.sin(g)
            dirx[k] = cx
            diry[k] = sy
            row[k] = min(R, max(min(_exit(ox, cx, width), _exit(oy, sy, height)), 0.0))
            best_t[k] = INF
            best_p[k] = -1
        # ---- robots: neighbours (within R_G) and ray blockers
        for q in range(nb_pair_cut[a], nb_pair_cut[a + 1]):
            j = nb_pair_idx[q]
            rx = poses[j, 0] - ox
            ry = poses[j, 1] - oy
            d = np.hypot(rx, ry)
            if d <= R:
                nb_idx[n_nb] = j
                n_nb += 1
            relang = math.atan2(ry, rx) - th
            hw = _half_width(rr, d)
            for k in range(n_rays):
                dd = abs(_wrap(angles[k] - relang))
                if dd <= hw:
                    perp = d * math.sin(dd)
                    t = d * math.cos(dd) - math.sqrt(max(rr * rr - perp * perp, 0.0))
                    if t >= 0.0 and t < row[k]:
                        row[k] = t
        nb_cut[a + 1] = n_nb
        p0 = pair_cut[a]
        p1 = pair_cut[a + 1]
        if p0 == p1:
            continue
        # ---- candidate objects: bearing, angular half width, rays against the blocking ones in front
        for p in range(p0, p1):
            j = pj[p]
            relx = centroid[j, 0] - ox
            rely = centroid[j, 1] - oy
            pang[p] = math.atan2(rely, relx)
            prel[p] = _wrap(pang[p] - th)
            phw[p] = _half_width(radius[j], pd[p])
        for p in range(p0, p1):
            j = pj[p]
            if not (blocks[j] and pd[p] - radius[j] <= R and abs(prel[p]) <= half_fov + phw[p]):
                continue
            e0 = edge_start[j]
            for k in range(n_rays):
                if abs(_wrap(angles[k] - prel[p])) <= phw[p]:
                    for e in range(e0, e0 + n_edges[j]):
                        t = _cross_t(ox, oy, dirx[k], diry[k], edge_a[e, 0], edge_a[e, 1], edge_d[e, 0], edge_d[e, 1])
                        if t < INF:
                            if t < row[k]:
                                row[k] = t
                            if t <= best_t[k]:  # ties: the later crossing names the object
                                best_t[k] = t
                                best_p[k] = p
        for k in range(n_rays):
            if best_p[k] >= 0 and best_t[k] <= row[k]:
                det[best_p[k]] = True
        # ---- occluders: pairs of this robot whose object may hide part of pair p's
        for p in range(p0, p1):
            c_n = 0
            j = pj[p]
            for c in range(p0, p1):
                jc = pj[c]
                if blocks[jc] and jc != j and pd[c] - radius[jc] < pd[p] + radius[j] and \
                        abs(_wrap(pang[c] - pang[p])) <= phw[c] + phw[p]:
                    occ[p - p0, c_n] = c
                    c_n += 1
            n_occ[p - p0] = c_n
        # ---- wide FOV: whole bounding disc in G with nothing in the way, else sample points in G
        for p in range(p0, p1):
            j = pj[p]
            prad = radius[j]
            if det[p] or not (pd[p] - prad <= R and abs(prel[p]) <= half_fov + phw[p]):
                continue
            no = n_occ[p - p0]
            if pd[p] + prad <= R and abs(prel[p]) + phw[p] <= half_fov and no == 0:
                det[p] = True
                continue
            s0 = samp_start[j]
            for s in range(s0, s0 + n_samp[j]):
                vx = samp[s, 0] - ox
                vy = samp[s, 1] - oy
                if np.hypot(vx, vy) <= R and abs(_wrap(math.atan2(vy, vx) - th)) <= half_fov:
                    if no == 0 or not _sight_blocked(ox, oy, samp[s, 0], samp[s, 1], occ[p - p0], no, pj,
                                                      edge_start, n_edges, edge_a, edge_d):
                        det[p] = True
                        break
        # ---- accurate FOV: sample points in the reduced FOV (exact), its vertices in the footprint
        ct = math.cos(th)
        st = math.sin(th)
        for p in range(p0, p1):
            j = pj[p]
            prad = radius[j]
            if not is_target[j] or not pd[p] - prad <= s_reach:
                continue
            b = band[j]
            nv = rf_nv[b]
            if nv == 0:
                continue
            cx = ox + ct * rf_cx[b]
            cy = oy + st * rf_cx[b]
            if not np.hypot(centroid[j, 0] - cx, centroid[j, 1] - cy) <= rf_radius[b] + prad:
                continue
            no = n_occ[p - p0]
            z0 = rf_z[b, 0]
            z1 = rf_z[b, 1]
            s0 = samp_start[j]
            found = False
            for s in range(s0, s0 + n_samp[j]):
                vx = samp[s, 0] - ox
                vy = samp[s, 1] - oy
                lx = ct * vx + st * vy
                ly = -st * vx + ct * vy
                if cone_cos_max(lx, ly, z0, z1, apex_forward, apex_height, acc_range, ce, se) >= cos_half:
                    if no == 0 or not _sight_blocked(ox, oy, samp[s, 0], samp[s, 1], occ[p - p0], no, pj,
                                                      edge_start, n_edges, edge_a, edge_d):
                        found = True
                        break
            if not found:
                r2 = prad * prad
                e0 = edge_start[j]
                for v in range(nv):
                    lx = rf_poly[b, v, 0]
                    ly = rf_poly[b, v, 1]
                    fx = ox + ct * lx - st * ly
                    fy = oy + st * lx + ct * ly
                    ddx = fx - centroid[j, 0]
                    ddy = fy - centroid[j, 1]
                    if not ddx * ddx + ddy * ddy <= r2 + 1e-12:
                        continue
                    inside = True
                    for e in range(e0, e0 + n_edges[j]):
                        if not edge_d[e, 0] * (fy - edge_a[e, 1]) - edge_d[e, 1] * (fx - edge_a[e, 0]) >= -1e-12:
                            inside = False
                            break
                    if inside and (no == 0 or not _sight_blocked(ox, oy, fx, fy, occ[p - p0], no, pj, edge_start,
                                                                n_edges, edge_a, edge_d)):
                        found = True
                        break
            if found:
                mes[p] = True
    det_cut = np.zeros(a_n + 1, dtype=np.int64)
    mes_cut = np.zeros(a_n + 1, dtype=np.int64)
    det_obj = np.empty(n_pairs, dtype=np.int64)
    mes_obj = np.empty(n_pairs, dtype=np.int64)
    nd = 0
    nm = 0
    for a in range(a_n):
        for p in range(pair_cut[a], pair_cut[a + 1]):
            if det[p]:
                det_obj[nd] = pj[p]
                nd += 1
            if mes[p]:
                mes_obj[nm] = pj[p]
                nm += 1
        det_cut[a + 1] = nd
        mes_cut[a + 1] = nm
    return ranges, nb_cut, nb_idx[:n_nb].copy(), det_cut, det_obj[:nd].copy(), mes_cut, mes_obj[:nm].copy()
