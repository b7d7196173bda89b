"""The simulated FC's telemetry: one builder per message, from the simulation's state.

Each builder makes one pymavlink message of the FC's state at the current step
(``FlightController.now_s``; time_boot_ms/time_usec on the FC's own clock): what the
autopilot estimates (``sim.estimate``: ATTITUDE, LOCAL_POSITION_NED, …), what its sensors
give (HIGHRES_IMU, SCALED_IMU, RAW_IMU), the mocap relay's samples, and the truth
(SIM_STATE, ArduPilot's SITL message). ``FlightController`` streams them by name.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from kinematics.transforms import to_euler_zyx
from sitl.vehicle.multirotor import GRAVITY_M_S2, quat_to_matrix
from sitl.vehicle.sim import FlightState

if TYPE_CHECKING:
    from sitl.autopilot.fc import FlightController

__all__ = ["Telemetry"]

# SYS_STATUS sensor bits: gyro, accel, mag, abs pressure, GPS, motor outputs, AHRS, prearm.
_SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x200000 | 0x10000000
_GEOFENCE = 0x100000
# AUTOPILOT_VERSION capabilities: MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT,
# SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET,
# MAVLINK2, MISSION_FENCE, MISSION_RALLY.
_CAPABILITIES = 1 | 2 | 4 | 8 | 128 | 256 | 64 | 8192 | 16384 | 32768
# Magnetic field in NED (gauss), roughly mid-latitude.
_MAG_NED_GAUSS = np.array([0.21, 0.01, 0.43])


class Telemetry:
    """The message builders of one flight controller (``fc.telemetry``)."""

    def __init__(self, fc: FlightController) -> None:
        self.fc = fc

    def builders(self) -> dict[str, Any]:
        """Message name → builder, for the streams and MAV_CMD_REQUEST_MESSAGE."""
        return {
            "HEARTBEAT": self.heartbeat,
            "SYS_STATUS": self.sys_status,
            "EXTENDED_SYS_STATE": self.extended_sys_state,
            "ATTITUDE": self.attitude,
            "ATTITUDE_QUATERNION": self.attitude_quaternion,
            "LOCAL_POSITION_NED": self.local_position_ned,
            "GLOBAL_POSITION_INT": self.global_position_int,
            "GPS_RAW_INT": self.gps_raw_int,
            "HOME_POSITION": self.home_position,
            "VFR_HUD": self.vfr_hud,
            "SYSTEM_TIME": self.system_time,
            "AUTOPILOT_VERSION": self.autopilot_version,
            "HIGHRES_IMU": self.highres_imu,
            "SCALED_IMU": self.scaled_imu,
            "RAW_IMU": self.raw_imu,
            "ODOMETRY": self.odometry,
            "SIM_STATE": self.sim_state,
            "TIMESYNC": self.timesync_request,
        }

    def boot_ms(self) -> int:
        fc = self.fc
        return int(fc.fc_time_s(fc.now_s) * 1e3) & 0xFFFFFFFF

    def boot_us(self) -> int:
        fc = self.fc
        return int(fc.fc_time_s(fc.now_s) * 1e6)

    def heartbeat(self) -> Any:
        fc = self.fc
        sim = fc.sim
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if sim.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if sim.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            fc.flavor.mav_type,
            fc.flavor.autopilot,
            base,
            fc.flavor.modes[fc.mode],
            state,
            3,
        )

    def sys_status(self) -> Any:
        fc = self.fc
        health = _SENSORS | (_GEOFENCE if fc.flavor.geofence_healthy else 0)
        return mavlink.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            health,
            200,
            16000,
            1200 if fc.sim.armed else 50,
            80,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def extended_sys_state(self) -> Any:
        fc = self.fc
        st = fc.sim.flight_state
        if not fc.sim.in_air:
            landed = mavlink.MAV_LANDED_STATE_ON_GROUND
        elif st is FlightState.TAKEOFF:
            landed = mavlink.MAV_LANDED_STATE_TAKEOFF
        elif st is FlightState.LAND:
            landed = mavlink.MAV_LANDED_STATE_LANDING
        else:
            landed = mavlink.MAV_LANDED_STATE_IN_AIR
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)

    def euler(self) -> tuple[float, float, float]:
        fc = self.fc
        return to_euler_zyx(fc.sim.estimate.q_ned_from_frd)

    def attitude(self) -> Any:
        fc = self.fc
        r, p, y = self.euler()
        w = fc.sim.estimate.rates_frd_rad_s
        return mavlink.MAVLink_attitude_message(self.boot_ms(), r, p, y, w[0], w[1], w[2])

    def attitude_quaternion(self) -> Any:
        fc = self.fc
        q = fc.sim.estimate.q_ned_from_frd
        w = fc.sim.estimate.rates_frd_rad_s
        return mavlink.MAVLink_attitude_quaternion_message(
            self.boot_ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def local_position_ned(self) -> Any:
        fc = self.fc
        p = fc.sim.estimate.position_ned_m
        v = fc.sim.estimate.velocity_ned_m_s
        return mavlink.MAVLink_local_position_ned_message(
            self.boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2]
        )

    def global_position_int(self) -> Any:
        fc = self.fc
        p = fc.sim.estimate.position_ned_m
        v = fc.sim.estimate.velocity_ned_m_s
        lat, lon, alt = fc.ned_to_geodetic(p)
        hdg = int(math.degrees(self.euler()[2]) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self.boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1e3)),
            int(round(-p[2] * 1e3)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )

    def gps_raw_int(self) -> Any:
        fc = self.fc
        p = fc.sim.body.state.position_ned_m
        lat, lon, alt = fc.ned_to_geodetic(p)
        v = fc.sim.body.state.velocity_ned_m_s
        gs = math.hypot(v[0], v[1])
        cog = int(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            self.boot_us(),
            mavlink.GPS_FIX_TYPE_RTK_FIXED,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1e3),
            70,
            90,
            int(gs * 100),
            cog,
            18,
            int(alt * 1e3),
            20,
            30,
            10,
            0,
            0,
        )

    def home_position(self) -> Any:
        fc = self.fc
        return mavlink.MAVLink_home_position_message(
            int(fc.home_lat_deg * 1e7),
            int(fc.home_lon_deg * 1e7),
            int(fc.home_alt_m * 1e3),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self.boot_us(),
        )

    def vfr_hud(self) -> Any:
        fc = self.fc
        e = fc.sim.estimate
        v = e.velocity_ned_m_s
        hdg = int(math.degrees(self.euler()[2]) % 360.0)
        thr = float(np.sum(fc.sim.body.state.motor_thrust_n)) / (
            6 * fc.sim.config.params.motor_max_thrust_n
        )
        air = fc.sim.body.state.velocity_ned_m_s - fc.sim.wind.wind_ned_m_s
        return mavlink.MAVLink_vfr_hud_message(
            float(math.hypot(air[0], air[1])),
            float(math.hypot(v[0], v[1])),
            hdg,
            int(thr * 100),
            float(fc.home_alt_m - e.position_ned_m[2]),
            float(-v[2]),
        )

    def system_time(self) -> Any:
        return mavlink.MAVLink_system_time_message(int(self.fc.wall_clock() * 1e6), self.boot_ms())

    def autopilot_version(self) -> Any:
        fc = self.fc
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            fc.flavor.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            fc.flavor.usb_ids[0],
            fc.flavor.usb_ids[1],
            0x53494D4C0001,
        )

    def mag_frd(self) -> np.ndarray:
        fc = self.fc
        r = quat_to_matrix(fc.sim.body.state.q_ned_from_frd)
        return r.T @ _MAG_NED_GAUSS

    def pressure_hpa(self) -> float:
        fc = self.fc
        alt = fc.home_alt_m - fc.sim.body.state.position_ned_m[2]
        return 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588

    def highres_imu(self) -> Any:
        fc = self.fc
        e = fc.sim.estimate
        a, g, m = e.accel_frd_m_s2, e.gyro_frd_rad_s, self.mag_frd()
        pa = self.pressure_hpa()
        return mavlink.MAVLink_highres_imu_message(
            self.boot_us(),
            a[0],
            a[1],
            a[2],
            g[0],
            g[1],
            g[2],
            m[0],
            m[1],
            m[2],
            pa,
            0.0,
            float(fc.home_alt_m - fc.sim.body.state.position_ned_m[2]),
            35.0,
            0x1FFF,
            0,
        )

    def imu_ints(self) -> tuple[list[int], list[int], list[int]]:
        fc = self.fc
        e = fc.sim.estimate
        acc = [int(round(v * 1000.0 / GRAVITY_M_S2)) for v in e.accel_frd_m_s2]
        gyr = [int(round(v * 1000.0)) for v in e.gyro_frd_rad_s]
        mag = [int(round(v * 1000.0)) for v in self.mag_frd()]
        clip = lambda v: max(-32768, min(32767, v))  # noqa: E731
        return [clip(v) for v in acc], [clip(v) for v in gyr], [clip(v) for v in mag]

    def scaled_imu(self) -> Any:
        a, g, m = self.imu_ints()
        return mavlink.MAVLink_scaled_imu_message(self.boot_ms(), *a, *g, *m, 3500)

    def raw_imu(self) -> Any:
        a, g, m = self.imu_ints()
        return mavlink.MAVLink_raw_imu_message(self.boot_us(), *a, *g, *m, 0, 3500)

    def timesync_request(self) -> Any:
        """TIMESYNC request (tc1 = 0, ts1 = our boot time in ns), as both autopilots send:
        PX4 streams it at 10 Hz on an onboard link, ArduPilot every 10 s on every link
        (its ts1 carries the sysid in the last digits). Answers give ``timesync_rtts_s``."""
        fc = self.fc
        ts1 = int(fc.fc_time_s(fc.now_s) * 1e9) // 1000 * 1000
        if fc.flavor.timesync_ts1_sysid:
            ts1 += fc.sysid
        fc.note_timesync_sent(ts1)
        return mavlink.MAVLink_timesync_message(0, ts1)

    def odometry(self) -> Any:
        fc = self.fc
        e = fc.sim.estimate
        return _odometry_msg(
            self.boot_us(),
            e.position_ned_m,
            e.q_ned_from_frd,
            e.velocity_ned_m_s,
            e.rates_frd_rad_s,
            fc.sim.estimator.settings.pos_noise_m,
            mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        )

    def mocap_messages(self, which: int | None = None) -> list[Any]:
        """One mocap sample as ODOMETRY (estimator_type MOCAP) and/or ATT_POS_MOCAP
        (param SIM_MOC_MSG: 0 ODOMETRY, 1 ATT_POS_MOCAP, 2 both), from compid 197."""
        fc = self.fc
        est = fc.sim.estimator
        pos, q = est.mocap()
        # a mocap system measures the pose only (the thesis's VICON; Vicon/OptiTrack relays):
        # the velocity and body rates are unknown (NaN, as MAVLink's ODOMETRY allows), not the
        # truth, which no relay has (with the truth in them a mocap hold would rest on what a
        # real drone never gets)
        unknown = np.full(3, np.nan)
        kind = int(fc.params["SIM_MOC_MSG"].value) if which is None else which
        # stamped as a mocap system stamps its frames: the Unix-epoch time of the exposure
        # (Vicon/OptiTrack report it), ``mocap_latency_s`` before the step this sample is
        # sent in — the relay's clock, not the autopilot's boot clock, which a receiver
        # cannot map
        exposure_mono_s = fc.now_s - est.settings.mocap_latency_s
        t_us = int(round((exposure_mono_s + fc.wall_clock() - fc.clock()) * 1e6))
        out = []
        if kind in (0, 2):
            sigma = est.settings.mocap_pos_noise_m
            out.append(
                _odometry_msg(
                    t_us, pos, q, unknown, unknown, sigma, mavlink.MAV_ESTIMATOR_TYPE_MOCAP
                )
            )
        if kind in (1, 2):
            pv = max(est.settings.mocap_pos_noise_m, 1e-4) ** 2
            av = max(math.radians(est.settings.mocap_att_noise_deg), 1e-4) ** 2
            cov = [float("nan")] * 21
            for i, val in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av), strict=True):
                cov[i] = val
            out.append(
                mavlink.MAVLink_att_pos_mocap_message(
                    t_us, [q[0], q[1], q[2], q[3]], pos[0], pos[1], pos[2], cov
                )
            )
        return out

    def sim_state(self) -> Any:
        fc = self.fc
        s = fc.sim.body.state
        q = s.q_ned_from_frd
        roll, pitch, yaw = to_euler_zyx(q)
        lat, lon, alt = fc.ned_to_geodetic(s.position_ned_m)
        f, g, v = s.specific_force_frd_m_s2, s.rates_frd_rad_s, s.velocity_ned_m_s
        return mavlink.MAVLink_sim_state_message(
            q[0],
            q[1],
            q[2],
            q[3],
            roll,
            pitch,
            yaw,
            f[0],
            f[1],
            f[2],
            g[0],
            g[1],
            g[2],
            lat,
            lon,
            alt,
            0.0,
            0.0,
            v[0],
            v[1],
            v[2],
            int(lat * 1e7),
            int(lon * 1e7),
        )


def _odometry_msg(
    t_us: int,
    p: np.ndarray,
    q: np.ndarray,
    v_ned: np.ndarray,
    w: np.ndarray,
    pos_sigma_m: float,
    estimator_type: int,
) -> Any:
    # Velocity in the child frame (body FRD), as PX4 sends it.
    v_frd = quat_to_matrix(q).T @ v_ned
    pv = max(pos_sigma_m, 1e-4) ** 2
    av = math.radians(0.1) ** 2
    cov = [float("nan")] * 21
    for i, val in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av), strict=True):
        cov[i] = val
    vcov = [float("nan")] * 21
    if all(math.isfinite(float(c)) for c in (*v_ned, *w)):  # unknown: the whole matrix NaN
        for i in (0, 6, 11, 15, 18, 20):
            vcov[i] = 1e-4
    return mavlink.MAVLink_odometry_message(
        t_us,
        mavlink.MAV_FRAME_LOCAL_NED,
        mavlink.MAV_FRAME_BODY_FRD,
        p[0],
        p[1],
        p[2],
        [q[0], q[1], q[2], q[3]],
        v_frd[0],
        v_frd[1],
        v_frd[2],
        w[0],
        w[1],
        w[2],
        cov,
        vcov,
        0,
        estimator_type,
        100,
    )
