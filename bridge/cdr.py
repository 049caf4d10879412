"""Hand-written CDR encoders of the four per-tick messages (Clock, TFMessage, Odometry, LaserScan).

They write the bytes rosbags' ``serialize_cdr`` writes for the message bridge/convert.py builds from
the same values (tests/test_ros2_cdr.py checks that byte for byte), without building the message
objects: CDR little-endian with the 4-byte encapsulation header, each primitive aligned to its size
counted from the end of the header, strings as a uint32 length (with the NUL) then the bytes and a
NUL, sequences as a uint32 count then the elements. The bridge sends about 3·N + 1 of these a tick,
where building rosbags' message objects first is several times slower (BENCHMARKS.md).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Sequence

import numpy as np

HEADER = b"\x00\x01\x00\x00"
_ZERO36 = bytes(8 * 36)  # a zero covariance, float64[36]
_TIME = struct.Struct("<iI")
_U32 = struct.Struct("<I")


def _stamp(t: float) -> bytes:
    ns = int(round(float(t) * 1e9))
    return _TIME.pack(ns // 1_000_000_000, ns % 1_000_000_000)


def _pad(n: int, align: int) -> bytes:
    """Padding after ``n`` bytes of body (after the encapsulation header) to ``align``."""
    return b"\x00" * (-n % align)


def _string(buf: bytearray, s: bytes) -> None:
    buf += _pad(len(buf) - 4, 4)
    buf += _U32.pack(len(s) + 1)
    buf += s
    buf += b"\x00"


def clock(t: float) -> bytes:
    return HEADER + _stamp(t)


def odom(t: float, robot: int, pose: Sequence[float], vel: Sequence[float]) -> bytes:
    b = bytearray(HEADER)
    b += _stamp(t)
    _string(b, b"world")
    _string(b, f"robot{robot}/base_link".encode())
    b += _pad(len(b) - 4, 8)
    yaw = float(pose[2])
    b += struct.pack("<7d", float(pose[0]), float(pose[1]), 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    b += _ZERO36
    b += struct.pack("<6d", float(vel[0]), 0.0, 0.0, 0.0, 0.0, float(vel[1]))
    b += _ZERO36
    return bytes(b)


def tf(t: float, poses: Iterable[tuple[int, Sequence[float]]]) -> bytes:
    return tf_at((t, i, p) for i, p in poses)


def tf_at(items: Iterable[tuple[float, int, Sequence[float]]]) -> bytes:
    """One TFMessage of world → robot{i}/base_link for every (stamp, i, (x, y, θ))."""
    items = list(items)
    b = bytearray(HEADER)
    b += _U32.pack(len(items))
    for t, i, p in items:
        b += _pad(len(b) - 4, 4)
        b += _stamp(t)
        _string(b, b"world")
        _string(b, f"robot{i}/base_link".encode())
        b += _pad(len(b) - 4, 8)
        yaw = float(p[2])
        b += struct.pack("<7d", float(p[0]), float(p[1]), 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return bytes(b)


def scan(t: float, robot: int, angles: np.ndarray, ranges: np.ndarray, range_max: float) -> bytes:
    a = np.asarray(angles, dtype=np.float32)
    r = np.asarray(ranges, dtype="<f4")
    n = len(a)
    inc = float(a[-1] - a[0]) / (n - 1) if n > 1 else 0.0
    b = bytearray(HEADER)
    b += _stamp(t)
    _string(b, f"robot{robot}/base_link".encode())
    b += _pad(len(b) - 4, 4)
    b += struct.pack("<7f", float(a[0]) if n else 0.0, float(a[-1]) if n else 0.0, inc, 0.0, 0.0, 0.0,
                     float(range_max))
    b += _U32.pack(len(r))
    b += r.tobytes()
    b += _U32.pack(0)  # intensities
    return bytes(b)
