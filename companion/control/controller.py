"""The per-tick control law, as pure functions: pose → base-frame goal → workspace clamp →
rate/acceleration limit → IK (least travel) → joint limits → servo command.

Frames (README "Conventions"): NED world, FRD body, base B (z up, x toward leg 1).
The drone's pose is the position of the body origin in NED and ``q_ned_from_frd``; the arm's
base sits at ``base_position_frd_m`` in FRD, rotated by ``q_frd_from_base``. A world goal
E (NED) in the base frame is (thesis §5, E_M = q* ⊗ (E − O_M) ⊗ q, then the mount offset):

    goal_base = R_base_from_frd · ( R_frd_from_ned · (E − O_ned) − b_frd )

Nothing here keeps state between calls except what it returns (:class:`ControllerState`);
nothing performs I/O. The caller (``companion.service``) owns time and devices.
No NaN leaves :func:`step`: a non-finite goal or pose keeps the last valid command and sets
``Flags.INVALID_INPUT``.

Nothing freezes it either: the state :func:`step` returns is always a point IK solves, so
whatever came before (NaN, goals out of reach, at or above the base plane, beyond the joint
limits, jumps), the next reachable goal is reached. Where the limited path would cross a
point IK cannot solve (the thin ring near the base plane where the plate would sit above its
knees), the follower stops at the last solvable point of that tick's step and detours toward
the deepest point of the z axis (from where every reachable point is in a straight line)
until the straight way to the goal is clear again (``Flags.IK_FAILED`` on those ticks).

Over 600 lines because the control law is one job: the two controllers share its goal,
clamp and follower steps, and splitting them would split one tick's arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from companion import kin
from companion.control.arm_api import Flags
from kinematics import dynamics as kd
from kinematics import transforms as tf
from kinematics.geometry import Geometry
from kinematics.jacobian import LegVectors
from kinematics.transforms import Quat, Vec3

__all__ = [
    "Flags",
    "BodyPose",
    "ControllerSettings",
    "ControllerState",
    "Command",
    "base_from_world",
    "world_from_base",
    "base_velocity_from_world",
    "limit_motion",
    "clamp_joints",
    "step",
    "initial_state",
    "servo_stiffness_nm_rad",
]


@dataclass(frozen=True, slots=True)
class BodyPose:
    """The drone body's pose at time ``t_s`` (monotonic): body origin in NED (m), attitude
    ``q_ned_from_frd`` (w, x, y, z); velocity NED (m/s) and body rates FRD (rad/s) if known."""

    t_s: float
    position_ned_m: Vec3
    q_ned_from_frd: Quat
    velocity_ned_m_s: Vec3 | None = None
    rates_frd_rad_s: Vec3 | None = None


@dataclass(frozen=True, slots=True)
class ControllerSettings:
    """What the control law needs from the config (units in names, base frame)."""

    geometry: Geometry
    base_position_frd_m: Vec3 = (0.0, 0.0, 0.12)
    q_frd_from_base: Quat = (0.0, 1.0, 0.0, 0.0)
    workspace_margin_m: float = 0.005
    max_speed_m_s: float = 1.5
    max_accel_m_s2: float = 20.0
    joint_min_rad: float = -0.6
    joint_max_rad: float = 1.55
    feedforward: bool = True
    servo_lag_s: float = 0.0  # servo lag τ₁ compensated by θ_goal = θ + τ₁ θ̇ + τ₂ θ̈
    servo_accel_ff_s2: float = 0.0  # τ₂ (s²): the second-order term (inertia + P loop)
    workspace_centre_m: Vec3 = (0.0, 0.0, -0.24)
    # servo-model inverse (e-manual position loop: torque ≈ K (goal − present) at the shaft):
    # θ_goal = θ + τ₁θ̇ + τ₂θ̈ + (τ_load(θ, θ̇, θ̈, g) + τ_f tanh(θ̇/ω_f)) / K
    servo_stiffness_nm_rad: float = 0.0  # K; 0 = no load feed-forward
    friction_nm: float = 0.0
    masses: object | None = None  # kinematics.dynamics.Masses for the load torque
    accel_filter_s: float = 0.01  # low-pass of the θ̈ estimate
    # the speed/acceleration limiter (ours, off); False: the thesis's way, the clamped goal
    # straight to IK every tick
    motion_limit: bool = True
    jump_tolerance_m: float = 0.003  # limiter's allowance for sensor noise (see limit_motion)


@dataclass(frozen=True, slots=True)
class ControllerState:
    """The limiter's state (base frame) and the last valid command."""

    p_m: Vec3
    v_m_s: Vec3
    theta_rad: Vec3
    theta_dot_rad_s: Vec3 = (0.0, 0.0, 0.0)
    theta_ddot_rad_s2: Vec3 = (0.0, 0.0, 0.0)
    target_m: Vec3 | None = None  # last clamped target (its velocity estimate)
    target_v_m_s: Vec3 | None = None  # last target velocity (its acceleration estimate)
    detour: bool = False  # the straight way was blocked: heading for the deepest axis point
    ik_theta_rad: Vec3 | None = None  # IK of p_m before the joint limits: each leg's branch

    @property
    def branch_rad(self) -> Vec3:
        """The angles the next least-travel IK starts from: IK of p_m (not the joint-limited
        command, whose nearest branch may be another one)."""
        return self.ik_theta_rad if self.ik_theta_rad is not None else self.theta_rad


