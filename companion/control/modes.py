"""The arm's mode state machine: what the plate should do now, and safe reactions.

Modes (``companion.control.arm_api.ArmMode``): DISABLED (torque off), STOWED (the compact pose,
thesis: 8.5 cm below the base, for take-off and landing), HOLD_BODY (a base-frame goal),
HOLD_WORLD (a NED goal compensated for the drone's motion), TRACK (a trajectory), FAULT.

Every change of target — a mode change, a new goal, a trajectory start, recovery from a
stale pose — is a minimum-jerk blend from where the plate was commanded to be into the
new (possibly moving) target, never a jump (``trajectories.blend``).

Safety reactions, evaluated every tick in :meth:`ModeMachine.update`:
- pose stale in HOLD_WORLD → hold the last base-frame position (stop compensating); stale
  for longer than ``stow_after_stale_s`` → STOWED; compensating again only once the pose has
  been fresh for ``fresh_dwell_s`` without a break (hysteresis: poses arriving right at the
  timeout make one transition, not one per pose);
- autopilot link lost → STOWED; vehicle landed or disarmed (on the edge) → STOWED;
- servo alarm → FAULT, holding the last position or torque off (``fault_policy``); left
  only by ``clear_fault`` (→ HOLD_BODY where the arm is), or by DISABLED;
- shutdown (SIGINT/SIGTERM) → STOWED, then ``shutdown_complete`` once it is there, so the
  service can torque off.

The machine does no I/O and reads no clock: the service passes ``now_s`` (monotonic).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from companion.control.arm_api import ArmFault, ArmMode, CommandResult, MavResult, accepted, denied
from companion.control.trajectories import Sample, Trajectory, blend, move_duration_s
from kinematics.transforms import Vec3

__all__ = ["ModeSettings", "ModeInputs", "ModeOutput", "ModeMachine"]

_ZERO: Vec3 = (0.0, 0.0, 0.0)
_LINK_LOST = int(ArmFault.LINK_LOST)


@dataclass(frozen=True, slots=True)
class ModeSettings:
    stow_position_m: Vec3 = (0.0, 0.0, -0.085)
    transition_speed_m_s: float = 0.15
    min_transition_s: float = 0.4
    stow_after_stale_s: float = 3.0
    auto_stow_on_landed: bool = True
    auto_stow_on_disarmed: bool = True
    fault_policy: str = "hold"  # or "torque_off"
    arrived_tolerance_m: float = 0.01
    fresh_dwell_s: float = 0.5  # fresh this long without a break after a stale pose: resume


@dataclass(frozen=True, slots=True)
class ModeInputs:
    """What the machine needs each tick.

    world_target: the HOLD_WORLD goal in the base frame for the current (predicted) pose, or
    None when the pose is stale or no world goal is set. measured_base_m: FK of the measured
    joints (None if unknown). landed/armed: None when unknown (no auto-stow then)."""

    now_s: float
    world_target: Sample | None = None
    measured_base_m: Vec3 | None = None
    pose_fresh: bool = True
    link_ok: bool = True
    landed: bool | None = None
    armed: bool | None = None
    servo_alarm: bool = False
    alarm_text: str = ""


@dataclass(frozen=True, slots=True)
class ModeOutput:
    """The tick's target (base frame), or None: torque off."""

    mode: ArmMode
    target: Sample | None
    torque_on: bool
    transition: bool
    pose_stale: bool
    faults: ArmFault
    events: tuple[str, ...] = field(default_factory=tuple)


