"""The service's view of ``kinematics``: the same functions, with the service's policies.

There is one implementation of the Delta's kinematics, in ``kinematics/`` (thesis §3.1);
this module only adapts it to the loop (plain float tuples in and out, one error base):

- ``ik_least_travel``: ``kinematics.ik.ik`` (least travel without wrap-around: the joint
  limits lie within (−π, π], so a servo never turns through ±π to save travel), and it
  refuses angles whose plate would sit *above* its knee plane (``kinematics.fk.
  below_knee_plane``): the real arm cannot flip into that assembly mode, so such angles would
  put the plate at the mirror point, not the goal.
- ``workspace_margin_m`` / ``nearest_reachable``: ``kinematics.workspace`` with the service's
  rule that the arm works below the base (z ≤ −margin; without it the projection can return
  points above the base, where FK gives the mirror point).
- ``fk``, ``jacobian``, ``joint_rates``: ``kinematics.fk.fk`` and ``kinematics.jacobian``.

Base frame B (thesis): origin at the base centre, x toward leg 1, z up; θᵢ = 0 upper link
horizontal, positive down; metres and radians.
"""

from __future__ import annotations

from collections.abc import Sequence

from kinematics import errors as _kerr
from kinematics.fk import below_knee_plane as _below_knee_plane
from kinematics.fk import fk as _fk
from kinematics.geometry import Geometry
from kinematics.ik import ik as _ik
from kinematics.ik import ik_and_knee_out as _ik_and_knee_out
from kinematics.jacobian import LegVectors
from kinematics.jacobian import jacobian as _jacobian
from kinematics.jacobian import joint_velocity_of as _joint_velocity_of
from kinematics.transforms import Vec3
from kinematics.workspace import deepest_axis_point as _deepest_axis_point
from kinematics.workspace import nearest_reachable as _nearest_reachable
from kinematics.workspace import workspace_margin_m as _workspace_margin_m

__all__ = [
    "KinematicsError",
    "UnreachableError",
    "ik_least_travel",
    "fk",
    "jacobian",
    "joint_rates",
    "joint_rates_of",
    "workspace_margin_m",
    "nearest_reachable",
    "nearest_reachable_ik",
    "deepest_axis_point",
]


KinematicsError = _kerr.KinematicsError
UnreachableError = _kerr.UnreachableError


def _as_kin_error(exc: ValueError) -> KinematicsError:
    return exc if isinstance(exc, KinematicsError) else KinematicsError(str(exc))


def ik_least_travel(
    g: Geometry, p_m: Sequence[float], current_theta_rad: Sequence[float] | None = None
) -> Vec3:
    """Joint angles (rad) for plate position p_m (m, base frame): per leg the branch nearest
    the current angles (plain difference, no wrap), else the knee-out branch.

    Raises UnreachableError outside the workspace or where the angles would put the plate
    above its knee plane; KinematicsError for NaN/inf input.
    """
    try:
        th = _ik(g, p_m, current_theta_rad)
    except ValueError as exc:
        raise _as_kin_error(exc) from None
    if not _below_knee_plane(g, p_m, th):
        err = UnreachableError(p_m, 0)
        err.args = (
            f"point {err.point_m!r} m (base frame): the angles reaching it put the plate "
            "above its knee plane (the other assembly mode)",
        )
        raise err
    return th


def fk(g: Geometry, theta_rad: Sequence[float]) -> Vec3:
    """Plate centre (m, base frame) for joint angles (rad); KinematicsError if none."""
    try:
        return _fk(g, theta_rad)
    except ValueError as exc:
        raise _as_kin_error(exc) from None


def jacobian(g: Geometry, p_m: Sequence[float], theta_rad: Sequence[float]) -> list[list[float]]:
    """J (3×3, m/rad) with Ṗ = J θ̇ (``kinematics.jacobian.jacobian``)."""
    try:
        out: list[list[float]] = _jacobian(g, p_m, theta_rad).tolist()
    except ValueError as exc:
        raise _as_kin_error(exc) from None
    return out


def joint_rates(
    g: Geometry, p_m: Sequence[float], theta_rad: Sequence[float], v_m_s: Sequence[float]
) -> Vec3:
    """θ̇ = J⁻¹ Ṗ (rad/s) for a plate velocity (m/s, base frame); KinematicsError where a
    leg is stretched or folded (V = 0)."""
    return joint_rates_of(LegVectors(g, p_m, theta_rad), v_m_s)


def joint_rates_of(legs: LegVectors, v_m_s: Sequence[float]) -> Vec3:
    """``joint_rates`` from the pose's leg vectors (``kinematics.jacobian.LegVectors(g, p,
    θ)``), which the load feed-forward of the same pose uses too."""
    try:
        return _joint_velocity_of(legs, v_m_s)
    except ValueError as exc:
        raise _as_kin_error(exc) from None


