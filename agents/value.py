"""Ordering of milestones by their value R(q): (16) in EXPLORE, (17)–(19) in EXPLOIT (pure numpy).

(17)  R(q) = k2·exp(−1 / (2f·ρ_i(q)²)) + k1·Σ_{j∈N_i} exp(−ρ^t_j(q)² / (2e·V(j)²))

ρ_i(q) is the distance from the robot to the sample, ρ^t_j(q) the distance from the sample's C-target
of target j: the accurate FOV reduced to target j's height band (Fig. 4), placed at q, to target j's
polygon (0 when the FOV at q meets the target). By (18)–(19) the influence distance of target j is
√e·V(j): beyond a few of those, exp(−ρ²/(2eV²)) vanishes for every sample and (17) as written orders the
samples by the k2 term alone, i.e. the robot would wander. Two documented refinements keep EXPLOIT
moving toward far targets while leaving (17) unchanged near them:

1. Scale of the k2 term. The k2 term is weighted by s = min(1, max_q Σ_j exp(−ρ^t_j(q)²/(2eV(j)²))),
   the targets' term of the best sample of the batch, and the comparison is done in log space:
   key(q) = log(s·k2·A(q) + k1·Σ_j B_j(q)) − log s, computed with log-sum-exp so no term underflows.
   When some sample is within the targets' influence distance (s = 1) this orders exactly as (17); far
   from them the two terms stay commensurate and the sample closest to the targets (weighted by V)
   wins, as it would if the targets were near.
2. Detour. Where the known map stands between a sample and target j, the FOV at q cannot reach the
   target before the robot has travelled the way around, and the heading at q says nothing about how
   it will arrive: there ρ^t_j(q) = P_j(p) − r_far, with P_j(p) = E_j(p) + detour_j(p) the path length
   from the sample's position p to the target on the known map (E_j the straight distance, the detour
   the extra length the known obstacles force, ``agents.geodesic``) and r_far the reduced FOV's reach.
   Where the straight way is clear (detour below ``DETOUR_CLEAR``) ρ^t_j(q) is the paper's FOV
   distance. Since the FOV lies within r_far of the robot, the FOV distance is never below E − r_far,
   so the two agree where they meet; behind an obstacle the samples leading around it rank higher
   than those leading into it, whatever their heading.

With ``policy = random`` (Table I, row 3) every V(j) is 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from hysense.runtime import geometry as geo

DETOUR_CLEAR = 1.0  # m: a detour below this (two cells of the path grid) counts as a clear straight way
Detour = Callable[[np.ndarray], np.ndarray]  # (n, 2) points -> (n,) extra path length, m


def explore_value(xy: np.ndarray, pose: Sequence[float]) -> np.ndarray:
    """(16): R(q) = ρ_i(q), the distance from the robot to the sample."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return np.hypot(xy[:, 0] - float(pose[0]), xy[:, 1] - float(pose[1]))


def influence_distance(e: float, value: float) -> float:
    """(19): the inflection of exp(−ρ²/(2eV²)) in ρ, at ρ = √e·V (where ∂²R/∂ρ² = 0, (18))."""
    return math.sqrt(e) * value


