"""The demo's plan (which runs for the asked scenarios), running it a few worlds at a time,
and the summary of the scored runs."""

from __future__ import annotations

import json
import math
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..harness import (
    DEMO_SETTLE_S,
    HarnessError,
)
from .report import plots_of
from .runs import (
    DEFAULT_SCENARIOS,
    GUST_STEP_M_S,
    OFF_POSE_SOURCE,
    DemoError,
    RunResult,
    RunSpec,
    run_one,
)
from .score import band_ratios, ratio, score_fk_vs_truth, score_hold, score_touch, score_tracking
from .tuning import config_extra, tune_for, tuning_summary

# a world this far behind real time (p99) freezes its physics and catches up in bursts
PACE_LAG_OK_MS = 50.0
RUN_OVERHEAD_S = 12.0  # a run's start-up and shutdown beyond its settle and scored window


def progress_line(
    spec: RunSpec, n: int, total: int, elapsed_s: float, done_s: list[float], parallel: int
) -> str:
    """``run 2/3: hold / mocap / thesis — 0:52 elapsed, about 1:40 left``: the time left from
    the finished runs' mean (before any has finished: settle + window + start-up), the plan
    going ``parallel`` runs at a time."""
    per_run = (
        sum(done_s) / len(done_s) if done_s else spec.settle_s + spec.duration_s + RUN_OVERHEAD_S
    )
    waves = -(-total // max(1, parallel))
    left = max(0.0, waves * per_run - elapsed_s)

    def mmss(x: float) -> str:
        return f"{int(x) // 60}:{int(x) % 60:02d}"

    tag = " (tuned)" if spec.gains == "tuned" else ""
    return (f"run {n}/{total}: {spec.scenario} / {spec.pose_source} / {spec.controller}{tag} — "
            f"{mmss(elapsed_s)} elapsed, about {mmss(left)} left")  # fmt: skip


def run_plan(
    plan: list[RunSpec],
    out: Path,
    parallel: int,
    results: dict[str, RunResult],
    progress: Any = None,
    view: str | None = None,
    **companion: Any,
) -> None:
    """Run every (world, companion, GCS) triple of the plan, ``parallel`` at a time (each
    world is its own process with the run's seed and wind); results keyed
    ``scenario-source-controller``. With ``view`` ([HOST:]PORT) every companion serves the
    live view there, one run at a time; ``companion`` (``foxglove``, ``log_format``) goes to
    every ``run_one``."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil  # noqa: F401  (imported once, before the threads)

    gate = threading.Lock() if parallel > 1 else None
    cancel = threading.Event()  # set when the caller is interrupted: every run ends at once
    lock = threading.Lock()
    t0 = time.monotonic()
    done: list[float] = []  # wall seconds of each finished run
    started = [0]

    def one(spec: RunSpec) -> RunResult:
        with lock:
            started[0] += 1
            n = started[0]
            if progress:
                progress(progress_line(spec, n, len(plan), time.monotonic() - t0, done, parallel))
        t = time.monotonic()
        try:
            if view is not None:
                companion["view"] = view
            return run_one(spec, out, start_gate=gate, cancel=cancel, **companion)
        finally:
            with lock:
                done.append(time.monotonic() - t)

    errors: list[str] = []
    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        futures = [(sp, pool.submit(one, sp)) for sp in plan]
        try:
            for _sp, f in futures:
                f.exception()  # wait here, where Ctrl-C / SIGTERM (KeyboardInterrupt) arrive
        except BaseException:
            cancel.set()  # the running runs stop their processes at once; the rest never start
            for _sp, f in futures:
                f.cancel()
            raise
        for sp, f in futures:
            key = sp.key
            try:
                results[key] = f.result()
            except HarnessError as e:
                errors.append(f"{key}: {e}")
    if errors:
        raise DemoError("; ".join(errors))


def hold_section(
    runs: dict[str, RunResult], pose_source: str, thesis_rmse_m: Any
) -> dict[str, Any]:
    """One hold table: each controller's run scored, and ours against the thesis's way and
    against off (whole error, per band, tilt part, short windows), beside Table 6.3."""
    sec: dict[str, Any] = {c: score_hold(r) for c, r in runs.items()}
    sec["pose_source"] = pose_source
    sec["thesis_table_6_3_rmse_m"] = list(thesis_rmse_m)
    sec["ratio_ours_to_thesis_way"] = ratio(sec["ours"]["rmse_m"], sec["thesis"]["rmse_m"])
    sec["ratio_ours_to_off"] = ratio(sec["ours"]["rmse_m"], sec["off"]["rmse_m"])
    sec["disturbance_rms_m"] = sec["off"]["disturbance_rms_m"]
    band_ratios(sec)
    return sec


def touch_section(runs: dict[str, RunResult]) -> dict[str, Any]:
    """The touch table: each controller's run scored against the truth's force, and ours
    against the thesis's way (force error, slip)."""
    from .touch import SET_FORCE_N, wall_spec

    sec: dict[str, Any] = {c: score_touch(r, SET_FORCE_N) for c, r in runs.items()}
    any_run = next(iter(runs.values()))
    sec["pose_source"] = any_run.spec.pose_source
    sec["wall"] = wall_spec(any_run.spec.seed, any_run.spec.touch_wall_m)
    sec["set_force_n"] = SET_FORCE_N
    lags = [sec[c]["health"]["world_pace_lag_p99_ms"] for c in runs]
    sec["worlds_kept_real_time"] = all(x is not None and x <= PACE_LAG_OK_MS for x in lags)
    for key in ("force_rmse_n", "slip_rmse_m"):
        a, b = sec["ours"].get(key), sec["thesis"].get(key)
        sec[f"ratio_ours_to_thesis_way_{key}"] = a / b if a is not None and b else math.nan
    return sec


def run_demo(
    *,
    seed: int,
    wind: str,
    duration_s: float,
    flavor: str,
    out: Path,
    scenarios: tuple[str, ...] = DEFAULT_SCENARIOS,
    progress: Any = None,
    plots: bool = True,
    imu_settle_s: float = DEMO_SETTLE_S,
    parallel: int = 1,
    view: str | None = None,
    foxglove: str | None = None,
    log_format: str = "jsonl",
    gains: str = "factory",
) -> dict[str, Any]:
    """The plan for ``scenarios`` run and scored. Every world's servos are drawn from
    ``seed``. ``gains``: factory (the servos' own), tuned (hold_world and tracking with
    each controller at the gains ``servos tune`` chose for it, as ``hold_world_tuned`` /
    ``tracking_tuned``) or both."""
    from companion.offline.analyze import THESIS_TABLES

    t_start = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "seed": seed,
        "wind": wind,
        "duration_s": duration_s,
        "flavor": flavor,
        "parallel": parallel,
        "gains": gains,
        "servo_draw": seed,
    }
    results: dict[str, RunResult] = {}
    tuned_cfg: dict[str, str] = {}
    want_tuned = gains != "factory" and ("hold_world" in scenarios or "tracking" in scenarios)
    if want_tuned:  # on the bench first, as a builder would: each controller its own gains
        summary["tuning"] = {}
        for c in ("thesis", "ours"):
            if progress:
                progress(f"tuning the servos for {c} (servos tune on a chain drawn from {seed})")
            rep = tune_for(c, seed, out / "tuning")
            tuned_cfg[c] = json.dumps(config_extra(rep))
            summary["tuning"][c] = tuning_summary(rep)
    draw = seed

    holds = [
        ("hold_world", "mocap"),
        ("hold_world_autopilot", "autopilot"),
        ("hold_world_imu_only", "imu"),
    ]
    plan: list[RunSpec] = []

    def runs(scn: str, ctls: tuple[str, ...], src: str, calib: bool = False, **kw: Any) -> None:
        plan.extend(RunSpec(scn, c, src, duration_s, seed, wind, flavor, calib, imu_settle_s,
                            servo_draw=draw, **kw) for c in ctls)  # fmt: skip

    wanted_holds = [(name, src) for name, src in holds if name in scenarios]
    if wanted_holds:
        # "off" uses no pose at all (its base-frame goal is frozen when the hold begins), so
        # one run of it serves every pose source's table. Every hold run waits the IMU
        # filter's settling time (its high-pass and gyro bias must settle before it is used)
        # so that all of them are scored over the same stretch of the seeded wind.
        runs("hold", ("off",), OFF_POSE_SOURCE)
        for name, src in reversed(wanted_holds):  # the IMU runs (slowest start) first
            if not (name == "hold_world" and gains == "tuned"):
                runs("hold", ("thesis", "ours"), src)
    if "hold_world_gust_step" in scenarios:
        runs("gust", ("off", "thesis", "ours"), "mocap")
    factory_tracking = "fk_vs_truth" in scenarios or ("tracking" in scenarios and gains != "tuned")
    if factory_tracking:
        runs("tracking", ("thesis", "ours"), "autopilot", True)
    for scn, src, name, calib in (
        ("hold", "mocap", "hold_world", False),
        ("tracking", "autopilot", "tracking", True),
    ):
        if want_tuned and name in scenarios:
            for c in ("thesis", "ours"):
                runs(scn, (c,), src, calib, gains="tuned", tuned_config=tuned_cfg[c])
    touch_src = "mocap"  # the touch's goals are on the mocap pose
    if "touch" in scenarios:
        runs("touch", ("off", "thesis", "ours"), touch_src)
    companion: dict[str, Any] = {}
    if foxglove is not None:
        companion["foxglove"] = foxglove
    if log_format != "jsonl":
        companion["log_format"] = log_format
    one_at_a_time = view is not None or foxglove is not None  # one port for every run
    run_plan(plan, out, 1 if one_at_a_time else parallel, results, progress, view, **companion)

    def run_all(scn: str, ctls: tuple[str, ...], src: str, tag: str = "") -> dict[str, RunResult]:
        return {c: results[f"{scn}-{src}-{c}{tag}"] for c in ctls}

    def tracking_section(tr: dict[str, RunResult]) -> dict[str, Any]:
        sec: dict[str, Any] = {c: score_tracking(r) for c, r in tr.items()}
        sec["off"] = dict(sec["thesis"], note="base-frame tracking: off ≡ thesis")
        sec["thesis_table_6_1_rmse_m"] = list(THESIS_TABLES["tracking"])
        sec["ratio_ours_to_table_6_1"] = ratio(
            sec["ours"]["rmse_m"], list(THESIS_TABLES["tracking"])
        )
        sec["ratio_ours_to_thesis_way"] = ratio(sec["ours"]["rmse_m"], sec["thesis"]["rmse_m"])
        sec["disturbance_rms_m"] = sec["ours"]["disturbance_rms_m"]
        sec["rmse_m"] = sec["ours"]["rmse_m"]
        return sec

    if factory_tracking:
        tr = run_all("tracking", ("thesis", "ours"), "autopilot")
        if "tracking" in scenarios and gains != "tuned":
            summary["tracking"] = tracking_section(tr)
        if "fk_vs_truth" in scenarios:
            fk = score_fk_vs_truth(tr["ours"], seed)
            fk["thesis_table_6_2_rmse_m"] = list(THESIS_TABLES["fk_vs_truth"])
            summary["fk_vs_truth"] = fk
    if want_tuned and "tracking" in scenarios:
        sec = tracking_section(run_all("tracking", ("thesis", "ours"), "autopilot", "-tuned"))
        sec["gains"] = {c: json.loads(tuned_cfg[c]) for c in ("thesis", "ours")}
        summary["tracking_tuned"] = sec
    if want_tuned and "hold_world" in scenarios:
        runs = {"off": results[f"hold-{OFF_POSE_SOURCE}-off"]}
        runs.update(run_all("hold", ("thesis", "ours"), "mocap", "-tuned"))
        sec = hold_section(runs, "mocap", THESIS_TABLES["hold_world"])
        sec["off"]["note"] = "the one run of off (it uses no pose, at the servos' own gains)"
        sec["gains"] = {c: json.loads(tuned_cfg[c]) for c in ("thesis", "ours")}
        summary["hold_world_tuned"] = sec
    for name, src in holds:
        if name not in scenarios or (name == "hold_world" and gains == "tuned"):
            continue
        runs = {"off": results[f"hold-{OFF_POSE_SOURCE}-off"]}
        runs.update(run_all("hold", ("thesis", "ours"), src))
        sec = hold_section(runs, src, THESIS_TABLES["hold_world"])
        sec["off"]["note"] = "one run of off (it uses no pose) shared by the three hold tables"
        summary[name] = sec
    if "hold_world_gust_step" in scenarios:
        runs = run_all("gust", ("off", "thesis", "ours"), "mocap")
        sec = hold_section(runs, "mocap", THESIS_TABLES["hold_world"])
        sec["gust_step_m_s"] = GUST_STEP_M_S
        summary["hold_world_gust_step"] = sec
    if "touch" in scenarios:
        summary["touch"] = touch_section(run_all("touch", ("off", "thesis", "ours"), touch_src))
    summary["elapsed_s"] = time.monotonic() - t_start
    if plots:
        summary["plots"] = plots_of(results, out)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def parallel_from_env(cpu_count: int | None = None) -> int:
    """Worlds run at a time: ``DELTA_DEMO_PARALLEL`` (1–3), else one per two cores (1–3).

    One world with its companion needs up to a core: on a 2-core 2.0 GHz Xeon VM the world
    took 62–64 % of a core and the companion 48 % at 200 Hz (``python -m sitl.bench``); three
    at a time there (1.5 per core) leave every world behind real time and the demo with
    nothing it could score."""
    cores = os.cpu_count() if cpu_count is None else cpu_count
    raw = os.environ.get("DELTA_DEMO_PARALLEL", str(max(1, min(3, (cores or 1) // 2))))
    try:
        n = int(raw)
    except ValueError:
        raise DemoError(f"DELTA_DEMO_PARALLEL must be an integer 1–3, got {raw!r}") from None
    if not 1 <= n <= 3:
        raise DemoError(f"DELTA_DEMO_PARALLEL must be an integer 1–3, got {raw!r}")
    return n
