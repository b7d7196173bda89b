"""Command handling: the ArmCommandHandler the MAVLink component calls.

:class:`ArmCommands` answers each ARM_* command (``companion.control.arm_api``) against the running
service's state — the pose, the mode machine, the measured arm — and returns a
:class:`~companion.control.arm_api.CommandResult`; the builder hands it to the
component and keeps it as ``loop.commands`` (as cflib's ``cf.commander``). It sees the loop
through :class:`LoopView`, the part of the loop's state commands read and change, so it never
imports the loop. Commands arrive in the loop's thread (the component is serviced from the
tick), so no lock is needed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

from companion import kin
from companion.control.arm_api import (
    ArmFault,
    ArmMode,
    ArmStateReport,
    CommandResult,
    GoalFrame,
    MavResult,
    TrajectoryKind,
    accepted,
    denied,
)
from companion.control.capture import capture_world_point, held_joint_angles
from companion.control.controller import (
    BodyPose,
    ControllerSettings,
    ControllerState,
    base_from_world,
    world_from_base,
)
from companion.control.modes import ModeMachine
from companion.control.pose_source import PoseKeeper
from companion.control.reach import ReachEpisodes
from companion.control.servo_faults import ServoFaultPolicy, latched_alarms
from companion.control.trajectories import THESIS_SINUSOID, Sinusoid
from drivers.dynamixel.control_table import RAD_PER_TICK
from kinematics import transforms as tf
from kinematics.geometry import Geometry
from kinematics.transforms import Vec3

__all__ = ["ArmCommands", "LoopView"]


class LoopView(Protocol):
    """What the command handler reads and changes of the running loop
    (:class:`companion.control.loop.ControlLoop` is one)."""

    geometry: Geometry
    ctl: ControllerSettings
    modes: ModeMachine
    pose: PoseKeeper
    reach: ReachEpisodes
    faults: ServoFaultPolicy
    stats: Any
    servos: Any
    link: Any
    clock: Callable[[], float]
    controller_kind: str
    working_pose_m: Vec3
    body_pose: BodyPose | None
    pose_fresh: bool
    fk_base: Vec3 | None
    theta_meas: Vec3 | None
    ctl_state: ControllerState | None
    last_cmd: Any
    arm_state: Any
    touch: Any

    @property
    def torque_on(self) -> bool: ...

    def torque_lost(self) -> None: ...

    def forget_frozen_goal(self) -> None: ...

    def queue_capture_refinement(self, p_base_m: Vec3, goal_ned_m: Vec3) -> None: ...


class ArmCommands:
    """The service's command handler (``svc.commands``)."""

    def __init__(self, svc: LoopView) -> None:
        self.svc = svc

    def _reachable(self, p_base: Vec3) -> bool:
        svc = self.svc
        return kin.workspace_margin_m(svc.geometry, p_base) >= svc.ctl.workspace_margin_m

    def set_mode(self, mode: ArmMode) -> CommandResult:
        svc = self.svc
        mode = ArmMode(mode)
        if mode == ArmMode.HOLD_WORLD and svc.modes.goal_world_ned_m is None:
            r = self.hold_current()
            if not r.ok or r.reason:
                return r
            return accepted("holding the current position in the world")
        return svc.modes.request_mode(mode, pose_fresh=svc.pose_fresh)

    def set_goal(self, frame: GoalFrame, xyz_m: Vec3) -> CommandResult:
        svc = self.svc
        xyz = (float(xyz_m[0]), float(xyz_m[1]), float(xyz_m[2]))
        if not all(math.isfinite(c) for c in xyz):
            return denied("goal is not finite")
        if GoalFrame(frame) == GoalFrame.BASE:
            if not self._reachable(xyz):
                return denied(f"goal {xyz} is outside the workspace (margin included)")
            return svc.modes.set_goal_base(xyz)
        pose = svc.body_pose
        if pose is None or not svc.pose_fresh:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        g = base_from_world(xyz, pose, svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base)
        if not self._reachable(g):
            return denied("world goal is outside the workspace from the current pose")
        return svc.modes.set_goal_world(xyz)

    def hold_current(self) -> CommandResult:
        svc = self.svc
        pose = svc.body_pose
        if pose is None or not svc.pose_fresh:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        # what was commanded, not the measured plate: under load the plate sags below its
        # command, and holding the sagged point would command a sag on top of it;
        # ours, whose load feed-forward takes the sag out, holds where the servos stand
        target = svc.modes.last_target_m() if svc.torque_on else None
        p = target or svc.fk_base
        note = ""
        if svc.modes.mode == ArmMode.STOWED:
            # the stow point is near the top of the workspace: a small descent would push the
            # goal into the base plane. Hold the world point at the working pose instead.
            p = svc.working_pose_m
            note = (
                "from STOWED: moving to the working pose "
                f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, holding the world point there"
            )
        elif target is not None and svc.controller_kind == "ours":
            p = self._held_plate_m() or p
        if p is None:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "arm position unknown")
        if svc.modes.mode == ArmMode.FAULT:
            return svc.modes.request_mode(ArmMode.HOLD_WORLD, pose_fresh=True)
        goal = world_from_base(p, pose, svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base)
        if svc.controller_kind == "ours":  # a fixed-lag average, not one pose sample
            mount_b, mount_q = svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base
            avg = capture_world_point(p, svc.pose.recent, pose.t_s, mount_b, mount_q)
            goal = avg if avg is not None else goal
            svc.queue_capture_refinement(p, goal)
        svc.modes.set_goal_world(goal)
        svc.forget_frozen_goal()
        r = svc.modes.request_mode(ArmMode.HOLD_WORLD, pose_fresh=True)
        return accepted(note) if r.ok and note else r

    def _held_plate_m(self) -> Vec3 | None:
        """Where the plate stands (base frame) while the load feed-forward drives the servos
        to their reference angles: the reference, corrected by the encoders
        (``companion.control.capture.held_joint_angles``). None without that feed-forward (the plate
        then sags below its reference, and the hold must not command the sag twice) or
        without a reading from the last transaction."""
        svc = self.svc
        st, meas = svc.ctl_state, svc.theta_meas
        if not (svc.ctl.feedforward and svc.ctl.servo_stiffness_nm_rad > 0.0):
            return None
        if st is None or meas is None or svc.stats.consecutive_servo_errors:
            return None
        th = held_joint_angles(st.theta_rad, meas, RAD_PER_TICK, svc.approach_sign)
        try:
            return kin.fk(svc.geometry, th)
        except kin.KinematicsError:
            return None

    def start_trajectory(
        self, kind: TrajectoryKind, *, duration_s: float, amplitude_scale: float
    ) -> CommandResult:
        svc = self.svc
        scale = amplitude_scale if amplitude_scale > 0 else 1.0
        dur = duration_s if duration_s > 0 else math.inf
        base = THESIS_SINUSOID
        if TrajectoryKind(kind) == TrajectoryKind.CIRCLE:
            base = Sinusoid((0.05, 0.05, 0.0), (0.5, 0.5, 0.0), (0.0, math.pi / 2, 0.0))
        amp = tuple(a * scale for a in base.amplitude_m)
        traj = Sinusoid(amp, base.frequency_hz, base.phase_rad, base.centre_m, dur)  # type: ignore[arg-type]
        # the whole path must lie in the workspace
        for k in range(200):
            if not self._reachable(traj.at(k / 100.0).p):
                return denied("trajectory leaves the workspace at this amplitude")
        return svc.modes.start_trajectory(traj, svc.clock())

    def stop_trajectory(self) -> CommandResult:
        svc = self.svc
        return svc.modes.stop_trajectory()

    def touch(
        self, frame: GoalFrame, direction: Vec3, *, force_n: float, seconds: float
    ) -> CommandResult:
        """Press the plate along ``direction`` (world NED or base frame) at ``force_n`` for
        ``seconds``, then retract (``companion.control.touch``)."""
        svc = self.svc
        if svc.touch is None:
            return CommandResult(MavResult.UNSUPPORTED, "no touch on this arm")
        if svc.controller_kind == "off":  # its hold is a base-frame goal frozen at entry
            return denied("touch needs the hold-world compensation (controller is off)")
        pose = svc.body_pose
        d = (float(direction[0]), float(direction[1]), float(direction[2]))
        if GoalFrame(frame) == GoalFrame.BASE:
            if pose is None or not svc.pose_fresh:
                return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
            q = tf.multiply(pose.q_ned_from_frd, svc.ctl.q_frd_from_base)
            d = tf.rotate(q, d)
        return svc.touch.start(d, force_n, seconds, pose, svc.pose_fresh, svc.clock())

    def stop_touch(self) -> CommandResult:
        svc = self.svc
        return accepted() if svc.touch is None else svc.touch.stop()

    def clear_fault(self) -> CommandResult:
        svc = self.svc
        if getattr(svc.servos, "port_gone", False):
            return CommandResult(
                MavResult.TEMPORARILY_REJECTED, "servo bus is gone: waiting for it to come back"
            )
        latched = self._latched_alarms()
        if latched:
            # the servo still reports it: clearing now would only fault again on the next read
            return denied(f"servo alarm still latched ({latched}): reboot the servos first")
        svc.faults.cleared()  # re-raised by the next servo read if still present
        return svc.modes.clear_fault(svc.fk_base)

    def _latched_alarms(self) -> str:
        """The hardware-error bits the latest servo read reported, as text ('' if none)."""
        svc = self.svc
        return latched_alarms(svc.arm_state, getattr(svc.servos, "ids", ()))

    def reboot_servos(self) -> CommandResult:
        svc = self.svc
        bus = getattr(svc.servos, "bus", None)
        if bus is None:
            return CommandResult(MavResult.UNSUPPORTED, "no bus to reboot")
        try:
            for sid in getattr(svc.servos, "ids", ()):
                bus.reboot(sid)
            svc.torque_lost()
        except Exception as e:  # noqa: BLE001
            return CommandResult(MavResult.FAILED, f"reboot failed: {e}")
        return accepted("servos rebooted; clear the fault to resume")

    def state(self) -> ArmStateReport:
        svc = self.svc
        th = svc.theta_meas or (svc.ctl_state.theta_rad if svc.ctl_state else (0.0, 0.0, 0.0))
        ee_b = svc.fk_base or (0.0, 0.0, 0.0)
        pose = svc.body_pose
        ee_w = None
        if pose is not None and svc.fk_base is not None:
            ee_w = world_from_base(
                svc.fk_base, pose, svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base
            )
        goal_w = svc.modes.goal_world_ned_m
        err = None
        if goal_w is not None and ee_w is not None:
            err = (goal_w[0] - ee_w[0], goal_w[1] - ee_w[1], goal_w[2] - ee_w[2])
        faults = svc.modes.faults
        if not svc.pose_fresh and svc.modes.mode == ArmMode.HOLD_WORLD:
            faults |= ArmFault.POSE_LOST
        if svc.reach.clamped:
            faults |= ArmFault.IK_INFEASIBLE  # the goal is clamped to the nearest reachable
        return ArmStateReport(
            mode=svc.modes.mode,
            faults=faults,
            joint_angles_rad=th,
            ee_base_m=ee_b,
            ee_world_ned_m=ee_w,
            goal_base_m=svc.last_cmd.goal_base_m if svc.last_cmd else None,
            goal_world_ned_m=goal_w,
            error_m=err,
            pose_stale=not svc.pose_fresh,
            trajectory_active=svc.modes.trajectory is not None,
            fault_text=svc.modes.fault_text,
            extra={
                "overruns": float(svc.stats.overruns),
                "ticks": float(svc.stats.ticks),
                **self._touch_state(),
                **self._achieved_rates_hz(),
            },
        )

    def _touch_state(self) -> dict[str, float]:
        """``touch_phase`` (TouchPhase) and ``touch_force_n``, the pressing force estimate."""
        t = self.svc.touch
        if t is None:
            return {}
        return {"touch_phase": float(t.phase), "touch_force_n": float(t.press_force_n)}

    def _achieved_rates_hz(self) -> dict[str, float]:
        """``rate_<MESSAGE>_hz``: the rate each configured autopilot stream arrives at."""
        svc = self.svc
        rs = getattr(svc.link, "rate_status", None)
        return {} if rs is None else {f"rate_{r.name}_hz": r.measured_hz for r in rs()}
