"""The Delta's workspace: hᵢ(P) of thesis eq. 4.2, a signed margin, conditioning, a clamp.

Frames and units: base frame B (z up), metres. Leg i reaches P iff

    hᵢ(P) = Gᵢ² − (Eᵢ² + Fᵢ²) ≤ 0                              (eq. 4.2, from eq. 3.50)

with Eᵢ, Fᵢ, Gᵢ of eq. 3.41-3.43. Geometrically: the knee of leg i runs on a circle Kᵢ
(centre R̄ eᵢ, radius L, in the plane of eᵢ and z), and P is reachable iff
d_min,i ≤ l ≤ d_max,i, the nearest and farthest distances from P to Kᵢ. With ρ the
in-plane distance from P to the circle's centre and yᵢ the out-of-plane offset,
d_min = √((ρ − L)² + yᵢ²), d_max = √((ρ + L)² + yᵢ²).

The margin ``workspace_margin_m`` = minᵢ min(l − d_min,i, d_max,i − l) is 1-Lipschitz
(each term is), zero on the boundary and positive inside, so a margin of m guarantees the
whole ball of radius m about P is reachable; outside it is minus a lower bound of the
distance to the workspace. ``nearest_reachable`` projects a goal onto {margin ≥ m}.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics.design import h_batch as h_designs
from kinematics.geometry import LEG_COS, LEG_SIN, Geometry
from kinematics.ik import ik
from kinematics.jacobian import jacobian, m_v_matrices
from kinematics.transforms import Vec3

__all__ = [
    "h",
    "h_batch",
    "workspace_margin_m",
    "workspace_margin_batch_m",
    "conditioning",
    "jacobian_inverse_condition",
    "nearest_reachable",
    "deepest_axis_point",
]

_CA = LEG_COS
_SA = LEG_SIN


def h(geometry: Geometry, p_m: Sequence[float]) -> NDArray[np.float64]:
    """hᵢ(P) = Gᵢ² − (Eᵢ² + Fᵢ²) for the three legs (m⁴, eq. 4.2): ≤ 0 means reachable."""
    out: NDArray[np.float64] = h_batch(geometry, np.asarray(p_m, dtype=np.float64).reshape(1, 3))[0]
    return out


def h_batch(geometry: Geometry, points_m: ArrayLike) -> NDArray[np.float64]:
    """hᵢ for (..., 3) points: (..., 3) array, column i for leg i + 1 (the design tool's h)."""
    p = np.asarray(points_m, dtype=np.float64)
    one = np.array([1.0])
    hh = h_designs(one * geometry.L_m, one * geometry.l_m, one * geometry.Rbar_m, p.reshape(-1, 3))[
        0
    ]
    out: NDArray[np.float64] = hh.reshape(p.shape[:-1] + (3,))
    return out


def _constraints(
    geometry: Geometry, x: float, y: float, z: float
) -> list[tuple[float, float, float, float]]:
    """The six margins (l − d_min,i, d_max,i − l for each leg) with their unit gradients."""
    L = geometry.L_m
    rb = geometry.R_m - geometry.r_m
    l = geometry.l_m
    out = []
    for i in range(3):
        ca = _CA[i]
        sa = _SA[i]
        u = x * ca + y * sa - rb  # in-plane offset from the circle's centre, along eᵢ
        yi = -x * sa + y * ca
        rho = math.sqrt(u * u + z * z)
        if rho > 0.0:
            nu = u / rho
            nz = z / rho
        else:
            nu, nz = 1.0, 0.0
        # nearest knee point Qn = c + L n (in-plane), farthest Qf = c − L n
        dn_u = u - L * nu
        dn_z = z - L * nz
        dmin = math.sqrt(dn_u * dn_u + dn_z * dn_z + yi * yi)
        df_u = u + L * nu
        df_z = z + L * nz
        dmax = math.sqrt(df_u * df_u + df_z * df_z + yi * yi)
        # gradient of d = (P − Q)/d, back to the base frame: u along eᵢ, yi along eᵢ⊥
        if dmin > 0.0:
            gu, gy, gz = -dn_u / dmin, -yi / dmin, -dn_z / dmin
        else:
            gu, gy, gz = -nu, 0.0, -nz
        out.append((l - dmin, gu * ca - gy * sa, gu * sa + gy * ca, gz))
        gu, gy, gz = df_u / dmax, yi / dmax, df_z / dmax
        out.append((dmax - l, gu * ca - gy * sa, gu * sa + gy * ca, gz))
    return out


def _min_margin(geometry: Geometry, x: float, y: float, z: float) -> float:
    """The smallest of ``_constraints``' six margins, without their gradients: the distances
    from P to leg i's knee circle are √((ρ ∓ L)² + yᵢ²) (ρ the in-plane distance to its
    centre)."""
    L = geometry.L_m
    rb = geometry.R_m - geometry.r_m
    l = geometry.l_m
    out = math.inf
    for i in range(3):
        ca = _CA[i]
        sa = _SA[i]
        u = x * ca + y * sa - rb
        yi = -x * sa + y * ca
        rho = math.sqrt(u * u + z * z)
        y2 = yi * yi
        a = rho - L
        b = rho + L
        m = min(l - math.sqrt(a * a + y2), math.sqrt(b * b + y2) - l)
        if m < out:
            out = m
    return out


def workspace_margin_m(geometry: Geometry, p_m: Sequence[float]) -> float:
    """Signed margin (m): > 0 inside, 0 on the boundary, < 0 outside (1-Lipschitz)."""
    x, y, z = (float(c) for c in p_m)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ValueError(f"point must be finite (m, base frame), got {tuple(p_m)!r}")
    return _min_margin(geometry, x, y, z)


def workspace_margin_batch_m(geometry: Geometry, points_m: ArrayLike) -> NDArray[np.float64]:
    """``workspace_margin_m`` for (..., 3) points (numpy)."""
    p = np.asarray(points_m, dtype=np.float64)
    L = geometry.L_m
    rb = geometry.Rbar_m
    l = geometry.l_m
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    out = np.full(p.shape[:-1], np.inf)
    for i in range(3):
        u = x * _CA[i] + y * _SA[i] - rb
        yi = -x * _SA[i] + y * _CA[i]
        rho = np.sqrt(u * u + z * z)
        dmin = np.sqrt((rho - L) ** 2 + yi * yi)
        dmax = np.sqrt((rho + L) ** 2 + yi * yi)
        out = np.minimum(out, np.minimum(l - dmin, dmax - l))
    return out


def conditioning(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float] | None = None
) -> float:
    """Conditioning index in [0, 1] of the pose: small means near-singular; warn below ~0.1.

    min(κ⁻¹(M̂), minᵢ |βᵢ·γᵢ'|), where M̂ has the unit lower-link directions βᵢ as rows
    (eq. 3.65; κ⁻¹ → 0 at parallel singularities, M singular) and |βᵢ·γᵢ'| is the sine of
    the angle between lower and upper link i (eq. 3.66; → 0 when leg i is stretched or
    folded, i.e. on the workspace boundary, V singular). Unlike κ⁻¹(J) alone
    (``jacobian_inverse_condition``), this also falls to 0 when all legs stretch at once
    (J → 0 uniformly keeps κ(J) finite). ``theta_rad`` defaults to the knee-out IK branch;
    raises ``UnreachableError`` outside the workspace.
    """
    theta = ik(geometry, p_m) if theta_rad is None else theta_rad
    m, v = m_v_matrices(geometry, p_m, theta)
    norms = np.linalg.norm(m, axis=1)
    if not (norms > 0.0).all():
        return 0.0
    m_hat = m / norms[:, None]
    s = np.linalg.svd(m_hat, compute_uv=False)
    transmission = np.abs(np.diag(v)) / (norms * geometry.L_m)
    return float(min(s[-1] / s[0], transmission.min(), 1.0))


