"""Geometric synthesis (thesis §4.1): objective, readings of H, solver, TOML, CLI."""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.offline.design_cli import ProgressBar
from kinematics.design import box_grid_check, evaluate, h_batch, objective, solve, vertices_batch_m
from kinematics.design_problem import (
    THESIS_DESIGN,
    Design,
    DesignBounds,
    DesignProblem,
    InfeasibleProblemError,
    ProblemError,
    WantedVolume,
    load_problem,
    problem_from_mapping,
    problem_to_toml,
    thesis_problem,
)
from kinematics.geometry import Geometry
from tests._proc import stop_process

REPO = Path(__file__).resolve().parents[2]


def h_notes(L: float, l: float, Rbar: float, p: tuple[float, float, float]) -> list[float]:
    """THESIS_NOTES, per point and leg: rotate (x, y) into leg i's frame, h = G² − (E² + F²)."""
    out = []
    for alpha in (0.0, 2 * math.pi / 3, 4 * math.pi / 3):
        x = math.cos(alpha) * p[0] + math.sin(alpha) * p[1]
        y = -math.sin(alpha) * p[0] + math.cos(alpha) * p[1]
        z = p[2]
        E = 2 * L * (Rbar - x)
        F = 2 * L * z
        G = (x - Rbar) ** 2 + y**2 + z**2 + L**2 - l**2
        out.append(G**2 - (E**2 + F**2))
    return out


def reach_inside(L: float, l: float, Rbar: float, p: tuple[float, float, float]) -> list[bool]:
    """Independent of h: leg i reaches P iff l lies between the nearest and farthest
    distances from P to the knee circle (centre R̄ eᵢ, radius L, in the eᵢ–z plane)."""
    out = []
    for alpha in (0.0, 2 * math.pi / 3, 4 * math.pi / 3):
        x = math.cos(alpha) * p[0] + math.sin(alpha) * p[1]
        y = -math.sin(alpha) * p[0] + math.cos(alpha) * p[1]
        rho = math.hypot(x - Rbar, p[2])
        dmin = math.hypot(rho - L, y)
        dmax = math.hypot(rho + L, y)
        out.append(dmin <= l <= dmax)
    return out


def random_designs(rng: np.random.Generator, n: int) -> np.ndarray:
    b = DesignBounds()
    lo = np.array([v[0] for v in b.as_list()])
    hi = np.array([v[1] for v in b.as_list()])
    X = lo[:, None] + (hi - lo)[:, None] * rng.random((4, n))
    X[1] = np.maximum(X[1], X[0] + 0.01)
    return X


# ------------------------------------------------------------------ the workspace function


def test_h_batch_matches_per_point_formula_and_reach_criterion() -> None:
    rng = np.random.default_rng(1)
    X = random_designs(rng, 40)
    P = rng.uniform([-0.3, -0.3, -0.5], [0.3, 0.3, 0.0], size=(40, 7, 3))
    H = h_batch(X[0], X[1], X[2], P)
    assert H.shape == (40, 7, 3)
    agree = 0
    for s in range(40):
        for k in range(7):
            p = tuple(P[s, k])
            ref = h_notes(X[0, s], X[1, s], X[2, s], p)
            np.testing.assert_allclose(H[s, k], ref, rtol=1e-12, atol=1e-15)
            geo = reach_inside(X[0, s], X[1, s], X[2, s], p)
            for i in range(3):
                if abs(H[s, k, i]) > 1e-9:  # away from the boundary the sign must agree
                    assert (H[s, k, i] <= 0) == geo[i]
                    agree += 1
    assert agree > 500


def test_h_batch_agrees_with_single_geometry_workspace_h() -> None:
    """kinematics.workspace.h/h_batch (one geometry, any point shape) call this h_batch."""
    from kinematics import workspace

    rng = np.random.default_rng(2)
    X = random_designs(rng, 25)
    P = rng.uniform([-0.3, -0.3, -0.5], [0.3, 0.3, 0.0], size=(25, 5, 3))
    H = h_batch(X[0], X[1], X[2], P)
    for s in range(25):
        geometry = Geometry(L_m=X[0, s], l_m=X[1, s], R_m=0.1, r_m=0.1 - X[2, s])
        for k in range(5):
            np.testing.assert_allclose(
                H[s, k], workspace.h(geometry, P[s, k]), rtol=1e-9, atol=1e-15
            )
        np.testing.assert_allclose(H[s], workspace.h_batch(geometry, P[s]), rtol=1e-9, atol=1e-15)


