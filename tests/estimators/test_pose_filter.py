"""Pose filter: prediction goal, reference core, delayed/out-of-order/duplicate, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.samples import AttitudeSample, ImuSample, OdometrySample, PositionSample
from estimators.attitude_ekf import AttitudeEkf
from estimators.common import EstimatorConfigError, UpdateStatus
from estimators.imu_translation import ImuTranslation
from estimators.pose_filter import PoseFilter
from kinematics.transforms import from_axis_angle, multiply
from sitl.bench.estimators_baseline import FilterpyPvCore
from sitl.evaluate import prediction_goal


@pytest.mark.slow
def test_goal_prediction_30ms_latency_half_metre_per_second() -> None:
    r = prediction_goal(seed=3, duration_s=20.0, latency_s=0.030, drift_speed_m_s=0.5)
    assert r["max_speed_m_s"] >= 0.5
    assert r["ratio"] <= 0.3
    # without an IMU (constant-velocity model) prediction still beats the latest sample
    r2 = prediction_goal(seed=3, duration_s=20.0, use_imu=False)
    assert r2["ratio"] <= 0.3


def _imu(t: float, acc=(0.0, 0.0, -9.80665), gyr=(0.0, 0.0, 0.0)) -> ImuSample:  # type: ignore[no-untyped-def]
    return ImuSample(t, t, acc, gyr, "frd", "imu")


def _att(t: float, q=(1.0, 0.0, 0.0, 0.0)) -> AttitudeSample:  # type: ignore[no-untyped-def]
    return AttitudeSample(t, t + 0.03, q, (0.0, 0.0, 0.0), "autopilot")


def _pos(t: float, p, src: str = "ap") -> PositionSample:  # type: ignore[no-untyped-def]
    return PositionSample(t, t + 0.03, p, None, src)


def _run(pf: PoseFilter, order: list[int]) -> None:
    """IMU at 200 Hz with a 0.2 m/s² northward push; pose samples at 50 Hz, 30 ms late."""
    pf.update(_att(0.0))
    pf.update(_pos(0.0, (0.0, 0.0, -1.0)))
    poses = [
        (k * 0.02, (0.5 * 0.2 * (k * 0.02) ** 2 + 0.001 * math.sin(k), 0.0, -1.0))
        for k in range(1, 30)
    ]
    sent = 0
    for i in range(1, 140):
        t = i * 0.005
        pf.update(_imu(t, acc=(0.2, 0.0, -9.80665)))
        due = [j for j in order if poses[j][0] + 0.03 <= t and j >= 0]
        while sent < len(order) and order[sent] in due:
            j = order[sent]
            pf.update(_pos(*poses[j]))
            sent += 1


def test_out_of_order_equals_in_order() -> None:
    a, b = PoseFilter(), PoseFilter()
    order = list(range(29))
    swapped = order[:]
    for k in range(0, 28, 4):
        swapped[k], swapped[k + 1] = swapped[k + 1], swapped[k]
    _run(a, order)
    _run(b, swapped)
    ea, eb = a.estimate_at(0.7), b.estimate_at(0.7)
    assert np.allclose(ea.position_ned_m, eb.position_ned_m, atol=1e-12)
    assert np.allclose(ea.velocity_ned_m_s, eb.velocity_ned_m_s, atol=1e-12)
    assert ea.position_ned_m[0] == pytest.approx(0.5 * 0.2 * 0.7**2, abs=0.003)
    assert ea.velocity_ned_m_s[0] == pytest.approx(0.2 * 0.7, abs=0.02)


def test_fast_core_matches_filterpy_reference() -> None:
    a, b = PoseFilter(), PoseFilter(core=FilterpyPvCore())
    _run(a, list(range(29)))
    _run(b, list(range(29)))
    ea, eb = a.estimate_at(0.72), b.estimate_at(0.72)
    assert np.allclose(ea.position_ned_m, eb.position_ned_m, atol=1e-10)
    assert np.allclose(ea.velocity_ned_m_s, eb.velocity_ned_m_s, atol=1e-10)
    assert np.allclose(ea.covariance_diag, eb.covariance_diag, rtol=1e-8)


def test_duplicate_old_outlier_and_reinit() -> None:
    pf = PoseFilter(history_s=0.25)
    pf.update(_att(0.0))
    assert pf.update(_pos(0.0, (1.0, 2.0, -3.0))) == UpdateStatus.INITIALISED
    for i in range(1, 200):
        pf.update(_imu(i * 0.005))
        if i % 4 == 0 and i >= 8:
            assert pf.update(_pos(i * 0.005 - 0.03, (1.0, 2.0, -3.0))) == UpdateStatus.ACCEPTED
    before = pf.estimate_at(1.0)
    assert pf.update(_pos(196 * 0.005 - 0.03, (1.0, 2.0, -3.0))) == UpdateStatus.DUPLICATE
    assert pf.estimate_at(1.0) == before
    assert pf.update(_pos(0.2, (1.0, 2.0, -3.0))) == UpdateStatus.REJECTED_TIME  # too old
    # a 1 m jump is an outlier ... until it persists (an EKF reset upstream)
    statuses = [pf.update(_pos(0.97 + 0.002 * k, (2.0, 2.0, -3.0))) for k in range(5)]
    assert statuses[:4] == [UpdateStatus.REJECTED_OUTLIER] * 4
    assert statuses[4] == UpdateStatus.INITIALISED
    assert pf.estimate_at(0.978).position_ned_m[0] == pytest.approx(2.0, abs=1e-6)


def test_bad_input_and_silence() -> None:
    pf = PoseFilter(stale_after_s=0.25)
    assert pf.estimate_at(0.0).stale
    assert pf.update(_pos(0.0, (math.nan, 0.0, 0.0))) == UpdateStatus.REJECTED_NONFINITE
    assert pf.update(_att(0.0, q=(2.0, 0.0, 0.0, 0.0))) == UpdateStatus.REJECTED_QUATERNION
    assert pf.update(_att(0.0, q=(math.nan, 0.0, 0.0, 0.0))) == UpdateStatus.REJECTED_NONFINITE
    assert pf.update(_att(0.0, q=(1.02, 0.0, 0.0, 0.0))) == UpdateStatus.ACCEPTED  # renormalised
    assert pf.update(_pos(0.0, (0.0, 0.0, 0.0))) == UpdateStatus.INITIALISED
    assert pf.update(_imu(0.01, acc=(math.inf, 0.0, 0.0))) == UpdateStatus.REJECTED_NONFINITE
    assert pf.update(_imu(0.01)) == UpdateStatus.ACCEPTED
    assert pf.update(_imu(0.005)) == UpdateStatus.REJECTED_TIME
    assert pf.update(object()) == UpdateStatus.UNSUPPORTED
    odo = OdometrySample(
        0.02, 0.05, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (math.nan,) * 3, None, "vio"
    )  # type: ignore[arg-type]
    assert pf.update(odo) == UpdateStatus.ACCEPTED  # NaN velocity ignored, position used
    e1, e2 = pf.estimate_at(0.1), pf.estimate_at(0.4)
    assert not e1.stale and e2.stale  # silence: coast, then stale
    assert e2.covariance_diag[0] > e1.covariance_diag[0]
    for t in (0.1, 10.0, -5.0, math.inf, math.nan):
        e = pf.estimate_at(t)
        assert all(
            math.isfinite(c) for c in (*e.position_ned_m, *e.velocity_ned_m_s, *e.covariance_diag)
        )


def test_attitude_propagated_with_gyro() -> None:
    pf = PoseFilter()
    w = 0.5  # rad/s about D
    for i in range(1, 21):
        pf.update(_imu(i * 0.005, gyr=(0.0, 0.0, w)))
    q0 = from_axis_angle((1.0, 0.0, 0.0), 0.1)
    pf.update(_att(0.05, q=q0))  # 50 ms old when it arrives at 0.1
    pf.update(_pos(0.05, (0.0, 0.0, 0.0)))
    e = pf.estimate_at(0.1)
    want = multiply(q0, from_axis_angle((0.0, 0.0, 1.0), w * 0.05))
    assert np.allclose(e.q_ned_from_frd, want, atol=1e-9)


def test_stale_after_s_set_at_run_time_keeps_the_state() -> None:
    pf = PoseFilter(stale_after_s=0.25)
    assert pf.stale_after_s == 0.25
    pf.update(_att(0.0))
    pf.update(_pos(0.0, (0.3, 0.0, -1.0)))
    before = pf.estimate_at(0.2)
    assert not before.stale
    pf.set_stale_after_s(0.1)
    after = pf.estimate_at(0.2)
    assert after.stale and after.position_ned_m == before.position_ned_m
    assert not pf.estimate_at(0.09).stale
    pf.set_stale_after_s(1.0)
    assert not pf.estimate_at(0.9).stale and pf.estimate_at(1.1).stale
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(EstimatorConfigError, match="stale_after_s"):
            pf.set_stale_after_s(bad)
    assert pf.stale_after_s == 1.0  # a refused value keeps the old one


def test_imu_only_filters_stale_after_s_set_at_run_time() -> None:
    att = AttitudeEkf(stale_after_s=0.1)
    tr = ImuTranslation(attitude=att)
    for i in range(40):
        tr.update(_imu(i * 0.005))
    t_last = 39 * 0.005
    assert tr.estimate_at(t_last + 0.15).stale
    tr.set_stale_after_s(0.5)
    assert att.stale_after_s == tr.stale_after_s == 0.5
    assert not tr.estimate_at(t_last + 0.15).stale and tr.estimate_at(t_last + 0.6).stale
    assert not att.estimate_at(t_last + 0.45).stale
    with pytest.raises(EstimatorConfigError):
        att.set_stale_after_s(-0.1)
    assert tr.stale_after_s == 0.5
