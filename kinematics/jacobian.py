"""Velocity and acceleration kinematics (thesis §3.1.3-3.1.4, eq. 3.61-3.88).

Frames and units: base frame B (z up), P in m, Ṗ in m/s, P̈ in m/s², θ in rad, θ̇ in
rad/s, θ̈ in rad/s². Knee Cᵢ(θᵢ) as in ``kinematics.fk``; ∂Cᵢ/∂θᵢ = Cᵢ' = L·Rαᵢ·γᵢ' with
γᵢ' = (−sin θᵢ, 0, −cos θᵢ) (eq. 3.67), Cᵢ'' = ∂²Cᵢ/∂θᵢ².

Differentiating the loop closure ‖P − Cᵢ‖² = l² gives, row by row,

    M Ṗ = V θ̇,   Mᵢ = (P − Cᵢ)ᵀ,   V = diag((P − Cᵢ)·Cᵢ')            (eq. 3.61-3.66)

(the thesis's lβᵢᵀRᵢᴮ and lL·βᵢᵀγᵢ'; its eq. 3.63-3.64 spell them out), so
J = M⁻¹V maps θ̇ → Ṗ (eq. 3.68) and J⁻¹ = V⁻¹M (eq. 3.69-3.70). Differentiating once more
(eq. 3.71):

    Ṁ Ṗ + M P̈ = V̇ θ̇ + V θ̈
    (ṀṖ)ᵢ = (Ṗ − Ċᵢ)·Ṗ                                               (eq. 3.75-3.80)
    (V̇θ̇)ᵢ = [(Ṗ − Ċᵢ)·Cᵢ' + (P − Cᵢ)·Cᵢ'' θ̇ᵢ] θ̇ᵢ                    (eq. 3.82-3.86)

so θ̈ = V⁻¹(M P̈ + ṀṖ − V̇θ̇) (eq. 3.88) and P̈ = M⁻¹(V θ̈ + V̇θ̇ − ṀṖ).
M is singular at the parallel (type-2) singularities, V at the workspace boundary (a leg
stretched or folded, type-1): see ``kinematics.workspace.conditioning``.

The scalar helpers work on plain floats (pure Python, a few µs); the public functions
return numpy arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from kinematics.errors import KinematicsError
from kinematics.geometry import LEG_COS, LEG_SIN, Geometry
from kinematics.transforms import Vec3

__all__ = [
    "SingularPoseError",
    "jacobian",
    "inverse_jacobian",
    "m_v_matrices",
    "plate_velocity",
    "joint_velocity",
    "plate_acceleration",
    "joint_acceleration",
    # building blocks at one pose (kinematics.dynamics uses them)
    "LegVectors",
    "dot3",
    "solve3",
    "solve3_transposed",
    "plate_velocity_of",
    "joint_velocity_of",
    "mdot_pdot_minus_vdot_thetadot",
    "plate_acceleration_of",
]

_CA = LEG_COS
_SA = LEG_SIN

Mat3 = tuple[Vec3, Vec3, Vec3]


class SingularPoseError(KinematicsError):
    """M (parallel singularity) or V (workspace boundary) cannot be inverted at this pose."""


class LegVectors:
    """Per-leg vectors at one pose, floats only: dᵢ = P − Cᵢ, Cᵢ', Cᵢ'', vᵢ."""

    __slots__ = ("d", "c1", "c2", "v")

    def __init__(self, geometry: Geometry, p: Sequence[float], theta: Sequence[float]) -> None:
        L = geometry.L_m
        rb = geometry.R_m - geometry.r_m
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        d: list[Vec3] = []
        c1: list[Vec3] = []
        c2: list[Vec3] = []
        v: list[float] = []
        for i in range(3):
            ca = _CA[i]
            sa = _SA[i]
            ct = math.cos(theta[i])
            st = math.sin(theta[i])
            k = rb + L * ct
            di = (x - ca * k, y - sa * k, z + L * st)  # P − Cᵢ
            c1i = (-L * st * ca, -L * st * sa, -L * ct)  # Cᵢ'
            d.append(di)
            c1.append(c1i)
            c2.append((-L * ct * ca, -L * ct * sa, L * st))  # Cᵢ''
            v.append(di[0] * c1i[0] + di[1] * c1i[1] + di[2] * c1i[2])
        self.d = d
        self.c1 = c1
        self.c2 = c2
        self.v = v


