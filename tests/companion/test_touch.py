"""The touch session on synthetic servo readings: the force it reads from currents, its
phases, its refusals and every way it lets go."""

from __future__ import annotations

import math

import pytest

from companion.control.arm_api import ArmMode, MavResult
from companion.control.controller import BodyPose, world_from_base
from companion.control.modes import ModeMachine, ModeSettings
from companion.control.touch import TouchInputs, TouchPhase, TouchSession, TouchSettings
from kinematics import dynamics as kd
from kinematics import transforms as tf
from kinematics.geometry import THESIS_GEOMETRY as G
from kinematics.ik import ik
from kinematics.statics import joint_torques_of_plate_force
from kinematics.transforms import Vec3

Q_FB = (0.0, 1.0, 0.0, 0.0)  # base z up, FRD z down
MOUNT = (0.0, 0.0, 0.12)
G_BASE = tf.rotate(tf.conjugate(Q_FB), (0.0, 0.0, 9.80665))
KT = 1.3


class Rig:
    """A level drone at the origin holding the plate at ``p_base``; the servo currents are
    what an external force on the plate (NED) needs on top of the arm's own weight."""

    def __init__(self, settings: TouchSettings | None = None) -> None:
        self.modes = ModeMachine(ModeSettings(), start_mode=ArmMode.DISABLED)
        self.touch = TouchSession(self.modes, G, settings or TouchSettings(kt_nm_a=(KT,) * 3))
        self.p_base = (0.0, 0.0, -0.25)
        self.t = 0.0
        self.pose = BodyPose(0.0, (0.0, 0.0, -3.0), (1.0, 0.0, 0.0, 0.0))
        self.force_ned = (0.0, 0.0, 0.0)
        self.fresh = True
        self.link_ok = True
        self.pose_age_s = 0.0
        self.out_of_reach = False
        self.alarm = False
        self.velocity: tuple[float, float, float] | None = None  # the pose's, NED (m/s)
        self.omega = (0.0, 0.0, 0.0)  # joint rates (rad/s), the friction's sign
        self.friction_nm = 0.0  # the gearboxes' Coulomb friction the currents hold
        goal = world_from_base(self.p_base, self.pose, MOUNT, Q_FB)
        self.modes.set_goal_world(goal)
        assert self.modes.request_mode(ArmMode.HOLD_WORLD).ok
        self.modes.update(_mode_inputs(0.0))
        self.start_goal = goal

    def inputs(self) -> TouchInputs:
        th = ik(G, self.p_base)
        w = self.omega
        model = kd.joint_torques_at_pose(G, kd.THESIS_MASSES, self.p_base, th, w, (0,) * 3,
                                         G_BASE)  # fmt: skip
        f_base = tf.rotate(tf.conjugate(Q_FB), self.force_ned)  # level drone: NED = FRD
        ext = joint_torques_of_plate_force(G, self.p_base, th, f_base)
        fr = [math.copysign(self.friction_nm, x) if x else 0.0 for x in w]
        cur = tuple((float(model[i]) + ext[i] + fr[i]) / KT for i in range(3))
        return TouchInputs(self.t, self.pose, self.fresh, self.link_ok, th, w, cur,
                           self.p_base, G_BASE, Q_FB, MOUNT, self.pose_age_s,
                           self.out_of_reach)  # type: ignore[arg-type]  # fmt: skip

    def run(self, seconds: float, dt: float = 0.005) -> list[str]:
        ev: list[str] = []
        for _ in range(round(seconds / dt)):
            self.t += dt
            self.pose = BodyPose(self.t, self.pose.position_ned_m, self.pose.q_ned_from_frd,
                                 self.velocity)  # fmt: skip
            ev += self.touch.update(self.inputs())
            self.modes.update(_mode_inputs(self.t, self.fresh, self.link_ok, self.alarm))
        return ev


def _mode_inputs(t: float, fresh: bool = True, link_ok: bool = True, alarm: bool = False):  # type: ignore[no-untyped-def]
    from companion.control.modes import ModeInputs
    from companion.control.trajectories import Sample

    return ModeInputs(t, Sample((0.0, 0.0, -0.25), (0.0,) * 3, (0.0,) * 3), (0.0, 0.0, -0.25),
                      pose_fresh=fresh, link_ok=link_ok, servo_alarm=alarm)  # fmt: skip


