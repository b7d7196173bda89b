"""The control loop: :class:`ControlLoop`, the scheduler and the tick.

It owns nothing it did not receive: ``companion.service`` (the composition root:
``build_loop``, ``build_service``) builds the controller settings, mode machine, pose keeper,
transports and logs and passes them in; a test passes a simulated servo chain or a fake link.
Its jobs beside the tick are each another object's: the pose source
(``companion.control.pose_source``), command handling (``companion.control.arm_commands``,
``loop.commands``, handed to the MAVLink component by the builder), the servo fault policy
(``companion.control.servo_faults``, ``loop.faults``).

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

Over 600 lines because the tick and its scheduler are one job: the wait between ticks is
where poses arrive and re-phase the next tick, and the tick's steps share its state; what
is not the tick (the hold point's refinement, the tick's cost, servo faults, commands) is in
modules of its own.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import logging
import math
import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from companion import kin
from companion.config import Config
from companion.control import tick_cost as tc
from companion.control.arm_api import (
    ArmMode,
)
from companion.control.axis_gain import partial_goal, partial_velocity
from companion.control.controller import (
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
from companion.control.hold_refine import HoldRefiner
from companion.control.modes import ModeInputs, ModeMachine
from companion.control.pose_source import PoseKeeper
from companion.control.reach import ReachEpisodes
from companion.control.servo_faults import ServoFaultPolicy
from companion.control.touch import TouchInputs, TouchSession
from companion.control.trajectories import Sample
from companion.logs.ticklog import TickLogWriter, TickRecord, TlogWriter
from drivers.dynamixel.bus import (
    CorruptPacketError,
    DynamixelError,
    HardwareAlarmError,
    ServoTimeoutError,
)
from kinematics import transforms as tf
from kinematics.geometry import Geometry
from kinematics.transforms import Quat, Vec3

__all__ = ["ServoPort", "LoopStats", "ControlLoop"]

log = logging.getLogger(__name__)

_MAV_SEVERITY_WARNING = 4
# a goal out of reach (Flags bits, as an int: IntFlag operations are slow)
_OUT_OF_REACH = int(Flags.CLAMPED_WORKSPACE | Flags.JOINT_LIMITED)
_isfinite = math.isfinite


# capture → its refinements: 0, the fit through the estimates; 1, the smoothing of the samples


_MOVING_RAD_S = 0.005  # a reference moving faster than this moves its servo


class ServoPort(Protocol):
    """What the loop needs from the servos (``drivers.dynamixel.arm.ArmServos``)."""

    def start(self) -> None: ...

    def tick(self, theta_goal_rad: Sequence[float]) -> Any: ...

    def stop(self, policy: Any = None) -> None: ...


# ------------------------------------------------------------------------------ loop stats


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    servo_errors: int = 0
    consecutive_servo_errors: int = 0
    nonfinite_goals: int = 0  # non-finite servo goals caught before the bus (should stay 0)
    max_late_s: float = 0.0
    compute_s: list[float] = field(default_factory=list)  # the first `keep` ticks'
    # the last 50 ticks' (the measured lead), however long the run, and the same sorted
    recent_compute_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=50)
    )
    _recent_sorted: list[float] = field(default_factory=list)
    pose_to_write_s: list[float] = field(default_factory=list)
    keep: int = 20000

    def add_compute(self, s: float) -> None:
        recent, srt = self.recent_compute_s, self._recent_sorted
        if len(recent) == recent.maxlen:  # the oldest leaves the sorted copy too
            del srt[bisect.bisect_left(srt, recent[0])]
        recent.append(s)
        bisect.insort(srt, s)
        if len(self.compute_s) < self.keep:
            self.compute_s.append(s)

    def recent_compute_median_s(self) -> float | None:
        """The median of the last 50 ticks' compute time (a running median: no sort per
        tick); None before the first."""
        srt = self._recent_sorted
        return srt[len(srt) // 2] if srt else None

    def add_latency(self, s: float) -> None:
        if len(self.pose_to_write_s) < self.keep:
            self.pose_to_write_s.append(s)


# ------------------------------------------------------------------------------ the service


class ControlLoop:
    """The scheduler and the tick, over the parts the builder (``companion.service``) gives it."""

    def __init__(
        self,
        cfg: Config,
        servos: ServoPort,
        *,
        ctl: ControllerSettings,
        modes: ModeMachine,
        pose: PoseKeeper,
        working_pose_m: Vec3,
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
        touch: TouchSession | None = None,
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
        # ours' τ₁ while following a trajectory, when it is not the hold's (servo_lag_track_s)
        self._track_lag_s = (
            c.servo_lag_track_s if c.controller == "ours" and c.servo_lag_track_s >= 0.0 else None
        )
        self._ctl_track: tuple[ControllerSettings, ControllerSettings] | None = None
        # per joint, the sign of the reference's last motion (the side a servo that stopped
        # against friction stands short on: ``capture.held_joint_angles``); 0 before any
        self.approach_sign: list[int] = [0, 0, 0]
        self.ctl = ctl
        self.modes = modes
        self.pose = pose
        self.estimator = estimator
        self.reach = ReachEpisodes()  # goal out-of-reach episodes: told once each
        self.working_pose_m = working_pose_m  # hold-world from STOWED
        self.stats = LoopStats()
        self.touch = touch  # the press against a surface (control.touch), None: no touch
        # CPU and wall time by stage (companion.control.tick_cost); None: not timed
        self.stage_times: tc.StageTimes | None = None
        # the start's look at the board: run() times its first cost_window_s of ticks and
        # says once when the rate leaves under half a period free (tick_cost: what it found)
        self.cost_window_s = 3.0
        self.tick_cost: tc.TickCost | None = None
        self._cost_check: tc.TickCostCheck | None = None
        self.faults = ServoFaultPolicy(self.stats, clock)  # when servo errors are a FAULT
        # the ArmCommandHandler the component calls (control.arm_commands), set by the builder
        self.commands: Any = None
        self.ctl_state: ControllerState | None = None
        self.last_cmd: Command | None = None
        self.arm_state: Any = None
        self.fk_base: Vec3 | None = None
        self.theta_meas: Vec3 | None = None
        self.body_pose: BodyPose | None = None
        self.pose_fresh = False
        self._off_frozen: Vec3 | None = None
        # per NED axis, how much of a world hold the pose source says to compensate (None:
        # all of it; companion.control.axis_gain)
        wg = getattr(pose.estimator, "world_axis_gain", None)
        self._world_axis_gain: Vec3 | None = None if wg is None or min(wg) >= 1.0 else wg
        self._torque_on = False
        self._stop_requested = False
        self._stopped = False
        self._lead_s = c.lead_s if c.lead_s >= 0.0 else None
        # a mount change (ARM_MNT_* parameters) waits here for the start of the next tick
        self._pending_mount: tuple[Vec3, tuple[float, float, float, float]] | None = None
        # a captured hold point, refined once the samples around it are in
        self.refiner = HoldRefiner(modes, pose, self._event)
        self._last_goal: Vec3 | None = None
        self._last_tick_s: float | None = None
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
        if self.cost_window_s > 0.0 and self.stage_times is None and self.tick_cost is None:
            self._cost_check = tc.TickCostCheck(self.period_s, self.cost_window_s)
            self.stage_times = self._cost_check.stage_times
        try:
            self.run_window(duration_s)
            if not self._stop_requested:
                self.request_stop()
            self.run_window(shutdown_timeout_s, until_stowed=True)
        except BaseException:
            # a broken loop cannot be trusted to hold: torque off whatever stop_policy says
            log.exception("control loop failed: torque off")
            self._torque_off()
            self._stopped = True
            self._close_logs()
            raise
        self.close()
        return 0

    def run_window(self, duration_s: float | None, *, until_stowed: bool = False) -> None:
        """The fixed-rate loop for duration_s (None: until request_stop; with until_stowed:
        until the stow is complete), without ``run``'s start, stow and close around it: the
        benches (sitl.bench loop/soak/fuzz) time the real loop in windows with it."""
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
        """Block until the deadline, consuming samples; True if a new pose cut it short.

        With descriptors to wait on, the sources are read when ``select`` says one is
        readable: the tick before has read them, and after a ``select`` that timed out
        they are empty; a poll then would cost a system call and the link's housekeeping
        for nothing (the tick reads them first anyway)."""
        fds = self.wait_fds
        ready = not fds  # without descriptors: poll, then sleep
        while True:
            now = self.clock()
            rem = deadline - now
            st = self.stage_times
            if st is not None:
                st.lap(tc.WAIT)
            if ready:
                self._ingest(now)
                if st is not None:
                    st.lap(tc.INGEST)
                if self.pose_sync and self.pose.new_pose:
                    return True
            if rem <= 0.0:
                return False
            if fds:
                try:
                    ready = bool(select.select(fds, [], [], rem)[0])
                except (OSError, ValueError):
                    time.sleep(min(rem, 0.001))
                    ready = True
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
        st = self.stage_times
        if st is not None:
            st.lap(tc.WAIT)
        if self._pending_mount is not None:  # ARM_MNT_* sets: all at once, between ticks
            pos, q = self._pending_mount
            self._pending_mount = None
            self.ctl = dataclasses.replace(self.ctl, base_position_frd_m=pos, q_frd_from_base=q)
        self._ingest(now)
        if st is not None:
            st.lap(tc.INGEST)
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
        if st is not None:
            st.lap(tc.ESTIMATE)
        if self.refiner.pending:
            self.refiner.at_pose(now, pose, self.ctl)
        if st is not None:
            st.lap(tc.CAPTURE)
        link_ok = True if self.link is None else not bool(getattr(self.link, "link_lost", False))
        if self.touch is not None and self.touch.active:
            self._touch_tick(now, pose, fresh, link_ok)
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
                w = self._world_axis_gain if self.controller_kind == "ours" else None
                if w is not None:  # an axis the pose source says to leave to the drone
                    if self.modes.mode != ArmMode.HOLD_WORLD or self._off_frozen is None:
                        self._off_frozen = base_from_world(goal_w, pose, mount_b, mount_q)
                    goal_w = partial_goal(goal_w, self._off_frozen, pose, mount_b, mount_q, w)
                g = base_from_world(goal_w, pose, mount_b, mount_q)
                v = None
                if self.controller_kind == "ours":
                    v = base_velocity_from_world(goal_w, pose, mount_b, mount_q)
                    if v is not None and w is not None:
                        v = partial_velocity(v, pose, mount_q, w)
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
                servo_alarm=self.faults.alarm,
                alarm_text=self.faults.text,
            )
        )
        self.faults.alarm = False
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
                self._ctl_for_mode(),
                self.ctl_state,
                tgt.p,
                dt,
                goal_v_base_m_s=gv,
                gravity_base_m_s2=self._gravity_base(pose),
            )
            flags = cmd.flags
            goal = cmd.theta_goal_rad
            sign = self.approach_sign
            for k, w in enumerate(cmd.theta_dot_rad_s):
                if w > _MOVING_RAD_S or w < -_MOVING_RAD_S:
                    sign[k] = 1 if w > 0.0 else -1
        self._reach_tick(now, cmd)
        if out.pose_stale:
            flags |= Flags.POSE_STALE
        if out.transition:
            flags |= Flags.TRANSITION
        self.last_cmd = cmd
        if st is not None:
            st.lap(tc.CONTROL)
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
        if st is not None:
            st.lap(tc.SERVO_IO)
        # 5. telemetry and log
        if self.refiner.smoothing:
            self.refiner.smoothing_slice(now, self.ctl)
            if st is not None:
                st.lap(tc.CAPTURE)
        while self.log_events:
            self._event(now, self.log_events.popleft())
        if self.component is not None:
            try:
                self.component.service(now)
            except Exception:  # noqa: BLE001
                log.exception("component service failed")
        if st is not None:
            st.lap(tc.TELEMETRY)
        if self.tick_log is not None:
            self._log_tick(now, out.mode, flags, cmd, goal, dt, late)
        if st is not None:
            st.lap(tc.LOGGING)
            st.ticks += 1
        if self._cost_check is not None:
            self._end_cost_check(now)
        return cmd

    def _touch_tick(self, now: float, pose: BodyPose | None, fresh: bool, link_ok: bool) -> None:
        """The touch's tick (``companion.control.touch``), on the last servo read."""
        assert self.touch is not None
        st = self.arm_state
        inp = TouchInputs(
            now, pose, fresh, link_ok, self.theta_meas,
            tuple(st.omega_rad_s) if st is not None else None,  # type: ignore[arg-type]
            tuple(st.current_a) if st is not None else None,  # type: ignore[arg-type]
            self.fk_base, self._gravity_base(pose), self.ctl.q_frd_from_base,
            self.ctl.base_position_frd_m,
            pose_age_s=now - min(self.pose.raw_q_rx, self.pose.raw_p_rx),
            out_of_reach=self.last_cmd is not None
            and bool(int(self.last_cmd.flags) & _OUT_OF_REACH),
        )  # fmt: skip
        for ev in self.touch.update(inp):
            self._event(now, ev)

    def _end_cost_check(self, now: float) -> None:
        """The start's tick cost, once its window is in: logged; said (log and STATUSTEXT)
        when the rate leaves less than half a period free."""
        assert self._cost_check is not None
        cost = self._cost_check.after_tick(now)
        if cost is None:
            return
        if self.stage_times is self._cost_check.stage_times:
            self.stage_times = None
        self._cost_check = None
        self.tick_cost = cost
        log.info("%s", cost.summary())
        if cost.too_slow:
            self._event(now, cost.warning(), severity=_MAV_SEVERITY_WARNING)

    def _reach_tick(self, now: float, cmd: Command | None) -> None:
        """Out-of-reach episodes: one STATUSTEXT when one begins, a log line when it ends."""
        out_of_reach = (
            cmd is not None
            and self.modes.mode in (ArmMode.HOLD_WORLD, ArmMode.HOLD_BODY, ArmMode.TRACK)
            and bool(int(cmd.flags) & _OUT_OF_REACH)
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

    def _ctl_for_mode(self) -> ControllerSettings:
        """The controller's settings for this tick: in TRACK with ``servo_lag_track_s`` set,
        ours' τ₁ is that one (settings derived once per change of ``ctl``)."""
        if self._track_lag_s is None or self.modes.mode != ArmMode.TRACK:
            return self.ctl
        cached = self._ctl_track
        if cached is None or cached[0] is not self.ctl:
            cached = (self.ctl, dataclasses.replace(self.ctl, servo_lag_s=self._track_lag_s))
            self._ctl_track = cached
        return cached[1]

    def _measured_lead_s(self) -> float:
        # loop latency: compute from tick start to the write, measured (median of recent)
        loop = self.stats.recent_compute_median_s()
        if loop is None:
            loop = 0.001
        return loop + (0.0 if self.ctl.feedforward else self.cfg.control.servo_lag_s)

    def _servo_tick(self, goal: Sequence[float]) -> None:
        if not (_isfinite(goal[0]) and _isfinite(goal[1]) and _isfinite(goal[2])):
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
            self.faults.transaction_ok()
            self._take_arm_state(st)
            self._note_reconnect()
        except HardwareAlarmError as e:
            self.faults.hardware_alarm(e)
            st = getattr(e, "state", None)
            if st is not None:
                self._take_arm_state(st)
        except (DynamixelError, ValueError, OSError) as e:
            self.faults.transaction_failed(e)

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
        a, b, c = st.theta_rad
        th = (float(a), float(b), float(c))
        if _isfinite(th[0]) and _isfinite(th[1]) and _isfinite(th[2]):
            self.theta_meas = th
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
            self.faults.start_failed(e)

    def _event(self, now: float, text: str, *, severity: int | None = None) -> None:
        """Log line, tick-log event and STATUSTEXT (``severity``: a MAV_SEVERITY, logged as a
        warning; None: info)."""
        log.log(logging.INFO if severity is None else logging.WARNING, "%s", text)
        if self.tick_log is not None:
            self.tick_log.event(now, text)
        if self.component is not None:
            try:
                kw = {} if severity is None else {"severity": severity}
                self.component.statustext(text, **kw)  # prefixes "ARM: ", chunks long texts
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
        tch = self.touch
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
                tch=int(tch.phase) if tch is not None else 0,
                f_tch=tch.press_force_n if tch is not None and tch.active else None,
            )
        )

    # ------------------------------------------------------------ for the handlers
    # (svc.commands and the live parameters, companion.mavlink.params: they run in the loop's
    # thread, or set one attribute, so a tick sees either the old value or the new one)

    @property
    def torque_on(self) -> bool:
        """Whether the loop has the servos' torque on (it turns it on again by the start-up
        sequence when a mode needs the arm)."""
        return self._torque_on

    def torque_lost(self) -> None:
        """The servos lost their torque outside the loop (a servo reboot): the next tick that
        needs the arm turns it on again (start-up sequence)."""
        self._torque_on = False

    def queue_capture_refinement(self, p_base_m: Vec3, goal_ned_m: Vec3) -> None:
        """Refine the hold point just captured (:class:`HoldRefiner`)."""
        self.refiner.queue(p_base_m, goal_ned_m)

    def forget_frozen_goal(self) -> None:
        """Controller ``off`` (and ``ours`` on an axis left to the drone): drop the base-frame
        goal frozen on entering HOLD_WORLD; the next tick in HOLD_WORLD freezes the (new) world
        goal again (a new HOLD_CURRENT)."""
        self._off_frozen = None

    @property
    def lead_s(self) -> float | None:
        """The fixed prediction lead (s) the ``ours`` pose is estimated ahead; None: measured
        (pose age + loop + servo response)."""
        return self._lead_s

    def set_lead_s(self, lead_s: float | None) -> None:
        """Set ``lead_s`` (None: measured); the next tick uses it."""
        self._lead_s = lead_s

    def queue_mount(self, position_frd_m: Vec3, q_frd_from_base: Quat) -> None:
        """A new arm mount (base position in FRD, q_frd_from_base), applied whole at the start
        of the next tick, never half-way through one."""
        self._pending_mount = (position_frd_m, q_frd_from_base)
