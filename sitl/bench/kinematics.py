"""``delta-companion bench kinematics``: IK/FK timings beside their baselines, one run.

Baseline: ``sitl.bench.kinematics_baseline``, the thesis's equations written plainly, one point at a
time (pure Python, tangent half-angle, a loop over the legs and the 8 combinations); also
the same per point with small numpy arrays. All figures are medians of repeated timings
(``time.perf_counter``); the points are uniform in the 20 cm design cube (all reachable).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

from companion.cli import int_in
from sitl.bench.results import add_output_options, report

__all__ = ["register", "run_benchmark"]


def _median_s(fn: Callable[[], object], repeat: int, number: int = 1) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return statistics.median(times)


def run_benchmark(points: int = 1_000_000, repeat: int = 7, seed: int = 1) -> dict[str, Any]:
    """Run the kinematics benchmark; returns the JSON-able figures."""
    import numpy as np

    from kinematics.fk import fk, fk_batch
    from kinematics.geometry import THESIS_GEOMETRY as g
    from kinematics.ik import ik, ik_batch
    from sitl.bench.kinematics_baseline import (
        fk_baseline,
        fk_loop,
        ik_baseline,
        ik_loop,
        ik_numpy_per_point,
    )

    rng = np.random.default_rng(seed)
    pts = rng.uniform((-0.1, -0.1, -0.29), (0.1, 0.1, -0.1), size=(points, 3))
    p = tuple(float(c) for c in pts[0])
    cur = (0.4, 0.5, 0.6)
    n_scalar = 20_000
    ik_us = _median_s(lambda: ik(g, p), repeat * 2, n_scalar) * 1e6
    ik_cur_us = _median_s(lambda: ik(g, p, cur), repeat * 2, n_scalar) * 1e6
    theta = ik(g, p)
    fk_us = _median_s(lambda: fk(g, theta), repeat * 2, n_scalar) * 1e6
    ik_base_us = _median_s(lambda: ik_baseline(g, p), repeat, n_scalar // 4) * 1e6
    ik_base_cur_us = _median_s(lambda: ik_baseline(g, p, cur), repeat, n_scalar // 4) * 1e6
    ik_np_us = _median_s(lambda: ik_numpy_per_point(g, p), repeat, 500) * 1e6
    fk_base_us = _median_s(lambda: fk_baseline(g, theta), repeat, n_scalar // 4) * 1e6

    ik_batch(g, pts)  # warm the allocator (first-touch page faults)
    ik_b_s = _median_s(lambda: ik_batch(g, pts), repeat)
    ik_b_cur_s = _median_s(lambda: ik_batch(g, pts, cur), repeat)
    thetas = ik_batch(g, pts)
    fk_batch(g, thetas)
    fk_b_s = _median_s(lambda: fk_batch(g, thetas), repeat)
    n_base = min(points, 20_000)
    sub = pts[:n_base]
    ik_loop_s = _median_s(lambda: ik_loop(g, sub), 3) * points / n_base
    fk_loop_s = _median_s(lambda: fk_loop(g, thetas[:n_base]), 3) * points / n_base
    scalar_loop_s = _median_s(lambda: [ik(g, q) for q in sub.tolist()], 3) * points / n_base

    # the fast paths must agree with the baseline on what they computed
    agree_ik = float(np.abs(ik_loop(g, sub[:2000]) - thetas[:2000]).max())
    agree_fk = float(np.abs(fk_loop(g, thetas[:2000]) - pts[:2000]).max())
    return {
        "ik_scalar_us": ik_us,
        "ik_scalar_least_travel_us": ik_cur_us,
        "ik_batch_points_per_s": points / ik_b_s,
        "ik_batch_least_travel_points_per_s": points / ik_b_cur_s,
        "ik_batch_speedup": ik_loop_s / ik_b_s,
        "fk_scalar_us": fk_us,
        "fk_batch_points_per_s": points / fk_b_s,
        "fk_batch_speedup": fk_loop_s / fk_b_s,
        "baseline_ik_per_point_us": ik_base_us,
        "baseline_ik_least_travel_per_point_us": ik_base_cur_us,
        "baseline_ik_numpy_per_point_us": ik_np_us,
        "baseline_fk_per_point_us": fk_base_us,
        "baseline_ik_points_per_s": points / ik_loop_s,
        "baseline_fk_points_per_s": points / fk_loop_s,
        "ik_batch_speedup_vs_numpy_per_point": ik_np_us * 1e-6 * points / ik_b_s,
        "ik_batch_speedup_vs_fast_scalar_loop": scalar_loop_s / ik_b_s,
        "ik_scalar_speedup_vs_baseline": ik_base_us / ik_us,
        "max_abs_diff_ik_rad": agree_ik,
        "max_abs_diff_fk_m": agree_fk,
        "points": points,
        "baseline_points_timed": n_base,
        "repeat": repeat,
    }


def _handler(args: argparse.Namespace) -> int:
    r = run_benchmark(points=args.points, repeat=args.repeat)
    return report(args, r)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "kinematics", help="IK/FK scalar latency and batch throughput vs a per-point baseline"
    )
    p.add_argument("--points", type=int_in(1000), default=1_000_000, help="batch size (1,000,000)")
    p.add_argument("--repeat", type=int_in(1), default=7, help="timed repetitions (median)")
    add_output_options(p)
    p.set_defaults(handler=_handler)
