"""The servo tuner's side of the bus: reading and writing the three XM430s, streaming
goals with one read each, holding the arm (``companion.offline.tune`` drives it).

Joint angles are the thesis's θ (the config's calibration: ticks = zero + direction·θ/δ);
PWM and velocities in the thesis's sign. A ``TuneFault`` is what every check raises.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from companion.control.trajectories import min_jerk
from companion.offline import tune_fit as tf
from drivers.dynamixel import protocol as p
from drivers.dynamixel.bus import DynamixelBus, DynamixelError
from drivers.dynamixel.control_table import CURRENT_UNIT_A, VELOCITY_UNIT_RAD_S, XM430
from kinematics.fk import fk_or_none
from kinematics.geometry import Geometry

__all__ = ["FACTORY", "ArmOnBus", "ServoIO", "Trace", "TuneFault"]

FACTORY = tf.PidGains()  # the control table's initial values (e-manual)
# Realtime Tick(120, the servo's ms clock: the time of its state), Moving, Moving Status,
# Present PWM, Current, Velocity, Position (…135)
_READ_ADDR, _READ_LEN = XM430.REALTIME_TICK.address, 16
_GAIN_ADDR = XM430.POSITION_D_GAIN.address  # D(80) I(82) P(84)
_FF_ADDR = XM430.FEEDFORWARD_2ND_GAIN.address  # FF2(88) FF1(90)
_PROFILE_ADDR = XM430.PROFILE_ACCELERATION.address  # Profile Acceleration(108), Velocity(112)
# A read is stale when the servos' clock (Realtime Tick, 1 ms) has not moved for this long:
# a servo's never stands; a starved simulator's stands while its physics waits for the CPU
_STALE_S = 0.008
_MAX_STALE_FRACTION = 0.3  # more stale reads than this in a move: a fault
FAR_RAD = 0.35  # a joint this far from its goal while approaching or exciting: a fault


@dataclass(frozen=True, slots=True)
class ArmOnBus:
    """What a procedure on the bus knows of the arm: servo ids in leg order, the thesis-θ
    calibration (ticks = zero + direction·θ/δ), the geometry, the work point (base frame, m)."""

    ids: tuple[int, int, int]
    zero_offset_ticks: tuple[float, float, float]
    direction: tuple[int, int, int]
    geometry: Geometry
    work_point_m: tuple[float, float, float]


class TuneFault(RuntimeError):
    """A check tripped: the arm is held where it is, the gains found restored."""


@dataclass
class Trace:
    t_s: list[float] = field(default_factory=list)  # when each goal was sent
    read_t_s: list[float] = field(default_factory=list)  # when its read was answered
    servo_t_s: list[float] = field(default_factory=list)  # the servo's clock at its state
    goal: list[tuple[float, float, float]] = field(default_factory=list)  # θ, rad
    theta: list[tuple[float, float, float]] = field(default_factory=list)
    omega: list[tuple[float, float, float]] = field(default_factory=list)
    pwm: list[tuple[float, float, float]] = field(default_factory=list)  # thesis sign
    current_a: list[tuple[float, float, float]] = field(default_factory=list)
    plate_cmd: list[tuple[float, float, float]] = field(default_factory=list)
    stale: list[bool] = field(default_factory=list)  # the servo's clock fell behind ours


class ServoIO:
    """The bus operations of a tuning run on ``bus`` (opened by the caller); ``settings``
    is a ``TuneSettings`` (ids, calibration, limits)."""

    def __init__(
        self,
        bus: DynamixelBus,
        settings: Any,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        log: Callable[[str], None] = lambda _m: None,
    ) -> None:
        self.bus = bus
        self.s = settings
        self.clock = clock
        self.sleep = sleep
        self._log = log
        self._t0 = clock()
        self.found: dict[int, bytes] = {}  # id → RAM bytes 80..91, 100..101, 98, 108..115
        self._last_theta: tuple[float, float, float] | None = None
        self.volts = 12.0
        self._tick: int | None = None  # the first servo's Realtime Tick, last read
        self._tick_s = 0.0  # its time, unwrapped (s)

    def log(self, msg: str) -> None:
        self._log(f"{self.clock() - self._t0:6.2f} s  {msg}")

    # ---- units -----------------------------------------------------------------------

    def _theta(self, k: int, ticks: float) -> float:
        return (ticks - self.s.zero_offset_ticks[k]) * tf.RAD_PER_PULSE * self.s.direction[k]

    def _ticks(self, k: int, theta: float) -> int:
        return round(self.s.zero_offset_ticks[k] + self.s.direction[k] * theta / tf.RAD_PER_PULSE)

    @property
    def nm_per_pwm(self) -> float:
        return self.s.stall_torque_nm * (self.volts / 12.0) / 885.0

    # ---- bus -------------------------------------------------------------------------

    def check(self) -> None:
        for sid in self.s.ids:
            model, _ = self.bus.ping(sid)
            if model not in self.s.models:
                raise TuneFault(f"servo {sid}: model {model}, expected one of {self.s.models}")
            mode = self.bus.read_field(sid, XM430.OPERATING_MODE)
            if mode != 3:
                raise TuneFault(
                    f"servo {sid}: Operating Mode {mode}, the tuner needs 3 (position; "
                    "the service sets it at start-up)"
                )
            hw = self.bus.hardware_error(sid)
            if hw:
                raise TuneFault(f"servo {sid}: hardware alarm {hw!r} latched")
            self.found[sid] = (
                self.bus.read(sid, _GAIN_ADDR, 12)
                + self.bus.read(sid, XM430.GOAL_PWM.address, 2)
                + self.bus.read(sid, XM430.BUS_WATCHDOG.address, 1)
                + self.bus.read(sid, _PROFILE_ADDR, 8)
            )
        self.volts = self.bus.read_field(self.s.ids[0], XM430.PRESENT_INPUT_VOLTAGE) / 10.0
        self.pwm_limit = float(self.bus.read_field(self.s.ids[0], XM430.PWM_LIMIT))

    def found_gains(self, sid: int) -> tf.PidGains:
        b = self.found[sid]
        return tf.PidGains(
            p.i16(b, 4), p.i16(b, 2), p.i16(b, 0), p.i16(b, 10), p.i16(b, 8), p.i32(b, 19)
        )

    def write_gains(self, gains: Sequence[tf.PidGains]) -> None:
        for sid, g in zip(self.s.ids, gains, strict=True):
            self.bus.write(
                sid,
                _GAIN_ADDR,
                p.u16(g.position_d_gain) + p.u16(g.position_i_gain) + p.u16(g.position_p_gain),
            )
            self.bus.write(
                sid, _FF_ADDR, p.u16(g.feedforward_2nd_gain) + p.u16(g.feedforward_1st_gain)
            )
            # Profile Acceleration 0 and Profile Velocity: a rectangular profile (or none)
            self.bus.write(sid, _PROFILE_ADDR, p.u32(0) + p.u32(g.profile_velocity))

    def _goal_pwm(self, pwm: int) -> None:
        for sid in self.s.ids:
            self.bus.write(sid, XM430.GOAL_PWM.address, p.u16(pwm))

    def start_hold(self) -> None:
        for sid in self.s.ids:
            self.bus.write_field(sid, XM430.BUS_WATCHDOG, 0)
            self.bus.write_field(sid, XM430.BUS_WATCHDOG, 5)  # 5 × 20 ms
            if self.bus.read_field(sid, XM430.TORQUE_ENABLE) != 1:
                present = self.bus.read_field(sid, XM430.PRESENT_POSITION)
                self.bus.write_field(sid, XM430.GOAL_POSITION, present)
                self.bus.write_field(sid, XM430.TORQUE_ENABLE, 1)
        self.write_gains([FACTORY] * 3)
        self._goal_pwm(round(self.pwm_limit))  # the approach lifts the arm at full PWM

    def rearm_watchdog(self) -> None:
        """Bus Watchdog 0 then 100 ms: clears a watchdog stop (the servo held where it was
        while the tuner computed) so that goals are taken again, and arms it for a stream."""
        for sid in self.s.ids:
            self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00")
            self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x05")

    def hold(self) -> list[str]:
        """Goals := present positions for every servo that answers (torque kept), then the
        RAM values found restored. Returns what could not be done."""
        failed = []
        for sid in self.s.ids:
            try:
                self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00", check_alert=False)
                present = self.bus.read_field(sid, XM430.PRESENT_POSITION)
                self.bus.write_field(sid, XM430.GOAL_POSITION, present, check_alert=False)
            except DynamixelError as e:
                failed.append(f"servo {sid}: not held ({e})")
        failed += self.restore()
        return failed

    def restore(self) -> list[str]:
        failed = []
        for sid, b in self.found.items():
            try:
                self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00", check_alert=False)
                self.bus.write(sid, _GAIN_ADDR, b[0:6], check_alert=False)
                self.bus.write(sid, _FF_ADDR, b[8:12], check_alert=False)
                self.bus.write(sid, _PROFILE_ADDR, b[15:23], check_alert=False)
                self.bus.write(sid, XM430.GOAL_PWM.address, b[12:14], check_alert=False)
                self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00", check_alert=False)
                if b[14] and b[14] != 0xFF:
                    self.bus.write(sid, XM430.BUS_WATCHDOG.address, b[14:15], check_alert=False)
            except DynamixelError as e:
                failed.append(f"servo {sid}: gains not restored ({e})")
        return failed

    def _exchange(self, goals: Sequence[float]) -> tuple[tuple[float, ...], ...]:
        data = {
            sid: p.u32(self._ticks(k, g) & 0xFFFFFFFF)
            for k, (sid, g) in enumerate(zip(self.s.ids, goals, strict=True))
        }
        try:
            got = self.bus.sync_write_read(
                XM430.GOAL_POSITION.address, 4, data, _READ_ADDR, _READ_LEN, self.s.ids
            )
        except DynamixelError as e:
            raise TuneFault(f"bus: {e}") from e
        th, om, pw, cu = [], [], [], []
        for k, sid in enumerate(self.s.ids):
            err, d = got[sid]
            if err & 0x80:
                raise TuneFault(f"servo {sid}: hardware alarm {self.bus.hardware_error(sid)!r}")
            dr = self.s.direction[k]
            pw.append(dr * p.i16(d, 4))
            cu.append(dr * p.i16(d, 6) * CURRENT_UNIT_A)
            om.append(dr * p.i32(d, 8) * VELOCITY_UNIT_RAD_S)
            th.append(self._theta(k, p.i32(d, 12)))
        tick = p.i16(got[self.s.ids[0]][1], 0) & 0x7FFF
        if self._tick is not None:
            self._tick_s += ((tick - self._tick) % 32768) * 1e-3  # wraps at 32767 ms
        self._tick = tick
        return tuple(th), tuple(om), tuple(pw), tuple(cu)

    def present_theta(self) -> tuple[float, float, float]:
        th = []
        for k, sid in enumerate(self.s.ids):
            th.append(self._theta(k, self.bus.read_field(sid, XM430.PRESENT_POSITION)))
        return th[0], th[1], th[2]

    def stream(
        self,
        duration_s: float,
        period_s: float,
        goal_at: Callable[[float], tuple[Sequence[float], tuple[float, float, float] | None]],
        check: Callable[[int, float, Sequence[float], Sequence[float], bool], None] | None = None,
    ) -> Trace:
        """Send ``goal_at(t)`` (joint goals, plate command) about every period for
        duration_s, t the time since the start when it is sent (a late send takes the goal
        of its own time, and missed slots are skipped, as the service's loop does); the
        reads in a trace. ``check(k, t, goal, theta, stale)`` may raise TuneFault: t is the
        send time, which the read state is of (the servo answers within a millisecond; the
        exchange's end may be later by however long this process waited for the CPU),
        ``stale``: the servos' clock stood."""
        tr = Trace()
        self.rearm_watchdog()
        t0 = self.clock()
        k = 0
        last_tick_s, moved_at = self._tick_s, 0.0
        while True:
            due = t0 + k * period_s
            now = self.clock()
            if due > now:
                self.sleep(due - now)
            t = min(self.clock() - t0, duration_s)
            goal, plate = goal_at(t)
            for j, g in enumerate(goal):
                if not math.isfinite(g):
                    raise TuneFault(f"joint {j + 1}: goal {g} not finite")
            th, om, pw, cu = self._exchange(goal)
            t_read = 0.5 * (t + self.clock() - t0)
            # the servo's clock against ours: a servo keeps real time, so its state is never
            # older than the exchange; a starved simulator's can be (it then moves in bursts
            # no model predicts): such a read is marked stale, neither checked nor scored
            if self._tick_s != last_tick_s:
                last_tick_s, moved_at = self._tick_s, t_read
            stale = t_read - moved_at > _STALE_S  # its clock has not moved for that long
            tr.stale.append(stale)
            if check is not None:
                check(len(tr.t_s), t, goal, th, stale)  # the state is of the send time
            else:  # no prediction to hold it to: near its goal (approach, excitation)
                for j in range(3):
                    if abs(th[j] - goal[j]) > FAR_RAD:
                        raise TuneFault(
                            f"joint {j + 1}: {th[j]:.3f} rad, {abs(th[j] - goal[j]):.3f} rad "
                            "from its goal: a move nobody asked for"
                        )
            tr.t_s.append(t)
            tr.read_t_s.append(t_read)
            tr.servo_t_s.append(self._tick_s)
            tr.goal.append((goal[0], goal[1], goal[2]))
            tr.theta.append(th)  # type: ignore[arg-type]
            tr.omega.append(om)  # type: ignore[arg-type]
            tr.pwm.append(pw)  # type: ignore[arg-type]
            tr.current_a.append(cu)  # type: ignore[arg-type]
            tr.plate_cmd.append(plate if plate is not None else (math.nan,) * 3)
            if t >= duration_s:
                break
            k = max(k + 1, math.floor((self.clock() - t0) / period_s) + 1)
        n_stale = sum(tr.stale)
        if n_stale > _MAX_STALE_FRACTION * len(tr.stale):
            raise TuneFault(
                f"{n_stale} of {len(tr.stale)} reads found the servos' clock standing for over "
                f"{_STALE_S * 1e3:.0f} ms: they do not keep real time (a starved simulator?), "
                "so no figure of this move would be a servo's"
            )
        self._last_theta = tr.theta[-1]
        return tr

    # ---- moves and checks shared by the procedures (settings: geometry, work_point_m,
    # box_m) -------------------------------------------------------------------------

    def in_box(self, theta: Sequence[float], margin_m: float) -> bool:
        """Whether FK(θ) stands within ``box_m`` + margin of the work point (per axis)."""
        pt = fk_or_none(self.s.geometry, theta)
        if pt is None:
            return False
        w, r = self.s.work_point_m, self.s.box_m + margin_m
        return all(abs(a - b) <= r for a, b in zip(pt, w, strict=True))

    def box_check(self, _k: int, _t: float, g: Sequence[float], th: Sequence[float],
                  _stale: bool) -> None:  # fmt: skip
        """A ``stream`` check: a joint far from its goal or the plate out of the box."""
        if any(abs(a - b) > FAR_RAD for a, b in zip(th, g, strict=True)):
            raise TuneFault(f"θ = {[round(v, 3) for v in th]} far from its goal")
        if not self.in_box(th, 0.005):
            raise TuneFault(f"the plate left the box (θ = {[round(v, 3) for v in th]})")

    def move_to(
        self, theta_goal: Sequence[float], speed_rad_s: float, period_s: float,
        *, min_s: float = 0.25, settle_s: float = 0.05,
    ) -> None:  # fmt: skip
        """A minimum-jerk joint move from where the arm stands to ``theta_goal``."""
        start = self.present_theta()
        dist = max(abs(a - b) for a, b in zip(start, theta_goal, strict=True))
        dur = max(min_s, 1.875 * dist / speed_rad_s)

        def goal_at(t: float) -> tuple[Sequence[float], None]:
            s = min_jerk(min(max(t / dur, 0.0), 1.0))[0]
            return [a + s * (b - a) for a, b in zip(start, theta_goal, strict=True)], None

        self.stream(dur + settle_s, period_s, goal_at)

    def run_held(self, body: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        """``body()`` after ``check()``; any failure holds the arm (``hold``) and raises
        TuneFault with what could not be undone."""
        self.check()
        try:
            return body()
        except TuneFault as e:
            undone = self.hold()
            raise TuneFault(str(e) + ("; " + "; ".join(undone) if undone else "")) from e
        except DynamixelError as e:
            undone = self.hold()
            raise TuneFault(f"bus: {e}" + ("; " + "; ".join(undone) if undone else "")) from e
        except Exception as e:  # a bug or a fit that failed: the arm is held all the same
            undone = self.hold()
            raise TuneFault(
                f"{type(e).__name__}: {e}" + ("; " + "; ".join(undone) if undone else "")
            ) from e

    # ---- the procedure ---------------------------------------------------------------

    def hold_goals(self) -> None:
        for sid in self.s.ids:
            self.bus.write(sid, XM430.BUS_WATCHDOG.address, b"\x00")
            present = self.bus.read_field(sid, XM430.PRESENT_POSITION)
            self.bus.write_field(sid, XM430.GOAL_POSITION, present)
