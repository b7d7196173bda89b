"""Inverse dynamics of the Delta arm: Lagrange with multipliers (thesis §3.2, eq. 3.89-3.125).

Frames and units: base frame B (z up); torques in N·m about each hip axis, positive in the
sense of θᵢ (turning the upper link down); ``gravity_base_m_s2`` is the *effective* gravity
in the base frame, g − a_base when the base itself accelerates (m/s²); (0, 0, −9.81) for a
base at rest, level.

Model (the thesis's, after Brinker et al.):
- generalised coordinates (x, y, z, θ₁, θ₂, θ₃) with the constraints
  Γᵢ = ‖P − Cᵢ‖² − l² = 0 (eq. 3.104);
- plate and payload: a point mass at P (eq. 3.92, 3.100);
- upper link i: a uniform rod about the hip axis, I = m_U L²/3 (+ the motor's reflected
  rotor inertia, 0 by default: the thesis gives no figure), centre of mass at L/2
  (eq. 3.93, 3.101);
- lower parallelogram i (two rods of mass m_rod): K = (m_L/6)(‖Ṗ‖² + ‖Ċᵢ‖² + Ṗ·Ċᵢ) and
  U at the rods' midpoints (eq. 3.94, 3.99, 3.102). This is "one third of the mass at
  each end" plus the coupling term m_L/6·Ṗ·Ċᵢ — the exact energy of a uniform rod whose
  ends move with Cᵢ and P, so nothing of the rods is lumped away.
- base and servos are fixed to the base (no motion in B).

The Euler-Lagrange equations in P give 2Mᵀλ = A_P with
A_P = (m_P + Σm_L/3) P̈ + Σ (m_L/6) C̈ᵢ − (m_P + Σm_L/2) g (eq. 3.107-3.112, 3.122-3.124),
and then (eq. 3.113-3.114, 3.125; ∂Γᵢ/∂θᵢ = −2(P − Cᵢ)·Cᵢ' = −2Vᵢᵢ)

    τᵢ = (I + m_L L²/3) θ̈ᵢ + (m_L/6) P̈·Cᵢ' − ((m_U + m_L)/2) g·Cᵢ' + 2λᵢ Vᵢᵢ,

where 2λᵢVᵢᵢ = (Jᵀ A_P)ᵢ: the plate's share arrives through the Jacobian transpose.
Pure Python on floats, ~15-30 µs a call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from kinematics.fk import fk
from kinematics.geometry import LEG_COS, LEG_SIN, Geometry
from kinematics.ik import ik
from kinematics.jacobian import (
    LegVectors,
    dot3,
    joint_velocity_of,
    mdot_pdot_minus_vdot_thetadot,
    plate_acceleration_of,
    solve3_transposed,
)

__all__ = [
    "Masses",
    "THESIS_MASSES",
    "GRAVITY_M_S2",
    "PAYLOAD_MAX_KG",
    "joint_torques",
    "joint_torques_at_pose",
    "joint_torques_of",
    "plate_motion_torques",
    "center_of_mass_base_m",
    "moving_mass_kg",
    "total_mass_kg",
]

GRAVITY_M_S2 = 9.81
PAYLOAD_MAX_KG = 0.2  # thesis §4 design goal


@dataclass(frozen=True, slots=True)
class Masses:
    """Masses (kg) of the Delta arm, the thesis's robot by default (thesis §4, 630 g).

    ``lower_rod_kg`` is one rod with its joints; each leg has ``rods_per_leg`` of them.
    ``motor_inertia_kg_m2`` is the servo's reflected rotor inertia about the hip axis and
    ``upper_link_inertia_kg_m2`` the upper link's about it (None: uniform rod, m_U L²/3).
    """

    base_kg: float = 0.208
    upper_link_kg: float = 0.029
    lower_rod_kg: float = 0.0105
    rods_per_leg: int = 2
    plate_kg: float = 0.025
    servo_kg: float = 0.082
    payload_kg: float = 0.0
    motor_inertia_kg_m2: float = 0.0
    upper_link_inertia_kg_m2: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "base_kg",
            "upper_link_kg",
            "lower_rod_kg",
            "plate_kg",
            "servo_kg",
            "payload_kg",
            "motor_inertia_kg_m2",
            "upper_link_inertia_kg_m2",
        ):
            v = getattr(self, name)
            if v is None and name == "upper_link_inertia_kg_m2":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"masses {name} must be a number, got {v!r}")
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"masses {name} must be finite and >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not isinstance(self.rods_per_leg, int) or self.rods_per_leg < 1:
            raise ValueError(f"masses rods_per_leg must be an int >= 1, got {self.rods_per_leg!r}")

    @property
    def lower_link_kg(self) -> float:
        """m_L: one leg's lower parallelogram (all its rods)."""
        return self.lower_rod_kg * self.rods_per_leg

    def with_payload(self, payload_kg: float) -> Masses:
        return Masses(
            base_kg=self.base_kg,
            upper_link_kg=self.upper_link_kg,
            lower_rod_kg=self.lower_rod_kg,
            rods_per_leg=self.rods_per_leg,
            plate_kg=self.plate_kg,
            servo_kg=self.servo_kg,
            payload_kg=payload_kg,
            motor_inertia_kg_m2=self.motor_inertia_kg_m2,
            upper_link_inertia_kg_m2=self.upper_link_inertia_kg_m2,
        )


