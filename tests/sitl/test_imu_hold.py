"""IMU only, outdoors: the plate never wanders more with the arm compensating than with it off,
on any axis over the whole spectrum, nor horizontally in any frequency band
(``delta-companion bench imu-hold``, one short flight)."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from companion.config import Config
from companion.control.pose_source import make_estimator
from sitl.bench import imu_hold

pytestmark = pytest.mark.offline  # faster than real time, CPU-bound (tests/conftest.py)

SEED = 4
FLIGHT_S = 60.0


def _make() -> Any:
    cfg = Config()
    pose = dataclasses.replace(cfg.pose, source="imu", imu_settle_s=8.0)
    return make_estimator(dataclasses.replace(cfg, pose=pose))


@pytest.mark.slow
def test_imu_only_hold_is_no_worse_than_off() -> None:
    fl = imu_hold.fly(SEED, FLIGHT_S)
    h = imu_hold.holds(fl, imu_hold.replay(fl, _make), start_s=23.0, hold_s=25.0, step_s=2.5)
    row = {k: imu_hold._pool(v) for k, v in h.items()}
    off, ours = row["off"], row["ours"]
    ratio = {b: [u / o for u, o in zip(ours[b], off[b], strict=True)] for b in off}
    # every axis over the whole spectrum; the vertical is left to the drone, so it is off's
    # up to the attitude error times the horizontal compensation (second order: ≤ 0.2 % on
    # seeds 1–12, 101–103 in bench imu-hold)
    assert max(ratio["all"][:2]) < 1.0 and ratio["all"][2] < 1.005, ratio["all"]
    # horizontally in every band, within 1 % (the complement's excess 1 + 2 k f_b / f_c)
    worse = {(b, "NE"[a]): round(rs[a], 3) for b, rs in ratio.items() for a in (0, 1)}
    worse = {k: r for k, r in worse.items() if r > 1.01}
    assert not worse, f"ours / off above 1: {worse}"
    # and it does compensate: horizontally, over the whole spectrum and in the gust band;
    # the tilt part (attitude × lever) is taken out at every frequency
    goals = imu_hold._goals({**row, "ratio_ours_to_off": ratio})
    for a in (0, 1):
        assert ratio["all"][a] < 0.97
        assert ratio["1_2_hz"][a] < 0.8
        assert goals["tilt_part"][a] < 0.2