def _start(rig: Rig, force: float = 2.0, seconds: float = 1.0) -> None:
    r = rig.touch.start((1.0, 0.0, 0.0), force, seconds, rig.pose, True, rig.t)
    assert r.ok, r.reason


def _pressing() -> Rig:
    """A rig pressing (1.5 N) along north, its touch 30 s long."""
    rig = Rig()
    _start(rig, seconds=30.0)
    rig.run(0.4)
    rig.force_ned = (-1.5, 0.0, 0.0)
    rig.run(0.1)
    assert rig.touch.phase == TouchPhase.PRESS
    return rig


def test_refusals_say_why() -> None:
    rig = Rig()
    go = rig.touch.start
    assert "non-zero" in go((0.0, 0.0, 0.0), 2.0, 1.0, rig.pose, True, 0.0).reason
    assert "(0, 5] N" in go((1.0, 0.0, 0.0), 6.0, 1.0, rig.pose, True, 0.0).reason
    assert "(0, 600] s" in go((1.0, 0.0, 0.0), 2.0, 0.0, rig.pose, True, 0.0).reason
    r = go((1.0, 0.0, 0.0), 2.0, 1.0, rig.pose, False, 0.0)
    assert r.result == MavResult.TEMPORARILY_REJECTED and "stale" in r.reason
    rig.modes.request_mode(ArmMode.HOLD_BODY)
    assert "HOLD_WORLD" in go((1.0, 0.0, 0.0), 2.0, 1.0, rig.pose, True, 0.0).reason
    assert not rig.touch.active


def test_reads_the_pushing_force_through_the_jacobian() -> None:
    rig = Rig()
    _start(rig)
    rig.run(0.35)  # tare with nothing touching
    assert rig.touch.phase == TouchPhase.APPROACH
    rig.force_ned = (-0.4, 0.1, 0.0)  # below the contact threshold: still approaching
    rig.run(0.3)
    assert rig.touch.phase == TouchPhase.APPROACH
    assert rig.touch.press_force_n == pytest.approx(0.4, abs=1e-3)
    f = rig.touch.force_world_n
    assert f == pytest.approx((-0.4, 0.1, 0.0), abs=1e-3)


@pytest.mark.parametrize("compensated", [True, False])
def test_the_gearboxes_friction_while_the_joints_move_is_not_read_as_a_push(
    compensated: bool,
) -> None:
    fr = 0.02
    rig = Rig(TouchSettings(kt_nm_a=(KT,) * 3, friction_nm=(fr if compensated else 0.0,) * 3))
    rig.friction_nm = fr
    _start(rig)
    rig.run(0.35)  # tare standing still
    rig.omega = (0.3, -0.2, 0.25)  # compensating the drone's motion, nothing touching
    rig.run(0.3)
    assert rig.touch.phase == TouchPhase.APPROACH
    f = math.sqrt(sum(x * x for x in rig.touch.force_world_n))
    if compensated:
        assert f < 0.01
    else:  # what the friction reads as: a tenth of a newton and more at the plate
        assert f > 0.1


def test_approach_contact_press_then_back_to_the_start_point() -> None:
    rig = Rig()
    _start(rig, force=2.0, seconds=0.5)
    ev = rig.run(0.5)
    g = rig.modes.goal_world_ned_m
    assert g is not None and g[0] > rig.start_goal[0] + 0.001  # advancing north
    rig.force_ned = (-1.0, 0.0, 0.0)  # touching
    ev += rig.run(0.05)
    assert rig.touch.phase == TouchPhase.PRESS
    depth = rig.modes.goal_world_ned_m[0]  # type: ignore[index]
    ev += rig.run(0.2)  # below the set force: pressing deeper
    assert rig.modes.goal_world_ned_m[0] > depth  # type: ignore[index]
    rig.force_ned = (-3.0, 0.0, 0.0)  # above it: backing off
    depth = rig.modes.goal_world_ned_m[0]  # type: ignore[index]
    ev += rig.run(0.1)
    assert rig.modes.goal_world_ned_m[0] < depth  # type: ignore[index]
    ev += rig.run(0.3)
    assert not rig.touch.active and any(e.startswith("touch done") for e in ev)
    assert rig.modes.goal_world_ned_m == rig.start_goal
    assert rig.modes.mode == ArmMode.HOLD_WORLD


