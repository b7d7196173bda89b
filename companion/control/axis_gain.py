"""Per world axis, how much of a held world point's compensation the arm applies.

A pose source may say that an axis is not worth compensating at all: with the IMU alone the
vertical (``estimators.imu_translation.ImuTranslation.world_axis_gain``: its translation is
not followed, and the tilt part's vertical share, |b| sin θ₀ Δθ with θ₀ the lean into the
wind, is anticorrelated with the heave: taking out the one without the other leaves the
plate further from the point than leaving both; docs/estimators.md, "IMU only").

:func:`partial_goal` moves the world goal (NED), per axis, toward where the base-frame
target frozen at the hold's start now is: w = 1 compensates the axis fully, w = 0 leaves it
to the drone (on that axis the plate moves with the body, as with the arm off).
:func:`partial_velocity` scales the goal's base-frame velocity the same way, per NED
component. Frames: NED world, FRD body, base B (``companion.control.controller``).
"""

from __future__ import annotations

from collections.abc import Sequence

from companion.control.controller import BodyPose, world_from_base
from kinematics import transforms as tf
from kinematics.transforms import Vec3

__all__ = ["partial_goal", "partial_velocity"]


def partial_goal(
    goal_ned_m: Sequence[float],
    frozen_base_m: Sequence[float],
    pose: BodyPose,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
    w: Sequence[float],
) -> Vec3:
    """goal + (1 − w) ⊙ (world point of the frozen base-frame target − goal), NED m."""
    f = world_from_base(frozen_base_m, pose, base_position_frd_m, q_frd_from_base)
    return (
        goal_ned_m[0] + (1.0 - w[0]) * (f[0] - goal_ned_m[0]),
        goal_ned_m[1] + (1.0 - w[1]) * (f[1] - goal_ned_m[1]),
        goal_ned_m[2] + (1.0 - w[2]) * (f[2] - goal_ned_m[2]),
    )


def partial_velocity(
    v_base_m_s: Sequence[float],
    pose: BodyPose,
    q_frd_from_base: Sequence[float],
    w: Sequence[float],
) -> Vec3:
    """The base-frame velocity with its NED components scaled by w: Qᵀ (w ⊙ Q v), Q the
    rotation base → NED (q_ned_from_frd ⊗ q_frd_from_base), m/s."""
    q = tf.multiply(pose.q_ned_from_frd, q_frd_from_base)
    v = tf.rotate(q, v_base_m_s)
    return tf.rotate(tf.conjugate(q), (w[0] * v[0], w[1] * v[1], w[2] * v[2]))