def jacobian_inverse_condition(
    geometry: Geometry, p_m: Sequence[float], theta_rad: Sequence[float] | None = None
) -> float:
    """κ⁻¹(J) = σ_min/σ_max of J = M⁻¹V (eq. 3.68) at P, in [0, 1] (1: isotropic)."""
    theta = ik(geometry, p_m) if theta_rad is None else theta_rad
    try:
        j = jacobian(geometry, p_m, theta)
    except ValueError:
        return 0.0
    s = np.linalg.svd(j, compute_uv=False)
    if not s[0] > 0.0:
        return 0.0
    return float(s[-1] / s[0])


def deepest_axis_point(geometry: Geometry) -> Vec3:
    """The point of the z axis (below the base) with the largest workspace margin.

    On the axis every leg sees ρ = √(R̄² + z²) and the margin min(l − |ρ − L|, ρ + L − l)
    peaks at ρ = l with the value L: z = −√(l² − R̄²).
    """
    return (0.0, 0.0, -math.sqrt(max(geometry.l_m**2 - geometry.Rbar_m**2, 0.0)))


def _all_constraints(
    geometry: Geometry, x: float, y: float, z: float, z_max: float | None
) -> list[tuple[float, float, float, float]]:
    cons = _constraints(geometry, x, y, z)
    if z_max is not None:
        cons.append((z_max - z, 0.0, 0.0, -1.0))
    return cons