class ModeMachine:
    """The modes and their reactions (see the module docstring).

    ``on_enter``: None, or a callable given (mode, why) at every mode entry, before it takes
    effect (the fuzz bench records why a hold was left with it); it must not raise.
    """

    def __init__(self, settings: ModeSettings, *, start_mode: ArmMode = ArmMode.STOWED) -> None:
        self.s = settings
        self.mode = ArmMode.DISABLED
        self._requested_start = start_mode
        self.goal_base_m: Vec3 | None = None
        self.goal_world_ned_m: Vec3 | None = None
        self.trajectory: Trajectory | None = None
        self._traj_t0 = 0.0
        self._blend_start: Vec3 | None = None
        self._blend_t0 = 0.0
        self._blend_T = 0.0
        self._last_p: Vec3 | None = None
        self._stale_since: float | None = None
        self._stale_hold: Vec3 | None = None
        self._fresh_since: float | None = None  # fresh again since (while still held stale)
        self.faults = ArmFault.NONE
        self.fault_text = ""
        self._prev_landed: bool | None = None
        self._prev_armed: bool | None = None
        self._shutdown = False
        self._now = 0.0
        self._events: list[str] = []
        self._started = False
        self.on_enter: Callable[[ArmMode, str], None] | None = None

    # ------------------------------------------------------------ commands

    @property
    def shutting_down(self) -> bool:
        return self._shutdown

    @property
    def holding_stale(self) -> bool:
        """HOLD_WORLD holding the body-frame position after a stale pose (until the pose has
        been fresh for ``fresh_dwell_s``): the world goal is not followed meanwhile."""
        return self.mode == ArmMode.HOLD_WORLD and self._stale_since is not None

    def request_mode(self, mode: ArmMode, *, pose_fresh: bool = True) -> CommandResult:
        """A mode change asked for by a pilot/GCS (idempotent)."""
        mode = ArmMode(mode)
        if self._shutdown and mode != ArmMode.DISABLED:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "shutting down")
        if mode == ArmMode.FAULT:
            return denied("FAULT is entered by the service only")
        if self.mode == ArmMode.FAULT and mode != ArmMode.DISABLED:
            return denied(f"in FAULT ({self.fault_text or 'servo alarm'}): clear the fault first")
        if mode == self.mode:
            return accepted()
        if mode == ArmMode.HOLD_WORLD:
            if self.goal_world_ned_m is None:
                return denied("no world goal: send ARM_SET_GOAL (world) or ARM_HOLD_CURRENT")
            if not pose_fresh:
                return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        if mode == ArmMode.TRACK and self.trajectory is None and self.goal_base_m is None:
            return denied("no trajectory: send ARM_TRAJECTORY start")
        if mode == ArmMode.HOLD_BODY and self.goal_base_m is None:
            self.goal_base_m = self._last_p
        self._enter(mode, f"mode {mode.name} by command")
        return accepted()

    def set_goal_base(self, p_m: Vec3) -> CommandResult:
        self.goal_base_m = p_m
        if self.mode in (ArmMode.HOLD_BODY, ArmMode.TRACK) and self.trajectory is None:
            self._start_blend()
        return accepted()

    def set_goal_world(self, p_ned_m: Vec3) -> CommandResult:
        if self.goal_world_ned_m == p_ned_m:
            return accepted()
        self.goal_world_ned_m = p_ned_m
        if self.mode == ArmMode.HOLD_WORLD:
            self._start_blend()
        return accepted()

    def refine_goal_world(self, p_ned_m: Vec3) -> bool:
        """Move the held world point by a refinement of its own capture (sub-millimetre):
        in HOLD_WORLD only, and without a blend (a blend would leave the compensation for
        its duration). True if taken."""
        if self.mode != ArmMode.HOLD_WORLD or self.goal_world_ned_m is None:
            return False
        self.goal_world_ned_m = p_ned_m
        return True

    def hold_body_now(self, p_m: Vec3) -> bool:
        """HOLD_BODY at ``p_m`` (base frame) without a blend: a let-go that cannot wait for
        one (the controller's speed and acceleration limits still shape the move). Refused
        (False) in FAULT, DISABLED or shutting down."""
        if self._shutdown or self.mode in (ArmMode.FAULT, ArmMode.DISABLED):
            return False
        self.goal_base_m = p_m
        self.trajectory = None
        self._enter(ArmMode.HOLD_BODY, "HOLD_BODY at once (a let-go)", blend_=False)
        return True

    def fault_hold_at(self, p_m: Vec3) -> bool:
        """In FAULT holding (``fault_policy`` "hold"): hold ``p_m`` (base frame) instead of
        the last target, without a blend (a press let go: the healthy servos back off). True
        if taken."""
        if self.mode != ArmMode.FAULT or self.s.fault_policy == "torque_off":
            return False
        self._last_p = p_m
        return True

    def start_trajectory(self, traj: Trajectory, now_s: float) -> CommandResult:
        if self.mode == ArmMode.FAULT:
            return denied("in FAULT: clear the fault first")
        if self._shutdown:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "shutting down")
        self.trajectory = traj
        self._traj_t0 = now_s
        self._enter(ArmMode.TRACK, "trajectory started", force_blend=True)
        return accepted()

    def stop_trajectory(self) -> CommandResult:
        if self.trajectory is None:
            return accepted()
        self.trajectory = None
        if self.mode == ArmMode.TRACK:
            self.goal_base_m = self._last_p
            self._enter(ArmMode.HOLD_BODY, "trajectory stopped")
        return accepted()

    def clear_fault(self, measured_base_m: Vec3 | None) -> CommandResult:
        if self.mode != ArmMode.FAULT:
            self.faults = ArmFault.NONE
            return accepted()
        self.faults = ArmFault.NONE
        self.fault_text = ""
        self.goal_base_m = measured_base_m or self._last_p or self.s.stow_position_m
        self._last_p = self.goal_base_m
        self._enter(ArmMode.HOLD_BODY, "fault cleared")
        return accepted()

    def shutdown(self) -> None:
        """SIGINT/SIGTERM: stow, then report shutdown_complete."""
        if not self._shutdown:
            self._shutdown = True
            if self.mode not in (ArmMode.DISABLED, ArmMode.FAULT, ArmMode.STOWED):
                self._enter(ArmMode.STOWED, "shutdown: stowing")

    def shutdown_complete(self, measured_base_m: Vec3 | None) -> bool:
        if not self._shutdown:
            return False
        if self.mode in (ArmMode.DISABLED, ArmMode.FAULT):
            return True
        if self._in_blend():
            return False
        if measured_base_m is None:
            return True
        return math.dist(measured_base_m, self.s.stow_position_m) <= self.s.arrived_tolerance_m

    # ------------------------------------------------------------ tick

    def update(self, inp: ModeInputs) -> ModeOutput:
        self._now = inp.now_s
        if not self._started:
            self._started = True
            self._last_p = inp.measured_base_m
            if self._blend_start is None and self._blend_T <= 0.0 and self.mode != ArmMode.DISABLED:
                self._start_blend()  # a command before the first tick: blend from the arm
            if self._requested_start != ArmMode.DISABLED and self.mode == ArmMode.DISABLED:
                m = self._requested_start
                if m == ArmMode.HOLD_WORLD and self.goal_world_ned_m is None:
                    m = ArmMode.STOWED
                if m == ArmMode.TRACK and self.trajectory is None:
                    m = ArmMode.STOWED
                if m == ArmMode.HOLD_BODY and self.goal_base_m is None:
                    self.goal_base_m = inp.measured_base_m or self.s.stow_position_m
                # a restart does not restore the mode held before (a hold becomes STOWED:
                # safe), and the first status text says so
                self._enter(m, f"start in {m.name}: the mode before a restart is not restored")
        self._safety(inp)
        stale = False
        target: Sample | None
        mode = self.mode
        if mode == ArmMode.DISABLED:
            target = None
        elif mode == ArmMode.FAULT:
            if self.s.fault_policy == "torque_off" or self._last_p is None:
                target = None
            else:
                target = Sample(self._last_p, _ZERO, _ZERO)
        elif mode == ArmMode.STOWED:
            target = Sample(self.s.stow_position_m, _ZERO, _ZERO)
        elif mode == ArmMode.HOLD_BODY:
            g = self.goal_base_m or self._last_p or self.s.stow_position_m
            target = Sample(g, _ZERO, _ZERO)
        elif mode == ArmMode.TRACK:
            if self.trajectory is not None:
                t = self._now - self._traj_t0
                if t >= self.trajectory.duration_s:
                    end = self.trajectory.at(self.trajectory.duration_s).p
                    self.trajectory = None
                    self.goal_base_m = end
                    self.mode = ArmMode.HOLD_BODY
                    self._events.append("trajectory finished: HOLD_BODY")
                    target = Sample(end, _ZERO, _ZERO)
                else:
                    target = self.trajectory.at(t)
            else:
                g = self.goal_base_m or self._last_p or self.s.stow_position_m
                target = Sample(g, _ZERO, _ZERO)
        else:  # HOLD_WORLD
            fresh = inp.world_target is not None and inp.pose_fresh
            if fresh and self._stale_since is not None:
                if self._fresh_since is None:
                    self._fresh_since = self._now
                if self._now - self._fresh_since >= self.s.fresh_dwell_s:
                    self._stale_since = None
                    self._stale_hold = None
                    self._fresh_since = None
                    self._events.append("pose fresh again: compensating")
                    self._start_blend()
                else:
                    fresh = False  # not yet trusted again: keep holding
            elif not fresh:
                self._fresh_since = None
            if fresh and inp.world_target is not None:
                target = inp.world_target
            else:
                stale = True
                if self._stale_since is None:
                    self._stale_since = self._now
                    self._stale_hold = self._last_p
                    self._events.append("pose stale: holding body-frame position")
                    self._blend_start = None
                if self._now - self._stale_since >= self.s.stow_after_stale_s:
                    self._enter(ArmMode.STOWED, "pose stale too long: stowing")
                    target = Sample(self.s.stow_position_m, _ZERO, _ZERO)
                    stale = False
                else:
                    hp = self._stale_hold or self._last_p or self.s.stow_position_m
                    target = Sample(hp, _ZERO, _ZERO)
        transition = False
        if target is not None:
            if self._blend_start is None and self._last_p is None:
                self._last_p = target.p
            if self._in_blend() and self._blend_start is not None:
                if self._blend_T <= 0.0:
                    self._blend_T = move_duration_s(
                        self._blend_start,
                        target.p,
                        self.s.transition_speed_m_s,
                        self.s.min_transition_s,
                    )
                target = blend(self._blend_start, target, self._now - self._blend_t0, self._blend_T)
                transition = self._in_blend()
            self._last_p = target.p
        elif inp.measured_base_m is not None:
            self._last_p = inp.measured_base_m  # limp arm: resume from where it is
        events, self._events = tuple(self._events), []
        return ModeOutput(
            mode=self.mode,
            target=target,
            torque_on=target is not None,
            transition=transition,
            pose_stale=stale,
            faults=self.faults | ArmFault.POSE_LOST if stale else self.faults,
            events=events,
        )

    # ------------------------------------------------------------ internals

    def _safety(self, inp: ModeInputs) -> None:
        if inp.servo_alarm and self.mode != ArmMode.FAULT:
            self.faults |= ArmFault.SERVO_ALARM
            self.fault_text = inp.alarm_text or "servo hardware alarm"
            self._enter(ArmMode.FAULT, f"FAULT: {self.fault_text}", blend_=False)
            return
        active = self.mode in (ArmMode.HOLD_BODY, ArmMode.HOLD_WORLD, ArmMode.TRACK)
        if not inp.link_ok:
            self.faults |= ArmFault.LINK_LOST
            if active:
                self.trajectory = None
                self._enter(ArmMode.STOWED, "autopilot link lost: stowing")
        elif int(self.faults) & _LINK_LOST:  # (IntFlag operations are slow: only on a change)
            self.faults &= ~ArmFault.LINK_LOST
        landed_edge = (
            self.s.auto_stow_on_landed and inp.landed is True and self._prev_landed is False
        )
        disarm_edge = (
            self.s.auto_stow_on_disarmed and inp.armed is False and self._prev_armed is True
        )
        if inp.landed is not None:
            self._prev_landed = inp.landed
        if inp.armed is not None:
            self._prev_armed = inp.armed
        if (landed_edge or disarm_edge) and self.mode in (
            ArmMode.HOLD_BODY,
            ArmMode.HOLD_WORLD,
            ArmMode.TRACK,
        ):
            self.trajectory = None
            self._enter(ArmMode.STOWED, "landed: stowing" if landed_edge else "disarmed: stowing")

    def _enter(
        self, mode: ArmMode, why: str, *, blend_: bool = True, force_blend: bool = False
    ) -> None:
        if self.on_enter is not None:
            self.on_enter(mode, why)
        if mode != ArmMode.TRACK:
            self.trajectory = None if mode != self.mode else self.trajectory
        self.mode = mode
        self._stale_since = None
        self._stale_hold = None
        self._fresh_since = None
        self._events.append(why)
        if blend_ or force_blend:
            self._start_blend()
        else:
            self._blend_start = None

    def _start_blend(self) -> None:
        self._blend_start = self._last_p
        self._blend_t0 = self._now
        self._blend_T = 0.0  # computed on the next tick from the target

    def _in_blend(self) -> bool:
        if self._blend_start is None:
            return False
        if self._blend_T <= 0.0:
            return True
        return self._now - self._blend_t0 < self._blend_T

    # ------------------------------------------------------------ helpers for the service

    def last_target_m(self) -> Vec3 | None:
        return self._last_p