def test_no_contact_within_the_approach_distance_stops_and_retracts() -> None:
    rig = Rig(TouchSettings(kt_nm_a=(KT,) * 3, max_approach_m=0.01, approach_speed_m_s=0.02))
    _start(rig)
    ev = rig.run(1.5)
    assert any("no contact within 0.01 m" in e for e in ev)
    assert rig.modes.goal_world_ned_m == rig.start_goal and not rig.touch.active


@pytest.mark.parametrize(
    "fault",
    ["force", "drift", "stale", "link", "flicker", "age", "lost", "reach", "alarm", "away"],
)
def test_lets_go_on_a_fault(fault: str) -> None:
    rig = _pressing()
    if fault == "force":
        rig.force_ned = (-8.0, 0.0, 0.0)
    elif fault == "drift":
        rig.pose = BodyPose(rig.t, (0.0, 0.3, -3.0), rig.pose.q_ned_from_frd)
    elif fault in ("stale", "flicker"):
        rig.fresh = False
    elif fault == "age":  # fresh for the loop (0.2 s), too old for a press (60 ms)
        rig.pose_age_s = 0.07
    elif fault == "lost":
        rig.force_ned = (0.0, 0.0, 0.0)
    elif fault == "reach":
        rig.out_of_reach = True
    elif fault == "alarm":
        rig.alarm = True
    elif fault == "away":  # pushed south, away from the wall north of it
        rig.velocity = (-0.2, 0.0, 0.0)
    else:
        rig.link_ok = False
    before = rig.modes.last_target_m()
    if fault == "flicker":  # stale for one mode tick only: the machine still holds stale
        rig.modes.update(_mode_inputs(rig.t, False))
        rig.fresh = True
    if fault == "lost":
        rig.run(0.5)  # past the press's first half second, where a bounce is no loss
    ev = rig.run(0.3 if fault == "lost" else 0.1 if fault == "reach" else 0.05)
    assert not rig.touch.active, ev
    want = {"force": "above the limit", "drift": "drifted", "stale": "pose stale",
            "link": "link lost", "flicker": "pose stale", "age": "pose stale",
            "lost": "contact lost", "reach": "out of the arm's reach",
            "alarm": "backing off", "away": "moves away from the surface"}[fault]  # fmt: skip
    assert any(want in e for e in ev), ev
    if fault in ("force", "drift", "lost", "reach", "away"):
        assert rig.modes.goal_world_ned_m == rig.start_goal  # back to the held point
        assert rig.modes.mode == ArmMode.HOLD_WORLD
    elif fault == "alarm":  # FAULT holding 3 cm back along the direction (base −x)
        assert rig.modes.mode == ArmMode.FAULT
        held = rig.modes.last_target_m()
        assert before is not None and held is not None
        assert held[0] == pytest.approx(before[0] - 0.03, abs=1e-3)
    elif fault in ("stale", "flicker", "age"):  # away from the surface in the base frame
        assert rig.modes.mode == ArmMode.HOLD_BODY
        assert before is not None and rig.modes.goal_base_m is not None
        assert rig.modes.goal_base_m[0] == pytest.approx(before[0] - 0.08)
    else:
        assert rig.modes.mode == ArmMode.STOWED  # the mode machine's own reaction
    assert math.isfinite(rig.touch.press_force_n)


@pytest.mark.parametrize("v_ned", [(0.2, 0.0, 0.0), (0.0, 0.3, 0.0), (-0.1, 0.0, 0.0)])
def test_moving_toward_the_surface_along_it_or_slowly_away_is_no_fault(v_ned: Vec3) -> None:
    """Only a drone moving away from the surface faster than ``max_away_speed_m_s`` (0.12
    m/s) lets go: toward it, along it, or at 0.1 m/s away, the press goes on."""
    rig = _pressing()
    rig.velocity = v_ned
    ev = rig.run(0.2)
    assert rig.touch.phase == TouchPhase.PRESS, ev