def test_thesis_volume_vertices() -> None:
    p = thesis_problem()
    V = vertices_batch_m(p, np.array([0.2]))[0]
    assert V.shape == (9, 3)
    box = V[:8]
    np.testing.assert_allclose(box.max(axis=0) - box.min(axis=0), [0.22, 0.22, 0.22])
    np.testing.assert_allclose(box.mean(axis=0), [0.0, 0.0, -0.2], atol=1e-15)
    np.testing.assert_allclose(V[8], [0.0, 0.0, -0.075])
    up = vertices_batch_m(thesis_problem("upper_face"), np.array([0.2]))[0]
    assert up[:8, 2].max() == pytest.approx(-0.2)
    assert up[:8, 2].min() == pytest.approx(-0.42)


def test_objective_is_penalty_count_plus_power_of_points() -> None:
    rng = np.random.default_rng(3)
    prob = thesis_problem()
    X = random_designs(rng, 200)
    F = objective(prob, X)
    n_feasible = 0
    for s in range(200):
        verts = vertices_batch_m(prob, X[3:4, s])[0]
        hs = [v for p in verts for v in h_notes(X[0, s], X[1, s], X[2, s], tuple(p))]
        n_out = sum(v > 0 for v in hs)
        n_feasible += n_out == 0
        assert F[s] == pytest.approx(1000.0 * n_out + sum(abs(v) for v in hs), rel=1e-12)
    assert 0 < n_feasible < 200  # both kinds were exercised


# ------------------------------------------------------------------ the two readings of H


def test_thesis_design_feasible_with_centre_reading_only() -> None:
    centre = evaluate(thesis_problem("centre"), THESIS_DESIGN)
    assert centre.feasible
    assert centre.objective_m4 == pytest.approx(0.0631, abs=5e-5)
    assert centre.penalty_term_m4 == 0.0
    # an optimum sits on the boundary: its nearest vertex is ~100x closer than the typical one
    assert -centre.max_h_m4 < 0.02 * centre.power_of_points_m4 / 27

    upper = evaluate(thesis_problem("upper_face"), THESIS_DESIGN)
    assert not upper.feasible
    out = upper.outside()
    zs = {round(p[2], 6) for _, p, _, _ in out}
    assert zs == {round(-THESIS_DESIGN.H_m - 0.22, 6)}  # the lower corners, out of reach
    assert len({k for k, *_ in out}) == 4
    assert upper.objective_m4 > 1000.0


# ------------------------------------------------------------------ solver


@pytest.mark.slow
def test_solver_beats_thesis_by_half_feasibly_and_fast() -> None:
    prob = thesis_problem()
    thesis_f = evaluate(prob, THESIS_DESIGN).objective_m4
    t = time.perf_counter()
    res = solve(prob, seed=0)
    elapsed = time.perf_counter() - t
    assert elapsed < 60.0
    ev = evaluate(prob, res.design)  # re-evaluate independently of the result's copy
    assert ev.feasible and max(max(r) for r in ev.h_m4) <= 0.0
    assert ev.objective_m4 <= 0.5 * thesis_f
    assert ev.objective_m4 == pytest.approx(res.objective_m4)
    d = res.design
    b = prob.bounds
    for name in ("L_m", "l_m", "Rbar_m", "H_m"):
        lo, hi = getattr(b, name)
        assert lo <= getattr(d, name) <= hi
    assert d.L_m < d.l_m
    assert res.evaluations > 1000 and res.candidates_per_s > 0


def test_same_seed_same_answer() -> None:
    prob = thesis_problem()
    a = solve(prob, seed=7, popsize=8, maxiter=150)
    b = solve(prob, seed=7, popsize=8, maxiter=150)
    assert a.design == b.design
    assert a.objective_m4 == b.objective_m4
    assert a.evaluations == b.evaluations


def test_multistart_method_also_feasible_and_better() -> None:
    prob = thesis_problem()
    res = solve(prob, seed=0, method="multistart", popsize=3)
    assert res.feasible
    assert res.objective_m4 < evaluate(prob, THESIS_DESIGN).objective_m4


def test_impossible_volume_lists_the_vertices_outside() -> None:
    prob = DesignProblem(volume=WantedVolume(box_size_m=(0.6, 0.6, 0.1)), name="too-wide")
    with pytest.raises(InfeasibleProblemError) as info:
        solve(prob, seed=0, popsize=8, maxiter=100)
    exc = info.value
    assert exc.outside
    for k, p, legs, hmax in exc.outside:
        assert hmax > 0.0 and legs
        assert f"vertex {k}:" in str(exc)
        # the reported vertex is indeed outside for the reported design
        d = exc.design
        assert any(not inside for inside in reach_inside(d.L_m, d.l_m, d.Rbar_m, p))


