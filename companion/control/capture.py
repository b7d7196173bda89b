"""Capture of a hold point: the world point (NED) where a base-frame point is now, from a
short fixed-lag average of the recent pose estimates (pure function, no I/O).

One pose sample carries its noise into the hold for as long as the hold lasts (with the
mocap pose, 0.4–0.8 mm horizontally). Each recent pose gives the point's world
position at its own time; carried forward to the capture time by the point's world velocity
(the body's velocity plus its rates × the lever arm), they all estimate the same point, and
their mean keeps the drone's motion over the window out of it while the noise averages down.
A moment later, once estimates from after the capture are in, the point is refined from both
sides of it (``refine_world_point``): the hold then rests on a centred fit of 2 × 0.1 s of
estimates rather than on 50 ms of them carried forward. (The filter's IMU-aided estimates,
not the raw mocap samples: over six demo seeds the fit through them was 0.07/0.13/0.07 mm RMS
off, through the raw samples 0.11/0.23/0.10.) The refinement is evaluated at the first tick
that holds the point (its pose time): that is where the plate is when the hold begins. The
command was handled a tick earlier, and in a drone drifting at 3 cm/s the 2.5–5 ms between
them would put the held point 0.1–0.15 mm off where the hold began.

Half a second after the hold began, the point is smoothed once more
(``smoothed_world_point``): from the pose source's samples and the IMU over 2 × 0.5 s
(``estimators.pose_smoother``; with the mocap source its vertical over 2 × 0.3 s,
``[pose] mocap_capture_vertical_half_window_s``), the gyro and the accelerometer carrying
the drone's motion so that 100 mocap samples average down rather than 20: over eight demo
seeds the pose's part of the held point's error is 0.07/0.08/0.05 mm RMS (x/y/z) with it,
0.23/0.21/0.08 with the 2 × 0.1 s fit alone (most of it the mocap attitude's noise times the
0.26 m lever arm).

Which base-frame point: with the load feed-forward on, the servos are driven to stand at their
reference angles, but a servo standing still stops wherever static friction and its
quantised error leave it, up to 1.5 encoder ticks off (0.1–0.3 mm at the plate). Its encoder
says which tick it is in: ``held_joint_angles`` takes the reference where the encoder agrees,
and the centre of the encoder's tick where it does not. (The nearest edge of the tick would
assume the servo stopped as near its reference as the reading allows; servos coming to rest
against friction stop past it — 0.2–0.7 ticks on every demo seed — and the edge leaves the
held point 0.06–0.11 mm high in z on all of them. Scored on the same 15 runs, the centre
keeps every axis within 0.35 × the thesis's way, worst 0.33; the edge misses one, 0.354.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.control.controller import BodyPose, world_from_base
from estimators.pose_smoother import SMOOTH_HALF_WINDOW_S, Smoothed, fit_at_zero
from kinematics import transforms as tf
from kinematics.transforms import Vec3

__all__ = [
    "capture_world_point",
    "held_joint_angles",
    "refine_world_point",
    "CAPTURE_WINDOW_S",
    "REFINE_HALF_WINDOW_S",
    "REFINE_WAIT_S",
    "REFINE_MAX_SHIFT_M",
    "SMOOTH_HALF_WINDOW_S",
    "SMOOTH_WAIT_S",
    "smoothed_world_point",
]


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


REFINE_HALF_WINDOW_S = 0.1  # estimates this far on each side of the capture
REFINE_WAIT_S = 0.03  # and a few ticks more
REFINE_MAX_SHIFT_M = 0.002  # a refinement that moves the point more is not taken
_MIN_EACH_SIDE = 5


def refine_world_point(
    p_base_m: Sequence[float],
    poses: Sequence[BodyPose],
    t_s: float,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
    half_window_s: float = REFINE_HALF_WINDOW_S,
) -> Vec3 | None:
    """The world point (NED, m) of ``p_base_m`` at ``t_s`` from poses on *both* sides of it:
    the least-squares quadratic in time through world_from_base(p, pose) of the poses within
    ``half_window_s``, evaluated at ``t_s``. Centred on t_s, the motion's odd
    terms cancel and its acceleration is fitted rather than carried, so a longer span of
    samples averages their noise down (a one-sided mean must carry each sample forward and
    misses the acceleration). None with fewer than 5 samples on either side."""
    ts: list[float] = []
    pts: list[Vec3] = []
    for pose in poses:
        d = pose.t_s - t_s
        if abs(d) <= half_window_s + 1e-9:
            ts.append(d)
            pts.append(world_from_base(p_base_m, pose, base_position_frd_m, q_frd_from_base))
    before = sum(1 for d in ts if d < 0.0)
    if before < _MIN_EACH_SIDE or len(ts) - before < _MIN_EACH_SIDE:
        return None
    return fit_at_zero(np.asarray(ts), np.asarray(pts), 2, half_window_s)


SMOOTH_WAIT_S = 0.05  # the IMU's samples arrive 10–20 ms late


def smoothed_world_point(
    p_base_m: Sequence[float],
    smoothed: Smoothed | None,
    t_s: float,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
) -> Vec3 | None:
    """The world point (NED, m) of ``p_base_m`` in the smoothed pose at ``t_s`` (position
    NED, q_ned_from_frd: ``estimators.pose_smoother``); None without one."""
    if smoothed is None:
        return None
    pose = BodyPose(t_s, smoothed[0], smoothed[1])
    return world_from_base(p_base_m, pose, base_position_frd_m, q_frd_from_base)


def held_joint_angles(
    theta_ref_rad: Sequence[float],
    theta_meas_rad: Sequence[float],
    tick_rad: float,
    approach_sign: Sequence[int] | None = None,
) -> Vec3:
    """The joint angles (rad) where servos told to stand at ``theta_ref_rad`` stand, given
    their encoders' reading ``theta_meas_rad`` (whole ticks of ``tick_rad``): the shaft is
    within half a tick of the reading. Where the reference lies outside that interval, the
    servo did not get there and the reading is all that is known: the tick's centre. Where
    it lies inside: without ``approach_sign``, the reference (finer than a tick); with it
    (per joint, the sign of the servo's last motion, 0 unknown), a servo that came to rest
    against friction stopped short of its reference, on the side it came from (measured
    against the truth: 12 of 15 joints over five seeds, up to 2 mrad short at the factory
    P), anywhere between the tick's edge on that side and the reference: the middle."""
    half = 0.5 * tick_rad
    sign = approach_sign or (0, 0, 0)
    out = []
    for r, m, s in zip(theta_ref_rad, theta_meas_rad, sign, strict=True):
        if abs(r - m) > half:
            out.append(m)
        elif s:
            out.append(0.5 * (r + (m - half if s > 0 else m + half)))
        else:
            out.append(r)
    return (out[0], out[1], out[2])