def dot3(a: Sequence[float], b: Sequence[float]) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def solve3(m: Sequence[Sequence[float]], b: Sequence[float]) -> Vec3:
    """x with m x = b for a 3×3 m (rows), Cramer's rule; raises on a singular m."""
    (a11, a12, a13), (a21, a22, a23), (a31, a32, a33) = m
    c11 = a22 * a33 - a23 * a32
    c12 = a23 * a31 - a21 * a33
    c13 = a21 * a32 - a22 * a31
    det = a11 * c11 + a12 * c12 + a13 * c13
    scale = (
        math.sqrt(a11 * a11 + a12 * a12 + a13 * a13)
        * math.sqrt(a21 * a21 + a22 * a22 + a23 * a23)
        * math.sqrt(a31 * a31 + a32 * a32 + a33 * a33)
    )
    if not abs(det) > 1e-12 * scale:
        raise SingularPoseError("M is singular at this pose (parallel singularity)")
    b1, b2, b3 = b
    inv = 1.0 / det
    x1 = (b1 * c11 + b2 * (a13 * a32 - a12 * a33) + b3 * (a12 * a23 - a13 * a22)) * inv
    x2 = (b1 * c12 + b2 * (a11 * a33 - a13 * a31) + b3 * (a13 * a21 - a11 * a23)) * inv
    x3 = (b1 * c13 + b2 * (a12 * a31 - a11 * a32) + b3 * (a11 * a22 - a12 * a21)) * inv
    return (x1, x2, x3)


def solve3_transposed(m: Sequence[Sequence[float]], b: Sequence[float]) -> Vec3:
    """x with mᵀ x = b."""
    return solve3(
        (
            (m[0][0], m[1][0], m[2][0]),
            (m[0][1], m[1][1], m[2][1]),
            (m[0][2], m[1][2], m[2][2]),
        ),
        b,
    )