@dataclass(frozen=True, slots=True)
class Command:
    """One tick's output: joint goals for the servos and what led to them."""

    theta_goal_rad: Vec3  # what the servos are told (feed-forward included)
    theta_ref_rad: Vec3  # IK of the limited goal (no feed-forward)
    theta_dot_rad_s: Vec3  # joint rates of the limited goal (feed-forward source)
    goal_base_m: Vec3  # requested goal, base frame (before clamp)
    clamped_base_m: Vec3  # after the workspace clamp
    limited_base_m: Vec3  # after the rate/acceleration limit: what IK solved for
    flags: Flags = field(default=Flags.NONE)


def base_from_world(
    goal_ned_m: Sequence[float],
    pose: BodyPose,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
) -> Vec3:
    """A world point (NED) in the arm's base frame for the given body pose."""
    d = (
        goal_ned_m[0] - pose.position_ned_m[0],
        goal_ned_m[1] - pose.position_ned_m[1],
        goal_ned_m[2] - pose.position_ned_m[2],
    )
    d_frd = tf.rotate(tf.conjugate(pose.q_ned_from_frd), d)
    r = (
        d_frd[0] - base_position_frd_m[0],
        d_frd[1] - base_position_frd_m[1],
        d_frd[2] - base_position_frd_m[2],
    )
    return tf.rotate(tf.conjugate(q_frd_from_base), r)


def world_from_base(
    p_base_m: Sequence[float],
    pose: BodyPose,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
) -> Vec3:
    """Inverse of :func:`base_from_world`: a base-frame point in NED."""
    r = tf.rotate(q_frd_from_base, p_base_m)
    b = (
        r[0] + base_position_frd_m[0],
        r[1] + base_position_frd_m[1],
        r[2] + base_position_frd_m[2],
    )
    w = tf.rotate(pose.q_ned_from_frd, b)
    return (
        w[0] + pose.position_ned_m[0],
        w[1] + pose.position_ned_m[1],
        w[2] + pose.position_ned_m[2],
    )


def base_velocity_from_world(
    goal_ned_m: Sequence[float],
    pose: BodyPose,
    base_position_frd_m: Sequence[float],
    q_frd_from_base: Sequence[float],
) -> Vec3 | None:
    """d/dt of the base-frame goal of a fixed world point (m/s, base frame), from the body's
    velocity and rates; None when the pose carries neither.

    With g_frd = R_frdᵀ(E − O) − b:  ġ_frd = −ω × (g_frd + b) − R_frdᵀ v_ned."""
    if pose.velocity_ned_m_s is None and pose.rates_frd_rad_s is None:
        return None
    d = (
        goal_ned_m[0] - pose.position_ned_m[0],
        goal_ned_m[1] - pose.position_ned_m[1],
        goal_ned_m[2] - pose.position_ned_m[2],
    )
    qc = tf.conjugate(pose.q_ned_from_frd)
    d_frd = tf.rotate(qc, d)
    w = pose.rates_frd_rad_s or (0.0, 0.0, 0.0)
    v = tf.rotate(qc, pose.velocity_ned_m_s) if pose.velocity_ned_m_s else (0.0, 0.0, 0.0)
    wx = (
        w[1] * d_frd[2] - w[2] * d_frd[1],
        w[2] * d_frd[0] - w[0] * d_frd[2],
        w[0] * d_frd[1] - w[1] * d_frd[0],
    )
    g_dot = (-wx[0] - v[0], -wx[1] - v[1], -wx[2] - v[2])
    return tf.rotate(tf.conjugate(q_frd_from_base), g_dot)


