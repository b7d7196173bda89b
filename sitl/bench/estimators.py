"""`delta-companion bench estimators`: cost of each filter per update, beside its baseline.

Fast paths (plain Python / numpy) and their filterpy reference implementations
(``sitl.bench.estimators_baseline``, passed in as ``AttitudeEkf(algebra=...)`` and
``PoseFilter(core=...)``) run on the same simulated gusty-hover data in the same process,
so the ratio is meaningful even on a busy machine. Keys (µs, median p50 and p99):

attitude_update_us_*         AttitudeEkf.update (gyro propagation + accelerometer correction)
attitude_update_ref_us_*     the same with filterpy's ExtendedKalmanFilter
attitude_update_orientation_us_*  the same with the device's orientation in every sample
                             (heading fusion at 10 Hz)
pose_imu_us_*                PoseFilter.update(ImuSample)
pose_update_us_*             PoseFilter.update(PositionSample) 30 ms late (rewind + replay)
pose_update_ref_us_*         the same on filterpy's KalmanFilter core
translation_update_us_*      ImuTranslation.update (includes its AttitudeEkf)
predict_us_*                 Predictor.base_at (estimate at now + lead, moved to the base)
tick_pose_us_*               one 200 Hz tick with autopilot pose at 50 Hz + IMU at 200 Hz
tick_imu_only_us_*           one 200 Hz tick, IMU-only (translation + attitude + predict)
tick_us_p50                  the larger of the two tick medians (goal ≤ 150 µs)

``--goals`` also measures the accuracy goals (sitl.bench.evaluate): the attitude goal on
seeds 1..``--goal-seeds`` (10: about a minute) with per-seed keys ``attitude_seed<k>_*``,
the worst case ``attitude_worst_*`` and ``attitude_goal_met_all_seeds`` (1/0).
"""

from __future__ import annotations

import argparse
import time

from companion.cli import int_in
from sitl.bench.results import add_output_options, report

__all__ = ["register", "run_bench"]


def _stats(ns: list[int]) -> tuple[float, float]:
    import numpy as np

    a = np.asarray(ns, dtype=np.float64) / 1000.0
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def run_bench(*, ticks: int = 4000, seed: int = 11) -> dict[str, float]:
    """All timing figures (see the module docstring)."""
    from drivers.samples import AttitudeSample, ImuSample, PositionSample
    from estimators.attitude_ekf import AttitudeEkf
    from estimators.imu_translation import ImuTranslation
    from estimators.pose_filter import PoseFilter
    from estimators.predictor import Predictor
    from sitl.bench.estimators_baseline import FilterpyEkfAlgebra, FilterpyPvCore
    from sitl.bench.evaluate import imu_samples
    from sitl.bench.scenario import gusty_hover
    from sitl.imu.noise import MTI_630_LIKE, OrientationErrorModel

    rate = 200.0
    tr = gusty_hover(seed=seed, duration_s=ticks / rate, rate_hz=rate, drift_speed_m_s=0.5)
    imu, _ = imu_samples(tr, MTI_630_LIKE, seed)
    n = len(imu)
    pc = time.perf_counter_ns
    out: dict[str, float] = {}

    imu_dev, _ = imu_samples(tr, MTI_630_LIKE, seed, orientation=OrientationErrorModel(seed=seed))

    def time_attitude(ref: bool, data: list[ImuSample] = imu) -> list[int]:
        f = AttitudeEkf(algebra=FilterpyEkfAlgebra() if ref else None)
        ts: list[int] = []
        for s in data:
            t0 = pc()
            f.update(s)
            ts.append(pc() - t0)
        return ts[10:]

    for key, ref in (("attitude_update", False), ("attitude_update_ref", True)):
        p50, p99 = _stats(time_attitude(ref))
        out[f"{key}_us_p50"], out[f"{key}_us_p99"] = p50, p99
    p50, p99 = _stats(time_attitude(False, imu_dev))
    out["attitude_update_orientation_us_p50"], out["attitude_update_orientation_us_p99"] = p50, p99

    lat_n = 6  # 30 ms at 200 Hz
    every = 4  # pose at 50 Hz

    def pose_samples(j: int, t_rx: float) -> tuple[AttitudeSample, PositionSample]:
        tj = float(tr.t_s[j])
        q = tuple(float(c) for c in tr.q_ned_from_frd[j])
        w = tuple(float(c) for c in tr.omega_frd_rad_s[j])
        p = tuple(float(c) for c in tr.p_ned_m[j])
        return (
            AttitudeSample(tj, t_rx, q, w, "autopilot"),  # type: ignore[arg-type]
            PositionSample(tj, t_rx, p, None, "autopilot"),  # type: ignore[arg-type]
        )

    def time_pose(ref: bool) -> tuple[list[int], list[int], list[int], list[int]]:
        pf = PoseFilter(core=FilterpyPvCore() if ref else None)
        pr = Predictor(pf)
        t_imu: list[int] = []
        t_pos: list[int] = []
        t_pred: list[int] = []
        t_tick: list[int] = []
        for i in range(n):
            t = float(tr.t_s[i])
            t0 = pc()
            pf.update(imu[i])
            t1 = pc()
            tp = 0
            if i >= lat_n and (i - lat_n) % every == 0:
                att, pos = pose_samples(i - lat_n, t)
                pf.update(att)
                t2 = pc()
                pf.update(pos)
                t3 = pc()
                tp = t3 - t2
                t_pos.append(tp)
            t4 = pc()
            pr.base_at(t)
            t5 = pc()
            t_imu.append(t1 - t0)
            t_pred.append(t5 - t4)
            t_tick.append(t5 - t0)
        return t_imu[20:], t_pos[5:], t_pred[20:], t_tick[20:]

    ti, tp, tq, tt = time_pose(False)
    for key, v in (("pose_imu", ti), ("pose_update", tp), ("predict", tq), ("tick_pose", tt)):
        out[f"{key}_us_p50"], out[f"{key}_us_p99"] = _stats(v)
    _, tpr, _, ttr = time_pose(True)
    out["pose_update_ref_us_p50"], out["pose_update_ref_us_p99"] = _stats(tpr)
    out["tick_pose_ref_us_p50"], out["tick_pose_ref_us_p99"] = _stats(ttr)

    it = ImuTranslation()
    pr2 = Predictor(it)
    t_up: list[int] = []
    t_tick2: list[int] = []
    for s in imu:
        t0 = pc()
        it.update(s)
        t1 = pc()
        pr2.base_at(s.t_s)
        t2 = pc()
        t_up.append(t1 - t0)
        t_tick2.append(t2 - t0)
    out["translation_update_us_p50"], out["translation_update_us_p99"] = _stats(t_up[10:])
    out["tick_imu_only_us_p50"], out["tick_imu_only_us_p99"] = _stats(t_tick2[10:])
    out["tick_us_p50"] = max(out["tick_pose_us_p50"], out["tick_imu_only_us_p50"])
    out["tick_us_p99"] = max(out["tick_pose_us_p99"], out["tick_imu_only_us_p99"])
    out["attitude_ref_over_fast"] = (
        out["attitude_update_ref_us_p50"] / out["attitude_update_us_p50"]
    )
    out["pose_ref_over_fast"] = out["pose_update_ref_us_p50"] / out["pose_update_us_p50"]
    out["tick_goal_us"] = 150.0
    out["ticks"] = float(n)
    return out


