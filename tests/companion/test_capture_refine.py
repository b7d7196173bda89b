"""The hold point's refinement from pose samples on both sides of the capture."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.control.capture import capture_world_point, refine_world_point
from companion.control.controller import BodyPose, world_from_base
from kinematics import transforms as tf

MOUNT_B = (0.0, 0.0, 0.12)
MOUNT_Q = (0.0, 1.0, 0.0, 0.0)  # the base hangs under the drone
P_BASE = (0.0, 0.0, -0.24)


def _true_pose(t: float) -> BodyPose:
    """A hovering drone swaying: 2 cm at 0.7 Hz and 1 cm at 1.9 Hz, rolling 1.5° at 1.3 Hz;
    with its exact velocity (NED) and body rates."""
    w1, w2, w3 = 2 * math.pi * 0.7, 2 * math.pi * 1.9, 2 * math.pi * 1.3
    x = 0.02 * math.sin(w1 * t) + 0.01 * math.sin(w2 * t + 1.0)
    vx = 0.02 * w1 * math.cos(w1 * t) + 0.01 * w2 * math.cos(w2 * t + 1.0)
    a = math.radians(1.5)
    roll, roll_rate = a * math.sin(w3 * t), a * w3 * math.cos(w3 * t)
    return BodyPose(
        t, (x, 0.5 * x, -5.0), tf.from_euler_zyx(roll, 0.0, 0.3), (vx, 0.5 * vx, 0.0),
        (roll_rate, 0.0, 0.0),
    )  # fmt: skip


def _samples(rng: np.random.Generator, t0: float, t1: float) -> list[BodyPose]:
    """Mocap at 100 Hz: 0.3 mm and 0.05° of white noise."""
    out = []
    for k in range(int(round((t1 - t0) * 100))):
        t = t0 + 0.01 * k
        p = _true_pose(t)
        n = rng.normal(0.0, 0.0003, 3)
        e = rng.normal(0.0, math.radians(0.05), 3)
        dq = tf.from_axis_angle(tuple(e / np.linalg.norm(e)), float(np.linalg.norm(e)))
        pos = tuple(np.add(p.position_ned_m, n))
        out.append(
            BodyPose(
                t, pos, tf.multiply(p.q_ned_from_frd, dq), p.velocity_ned_m_s, p.rates_frd_rad_s
            )
        )  # with the exact velocity and rates: the best a one-sided mean can have
    return out


def test_a_centred_fit_halves_the_capture_error_of_a_one_sided_mean():
    rng = np.random.default_rng(4)
    err_refined, err_mean = [], []
    for k in range(200):
        t_c = 1.0 + 0.037 * k
        truth = world_from_base(P_BASE, _true_pose(t_c), MOUNT_B, MOUNT_Q)
        poses = _samples(rng, t_c - 0.3, t_c + 0.3)
        got = refine_world_point(P_BASE, poses, t_c, MOUNT_B, MOUNT_Q)
        assert got is not None
        err_refined.append(np.subtract(got, truth))
        before = [p for p in poses if p.t_s <= t_c]  # what a capture at t_c has
        err_mean.append(
            np.subtract(capture_world_point(P_BASE, before, t_c, MOUNT_B, MOUNT_Q), truth)
        )
    rms_refined = np.sqrt(np.mean(np.square(err_refined), axis=0))
    rms_mean = np.sqrt(np.mean(np.square(err_mean), axis=0))
    # one noisy sample: 0.3 mm of position and 0.05° × 0.36 m ≈ 0.31 mm of lever arm
    assert np.all(rms_refined < 0.2e-3), rms_refined
    # the one-sided mean carries each sample by its (here exact) velocity but misses the
    # acceleration: on the moving axes (x, y) the centred fit is far better, and on the still
    # one (z) it averages more samples
    assert np.all(rms_refined[:2] < 0.5 * rms_mean[:2]), (rms_refined, rms_mean)
    assert rms_refined[2] < rms_mean[2], (rms_refined, rms_mean)


def test_no_refinement_without_samples_on_both_sides():
    rng = np.random.default_rng(1)
    poses = _samples(rng, 0.0, 1.0)
    assert refine_world_point(P_BASE, poses, 0.98, MOUNT_B, MOUNT_Q) is None  # none after
    assert refine_world_point(P_BASE, poses, 0.02, MOUNT_B, MOUNT_Q) is None  # none before
    assert refine_world_point(P_BASE, poses, 0.5, MOUNT_B, MOUNT_Q) is not None


def test_held_joint_angles_keep_the_reference_where_the_encoder_agrees():
    """A servo standing still is within half a tick of its encoder's reading: the reference
    where it lies inside that interval, else the reading, the tick's centre (known numbers)."""
    from companion.control.capture import held_joint_angles

    tick = 2 * math.pi / 4096
    ref = (0.5, 0.5, 0.5)
    meas = (0.5 + 0.3 * tick, 0.5 + 2.0 * tick, 0.5 - 1.2 * tick)
    got = held_joint_angles(ref, meas, tick)
    assert got[0] == 0.5  # the encoder agrees: the reference, finer than a tick
    assert got[1] == meas[1]  # ref below the reading's tick: where in it, the reading's centre
    assert got[2] == meas[2]  # ref above it
    near_edge = held_joint_angles(ref, (0.5 + 0.49 * tick, 0.5 - 0.49 * tick, 0.5), tick)
    assert near_edge == ref  # just inside the interval the reference still agrees
    # a servo that came from below (+1) stopped short of its reference: between the tick's
    # lower edge and the reference; from above (−1) between the reference and the upper edge
    came = held_joint_angles(ref, meas, tick, (1, -1, -1))
    assert came[0] == pytest.approx(0.5 - 0.1 * tick)  # edge 0.5 − 0.2 tick, ref 0.5
    assert came[1:] == meas[1:]  # the reading's centre where the reference is outside it
    down = held_joint_angles(ref, (0.5 - 0.2 * tick,) * 3, tick, (-1, 0, 1))
    assert down[0] == pytest.approx(0.5 + 0.15 * tick) and down[1] == 0.5
    assert down[2] == pytest.approx(0.5 - 0.35 * tick)
