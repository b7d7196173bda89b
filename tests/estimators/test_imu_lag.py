"""The gyro's lag and bias fitted from the mocap attitude (estimators.imu_lag), and the pose
filter that takes them off (estimators.pose_filter, ``imu_lag_fit``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.samples import ImuSample, OdometrySample
from estimators.common import integrate_quat
from estimators.imu_lag import MAX_LAG_S, ImuLagFit
from estimators.pose_filter import PoseFilter
from kinematics.transforms import multiply

NAN3 = (math.nan, math.nan, math.nan)


def _rates(t: float) -> tuple[float, float, float]:
    """A hover's sway: roll and pitch rates of a few hundredths of a rad/s, a slow yaw."""
    return (
        0.04 * math.sin(2 * math.pi * 0.7 * t) + 0.02 * math.sin(2 * math.pi * 1.9 * t + 1.0),
        0.04 * math.sin(2 * math.pi * 0.5 * t + 2.0) + 0.02 * math.sin(2 * math.pi * 2.3 * t),
        0.003 * math.sin(2 * math.pi * 0.2 * t),
    )


def _stream(
    lag_s: float, bias: tuple[float, float, float], seconds: float, seed: int = 1
) -> list[object]:
    """The truth integrated at 1 kHz; a gyro at 200 Hz whose data is ``lag_s`` older than its
    stamps (+ bias, 0.003 rad/s white); mocap attitude at 100 Hz (0.05° white), stamped at
    its exposure, arriving 5 ms later. Samples in arrival order."""
    rng = np.random.default_rng(seed)
    dt = 0.001
    n = int(seconds / dt)
    q = (1.0, 0.0, 0.0, 0.0)
    qs = []
    for k in range(n):
        qs.append(q)
        q = integrate_quat(q, _rates(k * dt), dt)
    out: list[tuple[float, object]] = []
    sig = math.radians(0.05)
    for k in range(0, n, 10):  # mocap
        e = rng.standard_normal(3) * sig
        dq = (1.0, 0.5 * e[0], 0.5 * e[1], 0.5 * e[2])
        qm = multiply(qs[k], dq)
        nrm = math.sqrt(sum(c * c for c in qm))
        qm = tuple(c / nrm for c in qm)
        t = k * dt
        out.append(
            (t + 0.005, OdometrySample(t, t + 0.005, (0.0, 0.0, 0.0), qm, NAN3, NAN3, "mocap"))
        )
    lag_k = int(round(lag_s / dt))
    for k in range(max(lag_k, 0), n + min(lag_k, 0), 5):  # gyro
        w = _rates((k - lag_k) * dt)
        g = tuple(w[i] + bias[i] + 0.003 * rng.standard_normal() for i in range(3))
        t = k * dt
        out.append((t, ImuSample(t, t, (0.0, 0.0, -9.80665), g, "frd", "autopilot")))
    out.sort(key=lambda r: r[0])
    return [s for _, s in out]


def _fit(samples: list[object]) -> ImuLagFit:
    f = ImuLagFit()
    for s in samples:
        if isinstance(s, ImuSample):
            f.gyro(s.t_s, s.gyro_rad_s)
        elif isinstance(s, OdometrySample):
            f.attitude(s.t_s, s.q_ned_from_frd)
    return f


@pytest.mark.parametrize("lag_s", [0.0, 0.004, 0.010, 0.020])
def test_lag_and_bias_are_fitted(lag_s: float) -> None:
    bias = (0.0015, -0.0010, 0.0008)
    f = _fit(_stream(lag_s, bias, 12.0))
    assert f.lag_s is not None
    # the filter's own convention (each rate over the interval before it) sees the 200 Hz
    # gyro half an interval early: 2.5 ms less than the data's lag
    assert f.lag_s == pytest.approx(max(lag_s - 0.0025, 0.0), abs=0.0015)
    assert f.gyro_bias_rad_s is not None
    # within the gyro noise's random walk over six 2-s windows (≈ 1e-4 rad/s)
    for got, want in zip(f.gyro_bias_rad_s, bias, strict=True):
        assert got == pytest.approx(want, abs=3e-4)


def test_nothing_reported_before_two_windows() -> None:
    f = _fit(_stream(0.010, (0.0, 0.0, 0.0), 3.0))
    assert f.lag_s is None and f.gyro_bias_rad_s is None


def test_a_gyro_ahead_of_its_stamps_is_not_moved_later() -> None:
    f = _fit(_stream(-0.010, (0.0, 0.0, 0.0), 12.0))
    assert f.lag_s == 0.0
    assert MAX_LAG_S == 0.05


def _attitude_error_rad(pf: PoseFilter, samples: list[object], t_from: float) -> float:
    """RMS of the filter's attitude at each mocap sample's arrival against the truth there."""
    dt = 0.001
    q = (1.0, 0.0, 0.0, 0.0)
    truth = {}
    for k in range(int(12.0 / dt)):
        truth[k] = q
        q = integrate_quat(q, _rates(k * dt), dt)
    errs = []
    for s in samples:
        pf.update(s)
        if isinstance(s, OdometrySample) and s.rx_t_s >= t_from:
            e = pf.estimate_at(s.rx_t_s)
            qt = truth[int(round(s.rx_t_s / dt))]
            d = multiply((qt[0], -qt[1], -qt[2], -qt[3]), e.q_ned_from_frd)
            errs.append(2.0 * math.sqrt(d[1] ** 2 + d[2] ** 2 + d[3] ** 2))
    return float(np.sqrt(np.mean(np.square(errs))))


def test_pose_filter_carries_the_attitude_better_with_the_fit() -> None:
    samples = _stream(0.010, (0.0015, -0.0010, 0.0008), 11.5, seed=3)
    kw = {"position_sigma_m": 0.0005, "attitude_smoothing_s": 0.2, "rate_fit_s": 0.03}
    off = _attitude_error_rad(PoseFilter(**kw), samples, 6.0)
    on = _attitude_error_rad(PoseFilter(**kw, imu_lag_fit=True), samples, 6.0)
    assert on < 0.7 * off
