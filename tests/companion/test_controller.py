import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from companion import kin
from companion.control.controller import (
    BodyPose,
    ControllerSettings,
    Flags,
    base_from_world,
    base_velocity_from_world,
    initial_state,
    limit_motion,
    step,
    world_from_base,
)
from kinematics import transforms as tf
from kinematics.geometry import THESIS_GEOMETRY as G
from kinematics.workspace import deepest_axis_point

MOUNT_B = (0.0, 0.0, 0.10)
Q_HANG = (0.0, 1.0, 0.0, 0.0)


def test_level_drone_hanging_mount():
    # drone at origin, level, facing north: a point 0.34 m below the drone (NED z = +0.34)
    # is 0.24 m below the base (base z = -0.24)
    pose = BodyPose(0.0, (0.0, 0.0, 0.0), tf.Q_IDENTITY)
    g = base_from_world((0.0, 0.0, 0.34), pose, MOUNT_B, Q_HANG)
    assert g == pytest.approx((0.0, 0.0, -0.24))
    # north of the drone = base +x (forward); east = FRD right = base −y
    assert base_from_world((0.1, 0.0, 0.10), pose, MOUNT_B, Q_HANG) == pytest.approx((0.1, 0, 0))
    assert base_from_world((0.0, 0.1, 0.10), pose, MOUNT_B, Q_HANG) == pytest.approx((0, -0.1, 0))


def test_drone_moved_north_goal_moves_back_in_base():
    pose = BodyPose(0.0, (0.02, 0.0, 0.0), tf.Q_IDENTITY)
    g = base_from_world((0.0, 0.0, 0.34), pose, MOUNT_B, Q_HANG)
    assert g == pytest.approx((-0.02, 0.0, -0.24))


def test_yawed_drone():
    # yaw 90° (nose east): a point north of the drone is on its left = FRD −y = base +y
    q = tf.from_euler_zyx(0.0, 0.0, math.pi / 2)
    pose = BodyPose(0.0, (0.0, 0.0, 0.0), q)
    g = base_from_world((0.1, 0.0, 0.10), pose, MOUNT_B, Q_HANG)
    assert g == pytest.approx((0.0, 0.1, 0.0), abs=1e-12)


def test_pitched_drone_nose_up():
    # pitch +10° (nose up): a point straight below (NED down) appears toward the nose's back
    th = math.radians(10)
    q = tf.from_euler_zyx(0.0, th, 0.0)
    pose = BodyPose(0.0, (0.0, 0.0, 0.0), q)
    g = base_from_world((0.0, 0.0, 1.0), pose, (0.0, 0.0, 0.0), Q_HANG)
    # body FRD of the down vector: (−sin θ, 0, cos θ); base = (x, −y, −z)
    assert g == pytest.approx((-math.sin(th), 0.0, -math.cos(th)))


@given(
    st.tuples(*[st.floats(-3, 3)] * 3),
    st.tuples(*[st.floats(-1, 1)] * 3),
    st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(c * c for c in q) > 0.1),
    st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(c * c for c in q) > 0.1),
)
@settings(max_examples=100, deadline=None)
def test_world_base_round_trip(pos, p_base, q, qm):
    pose = BodyPose(0.0, pos, tf.normalize(q))
    w = world_from_base(p_base, pose, MOUNT_B, tf.normalize(qm))
    back = base_from_world(w, pose, MOUNT_B, tf.normalize(qm))
    assert back == pytest.approx(p_base, abs=1e-9)


