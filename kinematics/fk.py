"""Forward kinematics of the Delta arm: the three virtual spheres (thesis §3.1.1, eq. 3.32).

Frames and units as in ``kinematics.ik``. The knee of leg i in the base frame B is

    Cᵢ = (cos αᵢ (R̄ + L cos θᵢ), sin αᵢ (R̄ + L cos θᵢ), −L sin θᵢ)      (eq. 3.28)

and the plate centre P is where the three spheres of radius l about the knees meet. With
a = C₁ − C₃, b = C₂ − C₃ and w = a × b, the circumcentre of the knees is
O = C₃ + ((|a|² b − |b|² a) × w) / (2|w|²); P lies on the normal through O at height
h = √(l² − |O − C₃|²). Of the two solutions O ± h ŵ the one lower in z ("below the base",
thesis §3.1.1) is returned. No solution (h² < 0, the knees too far apart) or collinear
knees raise ``InfeasibleJointsError``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.errors import InfeasibleJointsError
from kinematics.geometry import LEG_COS, LEG_SIN, Geometry

__all__ = [
    "fk",
    "fk_or_none",
    "fk_batch",
    "knees_base_m",
    "knee_plane_offset_m",
    "below_knee_plane",
    "InfeasibleJointsError",
]

_C2 = LEG_COS[1]  # cos(2π/3) = cos(4π/3)
_S2 = LEG_SIN[1]  # sin(2π/3) = −sin(4π/3)
_CHUNK = 8192  # rows per numpy pass: temporaries of 64 KiB stay in cache


def knees_base_m(
    geometry: Geometry, theta_rad: Sequence[float]
) -> tuple[tuple[float, float, float], ...]:
    """Knee points C₁, C₂, C₃ (m, base frame, radially shifted by r as the thesis does)."""
    L = geometry.L_m
    rb = geometry.Rbar_m
    t1, t2, t3 = theta_rad
    k1 = rb + L * math.cos(t1)
    k2 = rb + L * math.cos(t2)
    k3 = rb + L * math.cos(t3)
    return (
        (k1, 0.0, -L * math.sin(t1)),
        (_C2 * k2, _S2 * k2, -L * math.sin(t2)),
        (_C2 * k3, -_S2 * k3, -L * math.sin(t3)),
    )


def knee_plane_offset_m(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]
) -> float:
    """Signed distance (m) of P from the plane through the three knees of ``theta_rad``.

    Negative below the plane (on the side of its downward normal), positive above, in the
    base frame; NaN when the knees are collinear or the plane is vertical (no "below").
    The two three-sphere solutions of θ are mirror images in this plane, and ``fk`` returns
    the lower one, so fk(θ) = P for a P at distance l from the knees iff the offset is < 0.
    """
    c1, c2, c3 = knees_base_m(geometry, theta_rad)
    ax, ay, az = c1[0] - c3[0], c1[1] - c3[1], c1[2] - c3[2]
    bx, by, bz = c2[0] - c3[0], c2[1] - c3[1], c2[2] - c3[2]
    wx, wy, wz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    norm = math.sqrt(wx * wx + wy * wy + wz * wz)
    if not (norm > 0.0 and wz != 0.0):
        return math.nan
    if wz < 0.0:  # orient the normal upward
        wx, wy, wz = -wx, -wy, -wz
    px, py, pz = (float(c) for c in p_m)
    return ((px - c3[0]) * wx + (py - c3[1]) * wy + (pz - c3[2]) * wz) / norm


def below_knee_plane(geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]) -> bool:
    """True when P lies below the plane of the knees of θ: the solution ``fk`` returns.

    This is the exact domain of the round trip fk(ik(P)) = P: where it is False, ``ik``'s
    angles reach P with the plate above its knees (the other assembly mode, e.g. a leg
    folded past the z axis near the rim, or most points above the base) and ``fk`` of them is
    the mirror image of P in the knee plane.
    """
    return knee_plane_offset_m(geometry, p_m, theta_rad) < 0.0


def fk(
    geometry: Geometry, theta_rad: Sequence[float] | NDArray[np.float64]
) -> tuple[float, float, float]:
    """Plate centre (m, base frame) for joint angles ``theta_rad`` (rad); pure-Python path.

    Raises ``InfeasibleJointsError`` when the three spheres do not meet, ValueError for
    NaN/inf input.
    """
    if type(theta_rad) is np.ndarray:  # numpy scalars would make the arithmetic slower
        theta_rad = theta_rad.tolist()
    L = geometry.L_m
    rb = geometry.R_m - geometry.r_m
    t1, t2, t3 = theta_rad
    cos = math.cos
    sin = math.sin
    try:
        k1 = rb + L * cos(t1)
        k2 = rb + L * cos(t2)
        k3 = rb + L * cos(t3)
        z1 = -L * sin(t1)
        z2 = -L * sin(t2)
        z3 = -L * sin(t3)
    except (ValueError, TypeError):  # math.cos(inf)
        raise ValueError(
            f"joint angles must be three finite numbers (rad), got {tuple(theta_rad)!r}"
        ) from None
    x3 = _C2 * k3
    y3 = -_S2 * k3
    # a = C1 − C3, b = C2 − C3
    ax = k1 - x3
    ay = -y3
    az = z1 - z3
    bx = _C2 * k2 - x3
    by = _S2 * k2 - y3
    bz = z2 - z3
    wx = ay * bz - az * by
    wy = az * bx - ax * bz
    wz = ax * by - ay * bx
    w2 = wx * wx + wy * wy + wz * wz
    aa = ax * ax + ay * ay + az * az
    bb = bx * bx + by * by + bz * bz
    ux = aa * bx - bb * ax
    uy = aa * by - bb * ay
    uz = aa * bz - bb * az
    if not w2 > 1e-24 * (aa * bb + 1e-300):  # collinear knees, or NaN
        if not all(math.isfinite(float(t)) for t in theta_rad):
            raise ValueError(f"joint angles must be finite (rad), got {tuple(theta_rad)!r}")
        raise InfeasibleJointsError(theta_rad, "the three knees are collinear")
    iw = 0.5 / w2
    ox = (uy * wz - uz * wy) * iw
    oy = (uz * wx - ux * wz) * iw
    oz = (ux * wy - uy * wx) * iw
    h2 = geometry.l_m * geometry.l_m - (ox * ox + oy * oy + oz * oz)
    if not h2 >= 0.0:
        if not all(math.isfinite(float(t)) for t in theta_rad):
            raise ValueError(f"joint angles must be finite (rad), got {tuple(theta_rad)!r}")
        raise InfeasibleJointsError(theta_rad, "no point lies at distance l from all three knees")
    s = math.sqrt(h2 / w2)
    if wz > 0.0:
        s = -s
    return (x3 + ox + s * wx, y3 + oy + s * wy, z3 + oz + s * wz)


def fk_or_none(geometry: Geometry, theta_rad: Sequence[float]) -> tuple[float, float, float] | None:
    """Like ``fk`` but None instead of raising."""
    try:
        return fk(geometry, theta_rad)
    except (ValueError, TypeError):
        return None


def fk_batch(
    geometry: Geometry, theta_rad: ArrayLike, *, raise_infeasible: bool = True
) -> NDArray[np.float64]:
    """Plate centres (N, 3) m for joint angles (N, 3) rad; numpy path of ``fk``.

    Infeasible rows raise ``InfeasibleJointsError`` naming the first, or with
    ``raise_infeasible=False`` come back as NaN rows. Non-finite input raises ValueError.
    """
    t = np.asarray(theta_rad, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"theta_rad must have shape (N, 3), got {t.shape}")
    if not np.isfinite(t).all():
        raise ValueError("theta_rad contains NaN or inf")
    n = t.shape[0]
    out = np.empty((n, 3), dtype=np.float64)
    bad = np.zeros(n, dtype=bool)
    for lo in range(0, n, _CHUNK):  # chunks keep the temporaries in cache
        hi = min(lo + _CHUNK, n)
        if _fk_chunk(geometry, t[lo:hi], out[lo:hi], bad[lo:hi]) and raise_infeasible:
            i = lo + int(np.argmax(bad[lo:hi]))
            raise InfeasibleJointsError(t[i])
    if bad.any():
        out[bad] = np.nan
    return out


def _fk_chunk(
    geometry: Geometry,
    t: NDArray[np.float64],
    out: NDArray[np.float64],
    bad_out: NDArray[np.bool_],
) -> bool:
    """Fill ``out`` for the rows of t; mark infeasible rows in ``bad_out``; True if any."""
    L = geometry.L_m
    rb = geometry.Rbar_m
    tt = np.ascontiguousarray(t.T)
    c = np.cos(tt)
    c *= L
    c += rb  # radial distance of each knee, (3, N)
    zs = np.sin(tt)
    zs *= -L
    x3 = c[2] * _C2
    y3 = c[2] * -_S2
    ax = c[0] - x3
    ay = -y3
    az = zs[0] - zs[2]
    bx = c[1] * _C2
    bx -= x3
    by = c[1] * _S2
    by -= y3
    bz = zs[1] - zs[2]
    wx = ay * bz
    wx -= az * by
    wy = az * bx
    wy -= ax * bz
    wz = ax * by
    wz -= ay * bx
    w2 = wx * wx
    w2 += wy * wy
    w2 += wz * wz
    aa = ax * ax
    aa += ay * ay
    aa += az * az
    bb = bx * bx
    bb += by * by
    bb += bz * bz
    ux = aa * bx
    ux -= bb * ax
    uy = aa * by
    uy -= bb * ay
    uz = aa * bz
    uz -= bb * az
    degenerate = ~(w2 > 1e-24 * aa * bb)
    iw = np.divide(0.5, w2, out=np.zeros_like(w2), where=~degenerate)
    ox = uy * wz
    ox -= uz * wy
    ox *= iw
    oy = uz * wx
    oy -= ux * wz
    oy *= iw
    oz = ux * wy
    oz -= uy * wx
    oz *= iw
    h2 = ox * ox
    h2 += oy * oy
    h2 += oz * oz
    np.subtract(geometry.l_m * geometry.l_m, h2, out=h2)
    bad = degenerate | (h2 < 0.0)
    any_bad = bool(bad.any())
    if any_bad:
        bad_out |= bad
        h2[bad] = 0.0
    s = np.sqrt(h2 * iw * 2.0)
    s *= (wz <= 0.0) * 2.0 - 1.0  # lower of the two solutions: opposite sign to w_z
    out[:, 0] = x3 + ox + s * wx
    out[:, 1] = y3 + oy + s * wy
    out[:, 2] = zs[2] + oz + s * wz
    return any_bad