def to_local(points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Points (k, 2) in the world expressed in the frame of each pose (N, 3): (N, k, 2), x ahead."""
    pts = np.asarray(points, dtype=float)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    c = np.cos(poses[:, 2])[:, None]
    s = np.sin(poses[:, 2])[:, None]
    dx = pts[None, :, 0] - poses[:, None, 0]
    dy = pts[None, :, 1] - poses[:, None, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def _edges(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return p, geo.nxt(p, axis=-2)


def _point_segments(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points pts (..., P, 2) to segments a→b (..., E, 2): min over segments, (..., P)."""
    ab = b - a  # (..., E, 2)
    ap = pts[..., :, None, :] - a[..., None, :, :]  # (..., P, E, 2)
    denom = np.maximum((ab * ab).sum(-1), 1e-18)[..., None, :]
    t = np.clip((ap * ab[..., None, :, :]).sum(-1) / denom, 0.0, 1.0)
    proj = a[..., None, :, :] + t[..., None] * ab[..., None, :, :]
    return np.linalg.norm(pts[..., :, None, :] - proj, axis=-1).min(axis=-1)


def sat_axes(poly: np.ndarray) -> np.ndarray:
    """The edge normals of a polygon (…, E, 2), unnormalised: the axes of the separating-axis test."""
    e = geo.nxt(poly, axis=-2) - poly
    return np.stack([-e[..., 1], e[..., 0]], axis=-1)


def _sat_overlap(p: np.ndarray, q: np.ndarray, p_axes: np.ndarray | None = None) -> np.ndarray:
    """Separating-axis test of convex polygon p (E, 2) against each q[i] (N, k, 2): (N,) overlap.
    ``p_axes``: ``sat_axes(p)`` when the caller keeps it (p is the same every tick)."""
    n = q.shape[0]
    pa = sat_axes(p) if p_axes is None else p_axes
    ax = np.concatenate([np.broadcast_to(pa, (n,) + p.shape), sat_axes(q)], axis=1)  # (N, A, 2)
    pp = np.einsum("ek,nak->nea", p, ax)  # (N, E, A)
    qq = np.einsum("nvk,nak->nva", q, ax)  # (N, k, A)
    sep = (pp.max(axis=1) < qq.min(axis=1)) | (qq.max(axis=1) < pp.min(axis=1))
    return ~sep.any(axis=1)


def convex_distance_batch(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance between convex polygon p (E, 2) and each convex polygon q[i] (N, k, 2); 0 on overlap."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    pa, pb = _edges(p)
    qa, qb = _edges(q)
    d1 = _point_segments(q, pa[None], pb[None]).min(axis=-1)  # q's vertices to p's edges
    d2 = _point_segments(np.broadcast_to(p, (len(q),) + p.shape), qa, qb).min(axis=-1)
    d = np.minimum(d1, d2)
    return np.where(_sat_overlap(p, q), 0.0, d)


def ctarget_distance(fov_local: np.ndarray | None, target: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """ρ^t_j(q): distance between the reduced FOV ``fov_local`` (robot frame, x ahead) placed at each
    pose (N, 3) and the target polygon (k, 2). An empty FOV (the band is out of the cone's reach) makes
    every distance infinite."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if fov_local is None or len(fov_local) < 3:
        return np.full(len(poses), math.inf)
    return convex_distance_batch(np.asarray(fov_local, dtype=float), to_local(target, poses))


def ctarget_overlap(fov_local: np.ndarray | None, target: np.ndarray, pose: Sequence[float],
                    fov_axes: np.ndarray | None = None) -> bool:
    """ρ^t_j(q) = 0: does the reduced FOV ``fov_local`` placed at ``pose`` meet the target polygon?
    The same answer as ``ctarget_distance(...) == 0`` for one pose, by the separating-axis test alone
    (no distances): the agent asks it every tick (``fov_axes``: ``sat_axes(fov_local)``, kept)."""
    if fov_local is None or len(fov_local) < 3:
        return False
    return bool(_sat_overlap(np.asarray(fov_local, dtype=float),
                             to_local(target, np.asarray(pose, dtype=float).reshape(1, 3)), fov_axes)[0])


def exploit_log_terms(rho_t: np.ndarray, values: np.ndarray, e: float) -> np.ndarray:
    """log of the targets' terms of (17): −ρ^t² / (2e·V²), (n_targets, n_samples); −inf where V = 0."""
    rho_t = np.atleast_2d(np.asarray(rho_t, dtype=float))
    v = np.asarray(values, dtype=float).reshape(-1, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -(rho_t ** 2) / (2.0 * e * v * v)
    out = np.where(v > 1e-12, out, -np.inf)
    return np.where(np.isnan(out), -np.inf, out)


def exploit_value_paper(rho_i: np.ndarray, rho_t: np.ndarray, values: np.ndarray, *, k1: float, k2: float,
                        e: float, f: float) -> np.ndarray:
    """(17) literally: k2·exp(−1/(2f ρ_i²)) + k1·Σ_j exp(−ρ^t_j² / (2e V(j)²)). ``rho_t`` is (n_targets, n)."""
    rho_i = np.asarray(rho_i, dtype=float)
    with np.errstate(divide="ignore"):
        a = np.exp(-1.0 / (2.0 * f * rho_i ** 2))
    terms = np.exp(exploit_log_terms(rho_t, values, e)) if np.size(rho_t) else np.zeros((0, len(rho_i)))
    return k2 * a + k1 * terms.sum(axis=0)


def exploit_key(rho_i: np.ndarray, rho_t: np.ndarray, values: np.ndarray, *, k1: float, k2: float, e: float,
                f: float) -> np.ndarray:
    """The ordering key of EXPLOIT (refinement 1 in the module doc): log(s·k2·A + k1·Σ_j B_j) − log s with
    s = min(1, max_q Σ_j B_j(q)), the targets' term of the best sample of this batch. Orders exactly as
    (17) whenever some sample is within the targets' influence (s = 1); never underflows."""
    rho_i = np.asarray(rho_i, dtype=float)
    with np.errstate(divide="ignore"):
        log_a = -1.0 / (2.0 * f * rho_i ** 2)
    log_b = exploit_log_terms(rho_t, values, e)  # (T, n)
    out = (math.log(k2) if k2 > 0 else -np.inf) + log_a
    if len(log_b) and k1 > 0:
        tb = np.logaddexp.reduce(log_b, axis=0)  # log Σ_j B_j(q), per sample
        best = float(tb.max()) if tb.size else -np.inf
        log_s = min(0.0, best) if math.isfinite(best) else 0.0
        out = np.logaddexp(out, math.log(k1) + tb - log_s)
    return out


def exploit_rho_t(targets: Sequence[tuple[np.ndarray | None, np.ndarray, Detour | None, float]],
                  poses: np.ndarray) -> np.ndarray:
    """ρ^t_j at each pose (N, 3) for each target (fov_local, polygon, detour, r_far): (n_targets, N),
    bounded below by the path term of refinement 2 where a ``detour`` callable is given."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    out = np.empty((len(targets), len(poses)))
    for j, (fov, poly, detour, r_far) in enumerate(targets):
        r = ctarget_distance(fov, poly, poses)
        if detour is not None and math.isfinite(r_far):
            extra = detour(poses[:, :2])
            path = geo.point_polygon_distance(np.asarray(poly, dtype=float), poses[:, :2]) + extra
            r = np.where(extra > DETOUR_CLEAR, np.maximum(path - r_far, 0.0), r)
        out[j] = r
    return out