THESIS_MASSES = Masses()


def moving_mass_kg(masses: Masses) -> float:
    """Mass that moves relative to the base: links, plate and payload (kg)."""
    return 3.0 * (masses.upper_link_kg + masses.lower_link_kg) + masses.plate_kg + masses.payload_kg


def total_mass_kg(masses: Masses) -> float:
    """The whole arm: base, servos, links, plate and payload (kg); 0.629 kg + payload."""
    return masses.base_kg + 3.0 * masses.servo_kg + moving_mass_kg(masses)


def _upper_inertia(geometry: Geometry, masses: Masses) -> float:
    iu = masses.upper_link_inertia_kg_m2
    if iu is None:
        iu = masses.upper_link_kg * geometry.L_m * geometry.L_m / 3.0
    return iu + masses.motor_inertia_kg_m2


def _torques(
    geometry: Geometry,
    masses: Masses,
    legs: LegVectors,
    p_ddot: Sequence[float],
    theta_dot: Sequence[float],
    theta_ddot: Sequence[float],
    g: Sequence[float],
) -> NDArray[np.float64]:
    L = geometry.L_m
    m_l = masses.lower_link_kg
    m_p = masses.plate_kg + masses.payload_kg
    i_hip = _upper_inertia(geometry, masses) + m_l * L * L / 3.0
    m_eff = m_p + m_l  # m_P + Σ m_L/3
    m_grav = m_p + 1.5 * m_l  # m_P + Σ m_L/2
    gx, gy, gz = g
    ax = m_eff * p_ddot[0] - m_grav * gx
    ay = m_eff * p_ddot[1] - m_grav * gy
    az = m_eff * p_ddot[2] - m_grav * gz
    k6 = m_l / 6.0
    for i in range(3):
        # C̈ᵢ = Cᵢ'θ̈ᵢ + Cᵢ''θ̇ᵢ²
        c1 = legs.c1[i]
        c2 = legs.c2[i]
        tdd = theta_ddot[i]
        td2 = theta_dot[i] * theta_dot[i]
        ax += k6 * (c1[0] * tdd + c2[0] * td2)
        ay += k6 * (c1[1] * tdd + c2[1] * td2)
        az += k6 * (c1[2] * tdd + c2[2] * td2)
    lam2 = solve3_transposed(legs.d, (ax, ay, az))  # 2λ
    k_u = 0.5 * (masses.upper_link_kg + m_l)
    out = np.empty(3, dtype=np.float64)
    for i in range(3):
        c1 = legs.c1[i]
        out[i] = (
            i_hip * theta_ddot[i]
            + k6 * dot3(p_ddot, c1)
            - k_u * (gx * c1[0] + gy * c1[1] + gz * c1[2])
            + lam2[i] * legs.v[i]
        )
    return out


def joint_torques_at_pose(
    geometry: Geometry,
    masses: Masses,
    p_m: Sequence[float],
    theta_rad: Sequence[float],
    theta_dot_rad_s: Sequence[float],
    theta_ddot_rad_s2: Sequence[float],
    gravity_base_m_s2: Sequence[float] = (0.0, 0.0, -GRAVITY_M_S2),
) -> NDArray[np.float64]:
    """``joint_torques`` when the plate position ``p_m`` of ``theta_rad`` is already known."""
    return joint_torques_of(
        geometry,
        masses,
        LegVectors(geometry, p_m, theta_rad),
        theta_dot_rad_s,
        theta_ddot_rad_s2,
        gravity_base_m_s2,
    )