def _hessian(geometry: Geometry, x: float, y: float, z: float, k: int) -> tuple[float, ...]:
    """∇²gₖ (1/m) of margin k < 6 of ``_constraints`` (2i: l − d_min,i; 2i + 1: d_max,i − l)
    as (xx, xy, xz, yy, yz, zz).

    d = √((ρ ∓ L)² + yᵢ²) depends on the distance ρ to the circle's axis (along eᵢ⊥) and on
    yᵢ only: its Hessian is (I − n nᵀ)/d in the (e_ρ, e_y) plane plus (∂d/∂ρ)/ρ along e_ψ.
    """
    i, far = divmod(k, 2)
    ca = _CA[i]
    sa = _SA[i]
    u = x * ca + y * sa - geometry.Rbar_m
    yi = -x * sa + y * ca
    rho = math.sqrt(u * u + z * z)
    a = rho + geometry.L_m if far else rho - geometry.L_m
    d = math.sqrt(a * a + yi * yi)
    if rho < 1e-12 or d < 1e-12:
        return (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    nr = a / d
    ny = yi / d
    sg = 1.0 / d if far else -1.0 / d
    crr = sg * (1.0 - nr * nr)
    cry = -sg * nr * ny
    cyy = sg * (1.0 - ny * ny)
    cpp = sg * a / rho
    # e_ρ = (u cₐ, u sₐ, z)/ρ, e_y = (−sₐ, cₐ, 0), e_ψ = (−z cₐ, −z sₐ, u)/ρ
    r0, r1, r2 = u * ca / rho, u * sa / rho, z / rho
    y0, y1 = -sa, ca
    p0, p1, p2 = -z * ca / rho, -z * sa / rho, u / rho
    return (
        crr * r0 * r0 + 2.0 * cry * r0 * y0 + cyy * y0 * y0 + cpp * p0 * p0,
        crr * r0 * r1 + cry * (r0 * y1 + y0 * r1) + cyy * y0 * y1 + cpp * p0 * p1,
        crr * r0 * r2 + cry * y0 * r2 + cpp * p0 * p2,
        crr * r1 * r1 + 2.0 * cry * r1 * y1 + cyy * y1 * y1 + cpp * p1 * p1,
        crr * r1 * r2 + cry * y1 * r2 + cpp * p1 * p2,
        crr * r2 * r2 + cpp * p2 * p2,
    )


def _lagrangian_hessian(
    geometry: Geometry, x: float, y: float, z: float, mus: dict[int, float]
) -> tuple[float, ...]:
    """W = I − Σ μₖ∇²gₖ at (x, y, z), the Hessian of ½‖x − p‖² − Σ μₖ(gₖ − m), packed."""
    w = [1.0, 0.0, 0.0, 1.0, 0.0, 1.0]
    for k, mu in mus.items():
        if mu > 0.0 and k < 6:
            hk = _hessian(geometry, x, y, z, k)
            for q in range(6):
                w[q] -= mu * hk[q]
    return tuple(w)


def _solve_gram(g: list[list[float]], c: list[float]) -> list[float] | None:
    """Solve a symmetric 1×1, 2×2 or 3×3 system by Cramer's rule; None if near singular."""
    n = len(c)
    if n == 1:
        return [c[0] / g[0][0]] if abs(g[0][0]) > 1e-14 else None
    if n == 2:
        (a, b), (_, d) = g
        det = a * d - b * b
        if abs(det) < 1e-14:
            return None
        return [(d * c[0] - b * c[1]) / det, (a * c[1] - b * c[0]) / det]
    (a, b, e), (_, d, f), (_, _, h) = g
    c00 = d * h - f * f
    c01 = e * f - b * h
    c02 = b * f - d * e
    det = a * c00 + b * c01 + e * c02
    if abs(det) < 1e-14:
        return None
    c11 = a * h - e * e
    c12 = b * e - a * f
    c22 = a * d - b * b
    return [
        (c00 * c[0] + c01 * c[1] + c02 * c[2]) / det,
        (c01 * c[0] + c11 * c[1] + c12 * c[2]) / det,
        (c02 * c[0] + c12 * c[1] + c22 * c[2]) / det,
    ]


def _kkt_step(
    w: tuple[float, ...] | None,
    normals: list[tuple[float, float, float]],
    r: tuple[float, float, float],
    c: list[float],
) -> tuple[tuple[float, float, float], list[float]] | None:
    """Null-space solution of min ½dxᵀW dx + rᵀdx s.t. nⱼ·dx = cⱼ (W = I if None).

    Returns (dx, μ) with W dx + r = Σ μⱼ nⱼ (least squares), or None when the normals are
    dependent or W is not positive definite on their orthogonal complement."""
    k = len(normals)
    g = [[a[0] * b[0] + a[1] * b[1] + a[2] * b[2] for b in normals] for a in normals]
    lam = _solve_gram(g, c)
    if lam is None:
        return None
    d0 = d1 = d2 = 0.0
    for j in range(k):
        n = normals[j]
        d0 += lam[j] * n[0]
        d1 += lam[j] * n[1]
        d2 += lam[j] * n[2]
    if w is None:
        w = (1.0, 0.0, 0.0, 1.0, 0.0, 1.0)
    wxx, wxy, wxz, wyy, wyz, wzz = w
    if k < 3:
        if k == 1:
            n1, n2, n3 = normals[0]
            e = (1.0, 0.0, 0.0) if abs(n1) < 0.9 else (0.0, 1.0, 0.0)
            t1 = (n2 * e[2] - n3 * e[1], n3 * e[0] - n1 * e[2], n1 * e[1] - n2 * e[0])
            t2 = (n2 * t1[2] - n3 * t1[1], n3 * t1[0] - n1 * t1[2], n1 * t1[1] - n2 * t1[0])
            zs = [t1, t2]
        else:
            (a1, a2, a3), (b1, b2, b3) = normals
            zs = [(a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1)]
        wz = [
            (
                wxx * t[0] + wxy * t[1] + wxz * t[2],
                wxy * t[0] + wyy * t[1] + wyz * t[2],
                wxz * t[0] + wyz * t[1] + wzz * t[2],
            )
            for t in zs
        ]
        q0 = wxx * d0 + wxy * d1 + wxz * d2 + r[0]
        q1 = wxy * d0 + wyy * d1 + wyz * d2 + r[1]
        q2 = wxz * d0 + wyz * d1 + wzz * d2 + r[2]
        rhs = [-(t[0] * q0 + t[1] * q1 + t[2] * q2) for t in zs]
        if k == 1:
            h00 = zs[0][0] * wz[0][0] + zs[0][1] * wz[0][1] + zs[0][2] * wz[0][2]
            h01 = zs[0][0] * wz[1][0] + zs[0][1] * wz[1][1] + zs[0][2] * wz[1][2]
            h11 = zs[1][0] * wz[1][0] + zs[1][1] * wz[1][1] + zs[1][2] * wz[1][2]
            det = h00 * h11 - h01 * h01
            if not (h00 > 0.0 and det > 1e-12 * (h00 + h11) ** 2):
                return None
            sv = [(h11 * rhs[0] - h01 * rhs[1]) / det, (h00 * rhs[1] - h01 * rhs[0]) / det]
        else:
            t = zs[0]
            h00 = t[0] * wz[0][0] + t[1] * wz[0][1] + t[2] * wz[0][2]
            if not h00 > 1e-9 * (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]):
                return None
            sv = [rhs[0] / h00]
        for j, t in enumerate(zs):
            d0 += sv[j] * t[0]
            d1 += sv[j] * t[1]
            d2 += sv[j] * t[2]
    q0 = wxx * d0 + wxy * d1 + wxz * d2 + r[0]
    q1 = wxy * d0 + wyy * d1 + wyz * d2 + r[1]
    q2 = wxz * d0 + wyz * d1 + wzz * d2 + r[2]
    mu = _solve_gram(g, [n[0] * q0 + n[1] * q1 + n[2] * q2 for n in normals])
    if mu is None:
        return None
    return (d0, d1, d2), mu