def test_the_limit_bounds_the_whole_push_not_only_its_part_along_the_direction() -> None:
    """A plate stuck sideways on a sticky wall: 3 N pressing (below the 5 N limit) and 4.5 N
    of friction across the direction, 5.4 N on the plate and on the vehicle: let go."""
    rig = _pressing()
    rig.force_ned = (-3.0, 4.5, 0.0)
    ev = rig.run(0.05)
    assert not rig.touch.active, ev
    assert any("above the limit" in e for e in ev), ev
    assert rig.modes.mode == ArmMode.HOLD_WORLD


def test_arm_touch_over_mavlink_reaches_the_handler_checked() -> None:
    """ARM_TOUCH over real UDP (COMMAND_LONG and COMMAND_INT): the handler gets the frame,
    direction, force and time; nonsense is refused before it with the reason."""
    from companion.control.arm_api import ArmCommand, GoalFrame
    from tests.companion.test_component_fakes import client, make_arm, running, wait_for

    a, h, port = make_arm()
    c = client(port)

    def send(params: list[float], *, as_int: bool = False) -> tuple[int, str]:
        if as_int:
            c.mav.command_int_send(1, 25, 1, ArmCommand.TOUCH, 0, 0, *params[:4],
                                   int(params[4]), int(params[5]), params[6])  # fmt: skip
        else:
            c.mav.command_long_send(1, 25, ArmCommand.TOUCH, 0, *params)
        ack = wait_for(c, lambda m: m.get_type() == "COMMAND_ACK" and m.command == 31005)
        assert ack is not None
        text = ""
        if ack.result != 0:
            st = wait_for(c, lambda m: m.get_type() == "STATUSTEXT")
            text = str(st.text) if st is not None else ""
        return int(ack.result), text

    with running(a):
        assert send([1, 1, 2.0, 5.0, 1.0, 0.0, 0.0]) == (0, "")
        assert h.calls[-1] == ("touch", GoalFrame.BASE, (1.0, 0.0, 0.0), 2.0, 5.0)
        assert send([1, 0, 1.5, 3.0, 0, 5000, 0.0], as_int=True)[0] == 0
        assert h.calls[-1] == ("touch", GoalFrame.WORLD_NED, (0.0, 0.5, 0.0), 1.5, 3.0)
        r, text = send([1, 0, 80.0, 3.0, 1.0, 0.0, 0.0])
        assert r == MavResult.DENIED and "param3" in text
        r, text = send([1, 0, 2.0, 3.0, 0.0, 0.0, 0.0])
        assert r == MavResult.DENIED and "direction" in text
        assert send([0, 0, 0, 0, 0, 0, 0])[0] == 0 and h.calls[-1] == ("stop_touch",)
    c.close()
    a.conn.close()


def test_hold_body_now_jumps_without_a_blend_and_never_out_of_fault() -> None:
    m = ModeMachine(ModeSettings(), start_mode=ArmMode.DISABLED)
    m.set_goal_world((0.0, 0.0, -2.7))
    assert m.request_mode(ArmMode.HOLD_WORLD).ok
    m.update(_mode_inputs(0.0))
    assert m.hold_body_now((0.03, 0.0, -0.25))
    out = m.update(_mode_inputs(0.005))
    assert out.mode == ArmMode.HOLD_BODY and out.target is not None
    assert out.target.p == (0.03, 0.0, -0.25) and not out.transition  # no blend
    m.update(_mode_inputs(0.01, fresh=True))
    from companion.control.modes import ModeInputs

    m.update(ModeInputs(0.02, None, (0.0, 0.0, -0.25), servo_alarm=True, alarm_text="overload"))
    assert m.mode == ArmMode.FAULT and not m.hold_body_now((0.0, 0.0, -0.2))


def test_gcs_touch_builds_arm_touch() -> None:
    """`delta-companion gcs touch …` parsed by the real CLI parser into ARM_TOUCH's params."""
    import argparse

    from companion.control.arm_api import ArmCommand
    from companion.offline.gcs import build_command, register

    p = argparse.ArgumentParser()
    register(p.add_subparsers())
    a = p.parse_args(["gcs", "touch", "--direction", "0", "1", "0", "--frame", "base",
                      "--force", "1.5", "--seconds", "4"])  # fmt: skip
    assert build_command(a) == (ArmCommand.TOUCH, [1.0, 1.0, 1.5, 4.0, 0.0, 1.0, 0.0])
    a = p.parse_args(["gcs", "touch", "--stop"])
    assert build_command(a) == (ArmCommand.TOUCH, [0.0] * 7)
