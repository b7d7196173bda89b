"""One simulated XM430 servo: its control table and its physics (servo frame).

Servo-frame angle: ``angle_rad = ticks × 2π/4096`` (Present Position 2048 = π rad with the
default Homing Offset 0; Present Position = shaft ticks + Homing Offset(20)), positive
counter-clockwise seen from the horn, as the servo counts. Drive Mode's reverse bit is not
modelled.

Position controller (e-manual "Position PID Gain", position control mode), run every step:
    PWM = Kp·e + Ki·Σe + Kd·Δe + Kff1·v_traj + Kff2·a_traj,  clamped to Goal PWM / PWM Limit
with e = Position Trajectory − Present Position in pulses, Kp = P/128, Ki = I/65536,
Kd = D/16, Kff = FF/4, the sum and difference taken per 1 ms control cycle and v, a in
pulses per ms (the e-manual gives the gains' scale, not the cycle: 1 ms is our assumption).
Σe is held within ±PWM limit/Ki, and at 0 while I = 0 (assumed: the e-manual says neither;
an integral kept running at I = 0 would release its windup the moment an I gain is set).
PWM 885 = 100 % of the input voltage (e-manual: PWM Limit(36) 0–885, 0.113 %).
The feed-forward acts on the profile's velocity and acceleration (Velocity Trajectory(136));
with Profile Velocity 0 the e-manual's profile is not used ("step instruction"), so there
is no trajectory velocity and FF1/FF2 do nothing.

Where each figure comes from:
- e-manual (XM430-W210/W350 control table): the gain registers and their scales, Goal PWM /
  PWM Limit 885, Current Limit 1193 × 2.69 mA (mode 5 only), Profile Velocity 0.229 rev/min
  and Profile Acceleration 214.577 rev/min² units, the four profiles, 4096 pulses a turn
  (0.088°, 1.53 mrad), Realtime Tick 1 ms, the factory gains P 800 / I 0 / D 0 / FF 0.
- datasheet (12 V): stall torque and current, no-load speed, the 212.6:1 (W210) and
  353.5:1 (W350) gear ratios.
- assumptions (no datasheet or thesis figure): the 1 ms control cycle, the reflected
  inertia, every friction figure (Coulomb, viscous, stiction), the thermal figures, and the
  unit-to-unit spreads of ``draw_motor_params``. Backlash is not modelled (neither the
  datasheet nor a measurement gives a figure).

(Gain scales and the controller's structure: ROBOTIS e-manual, XM430-W210, "Position PID
Gain(80, 82, 84), Feedforward 1st/2nd Gains(88, 90)": KPD = D/16, KPI = I/65536, KPP = P/128,
KFF2 = FF2/4, KFF1 = FF1/4, "the constant in each equation includes the sampling time".)

Motor + gearbox at the output shaft: a DC motor's straight torque-speed line
    τ_m = τ_stall·(V/12 V)·(PWM/885) − (τ_stall/ω_nl)·ω
with the datasheet figures at 12 V (XM430-W210: 3.0 N·m stall at 2.3 A, 77 rev/min no-load;
W350: 4.1 N·m, 2.3 A, 46 rev/min), current i = τ_m / (τ_stall/i_stall), and a reflected rotor
inertia J (mechanical time constant J·ω_nl/τ_stall ≈ 15 ms; assumed, the datasheet gives none).
Friction of the 212.6:1 gearbox (the datasheet's ratio; its figures are assumptions, no
datasheet or thesis figure exists): Coulomb F_c·sign(ω) plus viscous b·ω while turning, and
stiction: at rest the shaft stays put while |τ_m − τ_load| ≤ F_s (F_s ≥ F_c).
Dynamics: J·ω̇ = τ_m − τ_load − F_c·sign(ω) − b·ω, τ_load being the torque the arm demands.
Current limit (e-manual "Current Limit(38)": used in Torque Control and Current-based Position
Control Mode only, 2.69 mA units, ≤ 1193): in mode 5 the motor's current, and so τ_m, is
clamped to min(Current Limit, |Goal Current(102)|). In Position Control Mode only the PWM
limit acts. Encoder: 12 bit (AS5045), 4096 ticks a turn: Present Position is the shaft
angle rounded to a tick, and the controller sees that rounded value.

Servos are not identical: ``draw_motor_params(seed, n)`` draws each servo's figures about
the datasheet's (``MotorParams``'s defaults; the spreads are stated there).
Profile (velocity based): a trapezoid with Profile Velocity (0.229 rev/min) and Profile
Acceleration (214.577 rev/min²); 0 means unlimited. Temperature: first-order i²R heating.
Overload: PWM saturated and the shaft below half speed toward the goal for 2 s (as the real servo's
"persistent load"); overheating above Temperature Limit(31). Shutdown(63) bits cut torque.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from drivers.dynamixel.control_table import (
    CONTROL_TABLE_SIZE,
    CURRENT_UNIT_A,
    FIELDS_BY_ADDRESS,
    INDIRECT_FIELDS,
    MODEL_XM430_W210,
    MODEL_XM430_W350,
    PROFILE_ACCEL_UNIT_RAD_S2,
    RAD_PER_TICK,
    VELOCITY_UNIT_RAD_S,
    XM430,
    Field,
    HardwareError,
    OperatingMode,
)
from drivers.dynamixel.protocol import StatusError
from sitl.servos.current import CurrentSense, cap_motor_torque_nm, goal_current_cap_a

__all__ = ["MotorParams", "ServoModel", "motor_params_for", "draw_motor_params"]

_TWO_PI = 2.0 * math.pi
_RPM = _TWO_PI / 60.0


@dataclass(frozen=True, slots=True)
class MotorParams:
    """Output-shaft figures of a servo at 12 V (datasheet) plus model assumptions."""

    stall_torque_nm: float = 3.0
    stall_current_a: float = 2.3
    no_load_speed_rad_s: float = 77.0 * _RPM
    rated_voltage_v: float = 12.0
    inertia_kg_m2: float = 5.6e-3  # reflected rotor + gear inertia (assumed: τ_mech ≈ 15 ms)
    friction_nm: float = 0.02  # Coulomb friction of the gearbox (assumed)
    viscous_nm_s: float = 0.0  # viscous friction b (N·m·s/rad; assumed, 0: today's servo)
    stiction_nm: float = 0.02  # breakaway torque F_s ≥ friction_nm (assumed)
    thermal_resistance_k_w: float = 6.0  # assumed
    thermal_time_constant_s: float = 120.0  # assumed
    ambient_c: float = 25.0


def motor_params_for(model_number: int) -> MotorParams:
    if model_number == MODEL_XM430_W350:
        return MotorParams(stall_torque_nm=4.1, no_load_speed_rad_s=46.0 * _RPM)
    if model_number == MODEL_XM430_W210:
        return MotorParams()
    raise ValueError(f"unknown model number {model_number} (1030 XM430-W210, 1020 XM430-W350)")


def draw_motor_params(seed: int, n: int, model_number: int = MODEL_XM430_W210) -> list[MotorParams]:
    """n servos' figures drawn from ``seed`` (reproducible; each servo its own draw).

    About the datasheet's values (``motor_params_for``), uniformly: stall torque and no-load
    speed ±8 % (unit-to-unit spread of coreless motors; the datasheet gives typical values
    only), stall current ±5 %, reflected inertia ±30 % of 5.6e-3 kg·m², Coulomb friction
    0.01–0.045 N·m, viscous friction 0–0.03 N·m·s/rad (0–8 % of the back-EMF's 0.37),
    stiction 1.05–1.6 × Coulomb. All spreads are assumptions (no datasheet figure)."""
    import random

    base = motor_params_for(model_number)
    out = []
    for k in range(n):
        r = random.Random(f"servo-draw:{int(seed)}:{k}")
        coulomb = r.uniform(0.01, 0.045)
        out.append(
            MotorParams(
                stall_torque_nm=base.stall_torque_nm * r.uniform(0.92, 1.08),
                stall_current_a=base.stall_current_a * r.uniform(0.95, 1.05),
                no_load_speed_rad_s=base.no_load_speed_rad_s * r.uniform(0.92, 1.08),
                inertia_kg_m2=base.inertia_kg_m2 * r.uniform(0.7, 1.3),
                friction_nm=coulomb,
                viscous_nm_s=r.uniform(0.0, 0.03),
                stiction_nm=coulomb * r.uniform(1.05, 1.6),
            )
        )
    return out


def _byte_owner() -> list[Field | None]:
    owner: list[Field | None] = [None] * CONTROL_TABLE_SIZE
    for f in list(FIELDS_BY_ADDRESS.values()):
        for a in range(f.address, f.address + f.size):
            owner[a] = f
    return owner


_OWNER = _byte_owner()
_INDIRECT_DATA = {
    f.address: 168 + 2 * (f.address - 224)
    for f in INDIRECT_FIELDS
    if f.name.startswith("indirect_data") and f.address < 256
}
_INDIRECT_DATA.update(
    {
        f.address: 578 + 2 * (f.address - 634)
        for f in INDIRECT_FIELDS
        if f.name.startswith("indirect_data") and f.address >= 634
    }
)
_VALID_MODES = {int(m) for m in OperatingMode}
# 1 where an address is an Indirect Data byte; the spans of the Indirect Address entries
_IS_INDIRECT_DATA = bytes(1 if a in _INDIRECT_DATA else 0 for a in range(CONTROL_TABLE_SIZE))
_INDIRECT_ADDRESS_SPANS = tuple(
    (min(v for k, v in _INDIRECT_DATA.items() if (k >= 634) == hi),
     max(v for k, v in _INDIRECT_DATA.items() if (k >= 634) == hi) + 2)
    for hi in (False, True)
)  # fmt: skip
_PRESENT = XM430.PRESENT_POSITION.address
_CONFIG_END = 120  # the physics' settings live below the Present* fields (120…)
# Realtime Tick(120) … Present Temperature(146), as ``publish`` writes them
_PRESENT_BLOCK = struct.Struct("<HBBHHIIIIHB")


class ServoModel:
    """Control table + physics of one XM430. Not thread-safe (the chain holds a lock)."""

    def __init__(
        self,
        servo_id: int,
        *,
        model_number: int = MODEL_XM430_W210,
        firmware: int = 46,
        initial_position_rad: float = math.pi,
        supply_voltage_v: float = 12.0,
        motor: MotorParams | None = None,
    ) -> None:
        self.motor = motor or motor_params_for(model_number)
        self.model_number = model_number
        self.firmware = firmware
        self.supply_voltage_v = supply_voltage_v
        self.table = bytearray(CONTROL_TABLE_SIZE)
        self._defaults(servo_id, eeprom=True)
        self.theta_rad = float(initial_position_rad)
        self.omega_rad_s = 0.0
        self.alpha_rad_s2 = 0.0
        self.temperature_c = self.motor.ambient_c + 5.0
        # Present Current's torque law, noise and units (sitl.servos.current); None: the
        # datasheet's straight line, no noise. The cap of Operating Mode 5 (A) or None.
        self.current_sense: CurrentSense | None = None
        self._current_cap_a: float | None = None
        self.registered: tuple[int, bytes] | None = None
        self.time_s = 0.0
        self._cfg_snap = b""
        self._cfg: tuple[Any, ...] = ()
        self._indirect_cache: dict[tuple[int, int], tuple[bytes, list[int]]] = {}
        self._reset_controller()
        self.publish()

    # ---- table -----------------------------------------------------------------------

    def _defaults(self, servo_id: int, *, eeprom: bool) -> None:
        for f in FIELDS_BY_ADDRESS.values():
            if f.eeprom and not eeprom:
                continue
            v = f.initial
            self.table[f.address : f.address + f.size] = int(v).to_bytes(
                f.size, "little", signed=v < 0
            )
        self._set(XM430.MODEL_NUMBER, self.model_number)
        self._set(XM430.FIRMWARE_VERSION, self.firmware)
        if eeprom:
            self._set(XM430.ID, servo_id)

    def _get(self, f: Field) -> int:
        return int.from_bytes(self.table[f.address : f.address + f.size], "little", signed=f.signed)

    def _set(self, f: Field, v: int) -> None:
        self.table[f.address : f.address + f.size] = int(v).to_bytes(
            f.size, "little", signed=f.signed or v < 0
        )

    @property
    def servo_id(self) -> int:
        return self.table[XM430.ID.address]

    @property
    def return_delay_s(self) -> float:
        return self.table[XM430.RETURN_DELAY_TIME.address] * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.table[XM430.STATUS_RETURN_LEVEL.address]

    @property
    def torque_enabled(self) -> bool:
        return self.table[XM430.TORQUE_ENABLE.address] == 1

    @property
    def hardware_error(self) -> int:
        return self.table[XM430.HARDWARE_ERROR_STATUS.address]

    @property
    def error_byte(self) -> int:
        """Alert bit for status packets."""
        return 0x80 if self.hardware_error else 0

    def _resolve(self, address: int) -> int:
        target = _INDIRECT_DATA.get(address)
        if target is None:
            return address
        return int.from_bytes(self.table[target : target + 2], "little")

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(status error number, data)."""
        if length < 0 or address < 0 or address + length > CONTROL_TABLE_SIZE:
            return StatusError.ACCESS, b""
        end = address + length
        if 1 not in _IS_INDIRECT_DATA[address:end]:
            return 0, bytes(self.table[address:end])
        # through Indirect Data: the resolved addresses, cached until an Indirect Address
        # entry changes (the driver reads its 12-byte state block this way every tick)
        t = self.table
        (a0, a1), (b0, b1) = _INDIRECT_ADDRESS_SPANS
        key = t[a0:a1] + t[b0:b1]
        hit = self._indirect_cache.get((address, length))
        if hit is None or hit[0] != key:
            hit = (bytes(key), [self._resolve(a) for a in range(address, end)])
            self._indirect_cache[(address, length)] = hit
        return 0, bytes(map(t.__getitem__, hit[1]))

    def check_write(self, address: int, data: bytes) -> int:
        """Validate a write without applying it; a status error number (0 = fine)."""
        n = len(data)
        if n == 0 or address < 0 or address + n > CONTROL_TABLE_SIZE:
            return StatusError.ACCESS
        seen: set[int] = set()
        for a in range(address, address + n):
            f = _OWNER[a]
            if f is None:
                return StatusError.ACCESS
            if f.address in seen:
                continue
            seen.add(f.address)
            if f.address < address or f.address + f.size > address + n:
                return StatusError.DATA_LENGTH
            if not f.writable:
                return StatusError.ACCESS
            if f.eeprom and self.torque_enabled:
                return StatusError.ACCESS
            if f.address in _INDIRECT_DATA:
                target = self._resolve(f.address)
                tf = _OWNER[target]
                if tf is None or not tf.writable or (tf.eeprom and self.torque_enabled):
                    return StatusError.ACCESS
                continue
            off = f.address - address
            v = int.from_bytes(data[off : off + f.size], "little", signed=f.signed)
            if f.minimum is not None and v < f.minimum:
                return StatusError.DATA_RANGE
            if f.maximum is not None and v > f.maximum:
                return StatusError.DATA_RANGE
            if f is XM430.OPERATING_MODE and v not in _VALID_MODES:
                return StatusError.DATA_RANGE
            if f.address in (100, 102, 104, 116) and self._get(XM430.BUS_WATCHDOG) == -1:
                return StatusError.DATA_RANGE  # goal values are read-only after a watchdog stop
            if (
                f is XM430.TORQUE_ENABLE
                and v == 1
                and self.hardware_error & self._get(XM430.SHUTDOWN)
            ):
                return StatusError.RESULT_FAIL  # only REBOOT re-enables torque after a shutdown
        return 0

    def write(self, address: int, data: bytes) -> int:
        err = self.check_write(address, data)
        if err:
            return err
        was_on = self.torque_enabled
        for k, b in enumerate(data):
            a = self._resolve(address + k)
            self.table[a] = b
        if not was_on and self.torque_enabled:
            self._on_torque_enable()
        gp = XM430.GOAL_POSITION
        if address < gp.address + gp.size and address + len(data) > gp.address:
            lo, hi = self._get(XM430.MIN_POSITION_LIMIT), self._get(XM430.MAX_POSITION_LIMIT)
            g = self._get(gp)
            if self._get(XM430.OPERATING_MODE) == OperatingMode.POSITION and not lo <= g <= hi:
                self._set(gp, min(max(g, lo), hi))  # the servo clamps to its position limits
        return 0

    def _on_torque_enable(self) -> None:
        self._reset_controller()
        self._set(XM430.GOAL_POSITION, self._get(XM430.PRESENT_POSITION))

    def _position_ticks(self) -> float:
        """Shaft angle in the servo's position units: Present Position = shaft + Homing Offset."""
        return self.theta_rad / RAD_PER_TICK + self._get(XM430.HOMING_OFFSET)

    def _reset_controller(self) -> None:
        self._traj_ticks = self._position_ticks()
        self._traj_v = 0.0  # ticks/s
        self._traj_a = 0.0
        self._integral = 0.0
        self._prev_err = 0.0
        self._pwm = 0.0
        self._current_a = 0.0
        self._saturated_s = 0.0

    def reboot(self) -> None:
        self._defaults(self.servo_id, eeprom=False)
        self.registered = None
        self._reset_controller()
        self.publish()

    def factory_reset(self, option: int) -> None:
        sid, baud = self.servo_id, self.table[XM430.BAUD_RATE.address]
        self._defaults(sid, eeprom=True)
        if option in (0x01, 0x02):
            self.table[XM430.ID.address] = sid
        if option == 0x02:
            self.table[XM430.BAUD_RATE.address] = baud
        if option == 0xFF:
            self.table[XM430.ID.address] = 1
        self.reboot()

    def raise_alarm(self, bits: int) -> None:
        self._cfg_snap = b""  # the settings changed (torque may be cut): decode them again
        self.table[XM430.HARDWARE_ERROR_STATUS.address] |= bits & 0xFF
        if self.hardware_error & self._get(XM430.SHUTDOWN):
            self.table[XM430.TORQUE_ENABLE.address] = 0

    def watchdog_expired(self) -> None:
        """Bus Watchdog(98) timed out: stop (hold the present position), goals read-only."""
        self._set(XM430.BUS_WATCHDOG, -1)
        self._traj_ticks = self._position_ticks()
        self._traj_v = 0.0
        self._set(XM430.GOAL_POSITION, round(self._traj_ticks))

    # ---- physics ---------------------------------------------------------------------

    def motor_torque_nm(self, pwm: float, omega_rad_s: float) -> float:
        m = self.motor
        return m.stall_torque_nm * (
            (self.supply_voltage_v / m.rated_voltage_v) * (pwm / 885.0)
            - omega_rad_s / m.no_load_speed_rad_s
        )

    def decoded_config(self) -> tuple[Any, ...]:
        """The settings as ``config()`` last decoded them, without comparing the table again
        (decoded afresh if an alarm invalidated them since): only for a caller that knows
        nobody else wrote the table in between (the chain's substeps, under its lock)."""
        return self._cfg if self._cfg_snap else self.config()

    def config(self) -> tuple[Any, ...]:
        """The control-table settings the physics reads, decoded once per change of the table
        (bytes 0–119: EEPROM and the RAM settings up to Goal Position; the Present* fields the
        physics writes start at 120). Comparing a 120-byte snapshot per step is far cheaper
        than the ~15 ``int.from_bytes`` decodes it replaces, and it sees every write, however
        made (instructions, indirect addresses, alarms, direct table pokes)."""
        snap = self.table[0:_CONFIG_END]
        if snap == self._cfg_snap:
            return self._cfg
        pv = self._get(XM430.PROFILE_VELOCITY)
        pa = self._get(XM430.PROFILE_ACCELERATION)
        cfg = (
            self.table[XM430.TORQUE_ENABLE.address] == 1
            and self._get(XM430.OPERATING_MODE) in (3, 4, 5),
            float(self._get(XM430.GOAL_POSITION)),
            self._get(XM430.HOMING_OFFSET),
            self._get(XM430.POSITION_P_GAIN) / 128.0,
            self._get(XM430.POSITION_I_GAIN) / 65536.0,
            self._get(XM430.POSITION_D_GAIN) / 16.0,
            self._get(XM430.FEEDFORWARD_1ST_GAIN) / 4.0,
            self._get(XM430.FEEDFORWARD_2ND_GAIN) / 4.0,
            float(min(self._get(XM430.PWM_LIMIT), abs(self._get(XM430.GOAL_PWM)))),
            pv,
            pv * VELOCITY_UNIT_RAD_S / RAD_PER_TICK,
            pa * PROFILE_ACCEL_UNIT_RAD_S2 / RAD_PER_TICK if pa else math.inf,
            self._get(XM430.MIN_VOLTAGE_LIMIT),
            self._get(XM430.MAX_VOLTAGE_LIMIT),
            self._get(XM430.MOVING_THRESHOLD) * VELOCITY_UNIT_RAD_S,
            (
                min(self._get(XM430.CURRENT_LIMIT), abs(self._get(XM430.GOAL_CURRENT)))
                * CURRENT_UNIT_A
                if self._get(XM430.OPERATING_MODE) == OperatingMode.CURRENT_BASED_POSITION
                else math.inf
            ),
        )
        self._current_cap_a = goal_current_cap_a(
            self._get(XM430.OPERATING_MODE), self._get(XM430.GOAL_CURRENT),
            self._get(XM430.CURRENT_LIMIT),
        )  # fmt: skip
        self._cfg_snap = bytes(snap)
        self._cfg = cfg
        return cfg

    def step(self, dt_s: float, load_torque_nm: float = 0.0) -> None:
        """Advance by dt_s (≤ 1 ms recommended; the chain subdivides).

        The settings come from ``config`` (decoded once per table change); the arithmetic,
        its order and so every result are those of the reference step (every setting read
        from the table each call) in tests/sitl/_reference.py, pinned by
        tests/sitl/test_world_fast.py."""
        self.step_with(self.config(), dt_s, load_torque_nm)

    def step_with(self, cfg: tuple[Any, ...], dt_s: float, load_torque_nm: float) -> None:
        """``step`` with the settings of ``config()`` passed in (the chain decodes them once
        per step of the chain; an alarm raised here invalidates them). The profile and the
        shaft dynamics of that reference inlined on local variables: the same operations
        in the same order."""
        m = self.motor
        (
            active, goal, homing, kp, ki, kd, kff1, kff2, limit, pv, vmax, amax,
            vmin10, vmax10, _, current_cap_a,
        ) = cfg  # fmt: skip
        cycles = dt_s / 1e-3
        w = self.omega_rad_s
        if active:
            # ---- profile: velocity-based trapezoid toward the goal (ticks)
            tt = self._traj_ticks
            d = goal - tt
            if pv == 0:
                tv = d / dt_s if d else 0.0
                ta = 0.0
                tt = goal
            else:
                tv = self._traj_v
                if d == 0.0 and tv == 0.0:
                    ta = 0.0
                else:
                    v = tv
                    v_des = (
                        math.copysign(min(vmax, math.sqrt(2.0 * amax * abs(d))), d) if d else 0.0
                    )
                    dv = v_des - v
                    max_dv = amax * dt_s
                    if abs(dv) > max_dv:
                        dv = math.copysign(max_dv, dv)
                    v_new = v + dv
                    step = v_new * dt_s
                    if d == 0.0 or (step * d > 0 and abs(step) >= abs(d)):
                        ta = -v / dt_s
                        tv = 0.0
                        tt = goal
                    else:
                        ta = dv / dt_s
                        tv = v_new
                        tt += step
            self._traj_ticks = tt
            self._traj_v = tv
            self._traj_a = ta
            # ---- position PID + feed-forward → PWM → motor torque
            present = round(self.theta_rad / RAD_PER_TICK + homing)
            e = tt - present
            integral = self._integral + e * cycles
            if ki > 0:
                cap = limit / ki
                integral = min(max(integral, -cap), cap)
            else:  # no I gain: nothing integrated (no stored windup for a later I to release)
                integral = 0.0
            self._integral = integral
            de = (e - self._prev_err) / cycles if cycles > 0 else 0.0
            self._prev_err = e
            pwm = kp * e + ki * integral + kd * de
            if pv:  # the feed-forward acts on the profile's trajectory; none without one
                pwm += kff1 * tv * 1e-3 + kff2 * ta * 1e-6
            pwm = min(max(pwm, -limit), limit)
            self._pwm = pwm
            nl = m.no_load_speed_rad_s
            tau_m = m.stall_torque_nm * (
                (self.supply_voltage_v / m.rated_voltage_v) * (pwm / 885.0) - w / nl
            )
            if current_cap_a != math.inf:  # current-based position mode: the current limit
                cap_nm = current_cap_a * m.stall_torque_nm / m.stall_current_a
                tau_m = min(max(tau_m, -cap_nm), cap_nm)
            saturated = abs(pwm) >= 0.95 * limit and math.copysign(1.0, pwm) * w < 0.5 * nl
            self._saturated_s = self._saturated_s + dt_s if saturated else 0.0
            if self._current_cap_a is not None:  # mode 5: Goal Current caps the output
                sense = self.current_sense or CurrentSense(
                    m.stall_torque_nm / m.stall_current_a, stall_torque_nm=m.stall_torque_nm
                )
                tau_m, capped = cap_motor_torque_nm(tau_m, self._current_cap_a, sense)
                if capped:
                    self._saturated_s = 0.0  # pressing at the cap is no overload
        else:
            self._pwm = 0.0
            tau_m = 0.0
            self._saturated_s = 0.0
            self._traj_ticks = self.theta_rad / RAD_PER_TICK + homing
            self._traj_v = 0.0
        # ---- shaft dynamics, current, temperature
        fr_nm = m.friction_nm
        st_nm = m.stiction_nm
        drive = tau_m - load_torque_nm
        if abs(w) < 1e-4 and abs(drive) <= st_nm:
            alpha = -w / dt_s  # static friction holds
        else:
            fr = fr_nm * (math.copysign(1.0, w) if abs(w) >= 1e-4 else math.copysign(1.0, drive))
            alpha = (drive - fr - m.viscous_nm_s * w) / m.inertia_kg_m2
            w_new = w + alpha * dt_s
            if w != 0.0 and w_new * w < 0 and abs(drive) <= st_nm:
                alpha = -w / dt_s  # friction stops it, does not reverse it
        w = w + alpha * dt_s
        self.omega_rad_s = w
        self.alpha_rad_s2 = alpha
        self.theta_rad += w * dt_s
        current = tau_m * m.stall_current_a / m.stall_torque_nm
        self._current_a = current
        # thermal: dT/dt = (P·Rth − (T − Tamb)) / τth, P = i²·R_winding
        temp = self.temperature_c
        p_w = current**2 * (m.rated_voltage_v / m.stall_current_a)
        temp += (p_w * m.thermal_resistance_k_w - (temp - m.ambient_c)) * (
            dt_s / m.thermal_time_constant_s
        )
        self.temperature_c = temp
        self.time_s += dt_s
        if self._saturated_s > 2.0:
            self.raise_alarm(HardwareError.OVERLOAD)
        if temp > self.table[XM430.TEMPERATURE_LIMIT.address]:
            self.raise_alarm(HardwareError.OVERHEATING)
        v10 = round(self.supply_voltage_v * 10)
        if not vmin10 <= v10 <= vmax10:
            self.raise_alarm(HardwareError.INPUT_VOLTAGE)

    def publish(self) -> None:
        """Copy the physical state into the Present* fields (quantised): bytes 120–146 in one
        ``struct.pack_into`` (the same bytes as field by field)."""
        cfg = self.config()
        ticks = round(self.theta_rad / RAD_PER_TICK + cfg[2])
        vel = round(self.omega_rad_s / VELOCITY_UNIT_RAD_S)
        cur = max(-32768, min(32767, round(self._current_a / 2.69e-3)))
        if self.current_sense is not None:
            m = self.motor
            cur = self.current_sense.present_current_units(
                self._current_a * m.stall_torque_nm / m.stall_current_a
            )
        moving = abs(self.omega_rad_s) > cfg[14]
        _PRESENT_BLOCK.pack_into(
            self.table,
            120,
            int(self.time_s * 1000) % 32768,
            1 if moving else 0,
            (1 if abs(self._traj_ticks - ticks) < 1 else 0) | (2 if self._traj_v else 0),
            round(self._pwm) & 0xFFFF,
            cur & 0xFFFF,
            vel & 0xFFFFFFFF,
            ticks & 0xFFFFFFFF,
            round(self._traj_v * RAD_PER_TICK / VELOCITY_UNIT_RAD_S) & 0xFFFFFFFF,
            round(self._traj_ticks) & 0xFFFFFFFF,
            round(self.supply_voltage_v * 10),
            max(0, min(255, round(self.temperature_c))),
        )