def m_v_matrices(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(M, V) of eq. 3.61 at a pose: M rows (P − Cᵢ)ᵀ in m, V diagonal in m²/rad."""
    legs = LegVectors(geometry, p_m, theta_rad)
    return np.array(legs.d, dtype=np.float64), np.diag(np.array(legs.v, dtype=np.float64))


def jacobian(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]
) -> NDArray[np.float64]:
    """J = M⁻¹V (eq. 3.68), 3×3, m/rad: Ṗ = J θ̇ (base frame).

    ``p_m`` and ``theta_rad`` must belong to one pose (``fk``/``ik``). Raises
    ``SingularPoseError`` where M is singular.
    """
    legs = LegVectors(geometry, p_m, theta_rad)
    cols = []
    for j in range(3):
        rhs = [0.0, 0.0, 0.0]
        rhs[j] = legs.v[j]
        cols.append(solve3(legs.d, rhs))
    return np.array(cols, dtype=np.float64).T


def inverse_jacobian(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]
) -> NDArray[np.float64]:
    """J⁻¹ = V⁻¹M (eq. 3.69), rad/m: θ̇ = J⁻¹ Ṗ. Raises at the workspace boundary (V = 0)."""
    legs = LegVectors(geometry, p_m, theta_rad)
    rows = []
    for i in range(3):
        vi = legs.v[i]
        if vi == 0.0:
            raise SingularPoseError(f"leg {i + 1} is stretched or folded (V = 0)")
        rows.append([c / vi for c in legs.d[i]])
    return np.array(rows, dtype=np.float64)


def plate_velocity_of(legs: LegVectors, theta_dot: Sequence[float]) -> Vec3:
    return solve3(legs.d, [legs.v[i] * theta_dot[i] for i in range(3)])


def joint_velocity_of(legs: LegVectors, p_dot: Sequence[float]) -> Vec3:
    out = []
    for i in range(3):
        vi = legs.v[i]
        if vi == 0.0:
            raise SingularPoseError(f"leg {i + 1} is stretched or folded (V = 0)")
        out.append(dot3(legs.d[i], p_dot) / vi)
    return (out[0], out[1], out[2])


def mdot_pdot_minus_vdot_thetadot(
    legs: LegVectors, p_dot: Sequence[float], theta_dot: Sequence[float]
) -> Vec3:
    """ṀṖ − V̇θ̇, per leg (eq. 3.80 and 3.86)."""
    out = []
    for i in range(3):
        td = theta_dot[i]
        c1 = legs.c1[i]
        rel = (p_dot[0] - c1[0] * td, p_dot[1] - c1[1] * td, p_dot[2] - c1[2] * td)  # Ṗ − Ċᵢ
        mp = dot3(rel, p_dot)
        vt = (dot3(rel, c1) + dot3(legs.d[i], legs.c2[i]) * td) * td
        out.append(mp - vt)
    return (out[0], out[1], out[2])


def plate_acceleration_of(
    legs: LegVectors, theta_dot: Sequence[float], theta_ddot: Sequence[float]
) -> Vec3:
    """P̈ at the pose of ``legs`` from θ̇ and θ̈: M P̈ = V θ̈ − (ṀṖ − V̇θ̇), eq. 3.71 solved
    for P̈ (with Ṗ = J θ̇)."""
    p_dot = plate_velocity_of(legs, theta_dot)
    q = mdot_pdot_minus_vdot_thetadot(legs, p_dot, theta_dot)
    return solve3(legs.d, [legs.v[i] * theta_ddot[i] - q[i] for i in range(3)])


def plate_velocity(
    geometry: Geometry,
    p_m: Sequence[float],
    theta_rad: Sequence[float],
    theta_dot_rad_s: Sequence[float],
) -> NDArray[np.float64]:
    """Ṗ = J θ̇ (m/s, base frame)."""
    return np.array(plate_velocity_of(LegVectors(geometry, p_m, theta_rad), theta_dot_rad_s))


def joint_velocity(
    geometry: Geometry,
    p_m: Sequence[float],
    theta_rad: Sequence[float],
    p_dot_m_s: Sequence[float],
) -> NDArray[np.float64]:
    """θ̇ = J⁻¹ Ṗ = V⁻¹ M Ṗ (eq. 3.70), rad/s."""
    return np.array(joint_velocity_of(LegVectors(geometry, p_m, theta_rad), p_dot_m_s))


def plate_acceleration(
    geometry: Geometry,
    p_m: Sequence[float],
    theta_rad: Sequence[float],
    theta_dot_rad_s: Sequence[float],
    theta_ddot_rad_s2: Sequence[float],
) -> NDArray[np.float64]:
    """P̈ (m/s², base frame) from joint rates and accelerations: eq. 3.71 solved for P̈."""
    legs = LegVectors(geometry, p_m, theta_rad)
    return np.array(plate_acceleration_of(legs, theta_dot_rad_s, theta_ddot_rad_s2))


def joint_acceleration(
    geometry: Geometry,
    p_m: Sequence[float],
    theta_rad: Sequence[float],
    p_dot_m_s: Sequence[float],
    p_ddot_m_s2: Sequence[float],
) -> NDArray[np.float64]:
    """θ̈ = V⁻¹(M P̈ + ṀṖ − V̇θ̇) (eq. 3.88), rad/s², with θ̇ = J⁻¹Ṗ."""
    legs = LegVectors(geometry, p_m, theta_rad)
    theta_dot = joint_velocity_of(legs, p_dot_m_s)
    q = mdot_pdot_minus_vdot_thetadot(legs, p_dot_m_s, theta_dot)
    return np.array(
        [(dot3(legs.d[i], p_ddot_m_s2) + q[i]) / legs.v[i] for i in range(3)],
        dtype=np.float64,
    )