def test_explicit_vertex_list_and_fixed_depth() -> None:
    # a small tetrahedron, H fixed: the thesis design's workspace contains it
    verts = ((0.03, 0.0, 0.0), (-0.03, 0.03, 0.0), (-0.03, -0.03, 0.0), (0.0, 0.0, -0.04))
    prob = DesignProblem(
        volume=WantedVolume(vertices_m=verts),
        bounds=DesignBounds(H_m=(0.25, 0.25)),
    )
    res = solve(prob, seed=1, popsize=8, maxiter=200)
    assert res.feasible and res.design.H_m == 0.25
    assert len(res.evaluation.vertices_m) == 4


# ------------------------------------------------------------------ problem data, TOML


def test_toml_round_trip(tmp_path: Path) -> None:
    prob = DesignProblem(
        volume=WantedVolume(
            box_size_m=(0.1, 0.15, 0.12),
            margin_m=0.005,
            box_centre_xy_m=(0.01, -0.02),
            depth_reference="upper_face",
            vertices_m=((0.0, 0.0, -0.2),),
            extra_points_m=((0.0, 0.0, -0.09), (0.02, 0.0, -0.1)),
            grid_per_edge=3,
        ),
        bounds=DesignBounds(
            L_m=(0.06, 0.18), l_m=(0.1, 0.28), Rbar_m=(0.031, 0.049), H_m=(0.2, 0.3)
        ),
        penalty_m4=123.5,
        name='lab "B" arm',
    )
    path = tmp_path / "p.toml"
    path.write_text(problem_to_toml(prob), encoding="utf-8")
    back = load_problem(path)
    assert back == prob
    assert back.volume.moving_vertices_m().tolist() == prob.volume.moving_vertices_m().tolist()
    # the built-in thesis problem round-trips too
    path.write_text(problem_to_toml(thesis_problem()), encoding="utf-8")
    assert load_problem(path) == thesis_problem()


def test_hand_written_toml_with_defaults(tmp_path: Path) -> None:
    path = tmp_path / "w.toml"
    path.write_text(
        "[volume]\nbox_size_m = [0.2, 0.2, 0.2]\nmargin_m = 0.01\n"
        "extra_points_m = [[0.0, 0.0, -0.075]]\n"
    )
    prob = load_problem(path)
    assert prob.bounds == DesignBounds() and prob.penalty_m4 == 1000.0
    assert evaluate(prob, THESIS_DESIGN).objective_m4 == pytest.approx(0.0631, abs=5e-5)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"volume": {"box_size_m": [0.2, 0.2]}}, "box_size_m"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2], "margin_m": -1}}, "margin_m"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2], "depth_reference": "top"}}, "depth_reference"),
        ({"volume": {}}, "volume"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2]}, "bounds": {"L_m": [0.2, 0.1]}}, "L_m"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2]}, "bounds": {"H_m": [0.1]}}, "H_m"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2]}, "penalty_m4": 0}, "penalty_m4"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2], "colour": 1}}, "colour"),
        ({"volume": {"extra_points_m": [[0, 0, "x"]]}}, "extra_points_m"),
        ({"volume": {"box_size_m": [0.2, 0.2, 0.2], "grid_per_edge": 1}}, "grid_per_edge"),
        (
            {
                "volume": {"box_size_m": [0.2, 0.2, 0.2]},
                "bounds": {"L_m": [0.2, 0.3], "l_m": [0.05, 0.1]},
            },
            "L < l",
        ),
    ],
)
def test_bad_problem_names_the_field(data: dict, field: str) -> None:
    with pytest.raises(ProblemError, match=field):
        problem_from_mapping(data)


def test_design_to_geometry_uses_base_radius() -> None:
    g = Design(0.15, 0.25, 0.04, 0.2).to_geometry(0.0844)
    assert g.r_m == pytest.approx(0.0444) and g.Rbar_m == pytest.approx(0.04)


def test_progress_bar_draws_on_its_stream() -> None:
    s = io.StringIO()
    bar = ProgressBar(s, width=10, min_interval_s=0.0)
    bar(0.5, 0.04)
    bar(1.0, 0.03)
    bar.close()
    text = s.getvalue()
    assert "[#####-----]" in text and "[##########]" in text and text.endswith("\n")


