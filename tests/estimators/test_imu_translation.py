"""IMU-only translation: settling, a tone in the band, gaps, bad input (the band goal on
the plate: tests/sitl/test_imu_hold.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.samples import ImuSample
from estimators.imu_translation import ImuTranslation
from sitl.bench.scenario import band_recovery


def _imu(t: float, acc=(0.0, 0.0, -9.80665)) -> ImuSample:  # type: ignore[no-untyped-def]
    return ImuSample(t, t, acc, (0.0, 0.0, 0.0), "frd", "t")


def test_settling_takes_the_start_bias_out_and_gates_the_estimate() -> None:
    # a vertical accelerometer bias from the start (tilt cannot explain a wrong |a|): not
    # healthy while settling, and then no motion at all from it
    it = ImuTranslation(settle_s=2.0)
    for i in range(4 * 200):
        t = i * 0.005
        it.update(_imu(t, acc=(0.0, 0.0, -9.80665 + 0.05)))
        e = it.estimate_at(t)
        assert e.healthy == (t >= 2.0)
        assert abs(e.position_ned_m[2]) < 1e-6
    # nothing moves: on every axis the motion seen is below the estimate's own noise, so the
    # run-time gain is zero, and the reported position variance is what the noise would add
    assert it.axis_gain == (0.0, 0.0, 0.0)
    assert e.covariance_diag[:3] == (0.0, 0.0, 0.0)


@pytest.mark.slow
def test_sinusoid_in_band_followed() -> None:
    it = ImuTranslation(gain=1.0)
    f, amp = 1.0, 0.01
    w = 2 * math.pi * f
    est, tru = [], []
    for i in range(40 * 200):
        t = i * 0.005
        # x = amp (1 − cos ωt): starts at rest, so only the DC part is a transient
        it.update(_imu(t, acc=(amp * w * w * math.cos(w * t), 0.0, -9.80665)))
        if t >= 20.0:
            est.append(it.estimate_at(t).position_ned_m[0])
            tru.append(-amp * math.cos(w * t))
    # what the band filter's response says is recovered of a tone, through the attitude
    # filter and the settling
    want = 1.0 - abs(1.0 - it.band.response(f, 0.005))
    assert want > 0.5
    assert abs(band_recovery(np.array(tru), np.array(est), 200.0) - want) < 0.03


def test_gap_restarts_and_bad_input() -> None:
    it = ImuTranslation(max_gap_s=0.1, settle_s=0.5)
    for i in range(400):  # at rest, then a push north
        it.update(_imu(i * 0.005, acc=(0.3 if i > 200 else 0.0, 0.0, -9.80665)))
    assert it.estimate_at(2.0).position_ned_m[0] != 0.0
    # the pushed axis' motion is far above the noise (gain near 1), the others saw none
    w = it.axis_gain
    assert w[0] > 0.9 and w[1] == 0.0 and w[2] == 0.0
    n_var = it.noise_var_ned_m2[0]
    assert 0.0 < it.estimate_at(2.0).covariance_diag[0] < 1e-4 and 1e-8 < n_var < 1e-5
    it.update(_imu(5.0))
    assert it.estimate_at(5.0).position_ned_m == (0.0, 0.0, 0.0)
    it.update(_imu(5.005, acc=(math.nan, 0.0, 0.0)))
    it.update(_imu(4.0))
    for t in (5.0, 6.0, math.inf, math.nan):
        e = it.estimate_at(t)
        assert all(math.isfinite(c) for c in (*e.position_ned_m, *e.velocity_ned_m_s))
    assert e.position_kind == "highpass"
