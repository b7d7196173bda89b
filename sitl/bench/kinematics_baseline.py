"""Straightforward per-point IK/FK: the thesis's equations written plainly (benchmark baseline).

Not for use in the control loop: ``kinematics.ik``/``kinematics.fk`` compute the same
results faster. Here IK follows eq. 3.41-3.48 literally (leg rotation by αᵢ, tangent
half-angle t = (−F ∓ √(E²+F²−G²))/(G − E), θ = 2 atan t, then the 2³ combinations and the
arg-min of eq. 3.49); FK is textbook trilateration of the three spheres (eq. 3.32). Both
are used by ``delta-companion bench kinematics`` and as independent oracles in tests.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from kinematics.errors import InfeasibleJointsError, UnreachableError
from kinematics.geometry import LEG_ANGLES_RAD, Geometry

__all__ = ["ik_baseline", "fk_baseline", "ik_loop", "fk_loop", "ik_numpy_per_point"]


def ik_baseline(
    geometry: Geometry,
    p_m: Sequence[float],
    current_theta_rad: Sequence[float] | None = None,
) -> tuple[float, float, float]:
    """IK by the thesis's tangent half-angle (eq. 3.47-3.49); knee-out branch by default."""
    x, y, z = (float(c) for c in p_m)
    L, l, rb = geometry.L_m, geometry.l_m, geometry.Rbar_m
    pairs = []
    for leg, alpha in enumerate(LEG_ANGLES_RAD):
        xi = x * math.cos(alpha) + y * math.sin(alpha)
        yi = -x * math.sin(alpha) + y * math.cos(alpha)
        e = 2.0 * L * (rb - xi)
        f = 2.0 * z * L
        g = (xi - rb) ** 2 + yi**2 + z**2 + L**2 - l**2
        disc = e**2 + f**2 - g**2
        if disc < 0:
            raise UnreachableError((x, y, z), leg + 1)
        if abs(g - e) < 1e-15:  # t → ∞: θ = π
            sols = [math.pi, 2.0 * math.atan(-(g + e) / (2.0 * f)) if f != 0 else math.pi]
        else:
            sols = [
                2.0 * math.atan((-f - math.sqrt(disc)) / (g - e)),
                2.0 * math.atan((-f + math.sqrt(disc)) / (g - e)),
            ]
        pairs.append(sols)
    if current_theta_rad is None:
        return (pairs[0][0], pairs[1][0], pairs[2][0])
    best = None
    best_cost = math.inf
    for combo in itertools.product(*pairs):
        cost = sum(abs(c - t) for c, t in zip(current_theta_rad, combo, strict=True))
        if cost < best_cost:
            best, best_cost = combo, cost
    assert best is not None
    return (best[0], best[1], best[2])


def ik_numpy_per_point(geometry: Geometry, p_m: Sequence[float]) -> NDArray[np.float64]:
    """The same as ``ik_baseline`` written with small numpy arrays (as a MATLAB port reads)."""
    p = np.asarray(p_m, dtype=np.float64)
    L, l, rb = geometry.L_m, geometry.l_m, geometry.Rbar_m
    out = np.empty(3)
    for leg, alpha in enumerate(LEG_ANGLES_RAD):
        rot = np.array(
            [[np.cos(alpha), np.sin(alpha), 0.0], [-np.sin(alpha), np.cos(alpha), 0.0], [0, 0, 1]]
        )
        xi, yi, z = rot @ p
        e = 2.0 * L * (rb - xi)
        f = 2.0 * z * L
        g = (xi - rb) ** 2 + yi**2 + z**2 + L**2 - l**2
        disc = e**2 + f**2 - g**2
        if disc < 0:
            raise UnreachableError(p.tolist(), leg + 1)
        out[leg] = 2.0 * np.arctan((-f - np.sqrt(disc)) / (g - e))
    return out


def fk_baseline(geometry: Geometry, theta_rad: Sequence[float]) -> tuple[float, float, float]:
    """FK by textbook trilateration (frame on C₁, C₂, C₃), the lower solution."""
    L, l, rb = geometry.L_m, geometry.l_m, geometry.Rbar_m
    c = []
    for alpha, t in zip(LEG_ANGLES_RAD, theta_rad, strict=True):
        k = rb + L * math.cos(t)
        c.append((math.cos(alpha) * k, math.sin(alpha) * k, -L * math.sin(t)))

    def sub(a: Sequence[float], b: Sequence[float]) -> list[float]:
        return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]

    def dot(a: Sequence[float], b: Sequence[float]) -> float:
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    def cross(a: Sequence[float], b: Sequence[float]) -> list[float]:
        return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]

    d12 = sub(c[1], c[0])
    d = math.sqrt(dot(d12, d12))
    ex = [v / d for v in d12]
    d13 = sub(c[2], c[0])
    i = dot(ex, d13)
    ey_raw = [d13[k] - i * ex[k] for k in range(3)]
    j = math.sqrt(dot(ey_raw, ey_raw))
    if j < 1e-12:
        raise InfeasibleJointsError(theta_rad, "the three knees are collinear")
    ey = [v / j for v in ey_raw]
    ez = cross(ex, ey)
    px = d / 2.0  # equal radii
    py = (i * i + j * j) / (2.0 * j) - i * px / j
    pz2 = l * l - px * px - py * py
    if pz2 < 0:
        raise InfeasibleJointsError(theta_rad)
    pz = math.sqrt(pz2)
    sols = [[c[0][k] + px * ex[k] + py * ey[k] + s * pz * ez[k] for k in range(3)] for s in (1, -1)]
    low = min(sols, key=lambda q: q[2])
    return (low[0], low[1], low[2])


def ik_loop(geometry: Geometry, points_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """The baseline for many points: a Python loop of ``ik_baseline``."""
    return np.array([ik_baseline(geometry, p) for p in points_m.tolist()], dtype=np.float64)


def fk_loop(geometry: Geometry, theta_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """The baseline for many joint vectors: a Python loop of ``fk_baseline``."""
    return np.array([fk_baseline(geometry, t) for t in theta_rad.tolist()], dtype=np.float64)