# ------------------------------------------------------------------ CLI (real subprocesses)


def _cli(
    *args: str, timeout_s: float = 60.0, tty_stderr: bool = False
) -> subprocess.CompletedProcess[str]:
    """``design ARGS`` in a real process; with ``tty_stderr`` its stderr is a terminal (a pty)."""
    env = dict(os.environ, MPLBACKEND="Agg")
    master = slave = -1
    if tty_stderr:
        master, slave = os.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "design", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=slave if tty_stderr else subprocess.PIPE,
        text=True,
    )
    chunks: list[bytes] = []
    reader = None
    if tty_stderr:
        os.close(slave)

        def drain() -> None:
            while True:
                try:
                    data = os.read(master, 4096)
                except OSError:  # EIO: the process closed the terminal
                    return
                if not data:
                    return
                chunks.append(data)

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        stop_process(proc)
        if reader is not None:
            reader.join(5.0)
            os.close(master)
    if tty_stderr:
        err = b"".join(chunks).decode("utf-8", errors="replace")
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.slow
def test_cli_thesis_json_and_plot(tmp_path: Path) -> None:
    png = tmp_path / "ws.png"
    r = _cli("--problem", "thesis", "--seed", "3", "--json", "--plot", str(png), tty_stderr=True)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("L_m", "l_m", "Rbar_m", "H_m", "objective", "feasible", "evaluations"):
        assert key in out
    assert out["feasible"] is True
    assert out["objective"] <= 0.5 * out["thesis"]["objective"]
    assert out["r_m"] == pytest.approx(0.0844 - out["Rbar_m"])
    assert "\rdesign [" in r.stderr  # the bar went to the terminal, not into the JSON
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_cli_impossible_volume_exits_2(tmp_path: Path) -> None:
    path = tmp_path / "big.toml"
    path.write_text('name = "big"\n[volume]\nbox_size_m = [0.6, 0.6, 0.1]\n')
    r = _cli("--problem", str(path), "--seed", "0", "--popsize", "8", "--maxiter", "100")
    assert r.returncode == 2
    assert "no geometry within the bounds" in r.stderr
    assert "vertex 0:" in r.stderr and "outside leg" in r.stderr
    assert r.stdout == ""  # no silent (or any) design printed
    assert "\r" not in r.stderr and "design [" not in r.stderr  # no bar into a pipe


@pytest.mark.slow
@pytest.mark.parametrize("args", [("--seed", "-1"), ("--seed", str(2**32))])
def test_cli_bad_seed_exits_2_one_line(args: tuple[str, str]) -> None:
    r = _cli("--problem", "thesis", "--no-progress", *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "--seed" in r.stderr


def test_tiny_budget_restarts_from_the_violation_search_instead_of_giving_up() -> None:
    # 5 candidates, 1 generation: DE ends infeasible; W is feasible, so solve must not raise
    res = solve(thesis_problem(), seed=0, popsize=1, maxiter=1, polish=False)
    assert res.feasible and "restarted" in res.message


def test_write_problem_template_reads_back(tmp_path: Path) -> None:
    import argparse

    from companion.offline import design_cli

    parser = argparse.ArgumentParser()
    design_cli.register(parser.add_subparsers())
    path = tmp_path / "t.toml"
    args = parser.parse_args(["design", "--problem", "thesis", "--write-problem", str(path)])
    assert args.handler(args) == 0
    assert load_problem(path) == thesis_problem()
    bad = tmp_path / "bad.toml"
    bad.write_text("[volume]\nbox_size_m = 3\n")
    args = parser.parse_args(["design", "--problem", str(bad), "--no-progress"])
    assert args.handler(args) == 2


@pytest.mark.slow
def test_corners_inside_do_not_mean_the_box_is_and_grid_fixes_it() -> None:
    import dataclasses

    prob = thesis_problem()
    assert evaluate(prob, THESIS_DESIGN).feasible
    thesis_out, n = box_grid_check(prob, THESIS_DESIGN, n=21)
    assert n == 21**3 and thesis_out > 0  # the hollow near the axis cuts the upper face
    gridded = dataclasses.replace(prob, volume=dataclasses.replace(prob.volume, grid_per_edge=9))
    assert gridded.volume.n_vertices == 9**3 + 1
    assert not evaluate(gridded, THESIS_DESIGN).feasible
    res = solve(gridded, seed=0, popsize=8, maxiter=300)
    assert res.feasible
    out, _ = box_grid_check(prob, res.design, n=21)
    assert out < thesis_out
