"""The arm drawn link by link: a frame per link from the measured joints, and a scene of
shapes fixed in those frames (what Foxglove's 3D panel, and rviz, shows as the robot).

Frames (children of ``base``: origin at the base centre, x toward leg 1, z up; legs at
αᵢ = 0, 2π/3, 4π/3 about z), for legs i = 1, 2, 3:

    upper_i   origin at hip i, R (cos αᵢ, sin αᵢ, 0); rotation Rz(αᵢ)·Ry(θᵢ), so its x axis
              runs along the upper link (θ = 0 horizontal, positive down) and y along the
              hip axis; the link is x ∈ [0, L]
    lower_i   origin at knee i, Kᵢ = hipᵢ + L (cos αᵢ cos θᵢ, sin αᵢ cos θᵢ, −sin θᵢ); x along
              the parallelogram to its plate joint Aᵢ = P + r (cos αᵢ, sin αᵢ, 0) (|Aᵢ − Kᵢ|
              = l), y the hip axis made normal to x; the rods are drawn along x at
              y = ±ROD_GAP_M / 2
    plate     origin at the plate centre P (FK of the measured joints), axes of base

P comes from the project's FK (``kinematics.fk``), the knees from eq. 3.28 unshifted. The
scene (``foxglove.SceneUpdate``): base and plate as triangles of radius R and r, the upper
links, the parallelograms and the drone body as a flat box (a marker only: the airframe's
size is not configured); entities never expire and follow their frames
(``frame_locked``), so a scene sent once a second keeps drawing every tick's frames.
Quaternions here are (w, x, y, z).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from kinematics.geometry import LEG_ANGLES_RAD, LEG_COS, LEG_SIN, Geometry
from kinematics.transforms import Quat, Vec3

__all__ = ["ROD_GAP_M", "LINK_FRAMES", "link_frames", "scene_entities"]

ROD_GAP_M = 0.03  # drawing only: the parallelogram's rod spacing is not in the geometry
LINK_FRAMES = tuple(f"{k}_{i}" for i in (1, 2, 3) for k in ("upper", "lower"))


def _quat_from_axes(x: Vec3, y: Vec3, z: Vec3) -> Quat:
    """The rotation whose columns are the orthonormal axes x, y, z (Shepperd's method)."""
    m00, m10, m20 = x
    m01, m11, m21 = y
    m02, m12, m22 = z
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


def link_frames(
    geometry: Geometry, theta_rad: Sequence[float], plate_base_m: Sequence[float]
) -> list[tuple[str, Vec3, Quat]]:
    """(frame, origin in base m, q_base_from_frame (w, x, y, z)) of the six link frames, in
    the order of :data:`LINK_FRAMES`, for measured joints ``theta_rad`` and the plate
    ``plate_base_m`` (FK of those joints)."""
    R, r, L = geometry.R_m, geometry.r_m, geometry.L_m
    px, py, pz = (float(c) for c in plate_base_m)
    out: list[tuple[str, Vec3, Quat]] = []
    for i in range(3):
        a, ca, sa = LEG_ANGLES_RAD[i], LEG_COS[i], LEG_SIN[i]
        th = float(theta_rad[i])
        ct, st = math.cos(th), math.sin(th)
        hip = (R * ca, R * sa, 0.0)
        h, t = 0.5 * a, 0.5 * th  # q = qz(α) ⊗ qy(θ)
        chh, shh, cth, sth = math.cos(h), math.sin(h), math.cos(t), math.sin(t)
        out.append((f"upper_{i + 1}", hip, (chh * cth, -shh * sth, chh * sth, shh * cth)))
        knee = (hip[0] + L * ca * ct, hip[1] + L * sa * ct, -L * st)
        d = (px + r * ca - knee[0], py + r * sa - knee[1], pz - knee[2])
        n = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        x = (d[0] / n, d[1] / n, d[2] / n)
        hx, hy = -sa, ca  # the hip axis, made normal to x
        dot = hx * x[0] + hy * x[1]
        y0 = (hx - dot * x[0], hy - dot * x[1], -dot * x[2])
        m = math.sqrt(y0[0] * y0[0] + y0[1] * y0[1] + y0[2] * y0[2])
        y = (y0[0] / m, y0[1] / m, y0[2] / m)
        z = (x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0])
        out.append((f"lower_{i + 1}", knee, _quat_from_axes(x, y, z)))
    return out


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict[str, Any]:
    return {
        "position": {"x": x, "y": y, "z": z},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }


def _rgba(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _lines(
    points: list[Vec3], color: dict[str, float], thickness_m: float, kind: int = 0
) -> dict[str, Any]:
    """A foxglove.LinePrimitive (kind 0 strip, 1 loop, 2 list)."""
    return {
        "type": kind,
        "pose": _pose(),
        "thickness": thickness_m,
        "scale_invariant": False,
        "points": [{"x": p[0], "y": p[1], "z": p[2]} for p in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _entity(frame: str, ident: str, **shapes: list[dict[str, Any]]) -> dict[str, Any]:
    e: dict[str, Any] = {
        "timestamp": None,  # filled per message
        "frame_id": frame,
        "id": ident,
        "lifetime": {"sec": 0, "nsec": 0},  # forever
        "frame_locked": True,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts"):
        e[kind] = shapes.get(kind, [])
    e["models"] = []
    return e


def scene_entities(geometry: Geometry) -> list[dict[str, Any]]:
    """The foxglove.SceneEntity list of the arm (``timestamp`` still None)."""
    R, r, L, l = geometry.R_m, geometry.r_m, geometry.L_m, geometry.l_m
    grey, blue, orange, green = (
        _rgba(0.55, 0.55, 0.6),
        _rgba(0.2, 0.45, 0.9),
        _rgba(0.95, 0.55, 0.1),
        _rgba(0.1, 0.75, 0.3),
    )
    tri = [(math.cos(a), math.sin(a), 0.0) for a in LEG_ANGLES_RAD]
    out = [
        _entity(
            "body",
            "body",
            cubes=[
                {
                    "pose": _pose(),
                    "size": {"x": 0.25, "y": 0.25, "z": 0.05},
                    "color": _rgba(0.3, 0.3, 0.3, 0.5),
                }
            ],
        ),
        _entity(
            "base", "base", lines=[_lines([(R * c[0], R * c[1], 0.0) for c in tri], grey, 0.008, 1)]
        ),
        _entity(
            "plate",
            "plate",
            lines=[_lines([(r * c[0], r * c[1], 0.0) for c in tri], green, 0.008, 1)],
        ),
    ]
    g = 0.5 * ROD_GAP_M
    for i in (1, 2, 3):
        out.append(
            _entity(
                f"upper_{i}",
                f"upper_{i}",
                lines=[_lines([(0.0, 0.0, 0.0), (L, 0.0, 0.0)], blue, 0.012)],
            )
        )
        rods = [
            (0.0, -g, 0.0),
            (l, -g, 0.0),
            (0.0, g, 0.0),
            (l, g, 0.0),
            (0.0, -g, 0.0),
            (0.0, g, 0.0),
            (l, -g, 0.0),
            (l, g, 0.0),
        ]
        out.append(_entity(f"lower_{i}", f"lower_{i}", lines=[_lines(rods, orange, 0.005, 2)]))
    return out
