"""The autopilot's estimate as the pose source: the companion reproduces it and adds nothing.

The autopilot's LOCAL_POSITION_NED is already its EKF's output (IMU, GPS/baro fused, smooth):
treating it as a noisy measurement (1 cm σ) let the companion's own filter, driven by the
autopilot's noisy, biased accelerometer between samples, wander 2.5–3 mm RMS from it — in an
ArduPilot SITL hold that made ours 1.17–1.22 × the estimate's own error carried to the plate
(the goal is ≤ 1.1; with the estimate trusted: 1.01/1.01/0.98). Here: a smooth estimate at
50 Hz (with its velocity), the attitude at 100 Hz, and an accelerometer at 100 Hz with 0.3 m/s²
noise and a 0.1 m/s² bias; the configured filter, read at 200 Hz, must stay within 1 mm RMS of
the estimate on every axis."""

from __future__ import annotations

import math
import random

from companion.config import parse_config
from companion.service import make_estimator
from drivers.samples import AttitudeSample, ImuSample, PositionSample

G = 9.80665


def _traj(t: float) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
    """Position, velocity, acceleration (NED) of a hover wandering a few cm."""
    comps = ((0.03, 0.3, 0.0), (0.02, 0.7, 1.0), (0.01, 0.5, 2.0))
    p, v, a = [], [], []
    for k in range(3):
        amp, f, ph = comps[k]
        w = 2 * math.pi * f
        p.append(amp * math.sin(w * t + ph))
        v.append(amp * w * math.cos(w * t + ph))
        a.append(-amp * w * w * math.sin(w * t + ph))
    return tuple(p), tuple(v), tuple(a)


def test_the_configured_filter_follows_the_autopilots_estimate_within_1_mm():
    est = make_estimator(parse_config({"pose": {"source": "autopilot"}}))
    rng = random.Random(3)
    bias = (0.1, -0.1, 0.1)
    err2 = [0.0, 0.0, 0.0]
    n = 0
    for k in range(20 * 200):  # 20 s of 200 Hz ticks
        t = k / 200.0
        p, v, a = _traj(t)
        if k % 2 == 0:  # IMU and attitude at 100 Hz (level: FRD = NED axes)
            f = tuple(a[i] - (G if i == 2 else 0.0) + bias[i] + rng.gauss(0, 0.3) for i in range(3))
            est.update(ImuSample(t, t, f, (0.0, 0.0, 0.0), "frd", "autopilot"))
            est.update(AttitudeSample(t, t, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "autopilot"))
        if k % 4 == 0:  # the estimate at 50 Hz
            est.update(PositionSample(t, t, p, v, "autopilot"))
        t_read = t + 0.002  # the tick reads a little ahead of the newest sample
        if t > 2.0:  # after the start
            e = est.estimate_at(t_read).position_ned_m
            want = _traj(t_read)[0]
            for i in range(3):
                err2[i] += (e[i] - want[i]) ** 2
            n += 1
    rms_mm = [1e3 * math.sqrt(s / n) for s in err2]
    assert all(r < 1.0 for r in rms_mm), rms_mm


def test_only_the_mocap_filter_fits_the_gyro_lag():
    ap = make_estimator(parse_config({"pose": {"source": "autopilot"}}))
    assert ap.lag_fit is None  # an EKF's attitude: its own lag, nothing to fit against
    mocap = make_estimator(parse_config({"pose": {"source": "mocap"}}))
    assert mocap.lag_fit is not None
    off = make_estimator(parse_config({"pose": {"source": "mocap", "mocap_imu_lag_fit": False}}))
    assert off.lag_fit is None