def joint_torques_of(
    geometry: Geometry,
    masses: Masses,
    legs: LegVectors,
    theta_dot_rad_s: Sequence[float],
    theta_ddot_rad_s2: Sequence[float],
    gravity_base_m_s2: Sequence[float] = (0.0, 0.0, -GRAVITY_M_S2),
) -> NDArray[np.float64]:
    """``joint_torques_at_pose`` from the pose's leg vectors (``jacobian.LegVectors``), for a
    caller that already has them (the joint rates of the same pose)."""
    p_ddot = plate_acceleration_of(legs, theta_dot_rad_s, theta_ddot_rad_s2)
    return _torques(
        geometry, masses, legs, p_ddot, theta_dot_rad_s, theta_ddot_rad_s2, gravity_base_m_s2
    )


def joint_torques(
    geometry: Geometry,
    masses: Masses,
    theta_rad: Sequence[float],
    theta_dot_rad_s: Sequence[float],
    theta_ddot_rad_s2: Sequence[float],
    gravity_base_m_s2: Sequence[float] = (0.0, 0.0, -GRAVITY_M_S2),
) -> NDArray[np.float64]:
    """Actuation torques τ (3,) N·m for a joint-space motion (thesis eq. 3.125).

    ``gravity_base_m_s2``: effective gravity in the base frame (g − a_base). Raises
    ``InfeasibleJointsError`` for infeasible θ, ``SingularPoseError`` at a singular M.
    """
    p = fk(geometry, theta_rad)
    return joint_torques_at_pose(
        geometry, masses, p, theta_rad, theta_dot_rad_s, theta_ddot_rad_s2, gravity_base_m_s2
    )


def plate_motion_torques(
    geometry: Geometry,
    masses: Masses,
    p_m: Sequence[float],
    p_dot_m_s: Sequence[float],
    p_ddot_m_s2: Sequence[float],
    gravity_base_m_s2: Sequence[float] = (0.0, 0.0, -GRAVITY_M_S2),
    current_theta_rad: Sequence[float] | None = None,
) -> NDArray[np.float64]:
    """Torques (N·m) for a plate motion P, Ṗ, P̈ (base frame), via IK and eq. 3.70/3.88."""
    theta = ik(geometry, p_m, current_theta_rad)
    legs = LegVectors(geometry, p_m, theta)
    theta_dot = joint_velocity_of(legs, p_dot_m_s)
    q = mdot_pdot_minus_vdot_thetadot(legs, p_dot_m_s, theta_dot)
    theta_ddot = [(dot3(legs.d[i], p_ddot_m_s2) + q[i]) / legs.v[i] for i in range(3)]
    return _torques(geometry, masses, legs, p_ddot_m_s2, theta_dot, theta_ddot, gravity_base_m_s2)


def center_of_mass_base_m(
    geometry: Geometry,
    masses: Masses,
    theta_rad: Sequence[float],
    *,
    include_fixed: bool = True,
) -> NDArray[np.float64]:
    """Centre of mass (m, base frame) of the arm at joint angles ``theta_rad``.

    With ``include_fixed`` (default) the base and the three servos count too; they are
    taken at the base origin (the servos sit symmetrically at the hips, z = 0). Otherwise
    the CoM of the moving parts only (mass ``moving_mass_kg``). Real (unshifted) positions:
    hips at radius R, plate joints at r from P.
    """
    p = fk(geometry, theta_rad)
    L = geometry.L_m
    R = geometry.R_m
    r = geometry.r_m
    m_u = masses.upper_link_kg
    m_l = masses.lower_link_kg
    m_p = masses.plate_kg + masses.payload_kg
    sx = m_p * p[0]
    sy = m_p * p[1]
    sz = m_p * p[2]
    ca, sa = LEG_COS, LEG_SIN
    for i in range(3):
        ct = math.cos(theta_rad[i])
        st = math.sin(theta_rad[i])
        # upper link midpoint: hip (R) + L/2 γ; rods' midpoint: (knee + plate joint)/2
        u_rad = R + 0.5 * L * ct
        sx += m_u * ca[i] * u_rad
        sy += m_u * sa[i] * u_rad
        sz += m_u * (-0.5 * L * st)
        knee_rad = R + L * ct
        sx += m_l * 0.5 * (ca[i] * (knee_rad + r) + p[0])
        sy += m_l * 0.5 * (sa[i] * (knee_rad + r) + p[1])
        sz += m_l * 0.5 * (-L * st + p[2])
    m = moving_mass_kg(masses)
    if include_fixed:
        m = total_mass_kg(masses)
    return np.array((sx / m, sy / m, sz / m), dtype=np.float64)
