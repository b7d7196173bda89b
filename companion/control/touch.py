"""Touch: press the plate against a surface at a set force, then let go.

The operator names a direction (world NED or the arm's base frame, a unit vector into the
surface), a set force (N) and a time (s), with the arm holding a world point (HOLD_WORLD).
The session moves that world goal each tick (the hold-world compensation stays on):

1. TARE (``tare_s``): the force estimate's offset while nothing touches, averaged;
2. APPROACH: the goal advances along the direction at ``approach_speed_m_s``; contact is
   the estimated pressing force above ``contact_force_n``; none within ``max_approach_m``:
   stop, report, retract;
3. PRESS: an admittance law on top of the servos' position mode, the goal's depth along the
   direction s ← s + k·(F_set − F)·dt (rate-limited), for ``seconds``;
4. RETRACT: the goal back to the point held before the touch (the mode machine's blend).

The force: the servos' Present Current times their torque constant, minus the torques the
arm's own dynamics needs (``kinematics.dynamics``: gravity in the base frame, the legs'
velocities) and the gearboxes' Coulomb friction while a joint moves, mapped to the plate
through the Jacobian (``kinematics.statics``), minus the tare; low-passed at
``force_filter_hz``. F is the surface's push on the plate; the pressing force is −F·d.

Let go at once (retract, never limp, never frozen): the force (its magnitude, the
surface's friction included) above ``max_force_n``, the goal
deeper than ``max_penetration_m`` behind the contact point, the drone more than
``drift_limit_m`` from where the touch began, the drone moving away from the surface faster
than ``max_away_speed_m_s`` while pressing (blown or pushed away: the arm would run after the
wall at its speed), the goal out of the arm's reach (for
``out_of_reach_s``), contact lost
while pressing, the pose stale (its newest sample older than ``pose_stale_s``: a base-frame
retract along the direction, HOLD_BODY), the autopilot link lost (the mode machine stows), a
servo alarm (FAULT holding: the hold point backed off along the direction), any other mode
change (the mode machine's reaction stands).

No I/O, no clock: the loop passes the tick's inputs and its time.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum

from companion.control.arm_api import ArmMode, CommandResult, MavResult, accepted, denied
from companion.control.controller import BodyPose, world_from_base
from companion.control.modes import ModeMachine
from kinematics import dynamics as kd
from kinematics import transforms as tf
from kinematics.geometry import Geometry
from kinematics.statics import plate_force_from_joint_torques
from kinematics.transforms import Quat, Vec3

__all__ = [
    "CONTACT_FORCE_N",
    "DATASHEET_STALL_CURRENT_A",
    "TouchPhase",
    "TouchSettings",
    "TouchInputs",
    "TouchSession",
]

# XM430-W210 at 12 V: 3.0 N·m stall at 2.3 A; the torque per ampere of that point (N·m/A)
DATASHEET_STALL_CURRENT_A = 2.3
DATASHEET_KT_NM_A = 3.0 / DATASHEET_STALL_CURRENT_A
CONTACT_FORCE_N = 0.6  # contact: the estimate above this on a pose less exact than mocap's


class TouchPhase(IntEnum):
    IDLE = 0
    TARE = 1
    APPROACH = 2
    PRESS = 3


@dataclass(frozen=True, slots=True)
class TouchSettings:
    """Limits and gains of a touch (SI units; forces at the plate, N)."""

    max_force_n: float = 5.0
    # 3 cm/s: the first touch bounces, the estimate passes contact_force_n 10–50 ms after
    # it; the goal's lead at contact adds ~0.5 N to the first peak
    approach_speed_m_s: float = 0.03
    max_approach_m: float = 0.08
    max_penetration_m: float = 0.02
    # above the estimate's largest excursion untouched in moderate wind: with the mocap pose
    # 0.19–0.37 N over the lockstep bench's five seeds on the nominal servos, up to 0.46 N for
    # less than contact_dwell_s over 20 seeds of drawn servos (their friction unknown to the
    # config: the margin is the dwell's); the autopilot's estimate moves the model's gravity
    # and accelerations more (0.45 N once read 0.52 N 2 cm before the wall): CONTACT_FORCE_N
    # for every pose source but mocap
    contact_force_n: float = 0.45
    drift_limit_m: float = 0.15
    # pressing, the drone moving away from the surface faster than this (its estimated
    # velocity along −direction): let go at once. The arm reaches out after the wall at the
    # drone's speed until the goal leaves its workspace: pushed away by 8 N, 280–330 ms after
    # the push began; this sees it 82–94 ms after. Presses in moderate wind moved away at
    # ≤ 0.067 m/s (seeds 1–20)
    max_away_speed_m_s: float = 0.12
    tare_s: float = 0.3
    admittance_m_n_s: float = 0.008
    admittance_p_m_n: float = 0.001  # the depth's proportional part, m per N of force error
    max_p_offset_m: float = 0.005
    max_goal_speed_m_s: float = 0.01
    retract_m: float = 0.03
    # pose stale: the drone, pushed back while pressing, lurches toward the surface when let go
    retract_body_m: float = 0.08
    force_filter_hz: float = 12.0
    contact_dwell_s: float = 0.01  # the force above contact_force_n this long: contact
    # pressing, the force below contact_lost_n this long: contact lost (the drone blown away);
    # not in the press's first contact_settle_s (a first touch bounces: the hold's error on
    # the autopilot's estimate is millimetres, a wall of ~3000 N/m turns that into newtons)
    contact_lost_n: float = 0.3
    contact_lost_s: float = 0.2
    contact_settle_s: float = 0.5
    out_of_reach_s: float = 0.05  # the goal clamped to the workspace this long: out of reach
    # the newest pose sample older than this: stale for the touch (the loop's own limit,
    # ``safety.pose_stale_s``, is 0.2 s: the estimator rides its IMU that long; a press lets
    # go sooner). 6 samples of a 100 Hz mocap, 3 of a 50 Hz LOCAL_POSITION_NED
    pose_stale_s: float = 0.06
    kt_nm_a: Vec3 = (DATASHEET_KT_NM_A, DATASHEET_KT_NM_A, DATASHEET_KT_NM_A)
    # the gearbox's Coulomb friction (N·m per servo): the current holds it whenever a joint
    # moves (approaching, or compensating the drone's motion), and it reads as a push on the
    # plate; taken out as friction·tanh(ω/friction_speed_rad_s) (~0 when standing: the static
    # friction band is left in the estimate)
    friction_nm: Vec3 = (0.0, 0.0, 0.0)
    friction_speed_rad_s: float = 0.03


@dataclass(frozen=True, slots=True)
class TouchInputs:
    """One tick: the loop's time, pose and the last servo read (thesis θ, θ̇, current)."""

    now_s: float
    pose: BodyPose | None
    pose_fresh: bool
    link_ok: bool
    theta_rad: Vec3 | None
    omega_rad_s: Vec3 | None
    current_a: Vec3 | None
    fk_base_m: Vec3 | None
    gravity_base_m_s2: Vec3
    q_frd_from_base: Quat
    base_position_frd_m: Vec3 = (0.0, 0.0, 0.0)
    pose_age_s: float = 0.0  # now − the arrival of the pose source's newest sample (s)
    out_of_reach: bool = False  # the last tick's goal was clamped to the workspace


