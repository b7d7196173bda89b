"""The companion service: the ONE composition root, and the control loop.

:func:`build_service` turns a :class:`~companion.config.Config` into running parts —
the servo bus and arm (``drivers.dynamixel``), the autopilot link and the arm's MAVLink
component sharing one connection (``drivers.mavlink``, ``companion.mavlink_component``),
the pose estimator (``estimators``), the mode machine, the controller, the logs — and hands
them to :class:`CompanionService`, which owns nothing it did not receive (a test passes a
simulated servo chain or a fake link).

One tick (fixed rate, monotonic deadlines; default 200 Hz):

1. read every waiting MAVLink datagram / IMU frame → samples → estimator (and the raw
   "latest as received" pose kept for the thesis's way);
2. the pose of the body at the time the command takes effect: ``ours`` = filter estimate at
   now + lead; ``thesis`` = the latest sample as received; ``off`` = the world goal frozen
   into the base frame when HOLD_WORLD is entered;
3. mode machine → target (base frame) → controller (workspace clamp, limits, IK least
   travel, joint limits, feed-forward) → one servo transaction (sync write + sync read);
4. FK of the measured joints → telemetry (ArmComponent) and the tick log.

Waiting between ticks blocks in ``select`` on the MAVLink socket (never spins): a pose
datagram arriving while waiting is decoded at once, and with ``pose_sync`` the tick runs
right then (the next deadline is re-phased), so a pose reaches the servos within the
tick's own compute time instead of waiting up to a period.

Shutdown (SIGINT/SIGTERM or ``request_stop``): stow, then torque off (``servos.stop``).
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import logging
import math
import os
import select
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.dynamixel.bus import (
    CorruptPacketError,
    DynamixelError,
    HardwareAlarmError,
    PortGoneError,
    ServoTimeoutError,
)
from drivers.samples import (
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    LandedState,
    LandedStateSample,
    OdometrySample,
    PositionSample,
)
from kinematics import transforms as tf
from kinematics.geometry import Geometry
from kinematics.transforms import Vec3

from . import kin
from .capture import capture_world_point
from .commands import (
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
from .config import Config, working_pose_of
from .controller import (
    BodyPose,
    Command,
    ControllerSettings,
    ControllerState,
    Flags,
    base_from_world,
    base_velocity_from_world,
    initial_state,
    step,
    world_from_base,
)
from .modes import ModeInputs, ModeMachine, ModeSettings
from .reach import ReachEpisodes
from .ticklog import TickLogWriter, TickRecord, TlogWriter
from .trajectories import THESIS_SINUSOID, Sample, Sinusoid

__all__ = [
    "ServoPort",
    "PoseKeeper",
    "LoopStats",
    "CompanionService",
    "build_service",
    "attach_component",
    "run_service",
    "ServiceError",
    "LogFolderError",
    "check_log_folder",
]

log = logging.getLogger(__name__)

# servo fault policy: this many failed transactions in a row (timeouts, corrupt replies)
# are a FAULT; a vanished port is one at once
MISSED_TRANSACTIONS_FOR_FAULT = 3


class ServiceError(RuntimeError):
    """The service cannot be built from this config (device missing, wrong servo model…)."""


class LogFolderError(ServiceError):
    """The log folder cannot be created or written (checked before any port is opened)."""


class ServoPort(Protocol):
    """What the loop needs from the servos (``drivers.dynamixel.arm.ArmServos``)."""

    def start(self) -> None: ...

    def tick(self, theta_goal_rad: Sequence[float]) -> Any: ...

    def stop(self, policy: Any = None) -> None: ...


# ------------------------------------------------------------------------------ pose


class PoseKeeper:
    """Feeds samples to the estimator and keeps the latest raw pose (the thesis's way).

    ``source``: "autopilot" (ATTITUDE_QUATERNION + LOCAL_POSITION_NED or ODOMETRY from the
    autopilot), "mocap" (ODOMETRY/ATT_POS_MOCAP/VISION_POSITION_ESTIMATE from a relay), "imu"
    (IMU only: attitude filter + high-passed inertial translation)."""

    def __init__(
        self,
        source: str,
        estimator: Any,
        *,
        stale_s: float,
        imu_frame: str = "frd",
        q_frd_from_imu: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    ) -> None:
        self.source = source
        # an external IMU's own orientation is q_ned_from_sensor: ⊗ q_imu_from_frd gives the
        # drone's attitude (the thesis's way in IMU-only mode uses it as received)
        self._q_imu_from_frd = tf.conjugate(tf.normalize(q_frd_from_imu))
        self.imu_frame = imu_frame  # which IMU stream is the pose source (one only)
        self.estimator = estimator
        self.stale_s = stale_s
        self.raw_q: tuple[float, float, float, float] | None = None
        self.raw_q_t = -math.inf
        self.raw_q_rx = -math.inf
        self.raw_p: Vec3 | None = None
        self.raw_p_t = -math.inf
        self.raw_p_rx = -math.inf
        self.last_rx_s = -math.inf  # arrival of the newest pose sample (latency bench)
        self.new_pose = False
        self.armed: bool | None = None
        self.landed: bool | None = None
        self.n_samples = 0
        self._imu_has_q = False  # the IMU stream carries its own orientation
        self.recent: deque[BodyPose] = deque(maxlen=64)  # fresh estimates, for a capture

    def feed(self, s: Any) -> None:
        if isinstance(s, HeartbeatSample):
            self.armed = bool(s.armed)
            return
        if isinstance(s, LandedStateSample):
            if s.landed_state in (LandedState.ON_GROUND,):
                self.landed = True
            elif s.landed_state in (LandedState.IN_AIR, LandedState.TAKEOFF, LandedState.LANDING):
                self.landed = False
            return
        src = self.source
        use = False
        if isinstance(s, OdometrySample):
            want = "mocap" if src == "mocap" else "autopilot"
            if s.source == want and src != "imu":
                use = True
                self.raw_q, self.raw_q_t, self.raw_q_rx = s.q_ned_from_frd, s.t_s, s.rx_t_s
                self.raw_p, self.raw_p_t, self.raw_p_rx = s.position_ned_m, s.t_s, s.rx_t_s
        elif isinstance(s, AttitudeSample):
            # only the configured source's attitude: autopilot, the attitude of the pose;
            # imu, the autopilot's attitude is that of its own IMU, the raw attitude the
            # thesis's way uses while the IMU stream carries no orientation of its own (not
            # fed to our IMU filter); mocap, never (the mocap sample carries the attitude)
            if src == "autopilot" or (src == "imu" and not self._imu_has_q):
                self.raw_q, self.raw_q_t, self.raw_q_rx = s.q_ned_from_frd, s.t_s, s.rx_t_s
            use = src == "autopilot"
        elif isinstance(s, PositionSample):
            if src == "autopilot" and s.source == "autopilot":
                use = True
                self.raw_p, self.raw_p_t, self.raw_p_rx = s.position_ned_m, s.t_s, s.rx_t_s
        elif isinstance(s, ImuSample):
            if s.frame != self.imu_frame:
                return  # a second IMU stream would feed the filter twice
            if src == "imu":
                use = True
                if s.q_orientation is not None and all(math.isfinite(c) for c in s.q_orientation):
                    self._imu_has_q = True  # from now on the IMU's own attitude only
                    q = s.q_orientation
                    if s.frame == "imu":
                        q = tf.normalize(tf.multiply(q, self._q_imu_from_frd))
                    self.raw_q, self.raw_q_t, self.raw_q_rx = q, s.t_s, s.rx_t_s
                self.raw_p, self.raw_p_t, self.raw_p_rx = (0.0, 0.0, 0.0), s.t_s, s.rx_t_s
            elif src == "autopilot":
                use = True  # the pose filter is driven by the IMU between pose samples
        if not use:
            return
        self.n_samples += 1
        if not isinstance(s, ImuSample) or src == "imu":
            self.last_rx_s = max(self.last_rx_s, s.rx_t_s)
            self.new_pose = True
        if self.estimator is not None:
            try:
                self.estimator.update(s)
            except Exception:  # noqa: BLE001 - a filter must never stop the loop
                log.exception("estimator update failed")

    def raw_pose(self, now_s: float) -> tuple[BodyPose | None, bool]:
        """The latest pose as received (thesis): (pose, fresh)."""
        if self.raw_q is None or self.raw_p is None:
            return None, False
        t = min(self.raw_q_t, self.raw_p_t)
        fresh = now_s - t <= self.stale_s
        return BodyPose(t, self.raw_p, self.raw_q), fresh

    def estimated_pose(self, t_s: float, now_s: float) -> tuple[BodyPose | None, bool]:
        """The filter's pose at t_s (extrapolated): (pose, fresh)."""
        if self.estimator is None:
            return self.raw_pose(now_s)
        try:
            e = self.estimator.estimate_at(t_s)
        except Exception:  # noqa: BLE001
            log.exception("estimate_at failed")
            return None, False
        vals = (*e.position_ned_m, *e.q_ned_from_frd, *e.velocity_ned_m_s, *e.rates_frd_rad_s)
        if not all(math.isfinite(v) for v in vals):
            return None, False
        fresh = (not e.stale) and e.healthy  # IMU only: healthy once the high-pass settled
        if self.source != "imu" and e.position_kind == "none":
            fresh = False
        pose = BodyPose(
            t_s, e.position_ned_m, e.q_ned_from_frd, e.velocity_ned_m_s, e.rates_frd_rad_s
        )
        if fresh:
            self.recent.append(pose)
        else:
            self.recent.clear()
        return pose, fresh


def make_estimator(cfg: Config) -> Any:
    """The filter for the configured pose source (estimators package)."""
    if cfg.pose.source == "imu":
        from estimators.imu_translation import ImuTranslation

        # external IMU samples come in the sensor frame: FRD ← base ← IMU (mount, config)
        q_frd_from_imu = tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu)
        est = ImuTranslation(
            q_frd_from_sensor=q_frd_from_imu,
            crossover_hz=cfg.pose.imu_crossover_hz,
            dc_block_hz=cfg.pose.imu_crossover_hz / 5.0,
            settle_s=cfg.pose.imu_settle_s,
        )
        est.set_stale_after_s(cfg.safety.pose_stale_s)  # what ARM_POSE_TMO_S shows
        return est
    from estimators.pose_filter import PoseFilter

    sigma = 0.0005 if cfg.pose.source == "mocap" else 0.01
    return PoseFilter(position_sigma_m=sigma, stale_after_s=cfg.safety.pose_stale_s)


