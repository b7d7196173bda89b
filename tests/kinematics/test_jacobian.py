"""Velocity and acceleration kinematics against finite differences of FK (eq. 3.61-3.88)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from kinematics.fk import fk, fk_or_none
from kinematics.geometry import THESIS_GEOMETRY as G
from kinematics.ik import ik
from kinematics.jacobian import (
    SingularPoseError,
    inverse_jacobian,
    jacobian,
    joint_acceleration,
    joint_velocity,
    m_v_matrices,
    plate_acceleration,
    plate_velocity,
)
from kinematics.workspace import conditioning

angle = st.floats(-0.5, 1.6)
rate = st.floats(-5.0, 5.0)


def pose(t1, t2, t3):
    theta = np.array([t1, t2, t3])
    p = fk_or_none(G, theta)
    assume(p is not None)
    assume(conditioning(G, p, theta) > 0.02)  # away from singular poses
    return theta, np.array(p)


def fd_jacobian(theta, h=1e-6):
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((np.array(fk(G, theta + e)) - np.array(fk(G, theta - e))) / (2 * h))
    return np.array(cols).T


@settings(max_examples=300, deadline=None)
@given(angle, angle, angle)
def test_jacobian_matches_finite_differences(t1, t2, t3):
    theta, p = pose(t1, t2, t3)
    j = jacobian(G, p, theta)
    assert np.allclose(j, fd_jacobian(theta), rtol=1e-6, atol=1e-8)
    assert np.allclose(inverse_jacobian(G, p, theta) @ j, np.eye(3), atol=1e-8)
    m, v = m_v_matrices(G, p, theta)
    assert np.allclose(m @ j, v, atol=1e-12)  # M J = V (eq. 3.61)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(angle, angle, angle, rate, rate, rate, st.floats(-50, 50), st.floats(-50, 50))
def test_acceleration_matches_second_differences(t1, t2, t3, w1, w2, w3, a1, a2):
    theta, p = pose(t1, t2, t3)
    w = np.array([w1, w2, w3])
    a = np.array([a1, a2, -0.5 * a1])

    def path(t):
        return np.array(fk(G, theta + w * t + 0.5 * a * t * t))

    h = 1e-4
    v_fd = (path(h) - path(-h)) / (2 * h)
    acc_fd = (path(h) - 2 * path(0.0) + path(-h)) / (h * h)
    v = plate_velocity(G, p, theta, w)
    acc = plate_acceleration(G, p, theta, w, a)
    scale = 1.0 + np.abs(acc_fd).max()
    assert np.allclose(v, v_fd, atol=1e-6 * (1 + np.abs(v).max()))
    assert np.abs(acc - acc_fd).max() < 2e-4 * scale
    # eq. 3.88, the inverse relation, gives back the joint motion
    assert np.allclose(joint_velocity(G, p, theta, v), w, atol=1e-8)
    assert np.allclose(joint_acceleration(G, p, theta, v, acc), a, atol=1e-6 * (1 + abs(a).max()))


def test_jacobian_at_home_is_symmetric():
    theta = ik(G, (0.0, 0.0, -0.24))
    j = jacobian(G, (0.0, 0.0, -0.24), theta)
    # equal joint rates move the plate straight along z, downward for positive rates
    v = j @ np.ones(3)
    assert abs(v[0]) < 1e-12 and abs(v[1]) < 1e-12 and v[2] < 0


def test_stretched_legs_are_singular():
    # on the z axis with all legs stretched (upper and lower link collinear): V = 0
    reach = G.L_m + G.l_m
    z = -np.sqrt(reach**2 - G.Rbar_m**2)
    t = float(np.arccos(-G.Rbar_m / reach))
    m, v = m_v_matrices(G, (0.0, 0.0, z), (t, t, t))
    assert np.abs(np.diag(v)).max() < 1e-12
    assert conditioning(G, (0.0, 0.0, z), (t, t, t)) < 1e-6
    assert conditioning(G, (0.0, 0.0, -0.24)) > 0.5
    # conditioning falls continuously towards the stretched pose
    zs = np.linspace(-0.30, z + 1e-6, 8)
    c = [conditioning(G, (0.0, 0.0, zz)) for zz in zs]
    assert all(b < a for a, b in zip(c, c[1:], strict=False))


def test_parallel_singularity_raises():
    # all knees on the z axis (R̄ + L cos θ = 0): every lower link is vertical, M has rank 1
    t = float(np.arccos(-G.Rbar_m / G.L_m))
    with pytest.raises(SingularPoseError):
        jacobian(G, (0.0, 0.0, -0.3), (t, t, t))
    with pytest.raises(SingularPoseError):
        plate_velocity(G, (0.0, 0.0, -0.3), (t, t, t), (1.0, 0.0, 0.0))