def _unit(v: Vec3) -> Vec3 | None:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not (math.isfinite(n) and n > 1e-6):
        return None
    return (v[0] / n, v[1] / n, v[2] / n)


class TouchSession:
    """The touch of the module docstring, acting on the loop's mode machine."""

    def __init__(
        self, modes: ModeMachine, geometry: Geometry, settings: TouchSettings | None = None,
        masses: kd.Masses | None = None,
    ) -> None:  # fmt: skip
        self.modes = modes
        self.geometry = geometry
        self.settings = settings or TouchSettings()
        self.masses = masses or kd.THESIS_MASSES
        self.phase = TouchPhase.IDLE
        self.force_world_n: Vec3 = (0.0, 0.0, 0.0)  # filtered estimate, NED
        self.press_force_n = 0.0  # −F·d
        self.set_force_n = 0.0
        self._dir: Vec3 = (0.0, 0.0, 1.0)
        self._start_goal: Vec3 = (0.0, 0.0, 0.0)
        self._start_pos: Vec3 = (0.0, 0.0, 0.0)
        self._seconds = 0.0
        self._t0 = 0.0
        self._t_last: float | None = None
        self._s = 0.0  # goal depth along the direction from the start point (m)
        self._s_contact = 0.0
        self._depth = 0.0  # the press's commanded depth: the integral plus the proportional part
        self._t_contact = 0.0
        self._bias: list[float] = [0.0, 0.0, 0.0]
        self._n_tare = 0
        self._f_lp: Vec3 | None = None
        self._d_base: Vec3 = (0.0, 0.0, -1.0)
        self._above_since: float | None = None
        self._below_since: float | None = None
        self._reach_lost_since: float | None = None
        self.last_result = ""

    @property
    def active(self) -> bool:
        return self.phase != TouchPhase.IDLE

    def set_max_force_n(self, v: float) -> None:
        self.settings = dataclasses.replace(self.settings, max_force_n=v)

    # ------------------------------------------------------------ commands

    def start(
        self, direction_ned: Vec3, force_n: float, seconds: float, pose: BodyPose | None,
        pose_fresh: bool, now_s: float,
    ) -> CommandResult:  # fmt: skip
        s = self.settings
        d = _unit(direction_ned)
        if d is None:
            return denied("touch direction must be a non-zero finite vector")
        if not (math.isfinite(force_n) and 0.0 < force_n <= s.max_force_n):
            return denied(f"touch force must be in (0, {s.max_force_n:g}] N, got {force_n:g}")
        if not (math.isfinite(seconds) and 0.0 < seconds <= 600.0):
            return denied(f"touch time must be in (0, 600] s, got {seconds:g}")
        if self.active:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "a touch is under way")
        m = self.modes
        if m.mode != ArmMode.HOLD_WORLD or m.goal_world_ned_m is None:
            return denied("touch starts from HOLD_WORLD: hold a world point first")
        if pose is None or not pose_fresh or m.holding_stale:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        self._dir = d
        self.set_force_n = float(force_n)
        self._seconds = float(seconds)
        self._start_goal = m.goal_world_ned_m
        self._start_pos = pose.position_ned_m
        self._s = 0.0
        self._bias = [0.0, 0.0, 0.0]
        self._n_tare = 0
        self._f_lp = None
        self._t0 = now_s
        self._t_last = None
        self._above_since = None
        self._below_since = None
        self._reach_lost_since = None
        self.phase = TouchPhase.TARE
        return accepted(f"touch: {force_n:g} N for {seconds:g} s along ({d[0]:.2f}, "
                        f"{d[1]:.2f}, {d[2]:.2f}) NED")  # fmt: skip

    def stop(self) -> CommandResult:
        if not self.active:
            return accepted()
        self._release("touch stopped by command", at_once=False)
        return accepted("touch stopped: retracting")

    # ------------------------------------------------------------ tick

    def update(self, inp: TouchInputs) -> list[str]:
        """One tick; the events to report (STATUSTEXT and log)."""
        if not self.active:
            return []
        ev: list[str] = []
        s = self.settings
        m = self.modes
        dt = 0.0 if self._t_last is None else max(0.0, min(0.05, inp.now_s - self._t_last))
        self._t_last = inp.now_s
        if m.mode == ArmMode.FAULT:  # a servo alarm: the healthy servos back off, held there
            p = m.last_target_m()
            if p is not None:
                d, r = self._d_base, s.retract_m
                m.fault_hold_at((p[0] - d[0] * r, p[1] - d[1] * r, p[2] - d[2] * r))
            self._end(ev, f"touch let go: {m.fault_text or 'servo fault'}, backing off")
            return ev
        if m.mode != ArmMode.HOLD_WORLD:
            self._end(ev, f"touch ended: the arm left HOLD_WORLD ({m.mode.name})")
            return ev
        if not inp.link_ok:
            self._end(ev, "touch ended: autopilot link lost")  # the machine stows
            return ev
        pose = inp.pose
        if (pose is None or not inp.pose_fresh or m.holding_stale
                or inp.pose_age_s > s.pose_stale_s):  # fmt: skip
            self._retract_body(ev, "touch let go: pose stale, retracting in the base frame")
            return ev
        q_ned_from_base = tf.multiply(pose.q_ned_from_frd, inp.q_frd_from_base)
        self._d_base = tf.rotate(tf.conjugate(q_ned_from_base), self._dir)
        f_base = self._raw_force_base(inp)
        if f_base is None:
            self._release("touch let go: no servo current reading", ev)
            return ev
        if self.phase == TouchPhase.TARE:
            n = self._n_tare = self._n_tare + 1
            for i in range(3):
                self._bias[i] += (f_base[i] - self._bias[i]) / n
            if inp.now_s - self._t0 >= s.tare_s:
                self.phase = TouchPhase.APPROACH
                ev.append(f"touch: approaching (tare {self._norm(self._bias):.2f} N)")
            return ev
        fb = (f_base[0] - self._bias[0], f_base[1] - self._bias[1], f_base[2] - self._bias[2])
        fw = tf.rotate(q_ned_from_base, fb)
        a = 1.0 - math.exp(-2.0 * math.pi * s.force_filter_hz * dt) if dt > 0 else 1.0
        lp = self._f_lp or fw
        lp = (lp[0] + a * (fw[0] - lp[0]), lp[1] + a * (fw[1] - lp[1]), lp[2] + a * (fw[2] - lp[2]))
        self._f_lp = lp
        self.force_world_n = lp
        d = self._dir
        self.press_force_n = f = -(lp[0] * d[0] + lp[1] * d[1] + lp[2] * d[2])
        drift = math.dist(pose.position_ned_m, self._start_pos)
        # the whole push, not its part along the direction: a plate held sideways on a sticky
        # surface (a pose off by millimetres) adds friction up to μ·F_n, and its moment on the
        # vehicle (yaw most: the least authority) is what the limit bounds
        f_all = self._norm(lp)
        if f_all > s.max_force_n:
            self._release(f"touch let go: force {f_all:.2f} N above the limit "
                          f"{s.max_force_n:g} N (pressing {f:.2f} N)", ev)  # fmt: skip
            return ev
        v = pose.velocity_ned_m_s
        away = -(v[0] * d[0] + v[1] * d[1] + v[2] * d[2]) if v is not None else 0.0
        if self.phase == TouchPhase.PRESS and away > s.max_away_speed_m_s:
            self._release(f"touch let go: the drone moves away from the surface at "
                          f"{away:.2f} m/s (limit {s.max_away_speed_m_s:g} m/s)", ev)  # fmt: skip
            return ev
        if drift > s.drift_limit_m:
            self._release(f"touch let go: the drone drifted {drift:.3f} m "
                          f"(limit {s.drift_limit_m:g} m)", ev)  # fmt: skip
            return ev
        if not inp.out_of_reach or self.phase == TouchPhase.TARE:
            self._reach_lost_since = None
        elif self._reach_lost_since is None:
            self._reach_lost_since = inp.now_s
        if self._reach_lost_since is not None and (
            inp.now_s - self._reach_lost_since >= s.out_of_reach_s
        ):
            self._release("touch let go: the goal is out of the arm's reach", ev)
            return ev
        if self.phase == TouchPhase.APPROACH:
            if f < s.contact_force_n:
                self._above_since = None
            elif self._above_since is None:
                self._above_since = inp.now_s
            if self._above_since is not None and inp.now_s - self._above_since >= s.contact_dwell_s:
                self.phase = TouchPhase.PRESS
                # the goal leads the plate by the servos' lag: press on from where it is
                self._s = min(self._s, self._plate_depth_m(inp) or self._s)
                self._s_contact = self._depth = self._s
                self._t_contact = inp.now_s
                ev.append(f"touch: contact after {self._s:.3f} m, pressing {self.set_force_n:g} N")
            else:
                self._s += s.approach_speed_m_s * dt
                if self._s > s.max_approach_m:
                    why = f"touch: no contact within {s.max_approach_m:g} m: retracting"
                    self._release(why, ev, at_once=False)
                    return ev
        else:
            if f >= s.contact_lost_n or inp.now_s - self._t_contact < s.contact_settle_s:
                self._below_since = None
            elif self._below_since is None:
                self._below_since = inp.now_s
            if self._below_since is not None and inp.now_s - self._below_since >= s.contact_lost_s:
                self._release(f"touch let go: contact lost ({f:.2f} N)", ev)
                return ev
            if inp.now_s - self._t_contact >= self._seconds:
                why = f"touch done: {self._seconds:g} s at {self.set_force_n:g} N"
                self._release(why, ev, at_once=False)
                return ev
            step = s.admittance_m_n_s * (self.set_force_n - f) * dt
            lim = s.max_goal_speed_m_s * dt
            self._s += max(-lim, min(lim, step))
            p = s.admittance_p_m_n * (self.set_force_n - f)
            depth = self._s + max(-s.max_p_offset_m, min(s.max_p_offset_m, p))
            # deeper no faster than max_goal_speed_m_s (gently), backing off at once
            depth = min(depth, self._depth + lim)
            if depth - self._s_contact > s.max_penetration_m:
                self._release(f"touch let go: {s.max_penetration_m:g} m behind the contact "
                              "point without the set force", ev)  # fmt: skip
                return ev
            self._depth = depth
        g, k = self._start_goal, self._depth if self.phase == TouchPhase.PRESS else self._s
        m.refine_goal_world((g[0] + d[0] * k, g[1] + d[1] * k, g[2] + d[2] * k))
        return ev

    # ------------------------------------------------------------ internals

    @staticmethod
    def _norm(v: list[float] | Vec3) -> float:
        return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    def _plate_depth_m(self, inp: TouchInputs) -> float | None:
        """How far along the direction the measured plate stands from the start point (m)."""
        if inp.pose is None or inp.fk_base_m is None:
            return None
        p = world_from_base(inp.fk_base_m, inp.pose, inp.base_position_frd_m, inp.q_frd_from_base)
        g, d = self._start_goal, self._dir
        return (p[0] - g[0]) * d[0] + (p[1] - g[1]) * d[1] + (p[2] - g[2]) * d[2]

    def _raw_force_base(self, inp: TouchInputs) -> Vec3 | None:
        """The push on the plate (N, base frame) the currents hold beyond the arm's own
        dynamics, before the tare and the filter; None without a reading."""
        th, w, cur, p = inp.theta_rad, inp.omega_rad_s, inp.current_a, inp.fk_base_m
        if th is None or cur is None or p is None:
            return None
        if not all(math.isfinite(c) for c in cur):
            return None
        st = self.settings
        kt, fr, w0 = st.kt_nm_a, st.friction_nm, st.friction_speed_rad_s
        w = w or (0.0, 0.0, 0.0)
        tau = [kt[i] * cur[i] - fr[i] * math.tanh(w[i] / w0) for i in range(3)]
        g = inp.gravity_base_m_s2
        try:
            model = kd.joint_torques_at_pose(
                self.geometry, self.masses, p, th, w, (0.0, 0.0, 0.0), g
            )
            f = plate_force_from_joint_torques(
                self.geometry, p, th, [tau[i] - float(model[i]) for i in range(3)]
            )
        except (ValueError, ArithmeticError):
            return None
        return f if all(math.isfinite(c) for c in f) else None

    def _release(self, why: str, ev: list[str] | None = None, *, at_once: bool = True) -> None:
        """Let go in HOLD_WORLD. ``at_once`` (a fault): the goal jumps ``retract_m`` back
        along the direction (no blend: only the controller's speed and acceleration limits
        between the plate and the surface leaving it) and holds there; else (done, stopped,
        nothing touched) a blend back to the point held before the touch."""
        if at_once:
            g, d = self._start_goal, self._dir
            k = max(0.0, self._depth_now() - self.settings.retract_m)
            self.modes.refine_goal_world((g[0] + d[0] * k, g[1] + d[1] * k, g[2] + d[2] * k))
        else:
            self.modes.set_goal_world(self._start_goal)
        self._end(ev, why)

    def _depth_now(self) -> float:
        return self._depth if self.phase == TouchPhase.PRESS else self._s

    def _retract_body(self, ev: list[str], why: str) -> None:
        """Pose stale: ``retract_body_m`` back along the direction in the base frame, held there
        (HOLD_BODY, at once: the compensation cannot be trusted any more)."""
        p = self.modes.last_target_m()
        if p is not None:
            d, r = self._d_base, self.settings.retract_body_m
            self.modes.hold_body_now((p[0] - d[0] * r, p[1] - d[1] * r, p[2] - d[2] * r))
        self._end(ev, why)

    def _end(self, ev: list[str] | None, why: str) -> None:
        self.phase = TouchPhase.IDLE
        self.press_force_n = 0.0
        self.last_result = why
        if ev is not None:
            ev.append(why)
