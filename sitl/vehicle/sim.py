"""The simulated vehicle: rigid body + controller + wind + estimator, stepped with dt.

No sockets and no clock: ``VehicleSim.step(dt_s)`` advances everything by one physics step
(2 ms by default). The flight logic is a small state machine as both autopilots have:
DISARMED → (arm) ARMED on the ground → TAKEOFF → HOLD (position hold / guided) → LAND →
auto-disarm on touchdown. Frames: NED (home on the ground at the origin), q_ned_from_frd,
FRD; SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from sitl.vehicle.controller import CascadedController, ControllerGains
from sitl.vehicle.estimate import EstimatedState, EstimateModel, EstimateSettings
from sitl.vehicle.multirotor import HexParams, Multirotor
from sitl.vehicle.wind import WindModel, WindSettings

__all__ = ["FlightState", "VehicleSim", "VehicleError", "SimConfig"]


class VehicleError(RuntimeError):
    """A flight command the vehicle refuses in its current state (message says why)."""


class FlightState(Enum):
    DISARMED = "disarmed"
    ARMED = "armed"  # on the ground, motors at idle
    TAKEOFF = "takeoff"
    HOLD = "hold"
    LAND = "land"


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Seeds and settings of one simulated vehicle."""

    seed: int = 0
    dt_s: float = 0.002
    wind: WindSettings = WindSettings()
    estimate: EstimateSettings = EstimateSettings()
    params: HexParams = HexParams()
    gains: ControllerGains = ControllerGains()