def _project(
    geometry: Geometry,
    p: Vec3,
    start: Vec3,
    m: float,
    zmax: float | None,
) -> Vec3 | None:
    """Local projection of p onto {gⱼ ≥ m}, starting from ``start``; None if it fails."""
    px, py, pz = p
    x, y, z = start
    if abs(z) < 1e-9:  # z = 0 is a symmetry plane of every margin: a saddle for the SQP
        z = -1e-7
    tol = 1e-12
    # 1. steepest ascent on the most violated constraint until feasible (few steps)
    for _ in range(30):
        cons = _all_constraints(geometry, x, y, z, zmax)
        j = min(range(len(cons)), key=lambda k: cons[k][0])
        gj, nx, ny, nz = cons[j]
        if gj - m >= -tol:
            break
        step = m - gj + 1e-13
        x, y, z = x + step * nx, y + step * ny, z + step * nz
    # 2. active-set SQP on min |x − p|² s.t. linearised gⱼ ≥ m; the active set is sticky
    active: list[int] = []
    mus: dict[int, float] = {}
    budget = 48  # inner iterations in all
    for it in range(30):
        if it:  # the first iteration reuses phase 1's last evaluation
            cons = _all_constraints(geometry, x, y, z, zmax)
        for k, c in enumerate(cons):
            if k not in active and c[0] - m < 1e-9 and len(active) < 3:
                active.append(k)
        w = _lagrangian_hessian(geometry, x, y, z, mus)
        nx_, ny_, nz_ = x, y, z
        for _inner in range(12):  # bounded: add/drop could otherwise cycle
            budget -= 1
            if budget < 0:  # cycling: the polish below makes the point feasible
                break
            rows = [cons[k] for k in active]
            if not rows:  # nothing active: the unconstrained step goes to p
                nx_, ny_, nz_ = px, py, pz
                mus = {}
                added = False
                for k, c in enumerate(cons):
                    lin = c[0] + c[1] * (px - x) + c[2] * (py - y) + c[3] * (pz - z)
                    if lin - m < -1e-12:
                        active.append(k)
                        added = True
                        break
                if added:
                    continue
                break
            # Newton on the KKT system with W = I − Σ μⱼ∇²gⱼ (last multipliers; I at first):
            # W dx − Nᵀμ = p − x, ∇gⱼ·dx = m − gⱼ for the active j (W = I: x' = p + Nᵀμ)
            normals = [(r[1], r[2], r[3]) for r in rows]
            cj = [m - r[0] for r in rows]
            rr = (x - px, y - py, z - pz)
            sol = _kkt_step(None, normals, rr, cj)
            if sol is not None:
                # Newton step (multipliers: the last ones, else the plain step's), inside a
                # trust region: at most 5× as long as the plain step
                if not mus:
                    est = {active[k]: sol[1][k] for k in range(len(rows))}
                    w = _lagrangian_hessian(geometry, x, y, z, est)
                newton = _kkt_step(w, normals, rr, cj)
                if newton is not None:
                    s2 = sol[0][0] ** 2 + sol[0][1] ** 2 + sol[0][2] ** 2
                    n2 = newton[0][0] ** 2 + newton[0][1] ** 2 + newton[0][2] ** 2
                    if n2 <= 25.0 * s2 + 1e-10:
                        sol = newton
            if sol is None:
                active = active[:-1]
                continue
            dxs, mu = sol
            worst = min(range(len(mu)), key=lambda k: mu[k])
            if mu[worst] < 0.0:
                del active[worst]
                continue
            nx_, ny_, nz_ = x + dxs[0], y + dxs[1], z + dxs[2]
            mus = {active[k]: mu[k] for k in range(len(rows))}
            # a linearised constraint newly violated at x'? add it
            added = False
            for k, c in enumerate(cons):
                if k in active or len(active) >= 3:
                    continue
                lin = c[0] + c[1] * (nx_ - x) + c[2] * (ny_ - y) + c[3] * (nz_ - z)
                if lin - m < -1e-12:
                    active.append(k)
                    added = True
                    break
            if not added:
                break
        if budget < 0:
            break
        dx, dy, dz = nx_ - x, ny_ - y, nz_ - z
        x, y, z = nx_, ny_, nz_
        if dx * dx + dy * dy + dz * dz < 1e-22:  # 10 pm
            break
    # 3. polish: the linearisation leaves O(step²) violations; push them in
    for _ in range(8):
        cons = _all_constraints(geometry, x, y, z, zmax)
        j = min(range(len(cons)), key=lambda k: cons[k][0])
        gj, nx, ny, nz = cons[j]
        if gj - m >= 0.0:
            return (x, y, z)
        step = m - gj + 1e-13
        x, y, z = x + step * nx, y + step * ny, z + step * nz
    return None


