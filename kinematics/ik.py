"""Inverse kinematics of the Delta arm (thesis §3.1.2, eq. 3.39-3.50).

Frames and units: P = (x, y, z) is the plate centre in the base frame B (metres, z up, x
toward leg 1, the arm works at z < 0); θᵢ in radians, 0 = upper link horizontal, positive
turns it down. For leg i, with (xᵢ, yᵢ) the point rotated into the leg's local frame
(B rotated by αᵢ about z):

    Eᵢ cos θᵢ + Fᵢ sin θᵢ + Gᵢ = 0                                   (thesis eq. 3.40)
    Eᵢ = 2L(R̄ − xᵢ),  Fᵢ = 2Lz,  Gᵢ = (xᵢ − R̄)² + yᵢ² + z² + L² − l²   (eq. 3.41-3.43)

Solvable iff Dᵢ = Eᵢ² + Fᵢ² − Gᵢ² ≥ 0 (eq. 3.50). With φ = atan2(F, E) and
a = acos(−G/√(E²+F²)) the two solutions are θ = φ ± a (the same as the thesis's tangent
half-angle eq. 3.47-3.48, without its division by G − E). Expanding cos/sin of φ ± a gives
one ``atan2`` per branch and no ``acos``:

    θ⁺ = atan2(E√D − FG, −EG − F√D)      ("knee out": the default branch)
    θ⁻ = atan2(−E√D − FG, −EG + F√D)     ("knee in")

θ⁺ is the branch the thesis robot works in (upper link pointing away from the z axis,
e.g. θ ≈ 0.52 rad at P = (0, 0, −0.24)); it is returned when no current joint state is
given. With a current state, the combination of the 2³ = 8 with the least total travel
Σ|θᵢ(t*) − θᵢ| is returned (eq. 3.49); the sum separates, so each leg takes its nearer
branch. Angles are returned in (−π, π]; travel is the plain difference |θ − θ(t*)| (no
wrap-around: a servo does not turn through ±π to save travel).

fk(ik(P)) = P exactly where P lies below the plane of the knees of ik(P) (``fk`` returns the
lower of the two three-sphere solutions; ``kinematics.fk.below_knee_plane``): the design
cube and ~99 % of the workspace below the base, not the rim patches where a leg folds past
the z axis, nor most points above the base.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.errors import UnreachableError
from kinematics.geometry import LEG_COS, LEG_SIN, Geometry

__all__ = ["ik", "ik_and_knee_out", "ik_or_none", "ik_branches", "ik_batch", "UnreachableError"]

_C2 = LEG_COS[1]  # cos(2π/3) = cos(4π/3)
_S2 = LEG_SIN[1]  # sin(2π/3) = −sin(4π/3)
_CHUNK = 8192  # points per numpy pass: temporaries of 64 KiB stay in cache


def _bad_input(p_m: Sequence[float] | NDArray[np.float64]) -> ValueError | None:
    try:
        ok = len(p_m) == 3 and all(math.isfinite(float(c)) for c in p_m)
    except (TypeError, ValueError):
        ok = False
    if ok:
        return None
    return ValueError(f"point must be three finite numbers (m, base frame), got {p_m!r}")


def _fail(p_m: Sequence[float] | NDArray[np.float64], d1: float, d2: float, d3: float) -> Exception:
    bad = _bad_input(p_m)
    if bad is not None:
        return bad
    leg = 1 if not d1 >= 0.0 else (2 if not d2 >= 0.0 else 3)
    return UnreachableError(p_m, leg)


def ik(
    geometry: Geometry,
    p_m: Sequence[float] | NDArray[np.float64],
    current_theta_rad: Sequence[float] | NDArray[np.float64] | None = None,
) -> tuple[float, float, float]:
    """Joint angles (rad) that put the plate centre at ``p_m`` (m, base frame).

    Least-travel branch from ``current_theta_rad`` (thesis eq. 3.49), the knee-out branch θ⁺
    without it. Raises ``UnreachableError`` (names the point and the first failing leg,
    1-based) outside the workspace, ``ValueError`` for NaN/inf or malformed input (in the
    point or in the current angles).
    Pure Python on floats: this is the control-loop path.
    """
    return _solve(geometry, p_m, current_theta_rad)[0]


def ik_and_knee_out(
    geometry: Geometry,
    p_m: Sequence[float] | NDArray[np.float64],
    current_theta_rad: Sequence[float] | NDArray[np.float64] | None = None,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(``ik(geometry, p_m, current_theta_rad)``, the knee-out branch θ⁺ of ``p_m``): one
    solve for both, for a caller that needs each (the same errors as ``ik``)."""
    return _solve(geometry, p_m, current_theta_rad)


