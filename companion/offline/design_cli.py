"""`delta-companion design`: find (L, l, R̄, H) for a wanted workspace (thesis §4.1).

Exit status: 0 with a feasible design; 2 when no design within the bounds contains W
(the message lists the vertices outside) or the problem/arguments are malformed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any, TextIO

from drivers.cli_args import print_result

__all__ = ["register", "ProgressBar"]

DEFAULT_BASE_RADIUS_M = 0.0844  # thesis §4.1: R fixed at 0.0844 m, so r = R − R̄


class ProgressBar:
    """A one-line text bar on a stream (stderr), redrawn at most every ``min_interval_s``."""

    def __init__(self, stream: TextIO, *, width: int = 30, min_interval_s: float = 0.1) -> None:
        self._stream = stream
        self._width = width
        self._min_interval_s = min_interval_s
        self._last_s = -1e9
        self._t0 = time.monotonic()
        self._drawn = False
        self._last_drawn: tuple[float, float] | None = None

    def __call__(self, fraction: float, best_m4: float) -> None:
        now = time.monotonic()
        if fraction < 1.0 and now - self._last_s < self._min_interval_s:
            return
        if (fraction, best_m4) == self._last_drawn:
            return
        self._last_drawn = (fraction, best_m4)
        self._last_s = now
        n = int(round(max(0.0, min(1.0, fraction)) * self._width))
        bar = "#" * n + "-" * (self._width - n)
        self._stream.write(
            f"\rdesign [{bar}] {100 * fraction:5.1f} %  best F = {best_m4:.6g} m⁴  "
            f"{now - self._t0:5.1f} s"
        )
        self._stream.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            self._stream.write("\n")
            self._stream.flush()


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "design",
        help="find the arm's geometry (L, l, R̄, H) for a wanted workspace (thesis §4.1)",
        description=(
            "Minimise the thesis objective F = C·#(vertex, leg outside) + Σ|h_i| (m⁴) over "
            "(L, l, R̄, H) within the bounds, L < l. H is the depth of the box's centre "
            "below the base (the reading under which the thesis design is feasible)."
        ),
    )
    p.add_argument(
        "--problem",
        default="thesis",
        metavar="thesis|FILE.toml",
        help="the built-in thesis problem or a TOML problem file (default: thesis)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--method",
        choices=("de", "multistart"),
        default="de",
        help="de: differential evolution + feasible SLSQP polish (default); "
        "multistart: SLSQP from the best Sobol points",
    )
    p.add_argument(
        "--grid",
        type=int,
        metavar="N",
        help="require an N×N×N grid of W's box inside, not only its corners (N >= 2; "
        "the workspace is not convex; default: the problem's grid_per_edge, 0 for thesis)",
    )
    p.add_argument("--popsize", type=int, default=15, help="DE population per variable")
    p.add_argument("--maxiter", type=int, default=1000, help="DE generations at most")
    p.add_argument("--no-polish", action="store_true", help="skip the SLSQP polish")
    p.add_argument(
        "--base-radius",
        type=float,
        default=DEFAULT_BASE_RADIUS_M,
        metavar="R_m",
        help=f"base radius R in m, so r = R − R̄ (default {DEFAULT_BASE_RADIUS_M})",
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", metavar="OUT.png", help="draw the workspace slices with W")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar on stderr (there is none unless stderr is a terminal)",
    )
    p.add_argument(
        "--bench",
        action="store_true",
        help="benchmark the vectorised objective beside a per-candidate loop and exit",
    )
    p.add_argument(
        "--write-problem",
        metavar="FILE.toml",
        help="write the chosen problem as TOML (a template to edit) and exit",
    )
    p.set_defaults(handler=_run)


def _err(msg: str) -> int:
    print(f"delta-companion design: {msg}", file=sys.stderr)
    return 2


def _run(args: argparse.Namespace) -> int:
    import dataclasses

    from kinematics import design as dz
    from kinematics import design_problem as dp
    from kinematics.geometry import GeometryError

    try:
        problem = dp.thesis_problem() if args.problem == "thesis" else dp.load_problem(args.problem)
        if args.grid is not None:
            problem = dataclasses.replace(
                problem,
                volume=dataclasses.replace(problem.volume, grid_per_edge=args.grid),
                name=f"{problem.name}+grid{args.grid}",
            )
    except dp.DesignError as exc:
        return _err(str(exc))
    if args.write_problem:
        try:
            with open(args.write_problem, "w", encoding="utf-8") as fh:
                fh.write(dp.problem_to_toml(problem))
        except OSError as exc:
            return _err(f"{args.write_problem}: cannot write ({exc.strerror})")
        return 0
    if args.bench:
        from companion.offline.design_bench import benchmark_objective

        bench = benchmark_objective(problem)
        print_result(
            args,
            bench,
            f"objective F, {problem.volume.n_vertices} vertices × 3 legs: vectorised "
            f"{bench['vectorised_candidates_per_s']:.0f} candidates/s (batches of "
            f"{bench['batch']:.0f}), {bench['vectorised_6000_batch_candidates_per_s']:.0f}"
            f"/s (batches of 6000); per-candidate loop {bench['loop_candidates_per_s']:.0f}"
            f"/s; ratio {bench['speedup']:.1f}× (medians)",
        )
        return 0
    if not args.base_radius > 0.0:
        return _err(f"--base-radius must be > 0 m, got {args.base_radius}")
    if not 0 <= args.seed < 2**32:
        return _err(f"--seed must be an integer in [0, 2**32), got {args.seed}")

    # the bar redraws itself with \r: only for a person watching, never into a file or pipe
    bar = None if args.no_progress or not sys.stderr.isatty() else ProgressBar(sys.stderr)
    try:
        result = dz.solve(
            problem,
            seed=args.seed,
            method=args.method,
            popsize=args.popsize,
            maxiter=args.maxiter,
            polish=not args.no_polish,
            progress=bar,
        )
    except dp.InfeasibleProblemError as exc:
        if bar is not None:
            bar.close()
        if args.json:
            print(json.dumps(_infeasible_json(exc)))
        return _err(str(exc))
    except dp.DesignError as exc:
        if bar is not None:
            bar.close()
        return _err(str(exc))
    if bar is not None:
        bar.close()

    d = result.design
    try:
        geometry = d.to_geometry(args.base_radius)
    except GeometryError as exc:
        return _err(str(exc))
    thesis = dz.evaluate(problem, dp.THESIS_DESIGN)
    ratio = result.objective_m4 / thesis.objective_m4 if thesis.feasible else None
    grid_out, grid_points = dz.box_grid_check(problem, d, n=21)
    thesis_grid_out, _ = dz.box_grid_check(problem, dp.THESIS_DESIGN, n=21)
    out: dict[str, Any] = {
        "L_m": d.L_m,
        "l_m": d.l_m,
        "Rbar_m": d.Rbar_m,
        "H_m": d.H_m,
        "objective": result.objective_m4,
        "feasible": result.feasible,
        "evaluations": result.evaluations,
        "R_m": geometry.R_m,
        "r_m": geometry.r_m,
        "max_h_m4": result.evaluation.max_h_m4,
        "n_vertices": len(result.evaluation.vertices_m),
        "box_grid_points": grid_points,
        "box_grid_outside": grid_out,
        "problem": problem.name,
        "depth_reference": problem.volume.depth_reference,
        "method": result.method,
        "polished": result.polished,
        "seed": result.seed,
        "seconds": result.seconds,
        "candidates_per_s": result.candidates_per_s,
        "thesis": {
            "L_m": dp.THESIS_DESIGN.L_m,
            "l_m": dp.THESIS_DESIGN.l_m,
            "Rbar_m": dp.THESIS_DESIGN.Rbar_m,
            "H_m": dp.THESIS_DESIGN.H_m,
            "objective": thesis.objective_m4,
            "feasible": thesis.feasible,
            "ratio": ratio,
            "box_grid_outside": thesis_grid_out,
        },
    }
    if args.plot:
        from companion.offline.design_plot import plot_design

        try:
            plot_design(problem, d, args.plot, reference=dp.THESIS_DESIGN)
        except OSError as exc:
            return _err(f"{args.plot}: cannot write plot ({exc.strerror})")
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(out))
    else:
        _print_text(out, thesis.outside())
    return 0


def _print_text(out: dict[str, Any], thesis_outside: tuple[Any, ...]) -> None:
    t = out["thesis"]
    print(
        f"design for problem '{out['problem']}' (H = depth of W's {out['depth_reference']}), "
        f"method {out['method']}, seed {out['seed']}"
    )
    print(f"  {'':8}{'found':>10}  {'thesis':>10}")
    for key, label in (("L_m", "L"), ("l_m", "l"), ("Rbar_m", "R̄"), ("H_m", "H")):
        print(f"  {label + ' (m)':8}{out[key]:10.5f}  {t[key]:10.5f}")
    print(f"  R = {out['R_m']:.4f} m (chosen), r = R − R̄ = {out['r_m']:.4f} m")
    print(
        f"  objective F = {out['objective']:.6f} m⁴, all {out['n_vertices']} vertices inside "
        f"(max h = {out['max_h_m4']:.2e} m⁴)"
    )
    if t["feasible"]:
        print(
            f"  thesis design on the same objective: F = {t['objective']:.6f} m⁴ (feasible); "
            f"found / thesis = {t['ratio']:.3f}"
        )
    else:
        print(
            f"  thesis design on the same objective: F = {t['objective']:.6f} m⁴, infeasible "
            f"({len(thesis_outside)} vertices outside); no ratio"
        )
    if out["box_grid_points"]:
        print(
            f"  box grid check (21³): {out['box_grid_outside']} of "
            f"{out['box_grid_points']} points outside (thesis design: "
            f"{t['box_grid_outside']}): the workspace is not convex, see --grid"
        )
    print(
        f"  {out['evaluations']} candidates in {out['seconds']:.2f} s "
        f"({out['candidates_per_s']:.0f} candidates/s)"
        + ("" if "plot" not in out else f"; plot: {out['plot']}")
    )


def _infeasible_json(exc: Any) -> dict[str, Any]:
    d = exc.design
    return {
        "feasible": False,
        "error": "no design within the bounds was found that contains W",
        "least_violating": {"L_m": d.L_m, "l_m": d.l_m, "Rbar_m": d.Rbar_m, "H_m": d.H_m},
        "outside": [
            {"index": k, "vertex_m": list(p), "legs": list(legs), "max_h_m4": hmax}
            for k, p, legs, hmax in exc.outside
        ],
    }
