"""Workspace: h (eq. 4.2) against IK, the margin's guarantee, the clamp to the workspace."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kinematics.geometry import THESIS_GEOMETRY as G
from kinematics.ik import ik_or_none
from kinematics.workspace import (
    conditioning,
    deepest_axis_point,
    h,
    h_batch,
    jacobian_inverse_condition,
    nearest_reachable,
    workspace_margin_batch_m,
    workspace_margin_m,
)

# generation filters with assume(); on a loaded CI box it can be slow: not a failure
SLOW_OK = [HealthCheck.too_slow, HealthCheck.filter_too_much]

coord = st.floats(-0.45, 0.45)
zc = st.floats(-0.45, 0.15)


@settings(max_examples=300, deadline=None, suppress_health_check=SLOW_OK)
@given(coord, coord, zc)
def test_h_and_margin_agree_with_ik(x, y, z):
    p = (x, y, z)
    reachable = ik_or_none(G, p) is not None
    hh = h(G, p)
    m = workspace_margin_m(G, p)
    if abs(m) > 1e-9:
        assert reachable == bool((hh <= 0).all())
        assert reachable == (m > 0)
    assert np.allclose(h_batch(G, np.array([p]))[0], hh)
    assert workspace_margin_batch_m(G, np.array(p)) == pytest.approx(m, abs=1e-15)


@settings(max_examples=60, deadline=None, suppress_health_check=SLOW_OK)
@given(coord, coord, st.floats(-0.4, -0.02), st.integers(0, 2**32 - 1))
def test_margin_ball_is_reachable(x, y, z, seed):
    p = np.array([x, y, z])
    m = workspace_margin_m(G, p)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    if m > 0:  # every point of the ball of radius m is reachable
        ball = p + d * (m * rng.uniform(0, 1, size=(300, 1)) ** (1 / 3)) * 0.999999
        assert (workspace_margin_batch_m(G, ball) > 0).all()
    else:  # outside: nothing closer than |m| is reachable
        ball = p + d * (-m * rng.uniform(0, 1, size=(300, 1)) ** (1 / 3)) * 0.999999
        assert (workspace_margin_batch_m(G, ball) <= 1e-12).all()


def brute_nearest_distance(p, margin, radius):
    """Distance from p to the nearest grid point with at least the margin (2 mm grid)."""
    a = np.arange(-radius, radius + 1e-9, 0.002)
    gx, gy, gz = np.meshgrid(a, a, a, indexing="ij")
    pts = p + np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
    ok = workspace_margin_batch_m(G, pts) >= margin
    return np.linalg.norm(pts[ok] - p, axis=1).min() if ok.any() else math.inf


def ball_has_no_better_point(p, d, margin):
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(20000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    ball = p + dirs * (d * rng.uniform(0, 1, size=(20000, 1)) ** (1 / 3)) * (1 - 1e-6)
    return bool((workspace_margin_batch_m(G, ball) < margin + 1e-9).all())


@pytest.mark.slow
@settings(max_examples=25, deadline=None, suppress_health_check=SLOW_OK)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.5, 0.1), st.floats(0, 0.03))
def test_nearest_reachable_is_inside_and_nearest(x, y, z, margin):
    p = np.array([x, y, z])
    q = np.array(nearest_reachable(G, p, margin))
    assert workspace_margin_m(G, q) >= margin - 1e-12
    d = np.linalg.norm(q - p)
    if workspace_margin_m(G, p) >= margin:
        assert d == 0.0
        return
    if np.hypot(q[0], q[1]) < 0.06 and q[2] > -0.12:
        # the spindle's tip under the base: three margins meet in a cusp and the set is
        # not convex (two starts); no miss beyond the grid's resolution has been seen
        assert d <= brute_nearest_distance(p, margin, d + 0.004) + 0.001
        return
    if d > 0.2:
        return  # far out the projection is local (documented): feasibility is what counts
    # no point of the set is nearer: sample the ball of radius d, then a 2 mm grid search
    assert ball_has_no_better_point(p, d, margin)
    if d < 0.08:
        assert d <= brute_nearest_distance(p, margin, d + 0.004) + 1e-9


def test_nearest_reachable_examples_and_errors():
    q = nearest_reachable(G, (0.5, 0.0, -0.24), 0.01)
    assert workspace_margin_m(G, q) == pytest.approx(0.01, abs=1e-9)  # lands on the shell
    assert q[0] < 0.5 and abs(q[1]) < 1e-9
    inside = (0.01, 0.02, -0.24)
    assert nearest_reachable(G, inside, 0.01) == inside
    q = nearest_reachable(G, (0.0, 0.0, 0.2), 0.02, z_max_m=-0.1)
    assert q[2] <= -0.12 + 1e-9 and workspace_margin_m(G, q) >= 0.02 - 1e-12
    with pytest.raises(ValueError, match="finite"):
        nearest_reachable(G, (math.nan, 0, 0), 0.01)
    with pytest.raises(ValueError, match="margin"):
        nearest_reachable(G, (0, 0, -0.24), 1.0)


def test_deepest_axis_point_and_conditioning():
    d = deepest_axis_point(G)
    m = workspace_margin_m(G, d)
    for dz in (-0.005, 0.005):
        assert workspace_margin_m(G, (0, 0, d[2] + dz)) < m
    assert 0.5 < conditioning(G, (0, 0, -0.24)) <= 1.0
    assert 0.5 < jacobian_inverse_condition(G, (0, 0, -0.24)) <= 1.0
    # close to the rim conditioning collapses
    q = nearest_reachable(G, (0.5, 0.0, -0.24), 1e-7)
    assert conditioning(G, q) < 0.05


@pytest.mark.parametrize(
    "goal",
    [
        (0.0468, -0.0209, -0.0497),
        (-0.0301, -0.0138, 0.0396),
        (-0.0292, -0.0022, -0.0589),
        (0.0, 0.0, -0.02),
        (0.03, 0.03, 0.05),
    ],
)
def test_nearest_reachable_at_the_spindle_tip_is_the_nearest(goal):
    # goals above/inside the hollow under the base project onto the spindle's tip, where
    # the set is not convex; the result is the nearest point to within the 2 mm grid
    for margin in (0.0, 0.01):
        q = nearest_reachable(G, goal, margin)
        assert workspace_margin_m(G, q) >= margin - 1e-12
        d = math.dist(q, goal)
        assert d <= brute_nearest_distance(np.array(goal), margin, d + 0.004) + 0.001


@pytest.mark.parametrize(
    "centre, radius, z_m",
    [
        ((0.0, 0.0), 0.33, -0.25),  # around the outer rim (one or two legs stretched)
        ((0.0, 0.0), 0.30, -0.42),  # below the bottom of the workspace
        ((0.0, 0.0), 0.03, -0.03),  # around the spindle's tip under the base
    ],
)
def test_nearest_reachable_warm_start_agrees_with_cold(centre, radius, z_m):
    # a goal circling out of reach at 0.5 mm per tick, each tick warm-started from the last
    # clamped point (as the control loop does): same point as the cold call, every tick
    prev = None
    n = int(2 * math.pi * radius / 0.0005) // 4  # a quarter turn
    worst = 0.0
    for k in range(n):
        a = 0.0005 * k / radius
        p = (centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a), z_m)
        cold = nearest_reachable(G, p, 0.005, z_max_m=0.0)
        warm = nearest_reachable(G, p, 0.005, z_max_m=0.0, start_m=prev)
        assert workspace_margin_m(G, warm) >= 0.005 - 1e-12 and warm[2] <= 0.0
        assert cold != p  # the goal really is out of reach
        worst = max(worst, math.dist(warm, cold))
        prev = warm
    assert worst < 1e-7


def test_nearest_reachable_warm_start_edge_cases():
    inside = (0.01, 0.02, -0.24)
    assert nearest_reachable(G, inside, 0.01, start_m=(0.3, 0.0, -0.2)) == inside
    # a start far from the answer (even outside the workspace) still gives a valid point
    q = nearest_reachable(G, (0.5, 0.0, -0.24), 0.01, start_m=(-0.4, 0.3, 0.2))
    assert workspace_margin_m(G, q) >= 0.01 - 1e-12
    assert q == pytest.approx(nearest_reachable(G, (0.5, 0.0, -0.24), 0.01), abs=1e-9)
    with pytest.raises(ValueError, match="finite"):
        nearest_reachable(G, (0.5, 0.0, -0.24), 0.01, start_m=(0.0, math.inf, 0.0))