def _solve(
    geometry: Geometry,
    p_m: Sequence[float] | NDArray[np.float64],
    current_theta_rad: Sequence[float] | NDArray[np.float64] | None,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(least-travel branch from ``current_theta_rad`` or θ⁺ without it, θ⁺)."""
    if type(p_m) is np.ndarray:  # numpy scalars would make the arithmetic 4× slower
        p_m = p_m.tolist()
    L = geometry.L_m
    rb = geometry.R_m - geometry.r_m
    x, y, z = p_m
    # Leg-local x for α = 0, 2π/3, 4π/3 (thesis eq. 3.41-3.43 with R̄ = R − r).
    sy = _S2 * y
    hx = _C2 * x
    x2 = hx + sy
    x3 = hx - sy
    s = x * x + y * y + z * z + rb * rb + L * L - geometry.l_m * geometry.l_m
    L2 = 2.0 * L
    f = L2 * z
    ff = f * f
    e1 = L2 * (rb - x)
    e2 = L2 * (rb - x2)
    e3 = L2 * (rb - x3)
    g1 = s - 2.0 * rb * x
    g2 = s - 2.0 * rb * x2
    g3 = s - 2.0 * rb * x3
    d1 = e1 * e1 + ff - g1 * g1
    d2 = e2 * e2 + ff - g2 * g2
    d3 = e3 * e3 + ff - g3 * g3
    if not (d1 >= 0.0 and d2 >= 0.0 and d3 >= 0.0):  # also catches NaN/inf
        raise _fail(p_m, d1, d2, d3)
    r1 = math.sqrt(d1)
    r2 = math.sqrt(d2)
    r3 = math.sqrt(d3)
    atan2 = math.atan2
    if current_theta_rad is None:
        out = (
            atan2(e1 * r1 - f * g1, -e1 * g1 - f * r1),
            atan2(e2 * r2 - f * g2, -e2 * g2 - f * r2),
            atan2(e3 * r3 - f * g3, -e3 * g3 - f * r3),
        )
        return out, out
    if type(current_theta_rad) is np.ndarray:
        current_theta_rad = current_theta_rad.tolist()
    c1, c2, c3 = current_theta_rad
    if not (c1 - c1 == 0.0 and c2 - c2 == 0.0 and c3 - c3 == 0.0):  # NaN or inf
        raise ValueError(
            f"current_theta_rad must be three finite angles (rad), got {tuple(current_theta_rad)!r}"
        )
    a1 = atan2(e1 * r1 - f * g1, -e1 * g1 - f * r1)
    b = atan2(-e1 * r1 - f * g1, -e1 * g1 + f * r1)
    t1 = a1 if abs(a1 - c1) <= abs(b - c1) else b
    a2 = atan2(e2 * r2 - f * g2, -e2 * g2 - f * r2)
    b = atan2(-e2 * r2 - f * g2, -e2 * g2 + f * r2)
    t2 = a2 if abs(a2 - c2) <= abs(b - c2) else b
    a3 = atan2(e3 * r3 - f * g3, -e3 * g3 - f * r3)
    b = atan2(-e3 * r3 - f * g3, -e3 * g3 + f * r3)
    t3 = a3 if abs(a3 - c3) <= abs(b - c3) else b
    return (t1, t2, t3), (a1, a2, a3)


def ik_or_none(
    geometry: Geometry,
    p_m: Sequence[float] | NDArray[np.float64],
    current_theta_rad: Sequence[float] | NDArray[np.float64] | None = None,
) -> tuple[float, float, float] | None:
    """Like ``ik`` but returns None instead of raising (unreachable or non-finite point)."""
    try:
        return ik(geometry, p_m, current_theta_rad)
    except (ValueError, TypeError):
        return None


def ik_branches(
    geometry: Geometry, p_m: Sequence[float]
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Both solutions per leg, (θ⁺ of legs 1-3, θ⁻ of legs 1-3) in rad (eq. 3.47-3.48).

    Any of the 2³ combinations reaches ``p_m``; raises like ``ik``.
    """
    plus = ik(geometry, p_m)
    x, y, z = (float(c) for c in p_m)
    L = geometry.L_m
    rb = geometry.Rbar_m
    minus = []
    for alpha in (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0):
        xi = x * math.cos(alpha) + y * math.sin(alpha)
        yi = -x * math.sin(alpha) + y * math.cos(alpha)
        e = 2.0 * L * (rb - xi)
        f = 2.0 * L * z
        g = (xi - rb) ** 2 + yi * yi + z * z + L * L - geometry.l_m**2
        r = math.sqrt(max(e * e + f * f - g * g, 0.0))
        minus.append(math.atan2(-e * r - f * g, -e * g + f * r))
    return plus, (minus[0], minus[1], minus[2])


def ik_batch(
    geometry: Geometry,
    points_m: ArrayLike,
    current_theta_rad: ArrayLike | None = None,
    *,
    raise_unreachable: bool = True,
) -> NDArray[np.float64]:
    """Joint angles (N, 3) rad for plate positions (N, 3) m in the base frame; numpy path.

    Same equations and branch rule as ``ik``. ``current_theta_rad`` is one state (3,) for all
    points or one per point (N, 3). Non-finite input raises ValueError. Unreachable points
    raise ``UnreachableError`` naming the first one, or, with ``raise_unreachable=False``,
    come back as rows of NaN.
    """
    p = np.asarray(points_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_m must have shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points_m contains NaN or inf")
    n = p.shape[0]
    out = np.empty((n, 3), dtype=np.float64)
    cur = None if current_theta_rad is None else np.asarray(current_theta_rad, dtype=np.float64)
    if cur is not None and cur.shape not in ((3,), (n, 3)):
        raise ValueError(f"current_theta_rad must have shape (3,) or ({n}, 3), got {cur.shape}")
    if cur is not None and not np.isfinite(cur).all():
        raise ValueError("current_theta_rad contains NaN or inf")
    bad = np.zeros(n, dtype=bool)
    for lo in range(0, n, _CHUNK):  # chunks keep the temporaries in cache
        hi = min(lo + _CHUNK, n)
        ck = None if cur is None else (cur if cur.ndim == 1 else cur[lo:hi])
        leg = _ik_chunk(geometry, p[lo:hi], ck, out[lo:hi], bad[lo:hi])
        if leg and raise_unreachable:
            i = lo + int(np.argmax(bad[lo:hi]))
            ik(geometry, (float(p[i, 0]), float(p[i, 1]), float(p[i, 2])))  # raises, names leg
            raise UnreachableError(p[i], leg)  # pragma: no cover (rounding at the boundary)
    if bad.any():
        out[bad] = np.nan
    return out


def _ik_chunk(
    geometry: Geometry,
    p: NDArray[np.float64],
    cur: NDArray[np.float64] | None,
    out: NDArray[np.float64],
    bad: NDArray[np.bool_],
) -> int:
    """Fill ``out`` (rows of p); mark unreachable rows in ``bad``; return the first bad leg."""
    L = geometry.L_m
    rb = geometry.Rbar_m
    pt = p.T.copy()  # contiguous x, y, z
    x = pt[0]
    y = pt[1]
    z = pt[2]
    s = x * x
    s += y * y
    s += z * z
    s += rb * rb + L * L - geometry.l_m * geometry.l_m
    f = z * (2.0 * L)
    ff = f * f
    hx = x * _C2
    sy = y * _S2
    first_bad = 0
    for k in range(3):
        if k == 0:
            xi = x
        elif k == 1:
            xi = hx + sy
        else:
            xi = hx - sy
        e = (rb - xi) * (2.0 * L)
        g = xi * (-2.0 * rb)
        g += s
        d = e * e
        d += ff
        d -= g * g
        neg = d < 0.0
        if neg.any():
            if not first_bad:
                first_bad = k + 1
            bad |= neg
            d[neg] = 0.0
        np.sqrt(d, out=d)  # d is now √D
        fg = f * g
        eg = e * g
        ed = e * d
        fd = f * d
        num = ed - fg
        den = -eg
        den -= fd
        col = np.arctan2(num, den)
        if cur is not None:
            ck = cur[..., k]
            np.negative(ed, out=num)
            num -= fg
            np.subtract(fd, eg, out=den)
            other = np.arctan2(num, den)
            swap = np.abs(other - ck) < np.abs(col - ck)
            np.copyto(col, other, where=swap)
        out[:, k] = col
    return first_bad
