"""AttitudeEkf with the device's own orientation: initialisation, heading fusion, gating."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from drivers.samples import ImuSample
from estimators.attitude_ekf import AttitudeEkf
from estimators.common import UpdateStatus
from kinematics.transforms import (
    conjugate,
    from_axis_angle,
    from_euler_zyx,
    multiply,
    rotate,
    to_euler_zyx,
)
from sitl.bench.estimators_baseline import FilterpyEkfAlgebra
from sitl.bench.evaluate import imu_samples
from sitl.bench.scenario import gusty_hover
from sitl.imu.noise import MTI_630_LIKE, OrientationErrorModel
from tests.estimators._attitude import ekf_tilt_error_deg

G = 9.80665
RATE = 200.0
DT = 1.0 / RATE


def _level(t: float, yaw_dev_deg: float | None, bias_z: float = 0.0) -> ImuSample:
    q = None if yaw_dev_deg is None else from_euler_zyx(0.0, 0.0, math.radians(yaw_dev_deg))
    return ImuSample(t, t, (0.0, 0.0, -G), (0.0, 0.0, bias_z), "frd", "t", q)


def _yaw_deg(ekf: AttitudeEkf) -> float:
    return math.degrees(to_euler_zyx(ekf.q)[2])


@pytest.mark.slow
def test_heading_holds_yaw_and_estimates_vertical_bias() -> None:
    # level, still drone, true yaw 30°, vertical gyro bias 0.2 °/s (the IMU-only yaw drift)
    bz = math.radians(0.2)
    fused, bare = AttitudeEkf(), AttitudeEkf(heading_sigma_rad=None)
    n = int(40.0 * RATE)
    for i in range(n):
        s = _level(i * DT, 30.0, bz)
        fused.update(s)
        bare.update(replace(s, q_orientation=None))
    assert abs(_yaw_deg(fused) - 30.0) < 0.2
    assert fused.bias[2] == pytest.approx(bz, abs=math.radians(0.01))
    assert fused.heading_updates >= 399 and fused.heading_rejected == 0
    # without it the yaw drifts by bias × time (0.2 °/s × 40 s = 8°)
    assert abs(_yaw_deg(bare)) == pytest.approx(8.0, abs=0.3)
    assert bare.heading_updates == 0
    # tilt untouched by the heading updates
    r, p = fused.tilt_rad()
    assert abs(r) < 1e-6 and abs(p) < 1e-6


@pytest.mark.slow
def test_heading_gate_rejects_a_disturbance_then_realigns_when_it_persists() -> None:
    ekf = AttitudeEkf(heading_realign_after=30)  # 30 × 0.1 s = 3 s of rejections in a row
    t = 0.0
    for _ in range(int(10 * RATE)):
        ekf.update(_level(t, 30.0))
        t += DT
    assert abs(_yaw_deg(ekf) - 30.0) < 0.2
    # 1 s magnetic disturbance: the device says 90°; the gate rejects it, yaw stays put
    for _ in range(int(1 * RATE)):
        ekf.update(_level(t, 90.0))
        t += DT
    assert ekf.heading_rejected >= 9 and ekf.heading_realigned == 0  # init was aligned
    assert abs(_yaw_deg(ekf) - 30.0) < 0.2
    for _ in range(int(2 * RATE)):
        ekf.update(_level(t, 30.0))
        t += DT
    # the device's heading really changed (re-initialised): after 3 s the yaw follows it
    for _ in range(int(3.5 * RATE)):
        ekf.update(_level(t, -100.0))
        t += DT
    assert ekf.heading_realigned == 1
    assert abs(_yaw_deg(ekf) + 100.0) < 0.5
    for t2 in (t, t + 0.01):
        e = ekf.estimate_at(t2)
        assert all(math.isfinite(c) for c in (*e.q_ned_from_frd, *e.covariance_diag))


def test_first_heading_aligns_yaw_when_started_without_one() -> None:
    ekf = AttitudeEkf()
    assert ekf.update(_level(0.0, None)) == UpdateStatus.INITIALISED
    assert not ekf.heading_aligned and _yaw_deg(ekf) == 0.0
    for i in range(1, 40):
        ekf.update(_level(i * DT, 135.0))
    assert ekf.heading_aligned and abs(_yaw_deg(ekf) - 135.0) < 0.1


def test_bad_orientation_is_ignored_not_fatal() -> None:
    ekf = AttitudeEkf()
    bad = ImuSample(0.0, 0.0, (0.0, 0.0, -G), (0.0, 0.0, 0.0), "frd", "t", (math.nan, 0, 0, 1))
    assert ekf.update(bad) == UpdateStatus.INITIALISED  # from the accelerometer instead
    assert not ekf.heading_aligned
    far = ImuSample(0.005, 0.005, (0.0, 0.0, -G), (0.0, 0.0, 0.0), "frd", "t", (2.0, 0, 0, 0))
    assert ekf.update(far) == UpdateStatus.ACCEPTED  # non-unit: orientation dropped
    assert not ekf.heading_aligned and ekf.heading_updates == 0


def test_init_from_mounted_device_orientation() -> None:
    # IMU mounted rolled 30° (frame "imu"); drone at roll 5°, pitch −3°, yaw 70°
    q_frd_from_imu = from_axis_angle((1.0, 0.0, 0.0), math.radians(30.0))
    q_ned_from_frd = from_euler_zyx(math.radians(5.0), math.radians(-3.0), math.radians(70.0))
    q_ned_from_imu = multiply(q_ned_from_frd, q_frd_from_imu)
    f_imu = rotate(conjugate(q_ned_from_imu), (0.0, 0.0, -G))
    ekf = AttitudeEkf(q_frd_from_sensor=q_frd_from_imu)
    s = ImuSample(0.0, 0.0, f_imu, (0.0, 0.0, 0.0), "imu", "t", q_ned_from_imu)
    assert ekf.update(s) == UpdateStatus.INITIALISED
    assert ekf.heading_aligned
    assert np.allclose(ekf.q, q_ned_from_frd, atol=1e-12) or np.allclose(
        ekf.q, [-c for c in q_ned_from_frd], atol=1e-12
    )
    for i in range(1, 400):
        ekf.update(replace(s, t_s=i * DT, rx_t_s=i * DT))
    r, p, y = to_euler_zyx(ekf.q)
    assert (math.degrees(r), math.degrees(p), math.degrees(y)) == pytest.approx(
        (5.0, -3.0, 70.0), abs=1e-4
    )


@pytest.mark.slow
def test_cold_start_mid_gust_from_device_orientation() -> None:
    # the companion restarts in the air: one accelerometer sample is linear acceleration/g
    # off (seed 3: the worst, 0.50° RMS over 60 s); the device's orientation is 0.2°-class
    tr = gusty_hover(seed=3, duration_s=20.0, rate_hz=RATE)
    smp, _ = imu_samples(tr, MTI_630_LIKE, 103, orientation=OrientationErrorModel(seed=3))
    errs = {}
    for key, data in (("accel", [replace(s, q_orientation=None) for s in smp]), ("dev", smp)):
        e = ekf_tilt_error_deg(data, tr.q_ned_from_frd)
        errs[key] = (float(np.sqrt(np.mean(e[:200] ** 2))), float(np.sqrt(np.mean(e**2))))
    assert errs["accel"][0] > 1.0  # the shortfall this init removes ...
    assert errs["dev"][0] < 0.5  # ... first second from the device's orientation
    assert errs["dev"][1] <= 0.3


def test_fast_and_reference_agree_with_heading_fusion() -> None:
    tr = gusty_hover(seed=2, duration_s=2.0, rate_hz=RATE)
    smp, _ = imu_samples(tr, MTI_630_LIKE, 3, orientation=OrientationErrorModel(seed=2))
    fast, ref = AttitudeEkf(), AttitudeEkf(algebra=FilterpyEkfAlgebra())
    for s in smp:
        assert fast.update(s) == ref.update(s)
    assert fast.heading_updates == ref.heading_updates >= 19
    assert np.allclose(fast.q, ref.q, atol=1e-6)
    assert np.allclose(fast.P, ref.P, rtol=1e-4, atol=1e-14)
