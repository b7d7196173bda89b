"""Cascaded multirotor controller: position → velocity → attitude → rate → motor thrusts.

The structure follows PX4's multicopter controllers (and ArduPilot's AC_PosControl /
AC_AttitudeControl): a P position loop giving a velocity setpoint, a PID velocity loop giving
an acceleration and so a thrust vector (tilt limited), a quaternion P attitude loop giving a
body-rate setpoint and a PID rate loop giving torques, allocated to the six motors with the
pseudo-inverse of the allocation matrix. It flies on the *estimate* it is given (noisy,
biased, delayed), like a real autopilot, so estimator noise moves the true vehicle.

Frames: NED for position/velocity, q_ned_from_frd, FRD for rates and torques; SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.vehicle.multirotor import GRAVITY_M_S2, HexParams, _floats

__all__ = ["ControllerGains", "CascadedController"]


@dataclass(frozen=True, slots=True)
class ControllerGains:
    """Loop gains (1/s, 1/s², …) and limits of the cascade."""

    pos_p: float = 1.2
    vel_p_xy: float = 3.0
    vel_i_xy: float = 1.0
    vel_d_xy: float = 0.1
    vel_p_z: float = 6.0
    vel_i_z: float = 3.0
    max_vel_xy_m_s: float = 3.0
    max_vel_up_m_s: float = 1.5
    max_vel_down_m_s: float = 1.0
    max_tilt_rad: float = math.radians(35.0)
    att_p: tuple[float, float, float] = (8.0, 8.0, 3.0)
    rate_p: tuple[float, float, float] = (15.0, 15.0, 4.0)
    rate_i: tuple[float, float, float] = (2.0, 2.0, 0.5)
    rate_d: tuple[float, float, float] = (0.05, 0.05, 0.0)
    max_rate_rad_s: tuple[float, float, float] = (3.5, 3.5, 1.5)


class CascadedController:
    """Stateful cascade; call ``update`` every physics step with the estimate."""

    def __init__(
        self, params: HexParams, allocation: np.ndarray, gains: ControllerGains | None = None
    ):
        self.params = params
        self.gains = gains or ControllerGains()
        self._alloc_pinv = np.linalg.pinv(allocation)
        self._inertia = np.array(params.inertia_kg_m2)
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._prev_rate_err = [0.0, 0.0, 0.0]
        self._prev_vel_err = [0.0, 0.0, 0.0]
        self.thrust_cmd_n = np.zeros(6)
        self._pinv_rows = [tuple(float(v) for v in row) for row in self._alloc_pinv]
        self._tan_tilt = math.tan(self.gains.max_tilt_rad)
        self.q_sp = np.array([1.0, 0.0, 0.0, 0.0])

    def reset(self) -> None:
        for state in (self._vel_int, self._rate_int, self._prev_rate_err, self._prev_vel_err):
            state[0] = state[1] = state[2] = 0.0

    def velocity_setpoint(
        self, position_sp_ned_m: np.ndarray, position_ned_m: np.ndarray
    ) -> np.ndarray:
        g = self.gains
        s0, s1, s2 = _floats(position_sp_ned_m)
        p0, p1, p2 = _floats(position_ned_m)
        k = g.pos_p
        v0, v1, v2 = k * (s0 - p0), k * (s1 - p1), k * (s2 - p2)  # = pos_p · (sp − p)
        vh = math.hypot(v0, v1)
        if vh > g.max_vel_xy_m_s:
            f = g.max_vel_xy_m_s / vh
            v0 *= f
            v1 *= f
        return np.array([v0, v1, min(max(v2, -g.max_vel_up_m_s), g.max_vel_down_m_s)])

    def update(
        self,
        dt_s: float,
        velocity_sp_ned_m_s: np.ndarray,
        yaw_sp_rad: float,
        velocity_ned_m_s: np.ndarray,
        q_ned_from_frd: np.ndarray,
        rates_frd_rad_s: np.ndarray,
        *,
        accel_ff_ned_m_s2: np.ndarray | None = None,
        integrate: bool = True,
    ) -> np.ndarray:
        """Motor thrust commands (N, 6) for a velocity setpoint and a yaw setpoint.

        Written on plain floats: this runs at the physics rate and numpy's per-call overhead
        on 3-vectors would dominate."""
        g = self.gains
        m = self.params.mass_kg
        # Velocity PID → acceleration setpoint (NED).
        s0, s1, s2 = _floats(velocity_sp_ned_m_s)
        u0, u1, u2 = _floats(velocity_ned_m_s)
        e0 = s0 - u0
        e1 = s1 - u1
        e2 = s2 - u2
        pe = self._prev_vel_err
        d0 = (e0 - pe[0]) / dt_s
        d1 = (e1 - pe[1]) / dt_s
        pe[0], pe[1], pe[2] = e0, e1, e2
        vi = self._vel_int
        if integrate:
            vi[0] = min(4.0, max(-4.0, vi[0] + g.vel_i_xy * e0 * dt_s))
            vi[1] = min(4.0, max(-4.0, vi[1] + g.vel_i_xy * e1 * dt_s))
            vi[2] = min(4.0, max(-4.0, vi[2] + g.vel_i_z * e2 * dt_s))
        a0 = g.vel_p_xy * e0 + vi[0] + g.vel_d_xy * d0
        a1 = g.vel_p_xy * e1 + vi[1] + g.vel_d_xy * d1
        a2 = g.vel_p_z * e2 + vi[2]
        if accel_ff_ned_m_s2 is not None:
            a0 += float(accel_ff_ned_m_s2[0])
            a1 += float(accel_ff_ned_m_s2[1])
            a2 += float(accel_ff_ned_m_s2[2])
        # Thrust vector in NED: f = m (a − g); body −z must point along it.
        f0, f1, f2 = m * a0, m * a1, m * (a2 - GRAVITY_M_S2)
        f2 = min(f2, -0.1 * m * GRAVITY_M_S2)
        fh = math.hypot(f0, f1)
        max_h = -f2 * self._tan_tilt
        if fh > max_h:
            f0 *= max_h / fh
            f1 *= max_h / fh
        fn = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        z0, z1, z2 = -f0 / fn, -f1 / fn, -f2 / fn  # desired body z (down) in NED
        # Desired attitude from z axis and yaw (PX4's bodyzToAttitude).
        y0, y1 = -math.sin(yaw_sp_rad), math.cos(yaw_sp_rad)
        x0, x1, x2 = y1 * z2, -y0 * z2, y0 * z1 - y1 * z0  # yc × zb, yc = (y0, y1, 0)
        xn = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        x0, x1, x2 = x0 / xn, x1 / xn, x2 / xn
        b0, b1, b2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0  # zb × xb
        sw, sx, sy, sz = _rot_to_quat(x0, b0, z0, x1, b1, z1, x2, b2, z2)
        self.q_sp = np.array([sw, sx, sy, sz])
        qw, qx, qy, qz = _floats(q_ned_from_frd)
        # Collective: f projected onto the current body −z (third column of R(q)).
        rz0 = 2 * (qx * qz + qw * qy)
        rz1 = 2 * (qy * qz - qw * qx)
        rz2 = 1 - 2 * (qx * qx + qy * qy)
        collective = max(0.0, -(f0 * rz0 + f1 * rz1 + f2 * rz2))
        # Attitude P on the body-frame quaternion error qe = q* ⊗ q_sp.
        ew = qw * sw + qx * sx + qy * sy + qz * sz
        ex = qw * sx - qx * sw - qy * sz + qz * sy
        ey = qw * sy + qx * sz - qy * sw - qz * sx
        ez = qw * sz - qx * sy + qy * sx - qz * sw
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        ap, mr = g.att_p, g.max_rate_rad_s
        r0 = min(mr[0], max(-mr[0], 2.0 * ap[0] * ex))
        r1 = min(mr[1], max(-mr[1], 2.0 * ap[1] * ey))
        r2 = min(mr[2], max(-mr[2], 2.0 * ap[2] * ez))
        # Rate PID → torques.
        w0, w1, w2 = _floats(rates_frd_rad_s)
        q0, q1, q2 = r0 - w0, r1 - w1, r2 - w2
        pr = self._prev_rate_err
        dr0, dr1, dr2 = (q0 - pr[0]) / dt_s, (q1 - pr[1]) / dt_s, (q2 - pr[2]) / dt_s
        pr[0], pr[1], pr[2] = q0, q1, q2
        ri = self._rate_int
        rp, rii, rd = g.rate_p, g.rate_i, g.rate_d
        if integrate:
            ri[0] = min(0.3, max(-0.3, ri[0] + rii[0] * q0 * dt_s))
            ri[1] = min(0.3, max(-0.3, ri[1] + rii[1] * q1 * dt_s))
            ri[2] = min(0.3, max(-0.3, ri[2] + rii[2] * q2 * dt_s))
        inertia = self.params.inertia_kg_m2
        t0 = inertia[0] * (rp[0] * q0 + ri[0] + rd[0] * dr0)
        t1 = inertia[1] * (rp[1] * q1 + ri[1] + rd[1] * dr1)
        t2 = inertia[2] * (rp[2] * q2 + ri[2] + rd[2] * dr2)
        tmax = self.params.motor_max_thrust_n
        out = self.thrust_cmd_n
        for i, (c0, c1, c2, c3) in enumerate(self._pinv_rows):
            out[i] = min(tmax, max(0.0, c0 * collective + c1 * t0 + c2 * t1 + c3 * t2))
        return out


def _rot_to_quat(
    r00: float, r01: float, r02: float,
    r10: float, r11: float, r12: float,
    r20: float, r21: float, r22: float,
) -> tuple[float, float, float, float]:  # fmt: skip
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (Shepperd's method)."""
    tr = r00 + r11 + r22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2.0
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2.0
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2.0
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)
