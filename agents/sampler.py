"""Milestone sampling: (2), (3) and (12)–(15) of the paper, as pure functions over numpy arrays.

The orientation of a sample is drawn from a mixture of normals, one component per reflex direction of
the range fan (12); the weight of a component is the reflex distance normalised over the fan (14),
with distances at or below the safety distance l0 set to zero; the spread σ1 of every component shrinks
with speed (13); the sample's distance is |l| + l0 with l ~ N(0, σ2²) and σ2 growing with speed (15);
the point is placed by (2).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

_TINY = 1e-9


def mixture_weights(ranges: np.ndarray, l0: float) -> np.ndarray:
    """(14): m_j = l_j / Σ l_j with l_j := 0 where l_j ≤ l0. All zeros when every direction is blocked."""
    r = np.asarray(ranges, dtype=float)
    lj = np.where(r > l0, r, 0.0)
    total = lj.sum()
    if total <= 0.0:
        return np.zeros_like(lj)
    return lj / total


def sigma1(v: float, v_max: float, a: float, b: float) -> float:
    """(13): σ1 = a·v_max / (v + b·v_max); larger speed, narrower spread of the orientation."""
    return a * v_max / max(abs(v) + b * v_max, _TINY)


def sigma2(v: float, v_max: float, c: float, d: float) -> float:
    """(15): σ2 = c·v / (v + d·v_max); larger speed, larger spread of the sample distance."""
    v = abs(v)
    return c * v / max(v + d * v_max, _TINY)


@dataclasses.dataclass(frozen=True)
class Milestones:
    """A batch of sampled configurations (x^s, y^s, θ^s) with the draws that produced them."""

    xy: np.ndarray  # (n, 2) m, world frame
    theta: np.ndarray  # (n,) rad, world frame: θ^s of (3)/(12)
    length: np.ndarray  # (n,) m, |l^s| + l0 of (2)
    component: np.ndarray  # (n,) index j of the mixture component each θ^s came from

    def __len__(self) -> int:
        return len(self.theta)


def mixture_pdf(theta: np.ndarray, means: np.ndarray, weights: np.ndarray, s1: float) -> np.ndarray:
    """Density of the mixture (12) at ``theta`` (on the real line, as the paper writes it)."""
    t = np.asarray(theta, dtype=float)[..., None]
    z = (t - means) / s1
    return (weights * np.exp(-0.5 * z * z) / (s1 * math.sqrt(2 * math.pi))).sum(axis=-1)


def sample_milestones(pose: tuple[float, float, float], v: float, scan_angles: np.ndarray,
                      scan_ranges: np.ndarray, n: int, rng: np.random.Generator, *, v_max: float,
                      a: float, b: float, c: float, d: float, l0: float) -> Milestones:
    """Draw ``n`` milestones around ``pose``: θ^s by (12) with weights (14) and σ1 (13); l^s by (3) with
    σ2 (15); the point by (2). ``scan_angles`` are in the robot frame; the mixture means are the world
    directions of the reflexes, μ_j = θ + angle_j. Returns an empty batch if every direction is blocked
    (every reflex at or below l0): the caller then rotates in place."""
    x, y, th = (float(p) for p in pose)
    means = th + np.asarray(scan_angles, dtype=float)
    m = mixture_weights(scan_ranges, l0)
    if n <= 0 or m.sum() <= 0.0:
        empty = np.zeros(0)
        return Milestones(np.zeros((0, 2)), empty, empty, np.zeros(0, dtype=int))
    s1 = sigma1(v, v_max, a, b)
    s2 = sigma2(v, v_max, c, d)
    comp = rng.choice(len(m), size=n, p=m)
    theta = means[comp] + s1 * rng.standard_normal(n)
    ls = s2 * rng.standard_normal(n)
    length = np.abs(ls) + l0
    xy = np.stack([x + np.cos(theta) * length, y + np.sin(theta) * length], axis=1)
    return Milestones(xy, theta, length, comp)


def rotate_direction(scan_angles: np.ndarray, scan_ranges: np.ndarray) -> float:
    """Sign (+1 left, −1 right) to rotate in place when every direction is blocked: toward the side
    whose reflexes are farther on average (left if equal)."""
    ang = np.asarray(scan_angles, dtype=float)
    r = np.asarray(scan_ranges, dtype=float)
    left = r[ang > 0].mean() if np.any(ang > 0) else 0.0
    right = r[ang < 0].mean() if np.any(ang < 0) else 0.0
    return 1.0 if left >= right else -1.0
