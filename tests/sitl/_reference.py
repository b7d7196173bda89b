"""The array/field-by-field forms the simulator's fast paths replaced: the oracles the
equivalence tests (test_world_fast.py) compare them with, bit for bit (or to 1e-14).

Each is a subclass adding the old method verbatim, so production code carries one form only.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.dynamixel.control_table import XM430, HardwareError
from sitl.imu.noise import F64, ImuNoiseModel
from sitl.servos.model import (
    _PRESENT,
    PROFILE_ACCEL_UNIT_RAD_S2,
    RAD_PER_TICK,
    VELOCITY_UNIT_RAD_S,
    ServoModel,
)
from sitl.vehicle.estimate import _F, _P, _Q, _V, _W, EstimatedState, EstimateModel, _small_rot
from sitl.vehicle.multirotor import GRAVITY_M_S2, quat_to_matrix
from sitl.world import World


class ReferenceServo(ServoModel):
    def _profile(self, goal: float, dt_s: float) -> None:
        """Velocity-based trapezoid toward ``goal`` (ticks); updates the trajectory."""
        pv = self._get(XM430.PROFILE_VELOCITY)
        pa = self._get(XM430.PROFILE_ACCELERATION)
        d = goal - self._traj_ticks
        if pv == 0:
            self._traj_v = d / dt_s if d else 0.0
            self._traj_a = 0.0
            self._traj_ticks = goal
            return
        vmax = pv * VELOCITY_UNIT_RAD_S / RAD_PER_TICK
        amax = pa * PROFILE_ACCEL_UNIT_RAD_S2 / RAD_PER_TICK if pa else math.inf
        v = self._traj_v
        if d == 0.0 and v == 0.0:
            self._traj_a = 0.0
            return
        v_des = math.copysign(min(vmax, math.sqrt(2.0 * amax * abs(d))), d) if d else 0.0
        dv = v_des - v
        max_dv = amax * dt_s
        if abs(dv) > max_dv:
            dv = math.copysign(max_dv, dv)
        v_new = v + dv
        step = v_new * dt_s
        if d == 0.0 or (step * d > 0 and abs(step) >= abs(d)):
            self._traj_a = -v / dt_s
            self._traj_v = 0.0
            self._traj_ticks = goal
            return
        self._traj_a = dv / dt_s
        self._traj_v = v_new
        self._traj_ticks += step

    def step_reference(self, dt_s: float, load_torque_nm: float = 0.0) -> None:
        """The reference step (every setting read from the table each call): what ``step``
        must equal bit for bit."""
        m = self.motor
        cycles = dt_s / 1e-3
        if self.torque_enabled and self._get(XM430.OPERATING_MODE) in (3, 4, 5):
            self._profile(float(self._get(XM430.GOAL_POSITION)), dt_s)
            present = round(self._position_ticks())
            e = self._traj_ticks - present
            kp = self._get(XM430.POSITION_P_GAIN) / 128.0
            ki = self._get(XM430.POSITION_I_GAIN) / 65536.0
            kd = self._get(XM430.POSITION_D_GAIN) / 16.0
            kff1 = self._get(XM430.FEEDFORWARD_1ST_GAIN) / 4.0
            kff2 = self._get(XM430.FEEDFORWARD_2ND_GAIN) / 4.0
            limit = float(min(self._get(XM430.PWM_LIMIT), abs(self._get(XM430.GOAL_PWM))))
            self._integral += e * cycles
            if ki > 0:
                cap = limit / ki
                self._integral = min(max(self._integral, -cap), cap)
            else:  # no I gain: nothing integrated (no stored windup for a later I to release)
                self._integral = 0.0
            d = (e - self._prev_err) / cycles if cycles > 0 else 0.0
            self._prev_err = e
            pwm = kp * e + ki * self._integral + kd * d
            if self._get(XM430.PROFILE_VELOCITY):  # no profile: no trajectory to feed forward
                pwm += kff1 * self._traj_v * 1e-3 + kff2 * self._traj_a * 1e-6
            pwm = min(max(pwm, -limit), limit)
            self._pwm = pwm
            tau_m = self.motor_torque_nm(pwm, self.omega_rad_s)
            saturated = (
                abs(pwm) >= 0.95 * limit
                and math.copysign(1.0, pwm) * self.omega_rad_s < 0.5 * m.no_load_speed_rad_s
            )
            self._saturated_s = self._saturated_s + dt_s if saturated else 0.0
        else:
            self._pwm = 0.0
            tau_m = 0.0
            self._saturated_s = 0.0
            self._traj_ticks = self._position_ticks()
            self._traj_v = 0.0
        drive = tau_m - load_torque_nm
        w = self.omega_rad_s
        if abs(w) < 1e-4 and abs(drive) <= m.friction_nm:
            alpha = -w / dt_s  # static friction holds
        else:
            fr = m.friction_nm * (
                math.copysign(1.0, w) if abs(w) >= 1e-4 else math.copysign(1.0, drive)
            )
            alpha = (drive - fr) / m.inertia_kg_m2
            w_new = w + alpha * dt_s
            if w != 0.0 and w_new * w < 0 and abs(drive) <= m.friction_nm:
                alpha = -w / dt_s  # friction stops it, does not reverse it
        self.omega_rad_s = w + alpha * dt_s
        self.alpha_rad_s2 = alpha
        self.theta_rad += self.omega_rad_s * dt_s
        self._current_a = tau_m * m.stall_current_a / m.stall_torque_nm
        # thermal: dT/dt = (P·Rth − (T − Tamb)) / τth, P = i²·R_winding
        r_w = m.rated_voltage_v / m.stall_current_a
        p_w = self._current_a**2 * r_w
        self.temperature_c += (
            p_w * m.thermal_resistance_k_w - (self.temperature_c - m.ambient_c)
        ) * (dt_s / m.thermal_time_constant_s)
        self.time_s += dt_s
        if self._saturated_s > 2.0:
            self.raise_alarm(HardwareError.OVERLOAD)
        if self.temperature_c > self.table[XM430.TEMPERATURE_LIMIT.address]:
            self.raise_alarm(HardwareError.OVERHEATING)
        v10 = round(self.supply_voltage_v * 10)
        if not self._get(XM430.MIN_VOLTAGE_LIMIT) <= v10 <= self._get(XM430.MAX_VOLTAGE_LIMIT):
            self.raise_alarm(HardwareError.INPUT_VOLTAGE)

    def publish_reference(self) -> None:
        """Field-by-field ``publish`` (what the packed one must equal)."""
        t = self.table
        ticks = round(self._position_ticks())
        t[_PRESENT : _PRESENT + 4] = (ticks & 0xFFFFFFFF).to_bytes(4, "little")
        vel = round(self.omega_rad_s / VELOCITY_UNIT_RAD_S)
        t[128:132] = (vel & 0xFFFFFFFF).to_bytes(4, "little")
        cur = max(-32768, min(32767, round(self._current_a / 2.69e-3)))
        t[126:128] = (cur & 0xFFFF).to_bytes(2, "little")
        pwm = round(self._pwm)
        t[124:126] = (pwm & 0xFFFF).to_bytes(2, "little")
        t[136:140] = (
            round(self._traj_v * RAD_PER_TICK / VELOCITY_UNIT_RAD_S) & 0xFFFFFFFF
        ).to_bytes(4, "little")
        t[140:144] = (round(self._traj_ticks) & 0xFFFFFFFF).to_bytes(4, "little")
        t[144:146] = round(self.supply_voltage_v * 10).to_bytes(2, "little")
        t[146] = max(0, min(255, round(self.temperature_c)))
        t[120:122] = (int(self.time_s * 1000) % 32768).to_bytes(2, "little")
        moving = abs(self.omega_rad_s) > self._get(XM430.MOVING_THRESHOLD) * VELOCITY_UNIT_RAD_S
        t[122] = 1 if moving else 0
        t[123] = (1 if abs(self._traj_ticks - ticks) < 1 else 0) | (2 if self._traj_v else 0)


class ReferenceEstimate(EstimateModel):
    def step_reference(self, truth_row: np.ndarray) -> EstimatedState:
        """``step`` in array form (what it must equal)."""
        self.delay.push(truth_row)
        n = self._normals()
        gm = self._gm
        gm *= self._a
        gm += self._b * n[: self._N]
        s = self.settings
        c = self._CH
        est = self.estimate
        rp = self.delay.at(self._pos_lag)
        ra = self.delay.at(self._att_lag)
        est.position_ned_m = rp[_P] + gm[c["pos_bias"]] + gm[c["pos_noise"]]
        est.velocity_ned_m_s = rp[_V] + gm[c["vel_noise"]]
        est.q_ned_from_frd = _small_rot(ra[_Q], gm[c["att_bias"]] + gm[c["att_noise"]])
        w = n[self._N : self._N + 3] * s.gyro_noise_rad_s
        bg = gm[c["gyro_bias"]] + self.turn_on_bias[:3]
        est.gyro_frd_rad_s = ra[_W] + bg + w
        est.rates_frd_rad_s = ra[_W] + bg + 0.3 * w  # filtered gyro
        est.accel_frd_m_s2 = (
            ra[_F]
            + (gm[c["accel_bias"]] + self.turn_on_bias[3:])
            + n[self._N + 3 : self._N + 6] * s.accel_noise_m_s2
        )
        return est


class ReferenceImuNoise(ImuNoiseModel):
    def apply_reference(self, t_s: float, f_m_s2: F64, w_rad_s: F64) -> tuple[F64, F64]:
        """``apply`` in array form (what it must equal)."""
        p = self.params
        rng = self._rng
        dt = 1.0 / self.rate_hz
        a = math.exp(-dt / p.bias_tau_s)
        k = math.sqrt(1.0 - a * a)
        self._gm_g = a * self._gm_g + k * p.gyro_bias_instability_rad_s * rng.normal(0, 1, 3)
        self._gm_a = a * self._gm_a + k * p.accel_bias_instability_m_s2 * rng.normal(0, 1, 3)
        sq = math.sqrt(dt)
        self._rw_g = self._rw_g + p.gyro_rate_random_walk_rad_s2_sqrt_hz * sq * rng.normal(0, 1, 3)
        self._rw_a = self._rw_a + p.accel_random_walk_m_s3_sqrt_hz * sq * rng.normal(0, 1, 3)
        sf = math.sqrt(self.rate_hz)
        ph = 2 * math.pi * p.vibration_hz * t_s + self._vib_phase
        vib = np.sin(ph)
        f = (
            np.asarray(f_m_s2, dtype=np.float64)
            + self.accel_bias_m_s2()
            + p.accel_noise_density_m_s2_sqrt_hz * sf * rng.normal(0, 1, 3)
            + p.vibration_accel_m_s2 * vib[0:3]
        )
        w = (
            np.asarray(w_rad_s, dtype=np.float64)
            + self.gyro_bias_rad_s()
            + p.gyro_noise_density_rad_s_sqrt_hz * sf * rng.normal(0, 1, 3)
            + p.vibration_gyro_rad_s * vib[3:6]
        )
        return f, w


class ReferenceWorld(World):
    def effective_gravity_reference(self) -> tuple[float, float, float]:
        """The numpy form of ``effective_gravity_base_m_s2``."""
        s = self.sim.body.state
        g_eff_ned = np.array([0.0, 0.0, GRAVITY_M_S2]) - s.accel_ned_m_s2
        r_nf = quat_to_matrix(s.q_ned_from_frd)
        g = self._r_fb.T @ (r_nf.T @ g_eff_ned)
        return (float(g[0]), float(g[1]), float(g[2]))
