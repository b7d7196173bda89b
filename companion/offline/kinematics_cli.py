"""The kinematics commands: ``ik``, ``fk``, ``sizing``, ``workspace`` (the maths is ``kinematics``).

Each takes ``--geometry FILE`` (TOML, see ``kinematics.geometry``; the thesis robot by
default) and ``--json``. Exit status 0 on success, 2 for an unreachable point, infeasible
joint angles or a bad geometry file (one line on stderr). ``ik`` also refuses, exit 2, an
answer the arm cannot be driven to: a joint outside ``--joint-range`` (the service's default
servo limits) or the mirror assembly mode, where the angles reach the point only with the
plate above its knees and FK of them lands elsewhere (``kinematics.fk.below_knee_plane``).
Heavy imports stay in handlers.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any, NoReturn

from drivers.cli_args import print_result

__all__ = ["register", "JOINT_RANGE_RAD"]

# The service's default servo limits (companion.config: servos.joint_min_rad, joint_max_rad).
JOINT_RANGE_RAD = (-0.6, 1.55)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--geometry", metavar="FILE", help="TOML geometry (default: thesis robot)")
    p.add_argument("--json", action="store_true", help="print JSON")


def _geometry(args: argparse.Namespace) -> Any:
    from kinematics.geometry import load_geometry

    return load_geometry(args.geometry)


def _fail(msg: str) -> NoReturn:
    """Bad input: ``delta-companion CMD: msg`` and exit 2 (companion.cli.main prints it)."""
    raise argparse.ArgumentTypeError(msg)


def _ik(args: argparse.Namespace) -> int:
    from kinematics.geometry import GeometryError
    from kinematics.ik import ik

    try:
        g = _geometry(args)
    except GeometryError as exc:
        return _fail(str(exc))
    current = None
    if args.current is not None:
        current = [math.radians(c) if args.deg else c for c in args.current]
    lo, hi = args.joint_range
    if not -math.pi <= lo < hi <= math.pi:
        return _fail(f"--joint-range must be MIN < MAX within [-pi, pi] rad, got {lo:g} {hi:g}")
    p = (args.x, args.y, args.z)
    try:
        theta = ik(g, p, current)
    except ValueError as exc:
        return _fail(str(exc))
    why = _not_drivable(g, p, theta, lo, hi)
    if why:
        return _fail(f"({args.x:g}, {args.y:g}, {args.z:g}) m: {why}")
    deg = ", ".join(f"{math.degrees(t):.4f}" for t in theta)
    text = f"theta_rad = [{', '.join(f'{t:.9f}' for t in theta)}]   ({deg} deg)"
    print_result(args, {"theta_rad": list(theta)}, text)
    return 0


def _not_drivable(g: Any, p: Any, theta: Any, lo: float, hi: float) -> str:
    """Why the arm cannot be driven to ``theta`` for point ``p``, or ""."""
    from kinematics.fk import below_knee_plane, fk_or_none

    for i, t in enumerate(theta):
        if not lo <= t <= hi:
            return (
                f"joint {i + 1} would be at {t:.4f} rad ({math.degrees(t):.1f} deg), outside "
                f"the joint range [{lo:g}, {hi:g}] rad (--joint-range)"
            )
    if not below_knee_plane(g, p, theta):
        at = fk_or_none(g, theta)
        lands = "nowhere" if at is None else "(" + ", ".join(f"{c:.4f}" for c in at) + ") m"
        return (
            "the angles reach it only with the plate above its knees (the mirror assembly "
            f"mode): FK of them lands at {lands}"
        )
    return ""


def _fk(args: argparse.Namespace) -> int:
    from kinematics.fk import fk
    from kinematics.geometry import GeometryError

    try:
        g = _geometry(args)
    except GeometryError as exc:
        return _fail(str(exc))
    theta = [args.t1, args.t2, args.t3]
    if args.deg:
        theta = [math.radians(t) for t in theta]
    try:
        p = fk(g, theta)
    except ValueError as exc:
        return _fail(str(exc))
    text = f"position_m = [{', '.join(f'{c:.9f}' for c in p)}]   (base frame, z up)"
    print_result(args, {"position_m": list(p)}, text)
    return 0


def _sizing(args: argparse.Namespace) -> int:
    from kinematics.dynamics import THESIS_MASSES
    from kinematics.geometry import GeometryError
    from kinematics.sizing import sizing_report

    try:
        g = _geometry(args)
    except GeometryError as exc:
        return _fail(str(exc))
    try:
        r = sizing_report(g, THESIS_MASSES.with_payload(args.payload_kg), n=args.grid)
    except ValueError as exc:
        return _fail(str(exc))
    if args.json:
        print(
            json.dumps(
                {
                    "static_torque_max_nm": r.static_torque_max_nm,
                    "peak_torque_nm": r.peak_torque_nm,
                    "speed_rpm": r.speed_rpm,
                    "details": r.to_dict(),
                }
            )
        )
        return 0
    print(
        f"design cube: {r.cube_side_m * 100:.0f} cm centred at z = {-r.cube_centre_depth_m} m, "
        f"{r.grid_points} grid points ({r.grid_points_outside} outside the workspace, skipped); "
        f"payload {r.payload_kg} kg"
    )
    print(
        f"static torque max   {r.static_torque_max_nm:.3f} N·m  (thesis 0.656) gravity in the "
        f"{r.static_gravity}, leg {r.static_leg} at {_pt(r.static_pose_m)}; "
        f"-z only {r.static_torque_minus_z_max_nm:.3f}"
    )
    print(
        f"peak torque         {r.peak_torque_nm:.3f} N·m  (thesis 0.905) {r.accel_m_s2} m/s² "
        f"from rest, leg {r.peak_leg} at {_pt(r.peak_pose_m)} (z <= {r.motion_z_max_m})"
    )
    print(
        f"joint speed         {r.speed_rpm:.1f} rpm    (thesis 48) for {r.plate_speed_m_s} m/s, "
        f"leg {r.speed_leg} at {_pt(r.speed_pose_m)} (z <= {r.motion_z_max_m}); "
        f"{r.speed_rpm_at_centre:.1f} rpm at the centre; whole cube {r.speed_rpm_whole_cube:.0f}"
    )
    return 0


def _pt(p: tuple[float, float, float]) -> str:
    return "(" + ", ".join(f"{c:.4f}" for c in p) + ") m"


def _workspace(args: argparse.Namespace) -> int:
    import numpy as np

    from kinematics.geometry import GeometryError
    from kinematics.workspace import deepest_axis_point, workspace_margin_batch_m

    if args.grid < 3:
        return _fail(f"--grid must be >= 3 points per axis, got {args.grid}")
    if not math.isfinite(args.z):
        return _fail(f"--z must be a finite height (m), got {args.z}")
    try:
        g = _geometry(args)
    except GeometryError as exc:
        return _fail(str(exc))
    reach = g.L_m + g.l_m + g.Rbar_m
    n = args.grid
    ax = np.linspace(-reach, reach, n)
    az = np.linspace(-(g.L_m + g.l_m), 0.0, n)
    cell = (ax[1] - ax[0]) ** 2 * (az[1] - az[0])
    volume = 0.0
    for z in az:  # slab by slab, to bound memory
        xx, yy = np.meshgrid(ax, ax, indexing="ij")
        pts = np.stack([xx, yy, np.full_like(xx, z)], axis=-1)
        volume += float((workspace_margin_batch_m(g, pts) >= 0.0).sum()) * cell
    deepest = deepest_axis_point(g)
    out: dict[str, Any] = {
        "reachable_volume_below_base_m3": volume,
        "slice_z_m": args.z,
        "deepest_axis_point_m": list(deepest),
        "geometry": g.to_dict(),
        "plot": None,
    }
    if args.plot:
        try:
            _plot(g, args.plot, args.z, volume)
        except OSError as exc:
            return _fail(f"{args.plot}: cannot write the plot ({exc.strerror or exc})")
        out["plot"] = args.plot
    text = [
        f"reachable volume below the base: {volume * 1e3:.2f} litres",
        f"deepest point of the z axis (largest margin): z = {deepest[2]:.4f} m",
        *([f"plot written to {args.plot}"] if args.plot else []),
    ]
    print_result(args, out, "\n".join(text))
    return 0


def _plot(g: Any, path: str, z_slice: float, volume_m3: float) -> None:
    """Three panels: a horizontal slice, the vertical section y = 0, the volume's boundary."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from kinematics.geometry import THESIS_GEOMETRY
    from kinematics.sizing import DESIGN_CUBE_CENTRE_DEPTH_M, DESIGN_CUBE_SIDE_M
    from kinematics.workspace import workspace_margin_batch_m

    reach = g.L_m + g.l_m + g.Rbar_m
    bottom = -(g.L_m + g.l_m) - 0.02
    a = np.linspace(-reach, reach, 241)
    zs = np.linspace(bottom, 0.08, 201)
    s, c = DESIGN_CUBE_SIDE_M / 2, -DESIGN_CUBE_CENTRE_DEPTH_M
    levels = np.arange(0.0, math.ceil(g.L_m * 100.0) + 1.0, 1.0)  # cm; the margin peaks at L
    fig = plt.figure(figsize=(17, 6))
    name = "thesis robot" if g == THESIS_GEOMETRY else "geometry"
    fig.suptitle(
        f"Delta workspace, {name}: L = {g.L_m:.4f} m, l = {g.l_m:.4f} m, "
        f"R̄ = R − r = {g.Rbar_m:.4f} m.  Reachable volume below the base: "
        f"{volume_m3 * 1e3:.1f} litres.\nColour: margin = distance to the workspace boundary "
        "(every point within it is reachable); white: out of reach.  Base frame B: x toward "
        "leg 1, z up, base at z = 0.",
        fontsize=11,
    )

    ax1 = fig.add_subplot(1, 3, 1)
    xx, yy = np.meshgrid(a, a, indexing="ij")
    m = workspace_margin_batch_m(g, np.stack([xx, yy, np.full_like(xx, z_slice)], axis=-1))
    cs = ax1.contourf(xx, yy, np.where(m >= 0, m, np.nan) * 100, levels=levels, cmap="viridis")
    ax1.contour(xx, yy, m, levels=[0.0], colors="k", linewidths=1.5)
    if c - s <= z_slice <= c + s:
        ax1.plot([-s, s, s, -s, -s], [-s, -s, s, s, -s], "r--", label="design cube (22 cm)")
    for i, alpha in enumerate((0.0, 2 * math.pi / 3, 4 * math.pi / 3)):
        hx, hy = g.R_m * math.cos(alpha), g.R_m * math.sin(alpha)
        ax1.plot(hx, hy, "k^", ms=7, label="hip joints (radius R)" if i == 0 else None)
        ax1.annotate(f"leg {i + 1}", (hx, hy), textcoords="offset points", xytext=(4, 4))
    ax1.legend(loc="lower left", fontsize=8)
    ax1.set_title(f"horizontal slice at z = {z_slice:g} m (seen from above)")
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_aspect("equal")

    ax2 = fig.add_subplot(1, 3, 2)
    xx, zz = np.meshgrid(a, zs, indexing="ij")
    m = workspace_margin_batch_m(g, np.stack([xx, np.zeros_like(xx), zz], axis=-1))
    cs = ax2.contourf(xx, zz, np.where(m >= 0, m, np.nan) * 100, levels=levels, cmap="viridis")
    ax2.contour(xx, zz, m, levels=[0.0], colors="k", linewidths=1.5)
    ax2.axhspan(0.0, zs[-1], color="0.85", alpha=0.8, zorder=2)
    ax2.axhline(0.0, color="0.3", lw=3, zorder=3)
    ax2.text(0.0, 0.04, "above the base: not used", ha="center", va="center", zorder=4)
    ax2.plot([-s, s, s, -s, -s], [c - s, c - s, c + s, c + s, c - s], "r--", label="design cube")
    ax2.axhline(z_slice, color="w", ls=":", lw=1.5, label=f"slice z = {z_slice:g} m")
    ax2.legend(loc="lower right", fontsize=8)
    fig.colorbar(
        cs,
        ax=[ax1, ax2],
        label="margin to the boundary (cm)",
        orientation="horizontal",
        fraction=0.05,
        pad=0.1,
        aspect=40,
    )
    ax2.set_title("vertical section y = 0 (through leg 1)")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("z (m)")
    ax2.set_aspect("equal")

    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    b = np.linspace(-reach, reach, 121)
    bx, by = np.meshgrid(b, b, indexing="ij")
    depths = np.linspace(bottom + 0.03, -0.01, 12)
    cmap = plt.get_cmap("viridis")
    for k, z in enumerate(depths):
        mm = workspace_margin_batch_m(g, np.stack([bx, by, np.full_like(bx, z)], axis=-1))
        if (mm >= 0.0).any():
            colour = cmap(k / (len(depths) - 1))
            ax3.contour(bx, by, mm, levels=[0.0], zdir="z", offset=z, colors=[colour])
    for zc in (c - s, c + s):  # the design cube's edges
        ax3.plot([-s, s, s, -s, -s], [-s, -s, s, s, -s], [zc] * 5, "r--", lw=1)
    for xc, yc in ((-s, -s), (s, -s), (s, s), (-s, s)):
        ax3.plot([xc, xc], [yc, yc], [c - s, c + s], "r--", lw=1)
    ax3.set_xlim(-reach, reach)
    ax3.set_ylim(-reach, reach)
    ax3.set_zlim(bottom, 0.0)
    ticks = np.round([-0.7 * reach, 0.0, 0.7 * reach], 2)
    ax3.set_xticks(ticks)
    ax3.set_yticks(ticks)
    ax3.set_title(
        f"reachable volume below the base ({volume_m3 * 1e3:.1f} L):\nits boundary at 12 depths"
    )
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)", labelpad=8)
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("ik", help="joint angles (rad) for a plate position (m, base frame)")
    p.add_argument("x", type=float, help="m, base frame (z up; the arm works at z < 0)")
    p.add_argument("y", type=float)
    p.add_argument("z", type=float)
    p.add_argument(
        "--current",
        nargs=3,
        type=float,
        metavar=("T1", "T2", "T3"),
        help="current joint angles: pick the least-travel branch (thesis eq. 3.49)",
    )
    p.add_argument("--deg", action="store_true", help="--current in degrees")
    p.add_argument(
        "--joint-range",
        nargs=2,
        type=float,
        default=JOINT_RANGE_RAD,
        metavar=("MIN", "MAX"),
        help="refuse answers with a joint outside MIN..MAX rad (default %(default)s: the "
        "service's default servo limits)",
    )
    _common(p)
    p.set_defaults(handler=_ik)

    p = subparsers.add_parser("fk", help="plate position (m, base frame) for joint angles")
    p.add_argument("t1", type=float, help="rad (degrees with --deg)")
    p.add_argument("t2", type=float)
    p.add_argument("t3", type=float)
    p.add_argument("--deg", action="store_true", help="angles in degrees")
    _common(p)
    p.set_defaults(handler=_fk)

    p = subparsers.add_parser("sizing", help="motor sizing over the design cube (thesis §4)")
    p.add_argument("--payload-kg", type=float, default=0.2, help="payload (default 0.2 kg)")
    p.add_argument("--grid", type=int, default=15, help="grid points per cube edge (15)")
    _common(p)
    p.set_defaults(handler=_sizing)

    p = subparsers.add_parser("workspace", help="reachable volume; --plot a PNG of it")
    p.add_argument("--plot", metavar="PNG", help="write a workspace slice/section/volume plot")
    p.add_argument("--z", type=float, default=-0.24, help="slice height (m, default -0.24)")
    p.add_argument("--grid", type=int, default=121, help="volume grid points per axis (121)")
    _common(p)
    p.set_defaults(handler=_workspace)