_FOLLOW_OMEGA_RAD_S = 40.0  # bandwidth of the limited follower (rad/s)
# share of the noise allowance kept while the limiter is engaged (hysteresis): a landing
# off by that much is a noise-sized step, not a jump, and the hand-back is not held off by
# a pose's noise
_ENGAGED_TOLERANCE = 0.2


def _finite(v: Sequence[float]) -> bool:
    return _isfinite(v[0]) and _isfinite(v[1]) and _isfinite(v[2])  # a 3-vector


def limit_motion(
    p_m: Sequence[float],
    v_m_s: Sequence[float],
    target_m: Sequence[float],
    target_v_m_s: Sequence[float] | None,
    dt_s: float,
    max_speed_m_s: float,
    max_accel_m_s2: float,
    target_a_m_s2: Sequence[float] | None = None,
    *,
    tolerance_m: float = 0.0,
    engaged: bool = False,
) -> tuple[Vec3, Vec3, bool]:
    """One step of a speed- and acceleration-limited follower (base frame): a safety
    limiter for jumps (a new goal, a mode change, a pose that comes back), not a filter.

    It lands exactly on the target each tick (no lag, no error added) while the target's
    speed is within the limit (its own velocity when given: a filter's, which noise does not
    make fast; else the step's) and its departure from the last velocity, ‖e − v·dt‖ (e = target −
    p; v the target's own velocity when it is given, else the last step's), is within what
    the acceleration limit allows in one tick, a·dt², plus ``tolerance_m``: the allowance
    for sensor noise, for a pose that arrives at a lower rate than the ticks (a staircase)
    and for ticks of uneven length, whose second difference would otherwise read as tens of
    m/s² and engage the limiter on most ticks of a steady hold. Otherwise (a jump larger
    than the allowance, a target faster than the limits) a critically damped follower with
    the target's velocity fed forward, acceleration and speed clipped and the approach speed
    bounded by the braking law √(2 a d). ``engaged`` (the last tick was limited): the
    allowance is a·dt² plus a fifth of ``tolerance_m``, on the departure and on the landing
    against the target's own velocity (‖e − v_target·dt‖), so that the follower hands back
    to exact landing only within the limits (at most a noise-sized step at the end of a
    limited move), and noise below the allowance does not re-engage it (hysteresis). All
    tests are on positions over the tick, so that a short catch-up tick after a late one
    gets the same noise allowance as a full one. Returns (p, v, limited)."""
    e = [target_m[k] - p_m[k] for k in range(3)]
    # the target's own velocity when it is known and finite (a filter's, smooth), else None
    known = target_v_m_s if target_v_m_s is not None and _finite(target_v_m_s) else None
    tv = known if known is not None else _ZERO3
    # exact-landing velocity
    v_exact = [e[k] / dt_s for k in range(3)]
    # The tests are on positions (m) over the tick, so that the noise allowance is the same
    # on a 0.8 ms catch-up tick after a late one as on a full tick (as a velocity, a noise
    # step of 1 mm over 0.8 ms reads 1.25 m/s). Departure from the last velocity (also the
    # error the follower below starts from, were the velocity kept: p_k = p_{k-1} + v_k dt):
    e_pre = [e[k] - v_m_s[k] * dt_s for k in range(3)]
    tol = max(0.0, tolerance_m) * (_ENGAGED_TOLERANCE if engaged else 1.0)
    allow_m = (max_accel_m_s2 * dt_s * dt_s + tol) * (1.0 + 1e-9)
    ok = math.sqrt(sum(c * c for c in e_pre)) <= allow_m
    # speed: the target's own velocity when known (noise does not read as speed), else the
    # step's; the departure test above bounds the step itself
    vn = math.sqrt(sum(c * c for c in (known if known is not None else v_exact)))
    ok = ok and vn <= max_speed_m_s * (1.0 + 1e-9)
    if ok and engaged:
        # hand back only near the target's own velocity (within one tick's acceleration and
        # the small engaged allowance): the next tick's exact landing then needs no more
        # than the limits either
        ok = math.sqrt(sum((e[k] - tv[k] * dt_s) ** 2 for k in range(3))) <= allow_m
    if ok:
        # the velocity carried to the next tick: the target's own when known, else the step
        vo = known if known is not None else v_exact
        return (
            (float(target_m[0]), float(target_m[1]), float(target_m[2])),
            (float(vo[0]), float(vo[1]), float(vo[2])),
            False,
        )
    # otherwise a critically damped second-order follower toward the target (its velocity
    # fed forward), acceleration and speed clipped; it converges, and once the exact landing
    # is within the limits again it lands exactly (no lag)
    w = _FOLLOW_OMEGA_RAD_S
    ta = target_a_m_s2 if target_a_m_s2 is not None else (0.0, 0.0, 0.0)
    v = [
        v_m_s[k] + (ta[k] + w * w * e_pre[k] + 2.0 * w * (tv[k] - v_m_s[k])) * dt_s
        for k in range(3)
    ]
    en = math.sqrt(sum(c * c for c in e))
    amax = max_accel_m_s2
    if en > 1e-12:
        # approach speed relative to the target bounded by the braking law √(2 a d)
        u = [c / en for c in e]
        rel = sum((v[k] - tv[k]) * u[k] for k in range(3))
        cap = math.sqrt(2.0 * amax * en)
        if rel > cap:
            v = [v[k] - (rel - cap) * u[k] for k in range(3)]
    dv = [v[k] - v_m_s[k] for k in range(3)]
    dvn = math.sqrt(sum(c * c for c in dv))
    if dvn > amax * dt_s:
        v = [v_m_s[k] + dv[k] * amax * dt_s / dvn for k in range(3)]
    vn = math.sqrt(sum(c * c for c in v))
    if vn > max_speed_m_s:
        v = [c * max_speed_m_s / vn for c in v]
    p = [p_m[k] + v[k] * dt_s for k in range(3)]
    return (p[0], p[1], p[2]), (v[0], v[1], v[2]), True


