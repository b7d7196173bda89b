"""IK and FK: round trips over the workspace, branches, errors (thesis §3.1.1-3.1.2)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from kinematics.errors import InfeasibleJointsError, KinematicsError, UnreachableError
from kinematics.fk import below_knee_plane, fk, fk_batch, fk_or_none, knees_base_m
from kinematics.geometry import THESIS_GEOMETRY as G
from kinematics.geometry import Geometry
from kinematics.ik import ik, ik_batch, ik_branches, ik_or_none
from kinematics.workspace import (
    deepest_axis_point,
    h,
    workspace_margin_batch_m,
    workspace_margin_m,
)
from sitl.bench.kinematics_baseline import fk_baseline, ik_baseline, ik_numpy_per_point

# generation filters with assume(); on a loaded CI box it can be slow: not a failure
SLOW_OK = [HealthCheck.too_slow, HealthCheck.filter_too_much]

# Points for the branch/baseline comparisons: the workspace below z = -0.05 m, 3 mm inside.
coord = st.floats(-0.45, 0.45)
depth = st.floats(-0.42, -0.05)


def working_point(x, y, z):
    p = (x, y, z)
    assume(workspace_margin_m(G, p) >= 0.003)
    return p


def rim_point(direction, inset_m):
    """A point ``inset_m`` inside the workspace boundary along a ray from the deepest point."""
    a = np.array(deepest_axis_point(G))
    d = np.array(direction, dtype=float)
    assume(np.linalg.norm(d) > 1e-3)
    d /= np.linalg.norm(d)
    lo, hi = 0.0, 1.0  # the ray leaves the workspace within 1 m
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if workspace_margin_m(G, a + mid * d) > 0.0 else (lo, mid)
    return tuple(a + max(lo - inset_m, 0.0) * d)


def mirror_in_knee_plane(p, theta):
    """P reflected in the plane through the three knees (computed here, not by fk)."""
    c1, c2, c3 = (np.array(k) for k in knees_base_m(G, theta))
    n = np.cross(c1 - c3, c2 - c3)
    n /= np.linalg.norm(n)
    d = np.dot(np.array(p) - c3, n)
    return np.array(p) - 2.0 * d * n, abs(d)


def check_round_trip(p):
    """FK(IK(p)) = p (1e-9 m) exactly where p lies below its knees; else fk gives the mirror."""
    theta = ik(G, p)
    for k in knees_base_m(G, theta):  # the angles do reach p (every leg at length l)
        assert math.dist(k, p) == pytest.approx(G.l_m, abs=1e-9)
    q = fk(G, theta)
    mirror, dist_to_plane = mirror_in_knee_plane(p, theta)
    assume(dist_to_plane > 1e-6)  # in the plane: a parallel singularity, FK ill-conditioned
    if below_knee_plane(G, p, theta):
        assert math.dist(p, q) < 1e-9
        assert q[2] < mirror[2]  # fk's answer is the lower of the two (checked apart from fk)
    else:
        assert math.dist(q, mirror) < 1e-9 and q[2] < p[2]


@pytest.mark.slow
@settings(max_examples=500, deadline=None, suppress_health_check=SLOW_OK)
@given(coord, coord, st.floats(-0.45, 0.3))
def test_fk_of_ik_over_the_whole_workspace(x, y, z):
    p = (x, y, z)
    assume(workspace_margin_m(G, p) > 0.0)
    check_round_trip(p)


@pytest.mark.slow
@settings(max_examples=400, deadline=None, suppress_health_check=SLOW_OK)
@given(st.tuples(*[st.floats(-1.0, 1.0)] * 3), st.sampled_from([1e-3, 1e-5, 1e-7, 1e-9, 0.0]))
def test_fk_of_ik_at_the_rim(direction, inset_m):
    p = rim_point(direction, inset_m)
    assume(ik_or_none(G, p) is not None)
    check_round_trip(p)


def test_fk_of_ik_domain_is_the_lower_assembly_mode():
    # below the base the round trip fails only where the plate is above its knees: ~1 % of
    # the volume, near the rim (a knee-out leg folded past the z axis); e.g. these two
    for p in ((-0.03532206, 0.12961436, -0.01670924), (0.1221, 0.1217, -0.3321)):
        theta = ik(G, p)
        assert workspace_margin_m(G, p) > 0.0 and not below_knee_plane(G, p, theta)
        assert math.dist(fk(G, theta), p) > 0.005
    rng = np.random.default_rng(7)
    pts = rng.uniform((-0.3, -0.3, -0.4), (0.3, 0.3, 0.0), size=(200_000, 3))
    pts = pts[workspace_margin_batch_m(G, pts) > 0.0]
    err = np.linalg.norm(fk_batch(G, ik_batch(G, pts), raise_infeasible=False) - pts, axis=1)
    ok = err < 1e-9
    assert 0.97 < ok.mean() < 1.0
    for i in np.flatnonzero(~ok)[:200]:
        assert not below_knee_plane(G, tuple(pts[i]), tuple(ik_batch(G, pts[i : i + 1])[0]))
    # the design cube (thesis sizing volume) is entirely in the lower mode
    cube = rng.uniform((-0.11, -0.11, -0.3003), (0.11, 0.11, -0.0803), size=(50_000, 3))
    cube = cube[workspace_margin_batch_m(G, cube) > 0.0]
    assert np.abs(fk_batch(G, ik_batch(G, cube)) - cube).max() < 1e-9


@settings(max_examples=400, deadline=None, suppress_health_check=SLOW_OK)
@given(st.floats(-0.8, 2.0), st.floats(-0.8, 2.0), st.floats(-0.8, 2.0))
def test_ik_of_fk_returns_theta_with_least_travel(t1, t2, t3):
    theta = (t1, t2, t3)
    p = fk_or_none(G, theta)
    assume(p is not None)
    got = ik(G, p, current_theta_rad=theta)
    assert np.allclose(got, theta, atol=1e-6)
    # and a nearby current state selects the same branch (least travel, eq. 3.49)
    near = tuple(t + 0.05 for t in theta)
    plus, minus = ik_branches(G, p)
    assume(all(abs(a - b) > 0.2 for a, b in zip(plus, minus, strict=True)))
    assert np.allclose(ik(G, p, near), theta, atol=1e-6)


@pytest.mark.slow
@settings(max_examples=200, deadline=None, suppress_health_check=SLOW_OK)
@given(coord, coord, depth, st.tuples(*[st.floats(-3.0, 3.0)] * 3))
def test_least_travel_matches_the_8_combinations_of_the_thesis(x, y, z, current):
    p = working_point(x, y, z)
    assert np.allclose(ik(G, p, current), ik_baseline(G, p, current), atol=1e-9)


@settings(max_examples=200, deadline=None, suppress_health_check=SLOW_OK)
@given(coord, coord, depth)
def test_default_branch_is_the_tangent_half_angle_solution(x, y, z):
    p = working_point(x, y, z)
    assert np.allclose(ik(G, p), ik_baseline(G, p), atol=1e-9)
    assert np.allclose(ik(G, p), ik_numpy_per_point(G, p), atol=1e-9)


def test_both_branches_reach_the_point_in_all_8_combinations():
    p = (0.03, -0.04, -0.22)
    plus, minus = ik_branches(G, p)
    for mask in range(8):
        theta = [minus[i] if mask >> i & 1 else plus[i] for i in range(3)]
        for k in knees_base_m(G, theta):
            assert math.dist(k, p) == pytest.approx(G.l_m, abs=1e-12)


def test_home_pose_is_symmetric_and_knee_out():
    t = ik(G, (0.0, 0.0, -0.24))
    assert t[0] == pytest.approx(t[1], abs=1e-12) == pytest.approx(t[2], abs=1e-12)
    assert 0.0 < t[0] < math.pi / 2  # upper links pointing down and outward


def test_unreachable_names_point_and_leg():
    with pytest.raises(UnreachableError) as exc:
        ik(G, (0.5, 0.0, -0.24))
    e = exc.value
    assert isinstance(e, ValueError) and isinstance(e, KinematicsError)
    assert e.point_m == (0.5, 0.0, -0.24) and e.leg == 1
    assert "0.5" in str(e) and "-0.24" in str(e) and "leg 1" in str(e)
    # points that only leg 2 / only leg 3 cannot reach (h_i > 0 for that leg alone)
    for p, leg in (((0.167, 0.231, -0.08), 2), ((-0.264, 0.062, -0.186), 3)):
        hh = h(G, p)
        assert hh[leg - 1] > 0 and (np.delete(hh, leg - 1) <= 0).all()
        with pytest.raises(UnreachableError, match=f"leg {leg}") as exc:
            ik(G, p)
        assert exc.value.leg == leg
    assert ik_or_none(G, (0.5, 0.0, -0.24)) is None


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_raises_value_error(bad):
    for p in ((bad, 0.0, -0.2), (0.0, bad, -0.2), (0.0, 0.0, bad)):
        with pytest.raises(ValueError, match="finite") as exc:
            ik(G, p)
        assert not isinstance(exc.value, UnreachableError)
        assert ik_or_none(G, p) is None
        with pytest.raises(ValueError):
            ik_batch(G, np.array([p]))
    for cur in ((bad, 0.5, 0.5), (0.5, 0.5, bad)):  # a non-finite current state too
        with pytest.raises(ValueError, match="current_theta_rad"):
            ik(G, (0.0, 0.0, -0.24), cur)
        with pytest.raises(ValueError, match="current_theta_rad"):
            ik_batch(G, np.array([[0.0, 0.0, -0.24]]), cur)
    with pytest.raises(ValueError, match="finite"):
        fk(G, (bad, 0.1, 0.1))
    with pytest.raises(ValueError):
        fk_batch(G, np.array([[0.1, bad, 0.1]]))


def test_infeasible_joints_raise():
    theta = (0.30682859, -1.521873, -2.54426881)
    with pytest.raises(InfeasibleJointsError) as exc:
        fk(G, theta)
    assert isinstance(exc.value, ValueError)
    assert "0.306829" in str(exc.value)
    assert fk_or_none(G, theta) is None
    with pytest.raises(InfeasibleJointsError):
        fk_batch(G, np.array([[0.5, 0.5, 0.5], theta]))
    out = fk_batch(G, np.array([[0.5, 0.5, 0.5], theta]), raise_infeasible=False)
    assert np.isnan(out[1]).all() and np.isfinite(out[0]).all()


def test_batch_agrees_with_scalar_and_baseline():
    rng = np.random.default_rng(3)
    pts = rng.uniform((-0.1, -0.1, -0.29), (0.1, 0.1, -0.1), size=(20_000, 3))
    th = ik_batch(G, pts)
    for i in range(0, 20_000, 997):
        assert np.allclose(th[i], ik(G, tuple(pts[i])), atol=1e-12)
        assert np.allclose(fk_baseline(G, th[i]), pts[i], atol=1e-12)
    assert np.abs(fk_batch(G, th) - pts).max() < 1e-12
    cur = np.full((20_000, 3), 2.9)  # far-side state: knee-in everywhere
    th_in = ik_batch(G, pts, cur)
    for i in range(0, 20_000, 1999):
        assert np.allclose(th_in[i], ik(G, tuple(pts[i]), (2.9, 2.9, 2.9)), atol=1e-12)
    assert np.allclose(ik_batch(G, pts[:50], (2.9, 2.9, 2.9)), th_in[:50])


def test_batch_unreachable_raises_or_nans():
    pts = np.array([[0.0, 0.0, -0.24], [0.0, 0.6, -0.24], [0.0, 0.0, -0.2]])
    with pytest.raises(UnreachableError) as exc:
        ik_batch(G, pts)
    assert exc.value.point_m == (0.0, 0.6, -0.24)
    out = ik_batch(G, pts, raise_unreachable=False)
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2]]).all()
    with pytest.raises(ValueError, match="shape"):
        ik_batch(G, np.zeros((3, 2)))


def test_other_geometry():
    g = Geometry(L_m=0.1, l_m=0.3, R_m=0.1, r_m=0.02)
    p = (0.02, 0.01, -0.25)
    assert math.dist(fk(g, ik(g, p)), p) < 1e-12