def test_base_velocity_matches_finite_difference():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q0 = tf.normalize(rng.normal(size=4))
        w = tuple(rng.normal(size=3))
        v = tuple(rng.normal(size=3))
        p0 = tuple(rng.normal(size=3))
        goal = (1.0, -0.5, 0.3)
        pose = BodyPose(0.0, p0, q0, v, w)
        dt = 1e-6
        # q̇ = ½ q ⊗ (0, ω_body)
        dq = tf.multiply(q0, (0.0, *w))
        q1 = tf.normalize([q0[k] + 0.5 * dt * dq[k] for k in range(4)])
        p1 = tuple(p0[k] + v[k] * dt for k in range(3))
        g0 = base_from_world(goal, pose, MOUNT_B, Q_HANG)
        g1 = base_from_world(goal, BodyPose(dt, p1, q1), MOUNT_B, Q_HANG)
        fd = [(g1[k] - g0[k]) / dt for k in range(3)]
        assert base_velocity_from_world(goal, pose, MOUNT_B, Q_HANG) == pytest.approx(
            fd, rel=1e-4, abs=1e-4
        )


def test_kin_adapter_matches_project_kinematics():
    ik_mod = pytest.importorskip("kinematics.ik")
    fk_mod = pytest.importorskip("kinematics.fk")
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = (rng.uniform(-0.08, 0.08), rng.uniform(-0.08, 0.08), rng.uniform(-0.32, -0.16))
        th = kin.ik_least_travel(G, p)
        th_k = ik_mod.ik(G, p)
        assert np.allclose(th, th_k, atol=1e-9)
        assert np.allclose(fk_mod.fk(G, th), kin.fk(G, th), atol=1e-9)


def test_ik_fk_and_least_travel():
    p = (0.03, -0.02, -0.25)
    th = kin.ik_least_travel(G, p)
    assert kin.fk(G, th) == pytest.approx(p, abs=1e-12)
    # the other branch is chosen when the current angles are near it
    other = kin.ik_least_travel(G, p, current_theta_rad=(2.5, 2.5, 2.5))
    assert all(o > 2.0 for o in other)  # the knee-in branch
    with pytest.raises(kin.UnreachableError):
        kin.ik_least_travel(G, (0.0, 0.0, -0.5))


def test_least_travel_does_not_wrap_through_pi():
    # A servo at -2.5 rad (joint limits lie within (-pi, pi]) reaches the knee-out branch
    # (~0.4-0.7 rad) by turning ~3 rad; the knee-in branch (~2.8-3.0 rad) is 5.3 rad away
    # the only way it can turn, although only ~1 rad "across" +-pi. No wrap-around.
    p = (0.03, -0.02, -0.25)
    th = kin.ik_least_travel(G, p, current_theta_rad=(-2.5, -2.5, -2.5))
    assert all(0.0 < t < 1.0 for t in th)
    assert th == pytest.approx(kin.ik_least_travel(G, p), abs=1e-12)


def test_ik_refuses_angles_with_the_plate_above_its_knees():
    # Far out at the rim a leg folds past the z axis: kinematics.ik has angles for the
    # point, but with the plate above the knee plane; fk of them is the mirror point.
    from kinematics.fk import below_knee_plane
    from kinematics.ik import ik

    rng = np.random.default_rng(3)
    found = 0
    for _ in range(20000):
        p = (rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-0.45, -0.01))
        try:
            th = ik(G, p)
        except ValueError:
            continue
        if below_knee_plane(G, p, th):
            assert kin.fk(G, kin.ik_least_travel(G, p)) == pytest.approx(p, abs=1e-9)
            continue
        found += 1
        assert math.dist(kin.fk(G, th), p) > 1e-6  # the hazard: fk is elsewhere
        with pytest.raises(kin.UnreachableError, match="knee plane"):
            kin.ik_least_travel(G, p)
        if found >= 3:
            break
    assert found >= 3


def test_nearest_reachable_never_returns_points_above_the_base():
    for p in [(0.0, 0.0, 0.3), (0.15, 0.05, 0.1), (0.3, 0.0, 0.0), (0.0, 0.25, 0.02)]:
        q, clamped = kin.nearest_reachable(G, p, 0.005)
        assert clamped and q[2] <= -0.005 + 1e-9
        th = kin.ik_least_travel(G, q)
        assert kin.fk(G, th) == pytest.approx(q, abs=1e-9)


