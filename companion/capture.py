"""Capture of a hold point: the world point (NED) where a base-frame point is now, from a
short fixed-lag average of the recent pose estimates (pure function, no I/O).

One pose sample carries its noise into the hold for as long as the hold lasts (with the
mocap pose, 0.4–0.8 mm horizontally: issue 14). Each recent pose gives the point's world
position at its own time; carried forward to the capture time by the point's world velocity
(the body's velocity plus its rates × the lever arm), they all estimate the same point, and
their mean keeps the drone's motion over the window out of it while the noise averages down.
"""

from __future__ import annotations

from collections.abc import Sequence

from kinematics import transforms as tf
from kinematics.transforms import Vec3

from .controller import BodyPose, world_from_base

__all__ = ["capture_world_point", "CAPTURE_WINDOW_S"]


CAPTURE_WINDOW_S = 0.05  # 5 mocap samples at 100 Hz, 10 ticks at 200 Hz


def capture_world_point(
    p_base_m: Sequence[float],
    poses: Sequence[BodyPose],
    t_s: float,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
    window_s: float = CAPTURE_WINDOW_S,
) -> Vec3 | None:
    """The world point (NED, m) of ``p_base_m`` (base frame) at time ``t_s``: the mean over
    the poses within ``window_s`` before ``t_s`` of world_from_base(p, pose) + u·(t_s − t),
    u = v_ned + R_ned←frd (ω_frd × r_frd) with r_frd the point's lever arm in FRD; a pose
    without velocity or rates is carried by what it has. None if no pose is in the window."""
    r_frd = tf.rotate(q_frd_from_base, p_base_m)
    r = (
        r_frd[0] + base_position_frd_m[0],
        r_frd[1] + base_position_frd_m[1],
        r_frd[2] + base_position_frd_m[2],
    )
    acc = [0.0, 0.0, 0.0]
    n = 0
    for pose in poses:
        age = t_s - pose.t_s
        if not (-1e-9 <= age <= window_s + 1e-9):
            continue
        w = world_from_base(p_base_m, pose, base_position_frd_m, q_frd_from_base)
        om = pose.rates_frd_rad_s or (0.0, 0.0, 0.0)
        wxr = (
            om[1] * r[2] - om[2] * r[1],
            om[2] * r[0] - om[0] * r[2],
            om[0] * r[1] - om[1] * r[0],
        )
        u = tf.rotate(pose.q_ned_from_frd, wxr)
        v = pose.velocity_ned_m_s or (0.0, 0.0, 0.0)
        for k in range(3):
            acc[k] += w[k] + (v[k] + u[k]) * age
        n += 1
    if n == 0:
        return None
    return (acc[0] / n, acc[1] / n, acc[2] / n)
