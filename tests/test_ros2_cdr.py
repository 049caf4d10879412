"""bridge/cdr.py writes, byte for byte, what rosbags' serialize_cdr writes for bridge/convert.py's messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hysense.bridge import cdr, wire
from hysense.bridge import convert as cv

CASES = [(0.0, 0, (0.0, 0.0, 0.0), (0.0, 0.0)), (12.3, 7, (4.5, -1.25, 2.9), (0.75, -0.4)),
         (1e5 + 0.1, 12, (-3.3, 1e-9, -math.pi), (-1.0, 1.5)), (59.99999999, 123, (1.0, 2.0, 7.0), (1e-300, -0.0))]


@pytest.mark.parametrize("t,robot,pose,vel", CASES)
def test_fast_encoders_equal_rosbags(t: float, robot: int, pose: tuple, vel: tuple) -> None:
    assert cdr.clock(t) == wire.to_cdr(cv.clock(t), cv.TOPICS[cv.CLOCK])
    assert cdr.odom(t, robot, pose, vel) == wire.to_cdr(cv.odom(t, robot, pose, vel), cv.TOPICS[cv.ODOM])
    poses = [(robot, pose), (robot + 1, vel + (0.5,)), (3, (1.0, 2.0, 3.0))]
    for k in range(4):
        assert cdr.tf(t, poses[:k]) == wire.to_cdr(cv.tf(t, poses[:k]), cv.TOPICS[cv.TF])
    for n in (0, 1, 5, 16):
        angles = np.linspace(-1.4, 1.4, n)
        ranges = np.random.default_rng(n).uniform(0.5, 10, n).astype(np.float32)
        assert cdr.scan(t, robot, angles, ranges, 10.0) == \
            wire.to_cdr(cv.scan(t, robot, angles, ranges, 10.0), cv.TOPICS[cv.SCAN])