class VehicleSim:
    """Physics + flight logic; read ``body.state`` (truth) and ``estimate`` (reported)."""

    IDLE_THRUST_FRACTION = 0.05

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = cfg = config or SimConfig()
        self.dt_s = cfg.dt_s
        seeds = np.random.SeedSequence(cfg.seed).spawn(2)
        self.body = Multirotor(cfg.params)
        self.wind = WindModel(cfg.wind, np.random.default_rng(seeds[0]))
        self.estimator = EstimateModel(cfg.estimate, np.random.default_rng(seeds[1]), cfg.dt_s)
        self.estimator.initialise()
        self.controller = CascadedController(cfg.params, self.body.allocation, cfg.gains)
        self.flight_state = FlightState.DISARMED
        self.position_sp_ned_m = np.zeros(3)
        self.yaw_sp_rad = 0.0
        self.t_s = 0.0
        self._touchdown_s = 0.0
        self._row = np.zeros(16)
        self.estimate: EstimatedState = self.estimator.step(self._truth_row())
        self.takeoff_alt_m = 2.5

    # ----------------------------------------------------------------- commands
    @property
    def armed(self) -> bool:
        return self.flight_state is not FlightState.DISARMED

    @property
    def in_air(self) -> bool:
        return not self.body.state.on_ground

    def start_airborne(self, altitude_m: float) -> None:
        """Start armed, hovering at altitude_m above home (HOLD)."""
        if not 0.3 <= altitude_m <= 100.0:
            raise VehicleError(f"altitude_m must be in [0.3, 100] m, got {altitude_m}")
        self.body.place(np.array([0.0, 0.0, -altitude_m]), airborne=True)
        self.position_sp_ned_m = np.array([0.0, 0.0, -altitude_m])
        self.flight_state = FlightState.HOLD
        self.wind.set_height(altitude_m)
        self.controller.reset()
        self.estimator.delay.fill(self._truth_row())
        self.estimate = self.estimator.step(self._truth_row())

    def arm(self) -> None:
        if self.flight_state is not FlightState.DISARMED:
            return
        if not self.body.state.on_ground:
            raise VehicleError("cannot arm in the air")
        self.controller.reset()
        self.flight_state = FlightState.ARMED

    def disarm(self, *, force: bool = False) -> None:
        if self.flight_state is FlightState.DISARMED:
            return
        if self.in_air and not force:
            raise VehicleError("cannot disarm in the air (land first, or force)")
        self.flight_state = FlightState.DISARMED

    def takeoff(self, altitude_m: float | None = None) -> None:
        alt = self.takeoff_alt_m if altitude_m is None else float(altitude_m)
        if not math.isfinite(alt) or not 0.3 <= alt <= 100.0:
            raise VehicleError(f"takeoff altitude must be in [0.3, 100] m, got {alt}")
        if self.flight_state is FlightState.DISARMED:
            raise VehicleError("arm before takeoff")
        if self.in_air and self.flight_state is not FlightState.LAND:
            raise VehicleError("already flying")
        p = self.estimate.position_ned_m
        self.position_sp_ned_m = np.array([p[0], p[1], -alt])
        self.flight_state = FlightState.TAKEOFF
        self.wind.set_height(alt)

    def land(self) -> None:
        if self.flight_state is FlightState.DISARMED:
            raise VehicleError("not flying")
        if not self.in_air:
            self.flight_state = FlightState.ARMED
            return
        self.flight_state = FlightState.LAND

    def hold(self, position_ned_m: np.ndarray | None = None, yaw_rad: float | None = None) -> None:
        """Position hold at position_ned_m (default: where the estimate is now)."""
        if not self.in_air:
            raise VehicleError("position hold needs the vehicle in the air")
        if position_ned_m is not None:
            p = np.asarray(position_ned_m, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)) or p[2] > -0.3 or p[2] < -100.0:
                raise VehicleError(f"position setpoint out of range: {p}")
            self.position_sp_ned_m = p
        elif self.flight_state is not FlightState.HOLD:
            self.position_sp_ned_m = self.estimate.position_ned_m.copy()
        if yaw_rad is not None and math.isfinite(yaw_rad):
            self.yaw_sp_rad = float(yaw_rad)
        self.flight_state = FlightState.HOLD

    def set_wind(self, settings: WindSettings) -> None:
        self.wind.set_settings(settings)

    def set_estimate_settings(self, settings: EstimateSettings) -> None:
        self.estimator.set_settings(settings)

    # ----------------------------------------------------------------- stepping
    def _truth_row(self) -> np.ndarray:
        s = self.body.state
        r = self._row
        r[0:3] = s.position_ned_m
        r[3:6] = s.velocity_ned_m_s
        r[6:10] = s.q_ned_from_frd
        r[10:13] = s.rates_frd_rad_s
        r[13:16] = s.specific_force_frd_m_s2
        return r

    def step(self, dt_s: float | None = None) -> None:
        dt = self.dt_s if dt_s is None else dt_s
        est = self.estimate
        st = self.flight_state
        p = self.config.params
        if st is FlightState.DISARMED:
            cmd = np.zeros(6)
        elif st is FlightState.ARMED:
            cmd = np.full(6, self.IDLE_THRUST_FRACTION * p.motor_max_thrust_n)
        else:
            if st is FlightState.LAND:
                v_sp = self.controller.velocity_setpoint(self.position_sp_ned_m, est.position_ned_m)
                alt = -est.position_ned_m[2]
                v_sp[2] = 0.5 if alt < 1.5 else 1.0
                self.position_sp_ned_m[2] = est.position_ned_m[2]
            else:
                v_sp = self.controller.velocity_setpoint(self.position_sp_ned_m, est.position_ned_m)
            cmd = self.controller.update(
                dt,
                v_sp,
                self.yaw_sp_rad,
                est.velocity_ned_m_s,
                est.q_ned_from_frd,
                est.rates_frd_rad_s,
                integrate=self.in_air,
            )
            if not self.in_air and st is not FlightState.LAND:
                # On the ground: spool up without rate integration so it leaves level.
                cmd = np.maximum(cmd, self.IDLE_THRUST_FRACTION * p.motor_max_thrust_n)
        self.body.step(dt, cmd, self.wind.step(dt))
        self.t_s += dt
        self.estimate = self.estimator.step(self._truth_row())
        # Flight-state transitions.
        if (
            st is FlightState.TAKEOFF
            and abs(est.position_ned_m[2] - self.position_sp_ned_m[2]) < 0.15
        ):
            self.flight_state = FlightState.HOLD
        elif st is FlightState.LAND:
            if self.body.state.on_ground:
                self._touchdown_s += dt
                if self._touchdown_s > 0.5:
                    self.flight_state = FlightState.DISARMED
                    self._touchdown_s = 0.0
            else:
                self._touchdown_s = 0.0