def clamp_joints(theta_rad: Sequence[float], lo: float, hi: float) -> tuple[Vec3, bool]:
    """Each angle into [lo, hi] (rad); True if any was clamped. NaN stays NaN (min/max
    would silently turn it into a limit: a jump), for the caller's finite check."""
    a, b, c = float(theta_rad[0]), float(theta_rad[1]), float(theta_rad[2])
    ca = min(hi, max(lo, a)) if a == a else math.nan
    cb = min(hi, max(lo, b)) if b == b else math.nan
    cc = min(hi, max(lo, c)) if c == c else math.nan
    return (ca, cb, cc), (ca != a or cb != b or cc != c)


def initial_state(s: ControllerSettings, theta_measured_rad: Sequence[float]) -> ControllerState:
    """Start the limiter at the arm's measured position (no jump at start)."""
    th = (float(theta_measured_rad[0]), float(theta_measured_rad[1]), float(theta_measured_rad[2]))
    try:
        p = kin.fk(s.geometry, th)
    except kin.KinematicsError:
        p = s.workspace_centre_m
        th = kin.ik_least_travel(s.geometry, p)
    return ControllerState(p_m=p, v_m_s=(0.0, 0.0, 0.0), theta_rad=th)


def step(
    s: ControllerSettings,
    state: ControllerState,
    goal_base_m: Sequence[float],
    dt_s: float,
    *,
    goal_v_base_m_s: Sequence[float] | None = None,
    gravity_base_m_s2: Sequence[float] = (0.0, 0.0, -9.80665),
) -> tuple[ControllerState, Command]:
    """One control tick in the base frame; returns the new state and the servo command.

    goal_base_m: where the mode wants the plate now (base frame, m); goal_v_base_m_s its rate
    of change if known (feed-forward). dt_s: the tick period. gravity_base_m_s2: gravity in
    the base frame (for the load feed-forward; base z up and level: (0, 0, −g))."""
    flags = 0  # Flags bits as a plain int until the Command (IntFlag operations are slow)
    goal = (float(goal_base_m[0]), float(goal_base_m[1]), float(goal_base_m[2]))
    if not _finite(goal) or not (dt_s > 0.0 and math.isfinite(dt_s)):
        return _stopped(state), _hold(state, goal, Flags.INVALID_INPUT)
    gv = goal_v_base_m_s
    if gv is not None and not _finite(gv):
        gv = None
    # 1. workspace check and clamp
    # the clamp's IK (least travel, within the joint limits) is also p's when p lands on it
    clamped, was_clamped, th_lt = kin.nearest_reachable_ik(
        s.geometry, goal, s.workspace_margin_m, state.branch_rad, start_m=state.target_m
    )
    th_clamped = _within_limits(s, th_lt)
    if th_clamped is None:
        # inside the workspace but beyond a joint limit: back off toward the axis
        clamped = _toward_axis(s, clamped, state.branch_rad)
        flags |= _JOINT_LIMITED
        was_clamped = True
    if was_clamped:
        flags |= _CLAMPED_WORKSPACE
        gv = None
    # 2. speed / acceleration limit
    tv = gv
    tm = state.target_m
    if tv is None and tm is not None:
        tv = ((clamped[0] - tm[0]) / dt_s, (clamped[1] - tm[1]) / dt_s, (clamped[2] - tm[2]) / dt_s)
    ta = None
    tvp = state.target_v_m_s
    if tv is not None and tvp is not None:
        ta = ((tv[0] - tvp[0]) / dt_s, (tv[1] - tvp[1]) / dt_s, (tv[2] - tvp[2]) / dt_s)
    detour = state.detour and not _segment_clear(s, state.p_m, clamped, state.branch_rad)
    if detour:
        # the straight way is blocked: head for the deepest axis point (zero velocity there)
        a = kin.deepest_axis_point(s.geometry)
        p, v, limited = limit_motion(
            state.p_m, state.v_m_s, a, _ZERO3, dt_s, s.max_speed_m_s, s.max_accel_m_s2, None
        )
        flags |= _IK_FAILED
        gv = None
    else:
        if s.motion_limit:
            p, v, limited = limit_motion(
                state.p_m, state.v_m_s, clamped, tv, dt_s, s.max_speed_m_s, s.max_accel_m_s2, ta,
                tolerance_m=s.jump_tolerance_m, engaged=state.target_m is not None
                and state.p_m != state.target_m,
            )  # fmt: skip
        else:  # the thesis's way: the clamped goal straight to IK, no limiter
            p = clamped
            v = tuple((clamped[k] - state.p_m[k]) / dt_s for k in range(3))  # type: ignore[assignment]
            limited = False
    if limited:
        flags |= _RATE_LIMITED
    # landing on the clamped point (not backed off toward the axis): margin and IK known
    lands = th_clamped is not None and p == clamped and s.workspace_margin_m > 0.0
    if not lands and kin.workspace_margin_m(s.geometry, p) < 0.0:
        # the straight-line limited path cut a corner of the workspace: re-clamp
        p, _ = kin.nearest_reachable(s.geometry, p, s.workspace_margin_m)
    # 3. IK, least travel from the last command
    th_ok = th_clamped if lands else _ik_or_none(s, p, state.branch_rad)
    if th_ok is None:
        # the step left the solvable set: slide back onto it toward the axis if that is a
        # small correction that still gets nearer the target, else stop at the last solvable
        # point of this step and detour from there
        q = _toward_axis(s, p, state.branch_rad)
        th_q = _ik_or_none(s, q, state.branch_rad)
        step_m = math.dist(p, state.p_m)
        if (
            th_q is not None
            and math.dist(q, p) <= max(2.0 * step_m, 1e-3)
            and math.dist(q, clamped) < math.dist(state.p_m, clamped)
        ):
            p, th_ok = q, th_q
        else:
            p, th_ok = _last_solvable(s, state, p)
            flags |= _IK_FAILED
            detour = True
        v = tuple((p[k] - state.p_m[k]) / dt_s for k in range(3))  # type: ignore[assignment]
        gv = None
    th = th_ik = th_ok
    # 4. joint limits
    th, jl = clamp_joints(th, s.joint_min_rad, s.joint_max_rad)
    if jl:
        flags |= _JOINT_LIMITED
    # 5. feed-forward: θ_goal = θ + τ θ̇ (first-order servo lag inverse)
    v_ff = v if gv is None or limited else gv
    legs = LegVectors(s.geometry, p, th)  # for the joint rates and the load of this pose
    try:
        th_dot = kin.joint_rates_of(legs, v_ff)
    except kin.KinematicsError:
        th_dot = (0.0, 0.0, 0.0)
    if not _finite(th_dot):
        th_dot = (0.0, 0.0, 0.0)
    prev = state.theta_dot_rad_s
    alpha = dt_s / (dt_s + s.accel_filter_s) if s.accel_filter_s > 0 else 1.0
    a0, a1, a2 = state.theta_ddot_rad_s2  # low-passed (θ̇ − θ̇_prev) / dt
    th_ddot = (
        a0 + alpha * ((th_dot[0] - prev[0]) / dt_s - a0),
        a1 + alpha * ((th_dot[1] - prev[1]) / dt_s - a1),
        a2 + alpha * ((th_dot[2] - prev[2]) / dt_s - a2),
    )
    if not _finite(th_ddot):
        th_ddot = (0.0, 0.0, 0.0)
    if s.feedforward:
        tau1, tau2 = s.servo_lag_s, s.servo_accel_ff_s2
        extra = [tau1 * th_dot[k] + tau2 * th_ddot[k] for k in range(3)]
        if s.servo_stiffness_nm_rad > 0.0:
            load = _load_torques(s, legs, th_dot, th_ddot, gravity_base_m_s2)
            for k in range(3):
                fr = s.friction_nm * math.tanh(th_dot[k] / 0.05)
                extra[k] += (load[k] + fr) / s.servo_stiffness_nm_rad
        th_goal, _ = clamp_joints(
            [th[k] + extra[k] for k in range(3)], s.joint_min_rad, s.joint_max_rad
        )
    else:
        th_goal = th
    if not (_finite(th_goal) and _finite(p) and _finite(v)):
        return _stopped(state), _hold(state, goal, Flags(flags) | Flags.INVALID_INPUT)
    new_state = ControllerState(
        p_m=p,
        v_m_s=v,
        theta_rad=th,
        theta_dot_rad_s=th_dot,
        theta_ddot_rad_s2=th_ddot,
        target_m=clamped,
        target_v_m_s=tv,  # type: ignore[arg-type]
        detour=detour,
        ik_theta_rad=th_ik,
    )
    return new_state, Command(
        theta_goal_rad=th_goal,
        theta_ref_rad=th,
        theta_dot_rad_s=th_dot,
        goal_base_m=goal,
        clamped_base_m=clamped,
        limited_base_m=p,
        flags=_flags_of(flags),
    )