# ------------------------------------------------------------------------------ loop stats


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    servo_errors: int = 0
    consecutive_servo_errors: int = 0
    nonfinite_goals: int = 0  # non-finite servo goals caught before the bus (should stay 0)
    max_late_s: float = 0.0
    compute_s: list[float] = field(default_factory=list)
    pose_to_write_s: list[float] = field(default_factory=list)
    keep: int = 20000

    def add_compute(self, s: float) -> None:
        if len(self.compute_s) < self.keep:
            self.compute_s.append(s)

    def add_latency(self, s: float) -> None:
        if len(self.pose_to_write_s) < self.keep:
            self.pose_to_write_s.append(s)


# ------------------------------------------------------------------------------ the service


class CompanionService:
    """The control loop + the ArmCommandHandler the MAVLink component calls."""

    def __init__(
        self,
        cfg: Config,
        servos: ServoPort,
        *,
        poll_samples: Callable[[float], list[Any]] | None = None,
        wait_fds: Sequence[int] = (),
        link: Any = None,
        component: Any = None,
        estimator: Any = None,
        tick_log: TickLogWriter | None = None,
        tlog: TlogWriter | None = None,
        clock: Callable[[], float] = time.monotonic,
        pose_sync: bool = True,
        log_events: collections.deque[str] | None = None,
    ) -> None:
        self.cfg = cfg
        self.servos = servos
        self.geometry: Geometry = cfg.geometry
        self.clock = clock
        self.link = link
        self.component = component
        self.poll_samples = poll_samples
        self.wait_fds = list(wait_fds)
        self.tick_log = tick_log
        self.tlog = tlog
        # texts the log writers' threads report (disk full, records dropped): the loop turns
        # each into one event (log line + STATUSTEXT) at its next tick
        self.log_events: collections.deque[str] = (
            log_events if log_events is not None else collections.deque(maxlen=64)
        )
        self.pose_sync = pose_sync
        self.period_s = 1.0 / cfg.control.rate_hz
        c = cfg.control
        self.controller_kind = c.controller
        ours = c.controller == "ours"
        self.ctl = ControllerSettings(
            geometry=cfg.geometry,
            base_position_frd_m=cfg.mount.base_position_frd_m,
            q_frd_from_base=cfg.mount.q_frd_from_base,
            workspace_margin_m=c.workspace_margin_m,
            max_speed_m_s=c.max_speed_m_s,
            max_accel_m_s2=c.max_accel_m_s2,
            joint_min_rad=cfg.servos.joint_min_rad,
            joint_max_rad=cfg.servos.joint_max_rad,
            feedforward=c.feedforward and ours,
            motion_limit=c.controller != "thesis",  # the thesis's way has no limiter
            **(_servo_model_ff(cfg) if ours else {}),
        )
        self.modes = ModeMachine(
            ModeSettings(
                stow_position_m=c.stow_position_m,
                transition_speed_m_s=cfg.safety.transition_speed_m_s,
                stow_after_stale_s=cfg.safety.stow_after_stale_s,
                auto_stow_on_landed=cfg.safety.auto_stow_on_landed,
                auto_stow_on_disarmed=cfg.safety.auto_stow_on_disarmed,
                fault_policy=cfg.servos.fault_policy,
            ),
            start_mode=ArmMode[c.start_mode.upper()],
        )
        if c.goal_world_ned_m is not None:
            self.modes.set_goal_world(c.goal_world_ned_m)
        self.pose = PoseKeeper(
            cfg.pose.source,
            estimator if ours else None,
            stale_s=cfg.safety.pose_stale_s,
            imu_frame="imu" if cfg.imu.port else "frd",
            q_frd_from_imu=tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu),
        )
        self.estimator = estimator
        self.reach = ReachEpisodes()  # goal out-of-reach episodes: told once each
        self.working_pose_m = working_pose_of(c, cfg.geometry)  # hold-world from STOWED
        self.stats = LoopStats()
        self.ctl_state: ControllerState | None = None
        self.last_cmd: Command | None = None
        self.arm_state: Any = None
        self.fk_base: Vec3 | None = None
        self.theta_meas: Vec3 | None = None
        self.body_pose: BodyPose | None = None
        self.pose_fresh = False
        self._off_frozen: Vec3 | None = None
        self._alarm_text = ""
        self._servo_alarm = False
        self._torque_on = False
        self._stop_requested = False
        self._stopped = False
        self._lead_s = c.lead_s if c.lead_s >= 0.0 else None
        # a mount change (ARM_MNT_* parameters) waits here for the start of the next tick
        self._pending_mount: tuple[Vec3, tuple[float, float, float, float]] | None = None
        self._last_goal: Vec3 | None = None
        self._last_tick_s: float | None = None
        self._last_servo_warn_s = -math.inf
        self._reconnects_seen = 0
        self._lat_last_rx = -math.inf
        self.t_start = clock()

    # ------------------------------------------------------------ lifecycle

    def start(self, *, attempts: int = 5) -> None:
        """Servo start-up sequence, then one read of where the arm is (retried: a busy bus or
        a slow simulator may miss a reply)."""
        bus = getattr(self.servos, "bus", None)
        loop_timeout = getattr(bus, "timeout_s", None)
        if loop_timeout is not None:
            bus.timeout_s = max(loop_timeout, 0.03)  # start-up is not time-critical
        try:
            for k in range(attempts):
                try:
                    self.servos.start()
                    self._torque_on = True
                    st = self.servos.tick(self._hold_goal_from_present())
                    self._take_arm_state(st)
                    break
                except (ServoTimeoutError, CorruptPacketError):
                    if k == attempts - 1:
                        raise
                    time.sleep(0.2)
        finally:
            bus = getattr(self.servos, "bus", None)  # a reconnect may have replaced it
            if loop_timeout is not None and bus is not None:
                bus.timeout_s = loop_timeout
        th = self.theta_meas or kin.ik_least_travel(self.geometry, self.cfg.control.stow_position_m)
        self.ctl_state = initial_state(self.ctl, th)
        import gc

        gc.collect()
        gc.freeze()  # long-lived objects out of the collector's way: shorter GC pauses

    def _hold_goal_from_present(self) -> Vec3:
        # The servos' goal was set to their present position at start-up; re-sending it is a
        # no-op move. Before the first read we do not know it: read via a zero-move tick.
        if self.theta_meas is not None:
            return self.theta_meas
        start = getattr(self.servos, "present_theta_rad", None)
        if callable(start):
            return start()  # type: ignore[no-any-return]
        bus = getattr(self.servos, "bus", None)
        cal = getattr(self.servos, "calibration", None)
        if bus is not None and cal is not None:
            from drivers.dynamixel.control_table import XM430

            th = [c.theta_rad(bus.read_field(c.servo_id, XM430.PRESENT_POSITION)) for c in cal]
            return (th[0], th[1], th[2])
        return kin.ik_least_travel(self.geometry, self.cfg.control.stow_position_m)

    def request_stop(self) -> None:
        """SIGINT/SIGTERM: stow, then torque off (the loop finishes the sequence)."""
        self._stop_requested = True
        self.modes.shutdown()

    def close(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        try:
            self.servos.stop(
                "torque_off" if self.cfg.servos.stop_policy == "torque_off" else "hold"
            )
        except Exception:  # noqa: BLE001
            log.exception("servo stop failed")
        self._close_logs()

    def _close_logs(self) -> None:
        for closer in (self.tick_log, self.tlog):
            if closer is not None:
                try:
                    closer.close()
                except Exception:  # noqa: BLE001
                    pass

    # ------------------------------------------------------------ the loop

    def run(self, duration_s: float | None = None, *, shutdown_timeout_s: float = 6.0) -> int:
        """Run ticks at the configured rate until stopped or duration_s; then stow (or give
        up after shutdown_timeout_s) and torque off."""
        if self.ctl_state is None:
            self.start()
        try:
            self._run_window(duration_s)
            if not self._stop_requested:
                self.request_stop()
            self._run_window(shutdown_timeout_s, until_stowed=True)
        except BaseException:
            # a broken loop cannot be trusted to hold: torque off whatever stop_policy says
            log.exception("control loop failed: torque off")
            self._torque_off()
            self._stopped = True
            self._close_logs()
            raise
        self.close()
        return 0

    def _run_window(self, duration_s: float | None, *, until_stowed: bool = False) -> None:
        """The fixed-rate loop for duration_s (None: until request_stop)."""
        clock = self.clock
        period = self.period_s
        t0 = clock()
        next_t = t0 + period
        stop_at = None if duration_s is None else t0 + duration_s
        while True:
            now = clock()
            if stop_at is not None and now >= stop_at:
                return
            if until_stowed and self.modes.shutdown_complete(self.fk_base):
                return
            if not until_stowed and self._stop_requested:
                return
            # wait for the deadline in select (pose datagrams are decoded as they arrive)
            fired_by_pose = self._wait_until(next_t)
            now = clock()
            late = now - next_t
            if late > period:
                self.stats.overruns += 1
                next_t = now + period
            else:
                next_t = (now + period) if fired_by_pose else (next_t + period)
            if late > self.stats.max_late_s:
                self.stats.max_late_s = late
            self.tick(now, late=max(0.0, late))

    def _wait_until(self, deadline: float) -> bool:
        """Block until the deadline, consuming samples; True if a new pose cut it short."""
        fds = self.wait_fds
        while True:
            now = self.clock()
            rem = deadline - now
            self._ingest(now)
            if self.pose_sync and self.pose.new_pose:
                return True
            if rem <= 0.0:
                return False
            if fds:
                try:
                    select.select(fds, [], [], rem)
                except (OSError, ValueError):
                    time.sleep(min(rem, 0.001))
            else:
                time.sleep(rem)

    def _ingest(self, now: float) -> None:
        if self.poll_samples is None:
            return
        try:
            samples = self.poll_samples(now)
        except Exception:  # noqa: BLE001 - link errors are logged, never fatal
            log.exception("sample poll failed")
            return
        for s in samples:
            self.pose.feed(s)

    # ------------------------------------------------------------ one tick

    def tick(self, now: float, *, late: float = 0.0) -> Command | None:
        t_begin = self.clock()
        if self._pending_mount is not None:  # ARM_MNT_* sets: all at once, between ticks
            pos, q = self._pending_mount
            self._pending_mount = None
            self.ctl = dataclasses.replace(self.ctl, base_position_frd_m=pos, q_frd_from_base=q)
        self._ingest(now)
        self.pose.new_pose = False
        dt = (
            self.period_s
            if self._last_tick_s is None
            else min(max(now - self._last_tick_s, 1e-4), 0.1)
        )
        self._last_tick_s = now
        if self.ctl_state is None:
            return None
        # 2. pose
        lead = self._lead_s if self._lead_s is not None else self._measured_lead_s()
        if self.controller_kind == "ours":
            pose, fresh = self.pose.estimated_pose(now + lead, now)
        else:
            pose, fresh = self.pose.raw_pose(now)
        self.body_pose, self.pose_fresh = pose, fresh
        link_ok = True if self.link is None else not bool(getattr(self.link, "link_lost", False))
        # 3. mode → target
        world_target: Sample | None = None
        goal_w = self.modes.goal_world_ned_m
        if goal_w is not None and pose is not None and fresh:
            mount_b, mount_q = self.ctl.base_position_frd_m, self.ctl.q_frd_from_base
            if self.controller_kind == "off":
                if self.modes.mode != ArmMode.HOLD_WORLD or self._off_frozen is None:
                    self._off_frozen = base_from_world(goal_w, pose, mount_b, mount_q)
                world_target = Sample(self._off_frozen, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            else:
                g = base_from_world(goal_w, pose, mount_b, mount_q)
                v = None
                if self.controller_kind == "ours":
                    v = base_velocity_from_world(goal_w, pose, mount_b, mount_q)
                world_target = Sample(g, v or (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        out = self.modes.update(
            ModeInputs(
                now_s=now,
                world_target=world_target,
                measured_base_m=self.fk_base,
                pose_fresh=fresh,
                link_ok=link_ok,
                landed=self.pose.landed,
                armed=self.pose.armed,
                servo_alarm=self._servo_alarm,
                alarm_text=self._alarm_text,
            )
        )
        self._servo_alarm = False
        for ev in out.events:
            self._event(now, ev)
        cmd: Command | None = None
        flags = Flags.NONE
        if out.target is None:
            if self._torque_on:
                self._torque_off()
            goal = self.theta_meas or self.ctl_state.theta_rad
            self.ctl_state = initial_state(self.ctl, goal)
        else:
            if not self._torque_on:
                self._torque_on_again()
            tgt = out.target
            gv = tgt.v if self.controller_kind == "ours" else None
            self.ctl_state, cmd = step(
                self.ctl,
                self.ctl_state,
                tgt.p,
                dt,
                goal_v_base_m_s=gv,
                gravity_base_m_s2=self._gravity_base(pose),
            )
            flags = cmd.flags
            goal = cmd.theta_goal_rad
        self._reach_tick(now, cmd)
        if out.pose_stale:
            flags |= Flags.POSE_STALE
        if out.transition:
            flags |= Flags.TRANSITION
        self.last_cmd = cmd
        # 4. servo transaction
        t_write = self.clock()
        self._servo_tick(goal)
        if (
            self.pose.last_rx_s > -math.inf
            and cmd is not None
            and self.pose.last_rx_s > (t_write - 0.5)
        ):
            if self.pose.last_rx_s >= self._lat_last_rx + 1e-9:
                self.stats.add_latency(t_write - self.pose.last_rx_s)
                self._lat_last_rx = self.pose.last_rx_s
        self.stats.ticks += 1
        self.stats.add_compute(t_write - t_begin)
        # 5. telemetry and log
        while self.log_events:
            self._event(now, self.log_events.popleft())
        if self.component is not None:
            try:
                self.component.service(now)
            except Exception:  # noqa: BLE001
                log.exception("component service failed")
        if self.tick_log is not None:
            self._log_tick(now, out.mode, flags, cmd, goal, dt, late)
        return cmd

    def _reach_tick(self, now: float, cmd: Command | None) -> None:
        """Out-of-reach episodes: one STATUSTEXT when one begins, a log line when it ends."""
        out_of_reach = (
            cmd is not None
            and self.modes.mode in (ArmMode.HOLD_WORLD, ArmMode.HOLD_BODY, ArmMode.TRACK)
            and bool(cmd.flags & (Flags.CLAMPED_WORKSPACE | Flags.JOINT_LIMITED))
        )
        short = math.dist(cmd.goal_base_m, cmd.clamped_base_m) if out_of_reach and cmd else 0.0
        start, end = self.reach.update(now, out_of_reach, short)
        if start is not None:
            self._event(now, start)
        if end is not None:
            log.info("%s", end)
            if self.tick_log is not None:
                self.tick_log.event(now, end)

    def _gravity_base(self, pose: BodyPose | None) -> Vec3:
        """Gravity in the base frame, R_base←frd R_frd←ned (0, 0, g); the drone level when
        there is no attitude."""
        g: Vec3 = (0.0, 0.0, 9.80665)
        if pose is not None:
            g = tf.rotate(tf.conjugate(pose.q_ned_from_frd), g)
        return tf.rotate(tf.conjugate(self.ctl.q_frd_from_base), g)

    def _measured_lead_s(self) -> float:
        # loop latency: compute from tick start to the write, measured (median of recent)
        cs = self.stats.compute_s
        loop = sorted(cs[-50:])[len(cs[-50:]) // 2] if cs else 0.001
        return loop + (0.0 if self.ctl.feedforward else self.cfg.control.servo_lag_s)

    def _servo_tick(self, goal: Sequence[float]) -> None:
        if not all(math.isfinite(float(g)) for g in goal):
            # last line of defence: never a NaN/inf on the bus; keep the last finite goal
            self.stats.nonfinite_goals += 1
            if self.stats.nonfinite_goals == 1 or self.stats.nonfinite_goals % 1000 == 0:
                log.error("non-finite servo goal %r replaced by the last one", tuple(goal))
            goal = self._last_goal or self.theta_meas or self.ctl_state.theta_rad  # type: ignore[union-attr]
            if not all(math.isfinite(float(g)) for g in goal):
                return
        self._last_goal = (float(goal[0]), float(goal[1]), float(goal[2]))
        try:
            st = self.servos.tick(goal)
            self.stats.consecutive_servo_errors = 0
            self._take_arm_state(st)
            self._note_reconnect()
        except HardwareAlarmError as e:
            self._servo_alarm = True
            self._alarm_text = f"servo alarm: {e}"
            st = getattr(e, "state", None)
            if st is not None:
                self._take_arm_state(st)
        except (DynamixelError, ValueError, OSError) as e:
            self.stats.servo_errors += 1
            self.stats.consecutive_servo_errors += 1
            now = self.clock()
            if now - self._last_servo_warn_s >= 1.0:  # rate-limited: at most one a second
                self._last_servo_warn_s = now
                log.warning("servo tick failed (%d so far): %s", self.stats.servo_errors, e)
            if isinstance(e, PortGoneError):
                self._servo_alarm = True  # FAULT now; ArmServos reopens it in the background
                self._alarm_text = f"servo bus: {e}"
            elif self.stats.consecutive_servo_errors >= MISSED_TRANSACTIONS_FOR_FAULT:
                self._servo_alarm = True
                self._alarm_text = (
                    f"servo bus: {self.stats.consecutive_servo_errors} transactions missed: {e}"
                )

    def _note_reconnect(self) -> None:
        """The servo port came back (ArmServos reopened it and re-ran start-up: goal :=
        present, torque on): the arm is held where it is, still in FAULT until cleared."""
        n = int(getattr(self.servos, "reconnects", 0))
        if n == self._reconnects_seen:
            return
        self._reconnects_seen = n
        self._torque_on = True
        self._event(self.clock(), "servo bus back: arm held; clear the fault to resume")

    def _take_arm_state(self, st: Any) -> None:
        if st is None:
            return
        self.arm_state = st
        th = tuple(float(x) for x in st.theta_rad)
        if all(math.isfinite(x) for x in th):
            self.theta_meas = (th[0], th[1], th[2])
            try:
                self.fk_base = kin.fk(self.geometry, self.theta_meas)
            except kin.KinematicsError:
                self.fk_base = None

    def _torque_off(self) -> None:
        try:
            self.servos.stop("torque_off")
        except Exception:  # noqa: BLE001
            log.exception("torque off failed")
        self._torque_on = False

    def _torque_on_again(self) -> None:
        try:
            self.servos.start()
            self._torque_on = True
            if self.theta_meas is not None:
                self.ctl_state = initial_state(self.ctl, self.theta_meas)
        except Exception as e:  # noqa: BLE001
            log.error("servo start failed: %s", e)
            self._servo_alarm = True
            self._alarm_text = f"servo start failed: {e}"

    def _event(self, now: float, text: str) -> None:
        log.info("%s", text)
        if self.tick_log is not None:
            self.tick_log.event(now, text)
        if self.component is not None:
            try:
                self.component.statustext(text)  # prefixes "ARM: ", chunks long texts
            except Exception:  # noqa: BLE001
                pass

    def _log_tick(
        self,
        now: float,
        mode: ArmMode,
        flags: Flags,
        cmd: Command | None,
        goal: Sequence[float],
        dt: float,
        late: float,
    ) -> None:
        pose = self.body_pose
        ee_w = None
        if pose is not None and self.fk_base is not None:
            ee_w = world_from_base(
                self.fk_base, pose, self.ctl.base_position_frd_m, self.ctl.q_frd_from_base
            )
        assert self.tick_log is not None
        self.tick_log.write(
            TickRecord(
                t=now,
                mode=mode.name,
                flags=int(flags),
                ctl=self.controller_kind,
                goal_b=cmd.goal_base_m if cmd else (math.nan,) * 3,
                lim_b=cmd.limited_base_m if cmd else (math.nan,) * 3,
                th_cmd=(float(goal[0]), float(goal[1]), float(goal[2])),
                th_meas=self.theta_meas,
                fk_b=self.fk_base,
                pose_t=pose.t_s if pose else None,
                pos=pose.position_ned_m if pose else None,
                q=pose.q_ned_from_frd if pose else None,
                goal_w=self.modes.goal_world_ned_m,
                ee_w=ee_w,
                dt=dt,
                late=late,
                ovr=self.stats.overruns,
                tm=getattr(self.arm_state, "t_s", None),
            )
        )

    # ------------------------------------------------------------ ArmCommandHandler

    def _reachable(self, p_base: Vec3) -> bool:
        return kin.workspace_margin_m(self.geometry, p_base) >= self.ctl.workspace_margin_m

    def set_mode(self, mode: ArmMode) -> CommandResult:
        mode = ArmMode(mode)
        if mode == ArmMode.HOLD_WORLD and self.modes.goal_world_ned_m is None:
            r = self.hold_current()
            if not r.ok or r.reason:
                return r
            return accepted("holding the current position in the world")
        return self.modes.request_mode(mode, pose_fresh=self.pose_fresh)

    def set_goal(self, frame: GoalFrame, xyz_m: Vec3) -> CommandResult:
        xyz = (float(xyz_m[0]), float(xyz_m[1]), float(xyz_m[2]))
        if not all(math.isfinite(c) for c in xyz):
            return denied("goal is not finite")
        if GoalFrame(frame) == GoalFrame.BASE:
            if not self._reachable(xyz):
                return denied(f"goal {xyz} is outside the workspace (margin included)")
            return self.modes.set_goal_base(xyz)
        pose = self.body_pose
        if pose is None or not self.pose_fresh:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        g = base_from_world(xyz, pose, self.ctl.base_position_frd_m, self.ctl.q_frd_from_base)
        if not self._reachable(g):
            return denied("world goal is outside the workspace from the current pose")
        return self.modes.set_goal_world(xyz)

    def hold_current(self) -> CommandResult:
        pose = self.body_pose
        if pose is None or not self.pose_fresh:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "pose is stale")
        # what was commanded, not the measured plate: under load the plate sags below its
        # command, and holding the sagged point would command a sag on top of it (issue 13)
        p = (self.modes.last_target_m() if self._torque_on else None) or self.fk_base
        note = ""
        if self.modes.mode == ArmMode.STOWED:
            # the stow point is near the top of the workspace: a small descent would push the
            # goal into the base plane. Hold the world point at the working pose instead.
            p = self.working_pose_m
            note = (
                "from STOWED: moving to the working pose "
                f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, holding the world point there"
            )
        if p is None:
            return CommandResult(MavResult.TEMPORARILY_REJECTED, "arm position unknown")
        if self.modes.mode == ArmMode.FAULT:
            return self.modes.request_mode(ArmMode.HOLD_WORLD, pose_fresh=True)
        goal = world_from_base(p, pose, self.ctl.base_position_frd_m, self.ctl.q_frd_from_base)
        if self.controller_kind == "ours":  # a fixed-lag average, not one pose sample
            mount_b, mount_q = self.ctl.base_position_frd_m, self.ctl.q_frd_from_base
            avg = capture_world_point(p, self.pose.recent, pose.t_s, mount_b, mount_q)
            goal = avg if avg is not None else goal
        self.modes.set_goal_world(goal)
        self._off_frozen = None
        r = self.modes.request_mode(ArmMode.HOLD_WORLD, pose_fresh=True)
        return accepted(note) if r.ok and note else r

    def start_trajectory(
        self, kind: TrajectoryKind, *, duration_s: float, amplitude_scale: float
    ) -> CommandResult:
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
        return self.modes.start_trajectory(traj, self.clock())

    def stop_trajectory(self) -> CommandResult:
        return self.modes.stop_trajectory()

    def clear_fault(self) -> CommandResult:
        if getattr(self.servos, "port_gone", False):
            return CommandResult(
                MavResult.TEMPORARILY_REJECTED, "servo bus is gone: waiting for it to come back"
            )
        latched = self._latched_alarms()
        if latched:
            # the servo still reports it: clearing now would only fault again on the next read
            return denied(f"servo alarm still latched ({latched}): reboot the servos first")
        self._servo_alarm = False  # re-raised by the next servo read if still present
        self.stats.consecutive_servo_errors = 0
        return self.modes.clear_fault(self.fk_base)

    def _latched_alarms(self) -> str:
        """The hardware-error bits the latest servo read reported, as text ('' if none)."""
        hw = getattr(self.arm_state, "hardware_error", None) or ()
        ids = list(getattr(self.servos, "ids", ())) or [1, 2, 3]
        parts = []
        for k, bits in enumerate(hw):
            if bits:
                sid = ids[k] if k < len(ids) else k + 1
                name = getattr(bits, "name", None) or f"0x{int(bits):02x}"
                parts.append(f"servo {sid}: {name}")
        return ", ".join(parts)

    def reboot_servos(self) -> CommandResult:
        bus = getattr(self.servos, "bus", None)
        if bus is None:
            return CommandResult(MavResult.UNSUPPORTED, "no bus to reboot")
        try:
            for sid in getattr(self.servos, "ids", ()):
                bus.reboot(sid)
            self._torque_on = False
        except Exception as e:  # noqa: BLE001
            return CommandResult(MavResult.FAILED, f"reboot failed: {e}")
        return accepted("servos rebooted; clear the fault to resume")

    def state(self) -> ArmStateReport:
        th = self.theta_meas or (self.ctl_state.theta_rad if self.ctl_state else (0.0, 0.0, 0.0))
        ee_b = self.fk_base or (0.0, 0.0, 0.0)
        pose = self.body_pose
        ee_w = None
        if pose is not None and self.fk_base is not None:
            ee_w = world_from_base(
                self.fk_base, pose, self.ctl.base_position_frd_m, self.ctl.q_frd_from_base
            )
        goal_w = self.modes.goal_world_ned_m
        err = None
        if goal_w is not None and ee_w is not None:
            err = (goal_w[0] - ee_w[0], goal_w[1] - ee_w[1], goal_w[2] - ee_w[2])
        faults = self.modes.faults
        if not self.pose_fresh and self.modes.mode == ArmMode.HOLD_WORLD:
            faults |= ArmFault.POSE_LOST
        if self.reach.clamped:
            faults |= ArmFault.IK_INFEASIBLE  # the goal is clamped to the nearest reachable
        return ArmStateReport(
            mode=self.modes.mode,
            faults=faults,
            joint_angles_rad=th,
            ee_base_m=ee_b,
            ee_world_ned_m=ee_w,
            goal_base_m=self.last_cmd.goal_base_m if self.last_cmd else None,
            goal_world_ned_m=goal_w,
            error_m=err,
            pose_stale=not self.pose_fresh,
            trajectory_active=self.modes.trajectory is not None,
            fault_text=self.modes.fault_text,
            extra={
                "overruns": float(self.stats.overruns),
                "ticks": float(self.stats.ticks),
                **self._achieved_rates_hz(),
            },
        )

    def _achieved_rates_hz(self) -> dict[str, float]:
        """``rate_<MESSAGE>_hz``: the rate each configured autopilot stream arrives at."""
        rs = getattr(self.link, "rate_status", None)
        return {} if rs is None else {f"rate_{r.name}_hz": r.measured_hz for r in rs()}


def _stream_report(link: Any) -> dict[str, dict[str, Any]] | None:
    """Per configured autopilot stream: what was asked, what arrives (the achieved rate) and
    its state (``AutopilotLink.rate_status``), for the run summary."""
    if link is None or not hasattr(link, "rate_status"):
        return None
    return {
        r.name: {
            "message": r.message,
            "asked_hz": r.asked_hz,
            "measured_hz": round(r.measured_hz, 1),
            "state": r.state,
        }
        for r in link.rate_status()
    }


# ------------------------------------------------------------------------------ composition


def _servo_model_ff(cfg: Config) -> dict[str, Any]:
    """Feed-forward terms from the servo model: K = stiffness of the position loop,
    τ₁ = b/K with b = τ_stall/ω_no_load (back-EMF), τ₂ = J/K (rotor inertia)."""
    from .controller import servo_stiffness_nm_rad

    s, c = cfg.servos, cfg.control
    k = servo_stiffness_nm_rad(s.position_p_gain, s.stall_torque_nm)
    if k <= 0.0:
        return {
            "servo_lag_s": max(c.servo_lag_s, 0.0),
            "servo_accel_ff_s2": max(c.servo_accel_ff_s2, 0.0),
        }
    b = s.stall_torque_nm / (s.no_load_speed_rpm * 2.0 * math.pi / 60.0)
    return {
        "servo_lag_s": c.servo_lag_s if c.servo_lag_s >= 0.0 else b / k,
        "servo_accel_ff_s2": (
            c.servo_accel_ff_s2 if c.servo_accel_ff_s2 >= 0.0 else s.rotor_inertia_kg_m2 / k
        ),
        "servo_stiffness_nm_rad": k if c.load_feedforward else 0.0,
        "friction_nm": s.friction_nm if c.load_feedforward else 0.0,
    }


def _servos_from_config(cfg: Config) -> Any:
    from drivers.dynamixel.arm import ArmServos, JointCalibration, ServoGains
    from drivers.dynamixel.bus import DynamixelBus, open_transport

    s = cfg.servos

    def make_bus() -> Any:
        return DynamixelBus(open_transport(s.port, s.baud), baudrate=s.baud, timeout_s=s.timeout_s)

    cal = [
        JointCalibration(
            servo_id=sid,
            zero_offset_ticks=z,
            direction=d,
            min_rad=s.joint_min_rad,
            max_rad=s.joint_max_rad,
        )
        for sid, z, d in zip(s.ids, s.zero_offset_ticks, s.direction, strict=True)
    ]
    gains = ServoGains(
        position_p=s.position_p_gain,
        position_i=s.position_i_gain,
        position_d=s.position_d_gain,
        profile_velocity=s.profile_velocity,
        profile_acceleration=s.profile_acceleration,
        bus_watchdog_s=s.watchdog_s,
    )
    return ArmServos(
        make_bus(),
        cal,
        gains,
        stop_policy=s.stop_policy,  # type: ignore[arg-type]
        models=s.model_numbers,
        reconnect=make_bus,
    )


def build_service(cfg: Config, *, log_dir: str | None = None) -> CompanionService:
    """Build every part from the config (the composition root). Raises ServiceError."""
    folder = Path(log_dir or cfg.log.folder)
    if cfg.log.tick_log or cfg.log.tlog:
        check_log_folder(folder)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_events: collections.deque[str] = collections.deque(maxlen=64)
    lk: dict[str, Any] = {
        "max_bytes": max(1, int(cfg.log.max_file_mb * 2**20)),
        "max_files": cfg.log.max_files,
        "capacity": cfg.log.queue_records,
        "on_event": log_events.append,  # deque.append: safe from the writer threads
    }
    tick_log = None
    if cfg.log.tick_log:
        from .config import config_to_dict

        header = {
            "config": config_to_dict(cfg),
            "started_monotonic_s": time.monotonic(),
            "wall_minus_monotonic_s": time.time() - time.monotonic(),
        }
        if cfg.log.format == "mcap":
            from .mcap_log import open_mcap_tick_log

            tick_log = open_mcap_tick_log(  # type: ignore[assignment]
                folder / f"ticks-{stamp}-{os.getpid()}.mcap", header, **lk
            )
        else:
            tick_log = TickLogWriter(
                folder / f"ticks-{stamp}-{os.getpid()}.jsonl", header=header, **lk
            )
    try:
        servos = _servos_from_config(cfg)
    except Exception as e:
        if tick_log is not None:
            tick_log.close()
        raise ServiceError(f"servos: {e}") from e
    estimator = make_estimator(cfg) if cfg.control.controller == "ours" else None

    # MAVLink: one connection shared by the autopilot link and the arm component
    from drivers.mavlink.link import AutopilotLink, open_connection

    try:
        key = cfg.signing_key()
    except ValueError as e:  # the key file changed since the config was checked
        raise ServiceError(str(e)) from e
    url = cfg.autopilot.url
    if not url.startswith(("udp", "tcp")) and "," not in url:
        url = f"{url},{cfg.autopilot.baud}"
    try:
        conn = open_connection(
            url,
            source_system=cfg.mavlink.system_id,
            source_component=cfg.mavlink.component_id,
            signing_key=key,
            accept_unsigned_telemetry=cfg.mavlink.accept_unsigned_telemetry,
            baud=cfg.autopilot.baud,
            connect_wait_s=None,  # tcp: wait for an autopilot that boots after us
        )
    except Exception as e:
        raise ServiceError(f"autopilot link: {e}") from e
    from .link_policy import log_link_policy

    log_link_policy(cfg)
    tlog = None
    if cfg.log.tlog:
        tlog = TlogWriter(folder / f"mav-{stamp}-{os.getpid()}.tlog", **lk)

    rates = {k: v for k, v in cfg.autopilot.rates.items() if v > 0}
    holder: dict[str, Any] = {}

    def sink(msg: Any, rx: float) -> None:
        comp = holder.get("component")
        if comp is not None:
            comp.handle_message(msg, rx)

    from .mavlink_component import WANTED_IDS

    link = AutopilotLink(
        conn,
        rates_hz=rates,
        link_timeout_s=cfg.autopilot.link_timeout_s,
        other_sink=sink,
        other_ids=WANTED_IDS,
    )
    if tlog is not None:  # every frame in and out, also those the fast path skips
        link.record_frames(tlog.record)
    imu_reader = None
    if cfg.pose.source == "imu" and cfg.imu.port:
        try:
            imu_reader = _imu_reader(cfg)
        except ServiceError:
            raise
        except Exception as e:  # noqa: BLE001 - serial errors of every kind
            raise ServiceError(f"imu: cannot open {cfg.imu.port}: {e}") from e

    lever = _imu_lever_arm(cfg) if imu_reader is not None else None

    def poll(_now: float) -> list[Any]:
        out = link.poll(0.0, until_sample=True)
        if imu_reader is not None:
            samples = imu_reader.poll()
            out.extend(samples if lever is None else [lever.apply(x) for x in samples])
        return out

    fds = [link.reader.fileno()]
    if imu_reader is not None and hasattr(imu_reader, "fileno"):
        fds.append(imu_reader.fileno())
    svc = CompanionService(
        cfg,
        servos,
        poll_samples=poll,
        wait_fds=fds,
        link=link,
        estimator=estimator,
        tick_log=tick_log,
        tlog=tlog,
        log_events=log_events,
    )
    comp = attach_component(svc, cfg, conn)
    holder["component"] = comp
    return svc


def check_log_folder(folder: Path) -> None:
    """Create the log folder and write a probe file there; LogFolderError (one line) when
    that fails (a path in /proc, a path that is a file, a read-only or full filesystem)."""
    probe = folder / f".write-probe-{os.getpid()}"
    try:
        if folder.exists() and not folder.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, "it is not a directory")
        folder.mkdir(parents=True, exist_ok=True)
        with probe.open("wb") as fh:
            fh.write(b"probe\n")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as e:
        why = e.strerror or str(e)
        raise LogFolderError(f"log folder {str(folder)!r} cannot be written: {why}") from e
    finally:
        try:
            probe.unlink()
        except OSError:
            pass


def attach_component(svc: CompanionService, cfg: Config, conn: Any) -> Any:
    """The arm's MAVLink component on ``conn`` with its parameters wired to ``svc``
    (``svc.component`` is set). Parameter values: the config's, overridden by accepted
    sets saved in ``params.toml`` beside the config file (writable parameters only: a
    read-only one always shows what the service runs with). Stored values are applied
    through the same functions a PARAM_SET uses, once the component exists."""
    from .mavlink_component import ArmComponent
    from .params import ParamStore, TomlParamFile, default_param_defs

    persist = None
    stored: dict[str, float] = {}
    values = _param_values(cfg)
    if cfg.source_path:
        # accepted PARAM_SETs persist beside the config (params.toml), loaded at start-up
        persist = TomlParamFile(Path(cfg.source_path).with_name("params.toml"))
        try:
            stored = persist.load()
        except Exception as e:  # noqa: BLE001
            log.warning("ignoring stored parameters: %s", e)
            stored = {}
        defs = {d.name: d for d in default_param_defs()}
        for k, v in list(stored.items()):
            d = defs.get(k)
            why = "unknown" if d is None else ("read-only" if d.read_only else d.check(v))
            if why:
                log.warning("%s: ignoring stored %s = %g: %s", persist.path, k, v, why)
                del stored[k]
        values.update(stored)
    apply = _param_apply(svc)
    params = ParamStore(default_param_defs(apply), values=values, persist=persist)
    comp = ArmComponent(
        conn,
        system_id=cfg.mavlink.system_id,
        component_id=cfg.mavlink.component_id,
        handler=svc,
        params=params,
        allowed_system_ids=cfg.mavlink.allowed_system_ids or None,
        state_rate_hz=params.get("ARM_STATE_HZ"),
    )
    svc.component = comp
    for name in stored:
        if name in apply:
            try:
                apply[name](params.get(name))  # a stored set overrides the config
            except Exception as e:  # noqa: BLE001 - e.g. a mount the IMU filter cannot take
                log.warning("stored parameter %s not applied: %s", name, e)
    return comp


def _imu_reader(cfg: Config) -> Any:
    """The external IMU (drivers.imu): an object with poll() -> [ImuSample] and fileno(),
    its output configured (or verified, ``[imu] configure = false``) before the servos
    are started; a device that does not answer or differs raises ServiceError."""
    from drivers.imu import open_imu
    from drivers.imu.mti import start_device
    from drivers.imu.xsens import XbusError

    reader = open_imu(cfg.imu.port, baud=cfg.imu.baud, q_base_from_imu=cfg.imu.q_base_from_imu)
    try:
        line = start_device(
            reader.transport,
            rate_hz=cfg.imu.rate_hz,
            configure=cfg.imu.configure,
            baud=cfg.imu.baud,
        )
        log.info("imu: %s", line)
    except XbusError as e:
        reader.close()
        raise ServiceError(f"imu: {cfg.imu.port}: {e}") from e
    return reader


def _imu_lever_arm(cfg: Config) -> Any:
    """The lever-arm correction for the external IMU's samples (frame "imu"), or None.

    r (from the drone's FRD origin to the IMU) = mount position + R_frd←base · [imu]
    position_base_m, expressed in the IMU frame; the corrected specific force is the FRD
    origin's, the point whose pose the service uses."""
    if cfg.imu.position_base_m is None:
        return None
    from drivers.imu.convert import LeverArm

    r_frd = tuple(
        a + b
        for a, b in zip(
            cfg.mount.base_position_frd_m,
            tf.rotate(cfg.mount.q_frd_from_base, cfg.imu.position_base_m),
            strict=True,
        )
    )
    q_frd_from_imu = tf.multiply(cfg.mount.q_frd_from_base, cfg.imu.q_base_from_imu)
    return LeverArm(tf.rotate(tf.conjugate(q_frd_from_imu), r_frd))


def _param_values(cfg: Config) -> dict[str, float]:
    c = cfg.control
    vals = {
        "ARM_LOOP_HZ": float(round(c.rate_hz)),
        "ARM_STATE_HZ": float(max(1, min(100, round(cfg.mavlink.state_rate_hz)))),
        "ARM_POSE_TMO_S": cfg.safety.pose_stale_s,
        "ARM_LINK_TMO_S": cfg.autopilot.link_timeout_s,
        "ARM_VMAX_M_S": c.max_speed_m_s,
        "ARM_AMAX_M_S2": c.max_accel_m_s2,
        "ARM_MNT_X_M": cfg.mount.base_position_frd_m[0],
        "ARM_MNT_Y_M": cfg.mount.base_position_frd_m[1],
        "ARM_MNT_Z_M": cfg.mount.base_position_frd_m[2],
        "ARM_LEAD_S": c.lead_s if c.lead_s >= 0.0 else -1.0,  # -1: measured
    }
    if vals["ARM_STATE_HZ"] != cfg.mavlink.state_rate_hz:
        log.warning(
            "mavlink.state_rate_hz %g: state telemetry runs at %g Hz (ARM_STATE_HZ: 1..100)",
            cfg.mavlink.state_rate_hz,
            vals["ARM_STATE_HZ"],
        )
    roll, pitch, yaw = tf.to_euler_zyx(cfg.mount.q_frd_from_base)
    vals["ARM_MNT_ROLL_D"] = math.degrees(roll)
    vals["ARM_MNT_PITCH_D"] = math.degrees(pitch)
    vals["ARM_MNT_YAW_D"] = math.degrees(yaw)
    from .params import default_param_defs

    defs = {d.name: d for d in default_param_defs()}
    return {k: v for k, v in vals.items() if k in defs and not defs[k].check(v)}


def _param_apply(svc: CompanionService) -> dict[str, Callable[[float], None]]:
    """The live parameters: name → function pushing a new value into ``svc``. All run in
    the loop's thread (a PARAM_SET is handled while the loop polls its socket, before a
    tick computes anything), so a tick sees either the old value or the new one. Read-only
    parameters (ARM_LOOP_HZ, ARM_STOW_ON_LOSS) have none."""
    import dataclasses

    def set_ctl(**kw: Any) -> None:
        svc.ctl = dataclasses.replace(svc.ctl, **kw)

    def lead(v: float) -> None:
        svc._lead_s = v if v >= 0.0 else None  # -1: measured

    # the mount as six numbers; a set replaces one and queues the whole mount for the next
    # tick (applied atomically between ticks, never half-way through one)
    m_pos = svc.ctl.base_position_frd_m
    m_rpy = [math.degrees(a) for a in tf.to_euler_zyx(svc.ctl.q_frd_from_base)]
    mount = [m_pos[0], m_pos[1], m_pos[2], m_rpy[0], m_rpy[1], m_rpy[2]]

    def set_mount(k: int, v: float) -> None:
        fixed = k >= 3 or svc.cfg.imu.position_base_m is not None
        if fixed and svc.cfg.pose.source == "imu" and abs(v - mount[k]) > 1e-6:
            # the IMU filter's sensor rotation (FRD <- base <- IMU) and lever arm are fixed
            raise ValueError("pose source imu: the IMU mounting is read-only (restart)")
        mount[k] = v
        q = tf.from_euler_zyx(*(math.radians(a) for a in mount[3:]))
        svc._pending_mount = ((mount[0], mount[1], mount[2]), tf.normalize(q))

    def mount_fn(k: int) -> Callable[[float], None]:
        return lambda v: set_mount(k, v)

    def state_rate(v: float) -> None:
        # the component is created after its parameters (attach_component): none yet, or
        # none at all (a service without MAVLink), means nothing is sent at any rate
        if svc.component is not None:
            svc.component.set_state_rate_hz(v)

    def pose_timeout(v: float) -> None:
        # both staleness limits at once, in the loop's thread: the raw pose's (thesis) and
        # the filter's own (ours); the filter checks the value first, so a refused set
        # changes neither
        setter = getattr(svc.estimator, "set_stale_after_s", None)
        if setter is not None:
            setter(v)
        svc.pose.stale_s = v

    def link_timeout(v: float) -> None:
        if svc.link is not None:  # AutopilotLink: checked at its next housekeeping (10 ms)
            svc.link.link_timeout_s = v

    return {
        "ARM_VMAX_M_S": lambda v: set_ctl(max_speed_m_s=v),
        "ARM_AMAX_M_S2": lambda v: set_ctl(max_accel_m_s2=v),
        "ARM_LEAD_S": lead,
        "ARM_MNT_X_M": mount_fn(0),
        "ARM_MNT_Y_M": mount_fn(1),
        "ARM_MNT_Z_M": mount_fn(2),
        "ARM_MNT_ROLL_D": mount_fn(3),
        "ARM_MNT_PITCH_D": mount_fn(4),
        "ARM_MNT_YAW_D": mount_fn(5),
        "ARM_POSE_TMO_S": pose_timeout,
        "ARM_STATE_HZ": state_rate,
        "ARM_LINK_TMO_S": link_timeout,
    }


def run_service(
    cfg: Config,
    *,
    duration_s: float | None = None,
    log_dir: str | None = None,
    view: tuple[str, int] | None = None,
) -> int:
    """`delta-companion run`: build, run until SIGINT/SIGTERM (or duration), stow, torque off;
    with ``view`` = (host, port) also serve the live view (companion.view)."""
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        svc = build_service(cfg, log_dir=log_dir)
    except ServiceError as e:
        print(f"delta-companion run: {e}", file=sys.stderr)
        return 2 if isinstance(e, LogFolderError) else 1
    if view is not None:
        from .view.attach import attach_view

        try:
            attach_view(svc, cfg, *view)
        except OSError as e:
            print(f"delta-companion run: view: cannot serve on {view}: {e}", file=sys.stderr)
            svc.close()
            return 1

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal %d: stowing, then torque off", signum)
        svc.request_stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            svc.start()
        except Exception as e:  # noqa: BLE001
            print(f"delta-companion run: servo start-up failed: {e}", file=sys.stderr)
            svc.close()
            return 1
        try:
            rc = svc.run(duration_s)
        except Exception as e:  # noqa: BLE001 - run() has already torqued the servos off
            print(f"delta-companion run: control loop failed: {e!r} (torque off)", file=sys.stderr)
            rc = 1
    finally:
        svc.close()
        for s, h in old.items():
            signal.signal(s, h)
    st = svc.stats
    cs = sorted(st.compute_s)
    summary = {
        "ticks": st.ticks,
        "overruns": st.overruns,
        "servo_errors": st.servo_errors,
        "compute_ms_p50": 1e3 * cs[len(cs) // 2] if cs else None,
        "tick_log": str(svc.tick_log.path) if svc.tick_log and svc.tick_log.path else None,
        "streams": _stream_report(svc.link),
    }
    import json

    print(json.dumps(summary), flush=True)
    return rc
