"""IMU-only attitude EKF: the goal, the filterpy reference, ahrs cross-check, bad input."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from drivers.samples import ImuSample
from estimators.attitude_ekf import AttitudeEkf
from estimators.common import UpdateStatus
from kinematics.transforms import from_axis_angle, rotate, rotation_matrices
from sitl.bench.estimators_baseline import FilterpyEkfAlgebra
from sitl.bench.evaluate import attitude_goal, imu_samples
from sitl.bench.scenario import gusty_hover
from sitl.imu.noise import MTI_630_LIKE, NOISELESS
from tests.estimators._attitude import ekf_tilt_error_deg

GOAL_SEEDS = (1, 3, 10)  # 3 and 10: the worst cold starts mid-gust (0.50°, 0.49°)


@pytest.mark.slow
@pytest.mark.parametrize("seed", GOAL_SEEDS)
def test_goal_attitude_60s_gusty_hover_over_seeds(seed: int) -> None:
    # realistic start: 5 s on the ground aligning, 3 s take-off, then the 60 s gusty hover;
    # the RMS is over ALL of the hover (nothing excluded), the bias time from power-up
    r = attitude_goal(seed=seed, duration_s=60.0, extras=False)
    for pre in ("", "imu_only_"):  # with the device's heading, and gyro + accel alone
        assert r[f"{pre}tilt_rms_deg"] <= 0.3
        assert r[f"{pre}tilt_rms_flight_deg"] <= 0.3  # take-off included
        assert r[f"{pre}tilt_max_deg"] < 1.0
        assert r[f"{pre}gyro_bias_xy_converged_s"] <= 10.0
        assert r[f"{pre}healthy_fraction"] == 1.0
    # the device's heading holds yaw near the device's (≈ 1° class) heading; no drift
    assert r["yaw_err_max_deg"] <= abs(r["device_heading_offset_deg"]) + 1.5
    assert r["yaw_drift_max_deg"] < r["imu_only_yaw_drift_max_deg"]
    assert r["heading_updates"] > 600 and r["heading_rejected"] == 0


def _ahrs_down_error_deg(Q: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    # ahrs works in a z-up sensor frame (FLU here) and returns q_world_from_sensor
    up_flu = rotation_matrices(Q)[:, 2, :]
    down_frd = -up_flu * np.array([1.0, -1.0, -1.0])
    gt = rotation_matrices(q_true)[:, 2, :]
    return np.degrees(np.arccos(np.clip(np.sum(down_frd * gt, axis=1), -1.0, 1.0)))


@pytest.mark.slow
def test_cross_check_with_ahrs_package() -> None:
    from ahrs.filters import Mahony

    tr = gusty_hover(seed=4, duration_s=30.0, rate_hz=200.0)
    flip = np.array([1.0, -1.0, -1.0])
    errs = {}
    for name, params in (("noiseless", NOISELESS), ("mti630", MTI_630_LIKE)):
        samples, _ = imu_samples(tr, params, 9)
        acc = np.array([s.accel_m_s2 for s in samples]) * flip
        gyr = np.array([s.gyro_rad_s for s in samples]) * flip
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            q_ahrs = Mahony(gyr=gyr, acc=acc, frequency=200.0).Q
        e_ahrs = _ahrs_down_error_deg(q_ahrs, tr.q_ned_from_frd)
        e_ours = ekf_tilt_error_deg(samples, tr.q_ned_from_frd)
        k = 10 * 200
        errs[name] = (
            float(np.sqrt(np.mean(e_ahrs[k:] ** 2))),
            float(np.sqrt(np.mean(e_ours[k:] ** 2))),
        )
    # an independent filter agrees with the scenario's truth (frames, signs, rates) ...
    assert errs["noiseless"][0] < 1.0
    # ... and ours is better than it on the same data
    assert errs["mti630"][1] < errs["mti630"][0]
    assert errs["noiseless"][1] < errs["noiseless"][0]


@pytest.mark.slow
def test_fast_path_matches_filterpy_reference() -> None:
    tr = gusty_hover(seed=2, duration_s=3.0, rate_hz=200.0)
    samples, _ = imu_samples(tr, MTI_630_LIKE, 3)
    fast, ref = AttitudeEkf(), AttitudeEkf(algebra=FilterpyEkfAlgebra())
    for i, s in enumerate(samples):
        assert fast.update(s) == ref.update(s)
        if i == 5:  # a few steps in: the same algebra to rounding
            assert np.allclose(fast.q, ref.q, atol=1e-13)
            assert np.allclose(fast.P, ref.P, rtol=1e-9, atol=1e-18)
    # 600 steps of a nonlinear filter: rounding differences grow a little, no more
    assert np.allclose(fast.q, ref.q, atol=1e-6)
    assert np.allclose(fast.bias, ref.bias, atol=1e-7)
    assert np.allclose(fast.P, ref.P, rtol=1e-4, atol=1e-14)


def _imu(t: float, acc=(0.0, 0.0, -9.80665), gyr=(0.0, 0.0, 0.0), frame: str = "frd") -> ImuSample:  # type: ignore[no-untyped-def]
    return ImuSample(t, t, acc, gyr, frame, "t")


def test_bad_input_never_nan() -> None:
    f = AttitudeEkf()
    assert f.update(_imu(0.0)) == UpdateStatus.INITIALISED
    assert f.update(_imu(0.005, acc=(math.nan, 0.0, -9.8))) == UpdateStatus.REJECTED_NONFINITE
    assert f.update(_imu(0.005, gyr=(math.inf, 0.0, 0.0))) == UpdateStatus.REJECTED_NONFINITE
    assert f.update(_imu(math.nan)) == UpdateStatus.REJECTED_NONFINITE
    assert f.update(_imu(0.005)) == UpdateStatus.ACCEPTED
    assert f.update(_imu(0.005)) == UpdateStatus.DUPLICATE
    assert f.update(_imu(0.001)) == UpdateStatus.REJECTED_TIME
    assert f.update(_imu(0.010, acc=(0.0, 0.0, -30.0))) == UpdateStatus.GATED  # manoeuvre
    assert f.update(_imu(0.015, acc=(1e30, 0.0, 0.0))) in (
        UpdateStatus.GATED,
        UpdateStatus.ACCEPTED,
    )
    assert f.update("not a sample") == UpdateStatus.UNSUPPORTED
    # a gap of 5 s: coasts (covariance grows), then carries on
    p_before = f.P[0, 0]
    assert f.update(_imu(5.0)) == UpdateStatus.ACCEPTED
    assert f.P[0, 0] > p_before
    for t in (5.0, 5.001, 5.2, 60.0, math.inf, math.nan):
        e = f.estimate_at(t)
        assert all(math.isfinite(c) for c in (*e.q_ned_from_frd, *e.covariance_diag, e.age_s))
    assert not f.estimate_at(5.0).stale
    assert not f.estimate_at(5.0).healthy  # 5 s of gyro-only coasting: tilt σ too large
    assert f.estimate_at(5.5).stale  # IMU silent for 0.5 s


def test_static_tilt_and_mounting() -> None:
    # level drone, IMU mounted rolled by 30° (frame "imu"): the FRD attitude comes out level
    q_frd_from_imu = from_axis_angle((1.0, 0.0, 0.0), math.radians(30.0))
    f_frd = (0.0, 0.0, -9.80665)
    q_imu_from_frd = (q_frd_from_imu[0], -q_frd_from_imu[1], -q_frd_from_imu[2], -q_frd_from_imu[3])
    f_imu = rotate(q_imu_from_frd, f_frd)
    ekf = AttitudeEkf(q_frd_from_sensor=q_frd_from_imu)
    for i in range(400):
        ekf.update(_imu(i * 0.005, acc=f_imu, frame="imu"))
    r, p = ekf.tilt_rad()
    assert abs(r) < 1e-6 and abs(p) < 1e-6