def _load_torques(
    s: ControllerSettings,
    legs: LegVectors,
    th_dot: Sequence[float],
    th_ddot: Sequence[float],
    g: Sequence[float],
) -> Sequence[float]:
    """The arm's inverse dynamics (kinematics.dynamics, thesis eq. 3.125): the torque each
    servo must give; zeros if unavailable or singular."""
    try:
        masses = s.masses if s.masses is not None else kd.THESIS_MASSES
        a, b, c = kd.joint_torques_of(s.geometry, masses, legs, th_dot, th_ddot, g).tolist()  # type: ignore[arg-type]
    except Exception:  # noqa: BLE001 - singular pose, missing module: no load term
        return (0.0, 0.0, 0.0)
    return (a, b, c) if _isfinite(a) and _isfinite(b) and _isfinite(c) else (0.0, 0.0, 0.0)


def servo_stiffness_nm_rad(p_gain: float, stall_torque_nm: float) -> float:
    """K of an XM430 position loop: PWM = (P/128)·e[pulse], 885 PWM = stall torque,
    4096 pulses per turn (e-manual, Position P Gain)."""
    return (p_gain / 128.0) * (stall_torque_nm / 885.0) * (4096.0 / (2.0 * math.pi))


_ZERO3: Vec3 = (0.0, 0.0, 0.0)
_isfinite = math.isfinite
_CLAMPED_WORKSPACE = int(Flags.CLAMPED_WORKSPACE)  # Flags bits as ints: | on them is C
_RATE_LIMITED = int(Flags.RATE_LIMITED)
_JOINT_LIMITED = int(Flags.JOINT_LIMITED)
_IK_FAILED = int(Flags.IK_FAILED)
_FLAGS: dict[int, Flags] = {}  # Flags of each combination of bits seen (a Flags(int) is slow)