def test_jacobian_by_finite_differences():
    th = (0.4, 0.6, 0.5)
    p = kin.fk(G, th)
    J = np.array(kin.jacobian(G, p, th))
    eps = 1e-7
    Jn = np.column_stack(
        [(np.array(kin.fk(G, np.add(th, eps * np.eye(3)[k]))) - p) / eps for k in range(3)]
    )
    assert np.allclose(J, Jn, atol=1e-5)
    v = (0.1, 0.2, -0.3)
    assert np.allclose(kin.joint_rates(G, p, th, v), np.linalg.solve(J, v))


def test_nearest_reachable_clamps_with_margin():
    for p in [(0.0, 0.0, -0.6), (0.4, 0.0, -0.2), (0.0, 0.0, 0.05), (0.2, 0.2, -0.1)]:
        q, clamped = kin.nearest_reachable(G, p, 0.005)
        assert clamped
        assert kin.workspace_margin_m(G, q) >= 0.005 - 1e-9
        kin.ik_least_travel(G, q)
    q, clamped = kin.nearest_reachable(G, (0.0, 0.0, -0.6), 0.005)
    assert abs(q[0]) < 1e-3 and abs(q[1]) < 1e-3  # straight up, not sideways
    inside = (0.01, 0.02, -0.24)
    assert kin.nearest_reachable(G, inside, 0.005) == (inside, False)


@settings(max_examples=40, deadline=None)
@example((0.0, 0.0, 0.3), (0.5, 0.5, 0.5), 0.005)  # above the base: backed off the plane
@example((0.15, 0.05, 0.1), (0.5, 0.5, 0.5), 0.005)
@example((0.25, 0.0, -0.02), (0.5, 0.5, 0.5), 0.005)  # inside, IK above its knees: None
@given(
    st.tuples(*[st.floats(-0.45, 0.45)] * 2, st.floats(-0.7, 0.15)),
    st.tuples(*[st.floats(-1.5, 2.5)] * 3),
    st.sampled_from([0.0, 0.005, 0.02]),
)
def test_nearest_reachable_ik_is_the_two_calls(p, theta, margin):
    """The controller's one-solve clamp gives what ``nearest_reachable`` then
    ``ik_least_travel`` of its point give (None where that raises): inside and outside the
    workspace, near the base plane, from current angles on either branch."""
    q, clamped = kin.nearest_reachable(G, p, margin)
    try:
        th = kin.ik_least_travel(G, q, theta)
    except kin.KinematicsError:
        th = None
    assert kin.nearest_reachable_ik(G, p, margin, theta) == (q, clamped, th)


def settings_(**kw):
    return ControllerSettings(geometry=G, **kw)


def test_step_outside_goal_is_clamped_and_flagged_never_nan():
    s = settings_()
    st0 = initial_state(s, kin.ik_least_travel(G, (0, 0, -0.24)))
    st1, cmd = step(s, st0, (0.0, 0.0, -0.9), 0.005)
    assert cmd.flags & Flags.CLAMPED_WORKSPACE
    assert all(math.isfinite(c) for c in cmd.theta_goal_rad)
    st2, cmd2 = step(s, st1, (math.nan, 0.0, -0.2), 0.005)
    assert cmd2.flags & Flags.INVALID_INPUT
    assert cmd2.theta_goal_rad == st1.theta_rad
    _, cmd3 = step(s, st1, (0.0, math.inf, -0.2), 0.005)
    assert cmd3.flags & Flags.INVALID_INPUT


