"""A 6-DOF rigid-body hexacopter with first-order motor lag and quadratic drag.

Frames: position/velocity in NED (m, m/s), attitude ``q_ned_from_frd`` (w, x, y, z), body
rates in FRD (rad/s). The body origin is the rotor plane centre; the rigid-body equations are
written about it, with gravity acting at the (arm-dependent) centre of mass, so a CoM shift
of the arm appears as a gravity torque r_cm × m g that the attitude controller must trim
(the coupling the thesis worried about). External body-frame loads — the arm's inertial
reaction, set by the world each step — enter through ``external_force_frd_n`` (applied at the
body origin) and ``external_torque_frd_nm`` (about it); both are zero by default.

Vehicle (``HexParams`` defaults): an F550-class hexacopter (0.275 m arms, 4S 5 Ah battery)
of 2.50 kg carrying the 0.63 kg Delta arm: m = 3.13 kg, I = diag(0.060, 0.060, 0.100) kg m²
(frame inertia ≈ diag(0.045, 0.045, 0.085) plus the arm as 0.63 kg at 0.15 m below the rotor
plane). Six motors of 15 N maximum thrust each (hover at ≈ 34 %), time constant 35 ms,
yaw moment 0.016 N·m per N of thrust. Drag: F = −½ ρ C_dA |v_rel| v_rel with C_dA 0.105 m²
horizontally (≈ 3° tilt into a 5 m/s wind, as ArduPilot SITL shows) and 0.20 m² vertically,
plus the rotors' thrust change with axial inflow: momentum theory at hover gives
T/(2 v_h) ≈ 2.4 N per m/s; 1.6 is used, a calibration choice so that the moderate preset
shows ~2 cm vertical RMS as ArduPilot SITL does,
through which vertical gusts move the drone up and down.

Integration: semi-implicit Euler with a fixed step (2 ms by default); motor lag discretised
exactly. ``step`` takes the motor thrust commands (N) and the wind (NED, m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from kinematics.transforms import rotation_matrix

__all__ = ["HexParams", "RigidBodyState", "Multirotor", "quat_to_matrix", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.80665
AIR_DENSITY_KG_M3 = 1.225


@dataclass(frozen=True, slots=True)
class HexParams:
    """Physical parameters of the simulated hexacopter (SI units, FRD body)."""

    mass_kg: float = 3.13
    inertia_kg_m2: tuple[float, float, float] = (0.060, 0.060, 0.100)
    arm_length_m: float = 0.275
    motor_max_thrust_n: float = 15.0
    motor_time_constant_s: float = 0.035
    yaw_moment_per_thrust_m: float = 0.016
    drag_area_horizontal_m2: float = 0.105
    drag_area_vertical_m2: float = 0.20
    angular_damping_nm_s: float = 0.01
    # Rotor thrust change with axial inflow (N per m/s of climb relative to the air):
    # dT/dV ≈ −T_hover / (2 v_h), v_h ≈ 6.4 m/s induced velocity of 10-inch props at hover.
    inflow_damping_n_s_m: float = 1.6
    # Nominal CoM offset from the rotor-plane centre, FRD (m), with the arm at rest.
    com_offset_frd_m: tuple[float, float, float] = (0.0, 0.0, 0.03)

    def motor_positions_frd_m(self) -> np.ndarray:
        """(6, 3) motor positions: hex X, motors at 30° + k·60°."""
        ang = np.radians(30.0 + 60.0 * np.arange(6))
        return np.stack(
            [self.arm_length_m * np.cos(ang), self.arm_length_m * np.sin(ang), np.zeros(6)], 1
        )

    def allocation_matrix(self) -> np.ndarray:
        """(4, 6) A with [T, τx, τy, τz] = A @ thrusts; spin directions alternate."""
        pos = self.motor_positions_frd_m()
        spin = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
        a = np.zeros((4, 6))
        a[0] = 1.0
        a[1] = -pos[:, 1]  # τx = y·(−T)·(−1): r × (0,0,−T) = (−y T, x T, 0)
        a[2] = pos[:, 0]
        a[3] = spin * self.yaw_moment_per_thrust_m
        return a


def _floats(v: Any) -> list[float]:
    """A small array (or sequence) as plain Python floats (exact; ``ndarray.tolist`` is ~10×
    cheaper than a ``float()`` per element)."""
    try:
        return v.tolist()  # type: ignore[no-any-return]
    except AttributeError:
        return [float(c) for c in v]


def rotation_floats(q: Any) -> tuple[float, float, float, float, float, float, float, float, float]:
    """R(q) of a unit quaternion (w, x, y, z), row by row, as plain floats: v_ned = R v_frd
    for q_ned_from_frd (the entries of ``kinematics.transforms.rotation_matrix``; numpy's
    per-call cost dominates on one 3×3)."""
    qw, qx, qy, qz = _floats(q)
    return (
        1 - 2 * (qy * qy + qz * qz),
        2 * (qx * qy - qw * qz),
        2 * (qx * qz + qw * qy),
        2 * (qx * qy + qw * qz),
        1 - 2 * (qx * qx + qz * qz),
        2 * (qy * qz - qw * qx),
        2 * (qx * qz - qw * qy),
        2 * (qy * qz + qw * qx),
        1 - 2 * (qx * qx + qy * qy),
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """R (3×3) of a unit quaternion (w, x, y, z): v_ned = R @ v_frd for q_ned_from_frd
    (``kinematics.transforms.rotation_matrix``, the project's one convention)."""
    return rotation_matrix(q)


@dataclass(slots=True)
class RigidBodyState:
    """True state: NED position/velocity/acceleration, q_ned_from_frd, FRD rates, motors."""

    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    accel_ned_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_ned_from_frd: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    specific_force_frd_m_s2: np.ndarray = field(
        default_factory=lambda: np.array([0.0, 0.0, -GRAVITY_M_S2])
    )
    motor_thrust_n: np.ndarray = field(default_factory=lambda: np.zeros(6))
    on_ground: bool = True


class Multirotor:
    """The rigid body; ``step(dt_s, thrust_cmd_n, wind_ned_m_s)`` advances the true state."""

    def __init__(self, params: HexParams | None = None) -> None:
        self.params = params or HexParams()
        p = self.params
        self.state = RigidBodyState()
        self._inertia = np.array(p.inertia_kg_m2)
        self._alloc = p.allocation_matrix()
        self.com_offset_frd_m = np.array(p.com_offset_frd_m)
        self.external_force_frd_n = np.zeros(3)
        self.external_torque_frd_nm = np.zeros(3)
        self._gravity = np.array([0.0, 0.0, GRAVITY_M_S2])

    @property
    def allocation(self) -> np.ndarray:
        return self._alloc

    def place(self, position_ned_m: np.ndarray, *, airborne: bool, yaw_rad: float = 0.0) -> None:
        """Put the vehicle at a position at rest; airborne starts with hover thrust."""
        s = self.state
        s.position_ned_m = np.array(position_ned_m, dtype=float)
        s.velocity_ned_m_s = np.zeros(3)
        s.q_ned_from_frd = np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])
        s.rates_frd_rad_s = np.zeros(3)
        s.on_ground = not airborne
        hover = self.params.mass_kg * GRAVITY_M_S2 / 6.0
        s.motor_thrust_n = np.full(6, hover if airborne else 0.0)

    def step(self, dt_s: float, thrust_cmd_n: np.ndarray, wind_ned_m_s: np.ndarray) -> None:
        """Advance by dt_s (plain floats inside: numpy's per-call cost dominates on 3-vectors)."""
        p = self.params
        s = self.state
        alpha = 1.0 - math.exp(-dt_s / p.motor_time_constant_s)
        tmax = p.motor_max_thrust_n
        # motor lag per motor, on plain floats (the same elementwise arithmetic as
        # m += α (clip(cmd, 0, max) − m) on arrays)
        s.motor_thrust_n = np.array(
            [m + alpha * (min(max(c, 0.0), tmax) - m)
             for c, m in zip(_floats(thrust_cmd_n), s.motor_thrust_n.tolist(), strict=True)]
        )  # fmt: skip
        thrust, tx, ty, tz = _floats(self._alloc @ s.motor_thrust_n)  # FRD
        qw, qx, qy, qz = _floats(s.q_ned_from_frd)
        # R(q) = [[r00 r01 r02], [r10 r11 r12], [r20 r21 r22]], v_ned = R v_frd.
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation_floats((qw, qx, qy, qz))
        m = p.mass_kg
        g0 = GRAVITY_M_S2
        # Forces (NED): thrust along body −z, drag on the air-relative velocity, gravity.
        vn, ve, vd = _floats(s.velocity_ned_m_s)
        wn, we, wd = _floats(wind_ned_m_s)
        un = vn - wn
        ue = ve - we
        ud = vd - wd
        k = 0.5 * AIR_DENSITY_KG_M3
        kh = k * p.drag_area_horizontal_m2 * math.hypot(un, ue)
        fd = -k * p.drag_area_vertical_m2 * abs(ud) * ud - p.inflow_damping_n_s_m * ud
        ex, ey, ez = _floats(self.external_force_frd_n)
        an = (-r02 * thrust - kh * un + r00 * ex + r01 * ey + r02 * ez) / m
        ae = (-r12 * thrust - kh * ue + r10 * ex + r11 * ey + r12 * ez) / m
        ad = (-r22 * thrust + fd + r20 * ex + r21 * ey + r22 * ez) / m + g0
        # Torques (FRD): rotors, gravity at the CoM (r_cm × m g_frd), damping, gyroscopic.
        gx, gy, gz = r20 * m * g0, r21 * m * g0, r22 * m * g0  # R^T (0, 0, m g)
        cx, cy, cz = _floats(self.com_offset_frd_m)
        wx, wy, wz = _floats(s.rates_frd_rad_s)
        ix, iy, iz = p.inertia_kg_m2
        damp = p.angular_damping_nm_s
        qx_, qy_, qz_ = _floats(self.external_torque_frd_nm)
        mx = tx + cy * gz - cz * gy - (wy * iz * wz - wz * iy * wy) - damp * wx + qx_
        my = ty + cz * gx - cx * gz - (wz * ix * wx - wx * iz * wz) - damp * wy + qy_
        mz = tz + cx * gy - cy * gx - (wx * iy * wy - wy * ix * wx) - damp * wz + qz_
        wx += dt_s * mx / ix
        wy += dt_s * my / iy
        wz += dt_s * mz / iz
        # Ground contact: the ground is the plane D = 0; it holds the vehicle until thrust lifts it.
        pos = s.position_ned_m
        if s.on_ground or (pos[2] >= 0.0 and ad >= 0.0 and vd >= 0.0):
            if ad < -0.05:
                s.on_ground = False
            else:
                s.on_ground = True
                pos[2] = 0.0
                s.velocity_ned_m_s[:] = 0.0
                s.accel_ned_m_s2[:] = 0.0
                s.rates_frd_rad_s[:] = 0.0
                yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
                s.q_ned_from_frd = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
                s.specific_force_frd_m_s2 = np.array([0.0, 0.0, -g0])
                return
        vn += dt_s * an
        ve += dt_s * ae
        vd += dt_s * ad
        s.velocity_ned_m_s = np.array([vn, ve, vd])
        pn, pe, pd = _floats(pos)
        s.position_ned_m = np.array([pn + dt_s * vn, pe + dt_s * ve, pd + dt_s * vd])
        s.accel_ned_m_s2 = np.array([an, ae, ad])
        fn, fe, fdn = an, ae, ad - g0  # specific force = a − g, into FRD with R^T
        s.specific_force_frd_m_s2 = np.array(
            [
                r00 * fn + r10 * fe + r20 * fdn,
                r01 * fn + r11 * fe + r21 * fdn,
                r02 * fn + r12 * fe + r22 * fdn,
            ]
        )
        s.rates_frd_rad_s = np.array([wx, wy, wz])
        # q̇ = ½ q ⊗ (0, ω): integrate with the exact rotation of the step.
        rate = math.sqrt(wx * wx + wy * wy + wz * wz)
        ang = rate * dt_s
        if ang > 1e-12:
            sa = math.sin(ang / 2) / rate
            bw, bx, by, bz = math.cos(ang / 2), wx * sa, wy * sa, wz * sa
            nw = qw * bw - qx * bx - qy * by - qz * bz
            nx = qw * bx + qx * bw + qy * bz - qz * by
            ny = qw * by - qx * bz + qy * bw + qz * bx
            nz = qw * bz + qx * by - qy * bx + qz * bw
            n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            s.q_ned_from_frd = np.array([nw / n, nx / n, ny / n, nz / n])
