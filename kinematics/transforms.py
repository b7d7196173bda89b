"""Rotations and frames: the one quaternion convention of the whole project.

Quaternion order
    **(w, x, y, z)**, scalar first, as MAVLink (ATTITUDE_QUATERNION.q1..q4) and most
    papers write it. scipy's ``Rotation.from_quat`` takes (x, y, z, w): never hand it one
    of ours without ``scalar_first=True``.

What a quaternion means
    ``q_a_from_b`` rotates vectors *from frame b into frame a*:
    ``v_a = rotate(q_a_from_b, v_b) = q ⊗ v_b ⊗ q*``.
    MAVLink's attitude quaternion is ``q_ned_from_frd`` (body FRD → local NED), so the
    thesis's E_M = q* ⊗ (E − O_M) ⊗ q (thesis §5, world vector into the MAV frame) is
    ``rotate(conjugate(q_ned_from_frd), e_ned_m - o_ned_m)``.

Frames used in the project
    NED   local world frame of the autopilot (north, east, down), metres.
    FRD   the drone's body frame (forward, right, down).
    base  the arm's base frame B of the thesis: origin at the base centre, x toward
          leg 1, **z up** (the arm works at z < 0).
The default mount hangs the base under the drone with base x = forward, so base z = −D
and base y = −R: ``q_frd_from_base = (0, 1, 0, 0)`` (180° about x).

All functions are pure and take/return plain tuples or numpy arrays of floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "rotation_matrices",
    "Quat",
    "Vec3",
    "conjugate",
    "multiply",
    "normalize",
    "rotate",
    "rotation_matrix",
    "from_axis_angle",
    "from_euler_zyx",
    "to_euler_zyx",
    "Q_IDENTITY",
    "Q_FRD_FROM_BASE_DEFAULT",
    "BASE_POSITION_FRD_DEFAULT_M",
]

Quat = tuple[float, float, float, float]  # (w, x, y, z): the project's one quaternion type
Vec3 = tuple[float, float, float]

Q_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)
Q_FRD_FROM_BASE_DEFAULT: Quat = (0.0, 1.0, 0.0, 0.0)
# The default mount (one source of truth for the simulated world and the service): the base
# origin 0.12 m below the drone's body origin (FRD, m), hanging (180° about x).
BASE_POSITION_FRD_DEFAULT_M: Vec3 = (0.0, 0.0, 0.12)


def normalize(q: Sequence[float]) -> Quat:
    """Unit quaternion (w, x, y, z); raises ValueError on a zero or non-finite one."""
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {tuple(q)!r} cannot be normalised (norm {n})")
    return (w / n, x / n, y / n, z / n)


def conjugate(q: Sequence[float]) -> Quat:
    """q* = (w, −x, −y, −z): the inverse rotation of a unit quaternion."""
    return (float(q[0]), -float(q[1]), -float(q[2]), -float(q[3]))


def multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a ⊗ b (apply b first, then a, when used as rotations)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """v' = q ⊗ v ⊗ q* for a unit quaternion q (w, x, y, z); scalar pure-Python path."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec × v); v' = v + w t + q_vec × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def rotation_matrix(q: Sequence[float]) -> NDArray[np.float64]:
    """3×3 matrix R with R @ v == rotate(q, v)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ],
        dtype=np.float64,
    )


def rotation_matrices(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4) unit quaternions (w, x, y, z) → (N, 3, 3): ``out[i] == rotation_matrix(q[i])``."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out: NDArray[np.float64] = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    return out


def from_axis_angle(axis: Sequence[float], angle_rad: float) -> Quat:
    """Rotation by angle_rad (right-handed) about axis (any non-zero length)."""
    ax, ay, az = (float(c) for c in axis)
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n < 1e-12:
        raise ValueError("rotation axis must be non-zero")
    s = math.sin(angle_rad / 2.0) / n
    return (math.cos(angle_rad / 2.0), ax * s, ay * s, az * s)


def from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """q_ned_from_frd from aerospace Euler angles (yaw about D, then pitch, then roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def to_euler_zyx(q: Sequence[float]) -> Vec3:
    """(roll, pitch, yaw) in radians of a q_ned_from_frd, inverse of from_euler_zyx."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (roll, pitch, yaw)