def test_step_jump_becomes_smooth_move():
    s = settings_(max_speed_m_s=0.5, max_accel_m_s2=5.0, feedforward=False)
    st0 = initial_state(s, kin.ik_least_travel(G, (0, 0, -0.2)))
    dt = 0.005
    ps, vs = [], []
    st_ = st0
    for _ in range(400):
        st_, cmd = step(s, st_, (0.05, 0.0, -0.28), dt)
        ps.append(st_.p_m)
        vs.append(st_.v_m_s)
    ps, vs = np.array(ps), np.array(vs)
    speed = np.linalg.norm(vs, axis=1)
    acc = np.linalg.norm(np.diff(vs, axis=0), axis=1) / dt
    assert speed.max() <= 0.5 + 1e-9
    assert acc.max() <= 5.0 + 1e-6
    assert np.linalg.norm(np.diff(ps, axis=0), axis=1).max() <= 0.5 * dt + 1e-9
    assert ps[-1] == pytest.approx((0.05, 0.0, -0.28), abs=1e-6)


def test_limit_motion_tracks_feasible_target_exactly():
    p, v = (0.0, 0.0, -0.24), (0.0, 0.0, 0.0)
    dt = 0.005
    for k in range(1, 200):
        t = k * dt
        tgt = (0.01 * math.sin(2 * math.pi * t), 0.0, -0.24)
        p, v, lim = limit_motion(p, v, tgt, None, dt, 1.5, 20.0)
        assert not lim
        assert p == pytest.approx(tgt)


def test_feedforward_leads_the_reference():
    s = settings_(servo_lag_s=0.01)
    th0 = kin.ik_least_travel(G, (0, 0, -0.24))
    st_ = initial_state(s, th0)
    st_, cmd = step(s, st_, (0.0, 0.0, -0.2401), 0.005, goal_v_base_m_s=(0.0, 0.0, -0.02))
    # moving down: θ grows; the goal leads the IK reference by τ θ̇
    assert all(g > r for g, r in zip(cmd.theta_goal_rad, cmd.theta_ref_rad, strict=True))


def test_clamp_joints_keeps_nan_for_the_finite_check():
    from companion.control.controller import clamp_joints

    out, _ = clamp_joints((math.nan, 2.0, -1.0), -0.6, 1.55)
    assert math.isnan(out[0]) and out[1:] == (1.55, -0.6)  # NaN is not turned into a limit


def test_clamp_of_a_moving_goal_outside_is_warm_started_from_the_last_target():
    """A goal sliding along outside the rim: every tick's clamp is the cold projection (the
    warm start only saves work) and keeps the margin."""
    s = settings_()
    state = initial_state(s, kin.ik_least_travel(G, (0, 0, -0.24)))
    for k in range(40):
        a = 0.02 * k
        goal = (0.32 * math.cos(a), 0.32 * math.sin(a), -0.26)
        state, cmd = step(s, state, goal, 0.005)
        assert cmd.flags & Flags.CLAMPED_WORKSPACE
        cold, _ = kin.nearest_reachable(G, goal, s.workspace_margin_m)
        if cmd.flags & Flags.JOINT_LIMITED:
            # beyond a joint limit there: backed off toward the deepest axis point
            a = np.array(deepest_axis_point(G))
            d = np.array(cmd.clamped_base_m) - a
            assert np.linalg.norm(np.cross(d, np.array(cold) - a)) < 1e-9
            th = kin.ik_least_travel(G, cmd.clamped_base_m)
            assert all(s.joint_min_rad - 1e-9 <= t <= s.joint_max_rad + 1e-9 for t in th)
        else:
            assert np.allclose(cmd.clamped_base_m, cold, atol=1e-6)
        assert kin.workspace_margin_m(G, cmd.clamped_base_m) >= s.workspace_margin_m - 1e-9


def _noisy_hold_goals(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A steady hold's base-frame goal as a pose filter delivers it: the drone's
    hover wander, a staircase of 100 Hz samples at 200 Hz ticks with 0.3 mm of jitter on
    every sample, and the wander's velocity (the filter's, smooth)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.005
    w = np.array([0.7, 0.5, 0.9])
    amp = np.array([0.004, 0.004, 0.002])
    wander = amp * np.sin(w * t[:, None])
    vel = amp * w * np.cos(w * t[:, None])
    samples = wander[::2] + rng.normal(0.0, 0.0003, wander[::2].shape)
    return np.array((0.0, 0.0, -0.24)) + np.repeat(samples, 2, axis=0)[:n], vel


