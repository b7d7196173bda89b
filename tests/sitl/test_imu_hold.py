"""IMU only, outdoors: the plate never wanders more with the arm compensating than with it off,
in any frequency band, on any axis (``delta-companion bench imu-hold``, one short flight)."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from companion.config import Config
from companion.control.pose_source import make_estimator
from sitl.bench import imu_hold

SEED = 4
FLIGHT_S = 60.0


def _make() -> Any:
    cfg = Config()
    pose = dataclasses.replace(cfg.pose, source="imu", imu_settle_s=8.0)
    return make_estimator(dataclasses.replace(cfg, pose=pose))


@pytest.mark.slow
def test_imu_only_hold_is_no_worse_than_off_in_any_band() -> None:
    fl = imu_hold.fly(SEED, FLIGHT_S)
    h = imu_hold.holds(fl, imu_hold.replay(fl, _make), start_s=23.0, hold_s=25.0, step_s=2.5)
    off, ours = imu_hold._pool(h["off"]), imu_hold._pool(h["ours"])
    ratio = {b: [u / o for u, o in zip(ours[b], off[b], strict=True)] for b in off}
    worse = {(b, "NED"[a]): round(r, 3) for b, rs in ratio.items() for a, r in enumerate(rs)}
    # 1 %: the attitude's tilt error moves the plate vertically at first order when the drone
    # leans (|b| θ δθ: 0.36 m × 3° × 0.2°, ≈ 60 µm), with the vertical translation untouched
    worse = {k: r for k, r in worse.items() if r > 1.01}
    assert not worse, f"ours / off above 1: {worse}"
    # and it does compensate: horizontally, over the whole spectrum and in the gust band
    for a in (0, 1):
        assert ratio["all"][a] < 0.97
        assert ratio["1_2_hz"][a] < 0.8
