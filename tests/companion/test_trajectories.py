import math

import numpy as np
import pytest

from companion import kin
from companion.control.trajectories import (
    THESIS_SINUSOID,
    MinJerkMove,
    Sample,
    blend,
    min_jerk,
)
from kinematics.geometry import THESIS_GEOMETRY as G


def test_thesis_sinusoid_values():
    s = THESIS_SINUSOID
    assert s.at(0.0).p == pytest.approx((0.0, 0.0, -0.24))
    assert s.at(0.25).p == pytest.approx((0.05, 0.05, -0.24))  # z at 2 Hz: sin(π) = 0
    assert s.at(0.125).p[2] == pytest.approx(-0.24 + 0.08)
    ts = np.linspace(0, 2, 4001)
    ps = np.array([s.at(t).p for t in ts])
    assert ps.max(axis=0) == pytest.approx((0.05, 0.05, -0.16), abs=1e-6)
    assert ps.min(axis=0) == pytest.approx((-0.05, -0.05, -0.32), abs=1e-6)


def test_sinusoid_derivatives_and_joint_demand():
    s = THESIS_SINUSOID
    dt = 1e-6
    for t in (0.1, 0.37, 0.9):
        fd_v = (np.array(s.at(t + dt).p) - s.at(t - dt).p) / (2 * dt)
        fd_a = (np.array(s.at(t + dt).v) - s.at(t - dt).v) / (2 * dt)
        assert np.allclose(s.at(t).v, fd_v, atol=1e-5)
        assert np.allclose(s.at(t).a, fd_a, atol=1e-3)
    ts = np.arange(0, 1, 0.001)
    th = np.array([kin.ik_least_travel(G, s.at(t).p) for t in ts])
    w = np.gradient(th, ts, axis=0)
    rpm = np.abs(w).max() * 60 / (2 * math.pi)
    assert 60 < rpm < 72  # the issue: "about 66 rpm"


def test_min_jerk_profile():
    assert min_jerk(0.0) == (0.0, 0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0, 0.0)
    assert min_jerk(0.5)[0] == pytest.approx(0.5)
    assert min_jerk(0.5)[1] == pytest.approx(1.875)
    m = MinJerkMove((0, 0, -0.1), (0.1, 0, -0.2), 2.0)
    assert m.at(0).p == (0, 0, -0.1)
    assert m.at(2.0).p == pytest.approx((0.1, 0, -0.2))
    assert m.at(2.0).v == pytest.approx((0, 0, 0))
    assert m.at(0.0).a == pytest.approx((0, 0, 0))
    with pytest.raises(ValueError):
        MinJerkMove((0, 0, 0), (1, 1, 1), 0.0)


def test_blend_into_moving_target_is_continuous():
    start = (0.0, 0.0, -0.085)
    T = 1.0
    ts = np.arange(0, 1.5, 0.001)
    ps = np.array([blend(start, THESIS_SINUSOID.at(t), t, T).p for t in ts])
    assert ps[0] == pytest.approx(start)
    step = np.linalg.norm(np.diff(ps, axis=0), axis=1)
    assert step.max() < 0.002  # no jump at 1 kHz sampling
    for t in (1.0, 1.2):
        assert blend(start, THESIS_SINUSOID.at(t), t, T).p == THESIS_SINUSOID.at(t).p
    b = blend(start, Sample((0.0, 0.0, -0.2), (0, 0, 0), (0, 0, 0)), 0.0, T)
    assert b.v == (0.0, 0.0, 0.0)