def test_limiter_does_not_engage_on_sensor_noise_in_a_steady_hold():
    """Issue 14: the limiter tripped on a pose's noise and staircase (RATE_LIMITED on most
    hold ticks, the limited goal off the wanted one by mm); now < 1 % of ticks and
    RMS(wanted − limited) ≤ 0.1 mm."""
    s = settings_(feedforward=False)
    goals, vel = _noisy_hold_goals(1000, 3)
    state = initial_state(s, kin.ik_least_travel(G, tuple(goals[0])))
    limited, diff = [], []
    for g, v in zip(goals, vel, strict=True):
        state, cmd = step(s, state, tuple(g), 0.005, goal_v_base_m_s=tuple(v))
        limited.append(bool(cmd.flags & Flags.RATE_LIMITED))
        diff.append(np.subtract(cmd.goal_base_m, cmd.limited_base_m))
    assert np.mean(limited) < 0.01
    assert np.sqrt(np.mean(np.square(diff), axis=0)).max() <= 0.0001


def test_limiter_does_not_engage_on_noise_at_uneven_ticks():
    """Seen in the demo: a late tick, then a 0.8 ms catch-up tick that carried a
    new pose's 1.4 mm noise step — read as 1.7 m/s, over the 1.5 m/s speed limit — engaged
    the limiter, and its hand-back test (landing velocity within a·dt of the target's, 17
    mm/s at 0.8 ms) then kept it engaged for 11 ticks through that noise."""
    s = settings_(feedforward=False)
    rng = np.random.default_rng(5)
    w, amp = np.array([0.7, 0.5, 0.9]), np.array([0.004, 0.004, 0.002])
    t, dts = 0.0, []
    for k in range(2000):  # 5 ms ticks, every 40th late by 4.2 ms and the next one short
        dts.append(0.0092 if k % 40 == 20 else 0.0008 if k % 40 == 21 else 0.005)
    state = None
    noise = np.zeros(3)
    limited, diff = [], []
    for k, dt in enumerate(dts):
        t += dt
        if k % 2 == 1:  # a pose every other tick (the short ones too), with its own noise
            noise = rng.normal(0.0, 0.0004, 3)
        g = np.array((0.0, 0.0, -0.24)) + amp * np.sin(w * t) + noise
        v = amp * w * np.cos(w * t)
        if state is None:
            state = initial_state(s, kin.ik_least_travel(G, tuple(g)))
        state, cmd = step(s, state, tuple(g), dt, goal_v_base_m_s=tuple(v))
        limited.append(bool(cmd.flags & Flags.RATE_LIMITED))
        diff.append(np.subtract(cmd.goal_base_m, cmd.limited_base_m))
    assert np.mean(limited) < 0.01, np.flatnonzero(limited)[:20]
    assert np.sqrt(np.mean(np.square(diff), axis=0)).max() <= 0.0001


def test_limiter_still_limits_a_jump_in_a_noisy_hold_and_hands_back():
    s = settings_(feedforward=False, max_speed_m_s=0.5)
    goals, vel = _noisy_hold_goals(600, 4)
    goals[100:] += (0.04, 0.0, -0.02)  # a new goal 4.5 cm away
    state = initial_state(s, kin.ik_least_travel(G, tuple(goals[0])))
    ps, flags = [], []
    for g, v in zip(goals, vel, strict=True):
        state, cmd = step(s, state, tuple(g), 0.005, goal_v_base_m_s=tuple(v))
        ps.append(cmd.limited_base_m)
        flags.append(cmd.flags)
    steps = np.linalg.norm(np.diff(np.array(ps), axis=0), axis=1)
    assert flags[100] & Flags.RATE_LIMITED  # the jump is limited, not passed on
    assert steps[99:].max() <= 0.5 * 0.005 + 1e-9  # never faster than the speed limit
    assert not any(f & Flags.RATE_LIMITED for f in flags[-200:])  # and it hands back
    assert np.linalg.norm(np.subtract(ps[-1], goals[-1])) < 1e-12