def nearest_reachable(
    geometry: Geometry,
    p_m: Sequence[float],
    margin_m: float = 0.0,
    *,
    z_max_m: float | None = None,
    start_m: Sequence[float] | None = None,
) -> Vec3:
    """The point nearest ``p_m`` whose workspace margin is ≥ ``margin_m`` (m, base frame).

    Returns ``p_m`` itself (as floats) when it already qualifies. Otherwise the Euclidean
    projection onto {margin ≥ margin_m} (and z ≤ z_max_m − margin_m if given), computed
    locally: steepest-ascent steps on the violated margins from the goal (unit gradients,
    so one step is exact for a tube constraint), then active-set SQP iterations of
    min ‖x − p‖² s.t. gⱼ(x) ≥ m with the analytic Hessians of the margins (Newton on the
    KKT system, inside a trust region of 5× the plain linearised step), which converge
    quadratically to a KKT point. For goals in the spindle under the base a second start,
    where the segment from the goal to the deepest axis point enters the set (bisection),
    guards against the wrong basin; the nearer result wins, the bisection point is the
    fallback. The result always satisfies the margin. Tested to be the true nearest point
    for goals up to 0.2 m outside (at the spindle's tip to within 1 mm, a 2 mm brute-force
    grid); farther out it is a local projection (up to ~2.5 cm farther than the optimum in
    tests).

    ``start_m`` (warm start, e.g. the previous control tick's result): the SQP starts there
    instead and its result is returned (no second start). For slowly moving goals it is the
    cold result (to ~1e-13 m in tests) at a fraction of the cost, except where the set is
    not convex (goals at or above the base plane, the spindle's tip): there it stays in the
    previous tick's basin, which can be nearer or farther (by cm) than the cold call's,
    and it does not jump between basins. Any finite point is accepted.
    Pure Python, medians: cold ~45-400 µs, warm ~90 µs. Raises ValueError for non-finite
    input or a margin that no point has.
    """
    px, py, pz = (float(c) for c in p_m)
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)):
        raise ValueError(f"point must be finite (m, base frame), got {tuple(p_m)!r}")
    m = float(margin_m)
    if not math.isfinite(m) or m < 0.0:
        raise ValueError(f"margin_m must be finite and >= 0, got {margin_m!r}")
    zmax = None if z_max_m is None else float(z_max_m)
    start: Vec3 | None = None
    if start_m is not None:
        sx, sy, sz = (float(c) for c in start_m)
        if not (math.isfinite(sx) and math.isfinite(sy) and math.isfinite(sz)):
            raise ValueError(f"start_m must be finite (m, base frame), got {tuple(start_m)!r}")
        start = (sx, sy, sz)

    def slack(x: float, y: float, z: float) -> float:
        return min(c[0] for c in _all_constraints(geometry, x, y, z, zmax)) - m

    inside = _min_margin(geometry, px, py, pz) - m >= 0.0
    if inside and (zmax is None or zmax - pz - m >= 0.0):
        return (px, py, pz)
    cons_p = _all_constraints(geometry, px, py, pz, zmax)
    p = (px, py, pz)
    if start is not None:
        warm = _project(geometry, p, start, m, zmax)
        if warm is not None:
            return warm
    best = _project(geometry, p, p, m, zmax)
    # In the spindle under the base (a "d_max" margin violated) the set is not convex and
    # the local projection from p can land in the wrong basin: also start from the point
    # where the segment to the deepest axis point enters the set, keep the nearer.
    inner = any(cons_p[k][0] - m < 0.0 for k in (1, 3, 5))
    if best is not None and not inner:
        return best
    ax, ay, az = deepest_axis_point(geometry)
    if zmax is not None:
        az = min(az, zmax - m - 1e-9)
    if slack(ax, ay, az) < 0.0:
        if best is not None:
            return best
        raise ValueError(f"no point of the workspace has a margin of {m} m")
    lo, hi = 0.0, 1.0  # fraction of the way from the anchor to p; lo feasible
    for _ in range(8):  # to ~4e-3 of the segment; the SQP refines from there
        mid = 0.5 * (lo + hi)
        if slack(ax + mid * (px - ax), ay + mid * (py - ay), az + mid * (pz - az)) >= 0.0:
            lo = mid
        else:
            hi = mid
    seg = (ax + lo * (px - ax), ay + lo * (py - ay), az + lo * (pz - az))
    cands = [c for c in (best, _project(geometry, p, seg, m, zmax), seg) if c is not None]
    return min(cands, key=lambda c: math.dist(c, p))