def workspace_margin_m(g: Geometry, p_m: Sequence[float]) -> float:
    """Signed margin (m) of P to the working set (≥ 0 inside): the workspace margin, and
    points at or above the base (z ≥ 0) count as outside: the arm works below."""
    try:
        m = _workspace_margin_m(g, p_m)
    except ValueError as exc:
        raise _as_kin_error(exc) from None
    return min(m, -float(p_m[2]))


def nearest_reachable(
    g: Geometry,
    p_m: Sequence[float],
    margin_m: float,
    *,
    interior_m: Sequence[float] | None = None,
    start_m: Sequence[float] | None = None,
) -> tuple[Vec3, bool]:
    """(point, clamped): P itself when its ``workspace_margin_m`` is ≥ ``margin_m`` and IK
    reaches it with the plate below its knees, else the nearest point that has the margin
    (``kinematics.workspace.nearest_reachable`` with z_max_m = 0).

    Where that point (or P itself, inside the margin) would put the plate above its knee
    plane (a thin ring near the base plane, off axis), the result backs off toward the
    deepest point of the z axis until ``ik_least_travel`` accepts it. ``start_m`` warm-starts
    the projection (the previous tick's clamped point: consecutive goals move little, and the
    answer then stays in the same region of the non-convex workspace). ``interior_m`` is
    accepted for compatibility and unused. Raises KinematicsError for non-finite input.
    """
    p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
    try:
        q = _nearest_reachable(g, p, margin_m, z_max_m=0.0, start_m=start_m)
    except ValueError as exc:
        raise _as_kin_error(exc) from None
    if q == p and _plate_below_knees(g, q):
        return q, False
    if _plate_below_knees(g, q):
        return q, True
    return _back_off(g, q, margin_m), True


def nearest_reachable_ik(
    g: Geometry,
    p_m: Sequence[float],
    margin_m: float,
    current_theta_rad: Sequence[float],
    *,
    start_m: Sequence[float] | None = None,
) -> tuple[Vec3, bool, Vec3 | None]:
    """(point, clamped, θ): ``nearest_reachable(g, p_m, margin_m, start_m=start_m)`` and
    ``ik_least_travel(g, point, current_theta_rad)`` of its point (None where that raises),
    with one IK solve where the two share it (the knee-out branch the reachability check
    uses is the least-travel one, or is computed beside it). Raises KinematicsError for
    non-finite input."""
    p = (float(p_m[0]), float(p_m[1]), float(p_m[2]))
    try:
        q = _nearest_reachable(g, p, margin_m, z_max_m=0.0, start_m=start_m)
        th, out = _ik_and_knee_out(g, q, current_theta_rad)
    except ValueError as exc:
        if isinstance(exc, _kerr.UnreachableError) or not isinstance(exc, _kerr.KinematicsError):
            # unreachable (or a bad current angle): the two calls, each as it decides
            q, clamped = nearest_reachable(g, p, margin_m, start_m=start_m)
            return q, clamped, _ik_least_travel_or_none(g, q, current_theta_rad)
        raise _as_kin_error(exc) from None
    if not _below_knee_plane(g, q, out):
        q = _back_off(g, q, margin_m)
        return q, True, _ik_least_travel_or_none(g, q, current_theta_rad)
    if th != out and not _below_knee_plane(g, q, th):
        return q, q != p, None
    return q, q != p, th


def _ik_least_travel_or_none(
    g: Geometry, p: Sequence[float], current_theta_rad: Sequence[float]
) -> Vec3 | None:
    try:
        return ik_least_travel(g, p, current_theta_rad)
    except KinematicsError:
        return None


def _back_off(g: Geometry, q: Vec3, margin_m: float) -> Vec3:
    """Near the base plane the projection can land where the plate would sit above its knee
    plane (fk gives the mirror point there): back off toward the deepest axis point."""
    a = _deepest_axis_point(g)
    lo, hi = 0.0, 1.0
    for _ in range(24):
        mid = 0.5 * (lo + hi)
        pt = (a[0] + mid * (q[0] - a[0]), a[1] + mid * (q[1] - a[1]), a[2] + mid * (q[2] - a[2]))
        if workspace_margin_m(g, pt) >= margin_m and _plate_below_knees(g, pt):
            lo = mid
        else:
            hi = mid
    return (a[0] + lo * (q[0] - a[0]), a[1] + lo * (q[1] - a[1]), a[2] + lo * (q[2] - a[2]))


def deepest_axis_point(g: Geometry) -> Vec3:
    """The point of the z axis with the largest workspace margin (``kinematics.workspace``):
    every reachable point is in a straight line from it."""
    return _deepest_axis_point(g)


def _plate_below_knees(g: Geometry, p: Vec3) -> bool:
    try:
        return _below_knee_plane(g, p, _ik(g, p))
    except ValueError:
        return False