def _flags_of(bits: int) -> Flags:
    f = _FLAGS.get(bits)
    if f is None:
        f = _FLAGS[bits] = Flags(bits)
    return f


def _stopped(state: ControllerState) -> ControllerState:
    """The state after a tick that kept the last command: the plate is not moving."""
    return ControllerState(
        p_m=state.p_m,
        v_m_s=_ZERO3,
        theta_rad=state.theta_rad,
        target_m=state.target_m,
        detour=state.detour,
        ik_theta_rad=state.ik_theta_rad,
    )


def _ik_or_none(s: ControllerSettings, p: Sequence[float], theta: Sequence[float]) -> Vec3 | None:
    """Least-travel IK of p if it exists with every joint within its limits, else None."""
    try:
        th = kin.ik_least_travel(s.geometry, p, theta)
    except kin.KinematicsError:
        return None
    return _within_limits(s, th)


def _within_limits(s: ControllerSettings, th: Vec3 | None) -> Vec3 | None:
    """``th`` if every joint is within its limits, else None."""
    if th is None:
        return None
    lo, hi = s.joint_min_rad - 1e-9, s.joint_max_rad + 1e-9
    return th if all(lo <= t <= hi for t in th) else None


def _toward_axis(s: ControllerSettings, p: Sequence[float], theta: Sequence[float]) -> Vec3:
    """The point of the segment (deepest axis point → p) nearest p that IK solves within
    the joint limits (bisection; the axis point itself if none is found)."""
    a = kin.deepest_axis_point(s.geometry)
    lo, hi = 0.0, 1.0
    th = _ik_or_none(s, a, theta)
    if th is None:
        return (float(p[0]), float(p[1]), float(p[2]))  # limits exclude the axis: nothing safer
    for _ in range(14):  # 2⁻¹⁴ of the segment: < 0.03 mm
        mid = 0.5 * (lo + hi)
        q = (a[0] + mid * (p[0] - a[0]), a[1] + mid * (p[1] - a[1]), a[2] + mid * (p[2] - a[2]))
        nxt = _ik_or_none(s, q, th)
        if nxt is not None:
            lo, th = mid, nxt
        else:
            hi = mid
    return (a[0] + lo * (p[0] - a[0]), a[1] + lo * (p[1] - a[1]), a[2] + lo * (p[2] - a[2]))