def test_thesis_way_has_no_limiter_only_clamp_and_joint_limits():
    s = settings_(feedforward=False, motion_limit=False)
    state = initial_state(s, kin.ik_least_travel(G, (0.0, 0.0, -0.24)))
    state, cmd = step(s, state, (0.05, 0.0, -0.28), 0.005)  # a 6 cm jump: straight to IK
    assert not cmd.flags & Flags.RATE_LIMITED
    assert cmd.limited_base_m == pytest.approx((0.05, 0.0, -0.28), abs=1e-12)
    assert cmd.theta_goal_rad == pytest.approx(kin.ik_least_travel(G, (0.05, 0.0, -0.28)))
    state, cmd = step(s, state, (0.5, 0.0, -0.28), 0.005)  # out of reach: still clamped
    assert cmd.flags & Flags.CLAMPED_WORKSPACE
    assert kin.workspace_margin_m(G, cmd.limited_base_m) >= s.workspace_margin_m - 1e-9


def _reach_s(s, p0, goal):
    """The follower's own time from p0 to goal by the longest way it may take (via the
    deepest axis point), at the speed and acceleration limits, plus 0.1 s to settle."""
    a = deepest_axis_point(s.geometry)
    d = math.dist(p0, a) + math.dist(a, goal)
    return d / s.max_speed_m_s + 4.0 * s.max_speed_m_s / s.max_accel_m_s2 + 0.1


def _reached(s, state, goal, dt, limit_s):
    """Step toward goal for limit_s; the tick it is reached (within 0.1 mm, IK of it
    commanded, no flag but rate limiting), or None."""
    th_goal = kin.ik_least_travel(s.geometry, goal)
    for k in range(int(limit_s / dt) + 1):
        state, cmd = step(s, state, goal, dt)
        assert all(math.isfinite(c) for c in cmd.theta_goal_rad)
        if (
            math.dist(cmd.limited_base_m, goal) < 1e-4
            and not cmd.flags & ~Flags.RATE_LIMITED
            and np.allclose(cmd.theta_ref_rad, th_goal, atol=1e-3)
        ):
            return k
    return None


def test_one_ik_failure_no_longer_freezes_the_controller():
    """Issue 12 item 1, offline: from the stow point a goal drifting in 100 ticks to
    (−0.044, −0.144, −0.005) m (off axis, at the base plane) froze the old controller for
    good (IK_FAILED every tick, also for the stow point and the workspace centre)."""
    s = settings_()
    stow = (0.0, 0.0, -0.085)
    state = initial_state(s, kin.ik_least_travel(G, stow))
    end = (-0.044, -0.144, -0.005)
    dt = 0.002
    for k in range(101):
        g = tuple(stow[i] + k / 100 * (end[i] - stow[i]) for i in range(3))
        state, _ = step(s, state, g, dt)
    for goal in (stow, (0.0, 0.0, -0.24)):
        k = _reached(s, state, goal, dt, _reach_s(s, state.p_m, goal))
        assert k is not None, goal
        for _ in range(k + 1):
            state, _ = step(s, state, goal, dt)


_point = st.tuples(st.floats(-0.25, 0.25), st.floats(-0.25, 0.25), st.floats(-0.40, 0.02))
_bad = st.one_of(
    st.just((math.nan, 0.0, -0.2)),
    st.just((0.0, math.inf, -0.2)),
    st.tuples(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.0, 2.0)),  # far out
    st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.01, 0.2)),  # base plane
    st.builds(  # the ring near the base plane where the plate would sit above its knees
        lambda a, r, z: (r * math.cos(a), r * math.sin(a), z),
        st.floats(-math.pi, math.pi),
        st.floats(0.13, 0.17),
        st.floats(-0.035, -0.004),
    ),
    _point,
)