def run_goals(*, attitude_seeds: int = 10) -> dict[str, float]:
    """Accuracy goals. The attitude goal per seed 1..attitude_seeds: ``attitude_seed<k>_*``,
    the worst over them ``attitude_worst_*``; ``attitude_*`` alone are seed 1."""
    from sitl.bench.evaluate import attitude_goal_seeds, prediction_goal, translation_goal

    out: dict[str, float] = {}
    n = max(1, attitude_seeds)
    att = attitude_goal_seeds(tuple(range(1, n + 1)))
    for k, v in att.items():
        out[f"attitude_{k}"] = v
        if k.startswith("seed1_"):
            out[f"attitude_{k[len('seed1_') :]}"] = v
    out["attitude_goal_tilt_rms_deg"] = 0.3
    out["attitude_goal_bias_converged_s"] = 10.0
    out["attitude_goal_met_all_seeds"] = float(
        att["worst_tilt_rms_deg"] <= 0.3
        and att["worst_imu_only_tilt_rms_deg"] <= 0.3
        and att["worst_gyro_bias_xy_converged_s"] <= 10.0
        and att["worst_imu_only_gyro_bias_xy_converged_s"] <= 10.0
    )
    for k, v in prediction_goal().items():
        out[f"prediction_{k}"] = v
    for k, v in prediction_goal(use_imu=False).items():
        out[f"prediction_no_imu_{k}"] = v
    for k, v in translation_goal().items():
        out[f"translation_{k}"] = v
    return out


def _handler(args: argparse.Namespace) -> int:
    res = run_bench(ticks=args.ticks, seed=args.seed)
    if args.goals:
        res.update(run_goals(attitude_seeds=args.goal_seeds))
    return report(args, res, width=45)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "estimators", help="filter cost per update and per 200 Hz tick (and --goals accuracy)"
    )
    add_output_options(p)
    p.add_argument(
        "--ticks",
        type=int_in(10, 10_000_000),
        default=4000,
        help="200 Hz ticks to simulate (4000)",
    )
    p.add_argument("--seed", type=int_in(0, 2**32 - 1), default=11)
    p.add_argument("--goals", action="store_true", help="also measure the accuracy goals")
    p.add_argument(
        "--goal-seeds",
        type=int_in(1, 1000),
        default=10,
        help="attitude goal over seeds 1..N, per seed and worst (10; ~5-9 s per seed)",
    )
    p.set_defaults(handler=_handler)