def _segment_clear(
    s: ControllerSettings, a: Sequence[float], b: Sequence[float], theta: Sequence[float]
) -> bool:
    """True when IK (least travel, chained) solves every sample of the segment a → b
    (about every 1 cm, at most 24 samples; b included)."""
    n = max(1, min(24, math.ceil(math.dist(a, b) / 0.01)))
    th: Sequence[float] = theta
    for k in range(1, n + 1):
        t = k / n
        q = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2]))
        nxt = _ik_or_none(s, q, th)
        if nxt is None:
            return False
        th = nxt
    return True


def _last_solvable(s: ControllerSettings, state: ControllerState, p: Vec3) -> tuple[Vec3, Vec3]:
    """The point nearest p on the step state.p_m → p that IK solves, and its angles.

    state.p_m was solved last tick, so this never jumps. If it is not solvable (a state from
    elsewhere), back off from p toward the deepest axis point, which always is."""
    start, th0 = state.p_m, _ik_or_none(s, state.p_m, state.branch_rad)
    if th0 is None:
        start = kin.deepest_axis_point(s.geometry)
        th0 = _ik_or_none(s, start, state.branch_rad) or kin.ik_least_travel(s.geometry, start)
    lo, hi, th_lo = 0.0, 1.0, th0
    for _ in range(14):  # 2⁻¹⁴ of the segment: < 0.03 mm
        mid = 0.5 * (lo + hi)
        q = tuple(start[k] + mid * (p[k] - start[k]) for k in range(3))
        th = _ik_or_none(s, q, th_lo)
        if th is not None:
            lo, th_lo = mid, th
        else:
            hi = mid
    q = tuple(start[k] + lo * (p[k] - start[k]) for k in range(3))
    return (q[0], q[1], q[2]), th_lo


def _hold(state: ControllerState, goal: Vec3, flags: Flags) -> Command:
    return Command(
        theta_goal_rad=state.theta_rad,
        theta_ref_rad=state.theta_rad,
        theta_dot_rad_s=(0.0, 0.0, 0.0),
        goal_base_m=goal,
        clamped_base_m=state.p_m,
        limited_base_m=state.p_m,
        flags=flags,
    )