@settings(max_examples=25, deadline=None)
@given(
    seq=st.lists(st.tuples(_bad, st.integers(1, 60), st.booleans()), min_size=1, max_size=5),
    final=st.builds(
        lambda a, r, z: (r * math.cos(a), r * math.sin(a), z),
        st.floats(-math.pi, math.pi),
        st.floats(0.0, 0.15),
        st.floats(-0.34, -0.03),
    ),
    dt=st.sampled_from([0.002, 0.005]),
)
@pytest.mark.slow
def test_no_goal_sequence_leaves_the_controller_unable_to_reach_a_reachable_goal(seq, final, dt):
    """Issue 12 item 1: whatever came before (NaN, far out, at or above the base plane, the
    knee ring, beyond the joint limits, jumps or drifts), the next reachable goal is reached
    within the follower's own time."""
    from hypothesis import assume

    s = settings_()
    assume(kin.workspace_margin_m(G, final) >= s.workspace_margin_m)
    try:
        th = kin.ik_least_travel(G, final)
    except kin.KinematicsError:
        assume(False)
    assume(all(s.joint_min_rad <= t <= s.joint_max_rad for t in th))
    state = initial_state(s, kin.ik_least_travel(G, (0.0, 0.0, -0.085)))
    prev = state.p_m
    for goal, n, drift in seq:
        for k in range(n):
            g = goal
            if drift and all(math.isfinite(c) for c in goal):
                g = tuple(prev[i] + (k + 1) / n * (goal[i] - prev[i]) for i in range(3))
            state, cmd = step(s, state, g, dt)
            assert all(math.isfinite(c) for c in cmd.theta_goal_rad)
        if all(math.isfinite(c) for c in goal):
            prev = goal
    assert _reached(s, state, final, dt, _reach_s(s, state.p_m, final)) is not None


def test_an_axis_left_to_the_drone_moves_with_it_and_the_others_are_held():
    from companion.control.axis_gain import partial_goal, partial_velocity

    goal = (1.0, 2.0, 0.34)
    start = BodyPose(0.0, (1.0, 2.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    frozen = base_from_world(goal, start, MOUNT_B, Q_HANG)
    # the drone heaves 5 cm, drifts 3 cm north and leans 5 deg about north
    q = tf.from_axis_angle((1.0, 0.0, 0.0), math.radians(5.0))
    now = BodyPose(1.0, (1.03, 2.0, 0.05), q, (0.1, 0.0, 0.2), (0.0, 0.0, 0.0))
    w = (1.0, 1.0, 0.0)
    g = partial_goal(goal, frozen, now, MOUNT_B, Q_HANG, w)
    plate = world_from_base(base_from_world(g, now, MOUNT_B, Q_HANG), now, MOUNT_B, Q_HANG)
    frozen_now = world_from_base(frozen, now, MOUNT_B, Q_HANG)
    assert plate[:2] == pytest.approx(goal[:2], abs=1e-12)  # N, E held at the point
    assert plate[2] == pytest.approx(frozen_now[2], abs=1e-12)  # D: where the arm-off plate is
    assert partial_goal(goal, frozen, now, MOUNT_B, Q_HANG, (1.0, 1.0, 1.0)) == goal
    # the feed-forward velocity: its vertical (NED) component gone, the rest kept
    v = base_velocity_from_world(g, now, MOUNT_B, Q_HANG)
    assert v is not None
    qb = tf.multiply(now.q_ned_from_frd, Q_HANG)
    vn, vp = tf.rotate(qb, v), tf.rotate(qb, partial_velocity(v, now, Q_HANG, w))
    assert vp[2] == pytest.approx(0.0, abs=1e-12) and abs(vn[2]) > 0.1
    assert vp[:2] == pytest.approx(vn[:2], abs=1e-12)
