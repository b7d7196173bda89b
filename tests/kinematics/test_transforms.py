"""Every transform checked with a known rotation (frame mistakes are this domain's bug)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from kinematics import transforms as tf


def close(a, b, tol=1e-12):
    return np.allclose(np.asarray(a, float), np.asarray(b, float), atol=tol)


def test_yaw_90_maps_body_forward_to_east():
    q_ned_from_frd = tf.from_euler_zyx(0.0, 0.0, math.pi / 2)
    assert close(tf.rotate(q_ned_from_frd, (1, 0, 0)), (0, 1, 0))
    # and the world east seen from the body is body forward
    assert close(tf.rotate(tf.conjugate(q_ned_from_frd), (0, 1, 0)), (1, 0, 0))


def test_pitch_up_tilts_forward_axis_up_which_is_negative_down():
    q = tf.from_euler_zyx(0.0, math.radians(30), 0.0)
    v = tf.rotate(q, (1, 0, 0))
    assert close(v, (math.cos(math.radians(30)), 0, -math.sin(math.radians(30))))


def test_roll_right_moves_right_axis_down():
    q = tf.from_euler_zyx(math.radians(90), 0.0, 0.0)
    assert close(tf.rotate(q, (0, 1, 0)), (0, 0, 1))


def test_default_mount_base_z_up_is_body_up():
    q = tf.Q_FRD_FROM_BASE_DEFAULT
    assert close(tf.rotate(q, (0, 0, 1)), (0, 0, -1))  # base z up = -D
    assert close(tf.rotate(q, (1, 0, 0)), (1, 0, 0))  # base x = forward
    assert close(tf.rotate(q, (0, 1, 0)), (0, -1, 0))  # base y = left


def test_matches_scipy_with_scalar_first():
    q = tf.normalize((0.3, -0.2, 0.9, 0.1))
    r = Rotation.from_quat(q, scalar_first=True)
    v = (0.1, -2.0, 0.5)
    assert close(tf.rotate(q, v), r.apply(v))
    assert close(tf.rotation_matrix(q), r.as_matrix())
    roll, pitch, yaw = tf.to_euler_zyx(q)
    assert close(r.as_euler("ZYX")[::-1], (roll, pitch, yaw), 1e-9)


quats = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(
    lambda q: sum(c * c for c in q) > 1e-3
)


@given(quats, quats)
def test_product_composes_rotations(a, b):
    a, b = tf.normalize(a), tf.normalize(b)
    v = (0.3, 0.2, -0.7)
    assert close(tf.rotate(tf.multiply(a, b), v), tf.rotate(a, tf.rotate(b, v)), 1e-9)


@given(st.floats(-3, 3), st.floats(-1.5, 1.5), st.floats(-3, 3))
def test_euler_round_trip(roll, pitch, yaw):
    got = tf.to_euler_zyx(tf.from_euler_zyx(roll, pitch, yaw))
    assert close(got, (roll, pitch, yaw), 1e-7)


def test_normalize_rejects_zero_and_nan():
    with pytest.raises(ValueError):
        tf.normalize((0, 0, 0, 0))
    with pytest.raises(ValueError):
        tf.normalize((math.nan, 0, 0, 1))


def test_axis_angle():
    q = tf.from_axis_angle((0, 0, 2), math.pi / 2)
    assert close(tf.rotate(q, (1, 0, 0)), (0, 1, 0))


def test_rotation_matrices_batch_matches_one_at_a_time_and_a_known_rotation():
    import numpy as np

    from kinematics import transforms as tf

    yaw90 = tf.from_axis_angle((0.0, 0.0, 1.0), np.pi / 2)
    rng = np.random.default_rng(0)
    qs = rng.normal(size=(20, 4))
    qs /= np.linalg.norm(qs, axis=1, keepdims=True)
    qs = np.vstack([np.array(yaw90), qs])
    rm = tf.rotation_matrices(qs)
    assert rm.shape == (21, 3, 3)
    assert rm[0] @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)
    for q, r in zip(qs, rm, strict=True):
        assert r == pytest.approx(tf.rotation_matrix(q), abs=1e-15)
