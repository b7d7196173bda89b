"""The arm's three XM430s: start-up sequence, one-transaction control tick, safe exit.

Joint convention (thesis): θᵢ = 0 with upper link i horizontal, positive turning it down.
Calibration per joint: ``ticks = zero_offset_ticks + direction × θ × 4096 / (2π)``.
How to calibrate a joint: with torque off, hold upper link i horizontal (a level on the
link, the base level) and read Present Position (``delta-companion servos read ID
present_position``): that is ``zero_offset_ticks``. Then turn the link down by hand: if the
ticks grow, ``direction = +1``, else −1. The joint limits (rad, thesis θ) become the servos'
Min/Max Position Limit at start-up, so a wrong goal can never drive a link into the base.

One control tick = one SYNC_WRITE of the three Goal Positions + one SYNC_READ (or
FAST_SYNC_READ) of a 13-byte Indirect Data block that start-up maps onto Hardware Error
Status(70), Present Current(126), Present Velocity(128), Present Position(132), Present
Temperature(146) and Bus Watchdog(98): the items are not contiguous in the control table.
A watchdog stop (Bus Watchdog = -1, the companion was silent longer than
``ServoGains.bus_watchdog_s``) is cleared and re-armed by the next tick.

A vanished port (unplugged adapter, closed pty) never blocks the caller: ``tick`` raises
``PortGoneError`` at once, and (given a ``reconnect`` factory) a background thread reopens
the port about every ``reconnect_interval_s`` and re-runs start-up on it — goal := present
position, torque on: the arm comes back held where it is. The next ``tick`` after that
takes the new bus (``reconnects`` counts them). While the adapter is away the servos' own
Bus Watchdog stops them where they are (torque stays on).
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

from kinematics.transforms import Vec3

from . import protocol as p
from .bus import (
    DynamixelBus,
    DynamixelError,
    HardwareAlarmError,
    PortGoneError,
    ServoTimeoutError,
)
from .control_table import (
    CURRENT_UNIT_A,
    RAD_PER_TICK,
    SUPPORTED_MODELS,
    TICKS_PER_REV,
    VELOCITY_UNIT_RAD_S,
    XM430,
    HardwareError,
    OperatingMode,
)

__all__ = [
    "JointCalibration",
    "ServoGains",
    "ArmState",
    "ArmServos",
    "ModelMismatchError",
    "STATE_BLOCK",
    "INDIRECT_DATA_1",
    "STATE_LEN",
    "StopPolicy",
]

log = logging.getLogger(__name__)

StopPolicy = Literal["torque_off", "hold"]

# (source address, size) mapped, in order, onto Indirect Data 1.. (address 224..)
STATE_BLOCK: tuple[tuple[int, int], ...] = (
    (XM430.HARDWARE_ERROR_STATUS.address, 1),
    (XM430.PRESENT_CURRENT.address, 2),
    (XM430.PRESENT_VELOCITY.address, 4),
    (XM430.PRESENT_POSITION.address, 4),
    (XM430.PRESENT_TEMPERATURE.address, 1),
    (XM430.BUS_WATCHDOG.address, 1),
)
_INDIRECT_ADDRESS_1 = 168
INDIRECT_DATA_1 = 224
STATE_LEN = sum(n for _, n in STATE_BLOCK)
# the block as read: error bits, current, velocity, position, temperature, watchdog
_STATE = struct.Struct("<BhiiBB")
assert _STATE.size == STATE_LEN
_HW = tuple(HardwareError(b) for b in range(256))


class ModelMismatchError(DynamixelError):
    pass


@dataclass(frozen=True, slots=True)
class JointCalibration:
    """One joint: servo id, ticks at θ = 0, direction ±1, joint limits (rad, thesis θ)."""

    servo_id: int
    zero_offset_ticks: float = 2048.0
    direction: int = 1
    min_rad: float = -0.6
    max_rad: float = 1.5

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction}")
        if not self.min_rad < self.max_rad:
            raise ValueError(f"min_rad {self.min_rad} must be below max_rad {self.max_rad}")
        if not 0 <= self.servo_id <= 252:
            raise ValueError(f"servo_id {self.servo_id} out of range 0..252")

    def ticks(self, theta_rad: float) -> int:
        return round(
            self.zero_offset_ticks + self.direction * theta_rad * TICKS_PER_REV / (2 * math.pi)
        )

    def theta_rad(self, ticks: float) -> float:
        return (ticks - self.zero_offset_ticks) * RAD_PER_TICK * self.direction

    def limit_ticks(self) -> tuple[int, int]:
        a, b = self.ticks(self.min_rad), self.ticks(self.max_rad)
        lo, hi = min(a, b), max(a, b)
        if lo < 0 or hi > 4095:
            raise ValueError(
                f"servo {self.servo_id}: joint limits map to ticks {lo}..{hi}, outside 0..4095 "
                "(position mode is single-turn: adjust zero_offset_ticks)"
            )
        return lo, hi


@dataclass(frozen=True, slots=True)
class ServoGains:
    """Control-table values (raw units of the e-manual) written at start-up."""

    position_p: int = 800
    position_i: int = 0
    position_d: int = 0
    feedforward_1st: int = 0
    feedforward_2nd: int = 0
    profile_velocity: int = 0  # 0.229 rev/min; 0 = no profile
    profile_acceleration: int = 0  # 214.577 rev/min²; 0 = unlimited
    return_delay_time: int = 0  # 2 µs units; the 250 default costs 0.5 ms per servo and read
    bus_watchdog_s: float = 0.1  # servos stop on their own this long after the last packet

    @property
    def bus_watchdog_units(self) -> int:
        return max(0, min(127, math.ceil(self.bus_watchdog_s / 0.020)))


@dataclass(frozen=True, slots=True)
class ArmState:
    """The three joints at t_s (monotonic clock, when the read was sent), thesis θ."""

    t_s: float
    theta_rad: Vec3
    omega_rad_s: Vec3
    current_a: Vec3
    temperature_c: Vec3
    hardware_error: tuple[HardwareError, HardwareError, HardwareError]


class ArmServos:
    """Drives the arm's servos through ``bus``. Use as a context manager: any exit leaves
    the servos torque-off (or holding), never driving toward a stale goal."""

    def __init__(
        self,
        bus: DynamixelBus,
        calibration: Sequence[JointCalibration],
        gains: ServoGains | Sequence[ServoGains] | None = None,
        *,
        stop_policy: StopPolicy = "torque_off",
        models: Sequence[int] = SUPPORTED_MODELS,
        fast_sync_read: bool = False,
        reconnect: Callable[[], DynamixelBus] | None = None,
        reconnect_timeout_s: float = 5.0,
        backoff_s: tuple[float, float] = (0.05, 1.0),
        reconnect_interval_s: float = 1.0,
        reboot_on_alarm: bool = False,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if len(calibration) != 3:
            raise ValueError(f"need 3 joint calibrations, got {len(calibration)}")
        if stop_policy not in ("torque_off", "hold"):
            raise ValueError(f"stop_policy must be 'torque_off' or 'hold', got {stop_policy!r}")
        self.bus = bus
        self.calibration = tuple(calibration)
        per = [gains] * 3 if isinstance(gains, ServoGains) else list(gains or [ServoGains()] * 3)
        if len(per) != 3:
            raise ValueError(f"need one ServoGains or 3, got {len(per)}")
        self.gains_per_servo = tuple(per)  # id order
        self.gains = per[0]  # the bus settings (return delay, watchdog) are the first's
        self.stop_policy: StopPolicy = stop_policy
        self.models = tuple(models)
        self.fast_sync_read = fast_sync_read
        self.reconnect_fn = reconnect
        self.reconnect_timeout_s = reconnect_timeout_s
        self.backoff_s = backoff_s
        self.reboot_on_alarm = reboot_on_alarm
        self.clock = clock
        self.sleep = sleep
        self.ids = tuple(c.servo_id for c in self.calibration)
        self._limits = tuple(c.limit_ticks() for c in self.calibration)
        read = p.fast_sync_read if fast_sync_read else p.sync_read
        self._read_packet = read(INDIRECT_DATA_1, STATE_LEN, self.ids)
        self.started = False
        self.reconnects = 0
        self.watchdog_trips = 0
        self.reconnect_interval_s = reconnect_interval_s
        self.port_gone = False  # the bus vanished; a background thread is reopening it
        self.reconnect_error: str = ""  # why the last background attempt failed
        self._ready_bus: DynamixelBus | None = None  # a reopened, started bus to take
        self._reopen_thread: threading.Thread | None = None
        self._closed = threading.Event()

    # ---- start-up --------------------------------------------------------------------

    def start(self) -> None:
        """Ping + model check, torque off, mode, delays, limits, gains, watchdog, torque on."""
        if self.port_gone:
            raise PortGoneError(f"servo bus gone ({self.reconnect_error or 'reopening'})")
        self._start_on(self.bus)
        self.started = True

    def _start_on(self, bus: DynamixelBus) -> None:
        for cal, (lo, hi), g in zip(
            self.calibration, self._limits, self.gains_per_servo, strict=True
        ):
            sid = cal.servo_id
            model, fw = bus.ping(sid)
            if model not in self.models:
                raise ModelMismatchError(
                    f"servo {sid}: model {model}, expected one of {self.models}"
                )
            try:  # a servo left at Status Return Level 0/1 applies this but does not answer
                bus.write_field(sid, XM430.STATUS_RETURN_LEVEL, 2, check_alert=False)
            except ServoTimeoutError:
                pass
            hw = bus.hardware_error(sid)
            if hw:
                if not self.reboot_on_alarm:
                    raise HardwareAlarmError(sid, hw)
                log.warning("servo %d: hardware error %r at start-up: rebooting it", sid, hw)
                bus.reboot(sid)
                self.sleep(0.5)
                bus.ping(sid)
            if not self._eeprom_ok(bus, sid, lo, hi):
                # EEPROM is locked while torque is on; on a reconnect with everything already
                # in place the torque stays on, so the arm does not drop
                bus.write_field(sid, XM430.TORQUE_ENABLE, 0, check_alert=False)
                bus.write_field(sid, XM430.RETURN_DELAY_TIME, g.return_delay_time)
                bus.write_field(sid, XM430.OPERATING_MODE, int(OperatingMode.POSITION))
                bus.write(sid, XM430.MAX_POSITION_LIMIT.address, p.u32(hi) + p.u32(lo))
            bus.write(
                sid,
                XM430.POSITION_D_GAIN.address,
                p.u16(g.position_d) + p.u16(g.position_i) + p.u16(g.position_p),
            )
            bus.write(
                sid,
                XM430.FEEDFORWARD_2ND_GAIN.address,
                p.u16(g.feedforward_2nd) + p.u16(g.feedforward_1st),
            )
            bus.write(
                sid,
                XM430.PROFILE_ACCELERATION.address,
                p.u32(g.profile_acceleration) + p.u32(g.profile_velocity),
            )
            mapping = b"".join(p.u16(a + k) for a, n in STATE_BLOCK for k in range(n))
            bus.write(sid, _INDIRECT_ADDRESS_1, mapping)
            bus.write_field(sid, XM430.BUS_WATCHDOG, 0)  # clears a previous watchdog stop
            present = bus.read_field(sid, XM430.PRESENT_POSITION)
            bus.write_field(sid, XM430.GOAL_POSITION, min(max(present, lo), hi))
        bus.return_delay_s = self.gains.return_delay_time * 2e-6
        for sid in self.ids:
            bus.write_field(sid, XM430.BUS_WATCHDOG, self.gains.bus_watchdog_units)
            bus.write_field(sid, XM430.TORQUE_ENABLE, 1)

    def _eeprom_ok(self, bus: DynamixelBus, sid: int, lo: int, hi: int) -> bool:
        eeprom = bus.read(sid, 0, XM430.MIN_POSITION_LIMIT.address + 4)
        return (
            eeprom[XM430.RETURN_DELAY_TIME.address] == self.gains.return_delay_time
            and eeprom[XM430.OPERATING_MODE.address] == OperatingMode.POSITION
            and p.i32(eeprom, XM430.MAX_POSITION_LIMIT.address) == hi
            and p.i32(eeprom, XM430.MIN_POSITION_LIMIT.address) == lo
        )

    # ---- control tick ----------------------------------------------------------------

    def goal_ticks(self, theta_goal_rad: Sequence[float]) -> tuple[int, int, int]:
        out = []
        for cal, (lo, hi), th in zip(self.calibration, self._limits, theta_goal_rad, strict=True):
            if not math.isfinite(th):
                raise ValueError(f"servo {cal.servo_id}: goal {th} is not finite")
            out.append(min(max(cal.ticks(th), lo), hi))
        return out[0], out[1], out[2]

    def _tick_once(self, goals: tuple[int, int, int]) -> ArmState:
        t_s = self.clock()
        out = p.sync_write_u32(XM430.GOAL_POSITION.address, self.ids, goals) + self._read_packet
        data = self.bus.send_and_sync_read(
            out, INDIRECT_DATA_1, STATE_LEN, self.ids, fast=self.fast_sync_read
        )
        # the three servos' state blocks, written out (no per-field lists: every tick)
        ca, cb, cc = self.calibration
        unpack = _STATE.unpack_from
        ra = unpack(data[ca.servo_id][1])
        rb = unpack(data[cb.servo_id][1])
        rc = unpack(data[cc.servo_id][1])
        hw = (_HW[ra[0]], _HW[rb[0]], _HW[rc[0]])
        # err, current, velocity, position, temperature, bus watchdog
        da, db, dc = ca.direction, cb.direction, cc.direction
        state = ArmState(
            t_s,
            (ca.theta_rad(ra[3]), cb.theta_rad(rb[3]), cc.theta_rad(rc[3])),
            (
                ra[2] * VELOCITY_UNIT_RAD_S * da,
                rb[2] * VELOCITY_UNIT_RAD_S * db,
                rc[2] * VELOCITY_UNIT_RAD_S * dc,
            ),
            (ra[1] * CURRENT_UNIT_A * da, rb[1] * CURRENT_UNIT_A * db, rc[1] * CURRENT_UNIT_A * dc),
            (float(ra[4]), float(rb[4]), float(rc[4])),
            hw,
        )
        for cal, bits in zip(self.calibration, hw, strict=True):
            if bits:
                raise HardwareAlarmError(cal.servo_id, bits, state)
        for cal, r in ((ca, ra), (cb, rb), (cc, rc)):
            if r[5] == 0xFF:  # Bus Watchdog(98) = -1: it stopped, goals locked
                self._rearm_watchdog(cal.servo_id)
        return state

    def _rearm_watchdog(self, servo_id: int) -> None:
        """After a watchdog stop (we were silent too long) the servo refuses goals until
        Bus Watchdog is cleared: clear and re-arm it; the next tick's goal is obeyed."""
        self.watchdog_trips += 1
        log.warning("servo %d: bus watchdog had stopped it; re-arming", servo_id)
        self.bus.write_field(servo_id, XM430.BUS_WATCHDOG, 0)
        self.bus.write_field(servo_id, XM430.BUS_WATCHDOG, self.gains.bus_watchdog_units)

    def tick(self, theta_goal_rad: Sequence[float]) -> ArmState:
        """Send the three goals (thesis θ, clamped to the joint limits) and read the state:
        one transaction. On a vanished port ``PortGoneError`` at once, no waiting; with a
        ``reconnect`` factory the port is reopened in the background (see the module
        docstring) and a later tick goes on with the new bus."""
        goals = self.goal_ticks(theta_goal_rad)
        if self.port_gone and not self._take_ready_bus():
            raise PortGoneError(f"servo bus gone ({self.reconnect_error or 'reopening'})")
        try:
            return self._tick_once(goals)
        except PortGoneError:
            if self.reconnect_fn is None:
                raise
            self._lost()
            raise

    def _lost(self) -> None:
        """The port vanished: close it, reopen it in the background."""
        self.port_gone = True
        self.bus.close()
        if self._reopen_thread is None or not self._reopen_thread.is_alive():
            self._reopen_thread = threading.Thread(
                target=self._reopen_loop, name="servo-reopen", daemon=True
            )
            self._reopen_thread.start()

    def _take_ready_bus(self) -> bool:
        bus, self._ready_bus = self._ready_bus, None
        if bus is None:
            return False
        self.bus = bus
        self.port_gone = False
        self.started = True
        self.reconnects += 1
        log.warning("servo bus reconnected (%d): holding where it is", self.reconnects)
        return True

    def _reopen_loop(self) -> None:
        """Background: one attempt about every reconnect_interval_s until one succeeds (the
        started bus waits in _ready_bus for the caller's next tick) or close()."""
        assert self.reconnect_fn is not None
        while not self._closed.is_set() and self._ready_bus is None:
            t0 = self.clock()
            bus: DynamixelBus | None = None
            try:
                bus = self.reconnect_fn()
                loop_timeout = bus.timeout_s
                bus.timeout_s = max(loop_timeout, 0.1)  # off the loop: not time-critical
                self._start_on(bus)
                bus.timeout_s = loop_timeout
                if self._closed.is_set():
                    bus.close()
                    return
                self._ready_bus = bus
                return
            except Exception as e:  # noqa: BLE001 - no port, no servos, a half-plugged cable
                self.reconnect_error = str(e)
                if bus is not None:
                    bus.close()
            self._closed.wait(max(0.0, self.reconnect_interval_s - (self.clock() - t0)))

    def reconnect(self) -> None:
        """Reopen the bus with exponential backoff until ``reconnect_timeout_s``; re-run
        start-up. Raises PortGoneError when the time is up."""
        if self.reconnect_fn is None:
            raise PortGoneError("no reconnect factory configured")
        self.bus.close()
        deadline = self.clock() + self.reconnect_timeout_s
        delay, cap = self.backoff_s
        last: Exception | None = None
        while True:
            try:
                self.bus = self.reconnect_fn()
                self.start()
                self.reconnects += 1
                log.warning("servo bus reconnected (%d)", self.reconnects)
                return
            except (PortGoneError, ServoTimeoutError, OSError) as e:
                last = e
                try:
                    self.bus.close()
                except Exception:  # noqa: BLE001
                    pass
            if self.clock() + delay > deadline:
                raise PortGoneError(
                    f"servo bus did not come back in {self.reconnect_timeout_s} s: {last}"
                )
            self.sleep(delay)
            delay = min(cap, delay * 2)

    # ---- exit ------------------------------------------------------------------------

    def stop(self, policy: StopPolicy | None = None) -> None:
        """torque_off: Torque Enable 0 on each servo. hold: goal := present position, torque
        stays on (the Bus Watchdog then keeps them holding after we stop talking)."""
        policy = policy or self.stop_policy
        if self.port_gone and not self._take_ready_bus():
            raise PortGoneError(f"servo bus gone ({self.reconnect_error or 'reopening'})")
        bus = self.bus
        if policy == "hold":
            data = bus.sync_read(XM430.PRESENT_POSITION.address, 4, self.ids)
            bus.sync_write(XM430.GOAL_POSITION.address, 4, {sid: d for sid, (_, d) in data.items()})
        else:
            bus.sync_write(XM430.TORQUE_ENABLE.address, 1, {sid: b"\x00" for sid in self.ids})
            for sid in self.ids:  # confirm one by one
                bus.write_field(sid, XM430.TORQUE_ENABLE, 0, check_alert=False)
        self.started = False

    def close(self) -> None:
        self._closed.set()
        if self._ready_bus is not None:  # reopened just now: it takes the stop below
            self._take_ready_bus()
        try:
            if self.started and not self.port_gone:
                self.stop()
        except DynamixelError as e:
            log.error("servo stop failed: %s", e)
        finally:
            self.bus.close()

    def __enter__(self) -> ArmServos:
        try:
            self.start()
        except BaseException:
            self.started = True  # torque may be on for some servos: switch it off
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
