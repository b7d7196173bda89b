"""IMU-only end to end, real processes: `sitl world` streams Xsens Xbus on a pty
(``imu_port``); `delta-companion run` with pose source "imu" reads it, holds a world point
and compensates the drone's motion; scored against the world's truth log."""

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.logs.ticklog import read_ticks
from tests._proc import stop_process

pytest.importorskip("sitl.world")


@pytest.mark.slow
@pytest.mark.world
def test_run_imu_only_reads_the_xsens_pty_and_compensates(tmp_path):
    from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame
    from companion.offline.analyze import load_truth
    from sitl.harness import GcsClient

    env = dict(os.environ, HOME=str(tmp_path), MAVLINK20="1")
    truth_log = tmp_path / "truth.csv"
    world = comp = None
    gcs = None
    try:
        world = subprocess.Popen(
            [sys.executable, "-m", "companion", "sitl", "world", "--wind", "moderate",
             "--seed", "2", "--airborne", "5", "--servo-baud", "4000000",
             "--truth-log", str(truth_log), "--duration", "60"],
            stdout=subprocess.PIPE, stderr=open(tmp_path / "world.err", "w"), text=True,
            env=env,
        )  # fmt: skip
        ready = json.loads(world.stdout.readline())
        assert ready["imu_port"], ready
        cfg = tmp_path / "c.toml"
        cfg.write_text(
            f'[servos]\nport = "{ready["servo_port"]}"\nbaud = 4000000\ntimeout_s = 0.02\n'
            f'[autopilot]\nurl = "{ready["companion"]}"\n'
            f'[pose]\nsource = "imu"\nimu_settle_s = 5.0\nimu_crossover_hz = 0.3\n'
            f'[imu]\nport = "{ready["imu_port"]}"\n'
            f'[control]\nstart_mode = "stowed"\n[log]\nfolder = "{tmp_path}"\n'
        )
        comp = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--duration", "40"],
            stdout=subprocess.PIPE, stderr=open(tmp_path / "comp.err", "w"), text=True, env=env,
        )  # fmt: skip
        gcs = GcsClient(ready["gcs"])
        assert gcs.wait_arm(20.0), (tmp_path / "comp.err").read_text()[-2000:]
        c = ArmCommand
        assert gcs.command(c.SET_GOAL, [float(GoalFrame.BASE), 0, 0, 0, 0.0, 0.0, -0.24]) == 0
        assert gcs.command(c.SET_MODE, [float(ArmMode.HOLD_BODY)]) == 0
        gcs.pump(1.5)
        end = time.monotonic() + 15.0
        while (ack := gcs.command(c.HOLD_CURRENT, [])) != 0 and time.monotonic() < end:
            gcs.pump(0.3)  # TEMPORARILY_REJECTED until the IMU filter has settled
        assert ack == 0
        t_hold = time.monotonic()
        gcs.pump(5.0)
        t_end = time.monotonic()
    finally:
        stop_process(comp, timeout_s=10)
        stop_process(world, timeout_s=10)
        if gcs is not None:
            gcs.close()
    assert comp.returncode == 0, (tmp_path / "comp.err").read_text()[-2000:]
    ticks = list(read_ticks(next(tmp_path.glob("ticks-*.jsonl"))))
    hold = [k for k in ticks if k["mode"] == "HOLD_WORLD" and t_hold + 1.5 <= k["t"] <= t_end]
    assert len(hold) > 300  # 200 Hz for ~3.5 s, the pose from the IMU fresh all along
    assert all(all(math.isfinite(v) for v in k["th_cmd"]) for k in ticks)
    truth = load_truth(truth_log)
    t = np.array([k["t"] for k in hold])
    # the pose the loop used is the IMU's: attitude within a few degrees of the true one (a
    # wrong mounting would be ~180 deg off: the base hangs upside down; the IMU-only tilt
    # in wind is ~1 deg off, the estimator's accuracy, not asserted here)
    from kinematics import transforms as tf

    idx = np.clip(np.searchsorted(truth.t_s, t), 0, len(truth.t_s) - 1)
    q_true = truth.q_ned_from_frd[idx]
    ang = []
    for k, qt in zip(hold, q_true, strict=True):
        d = tf.multiply(tf.conjugate(tuple(qt)), tuple(k["q"]))
        ang.append(2.0 * math.degrees(math.acos(min(1.0, abs(d[0])))))
    assert np.median(ang) < 3.0 and np.percentile(ang, 95) < 6.0, np.percentile(ang, [50, 95])
    # it compensates: the base-frame goal follows the drone's motion (mm-scale, not fixed)
    gb = np.array([k["goal_b"] for k in hold])
    assert gb[:, :2].std(axis=0).max() > 1e-3
    # ... horizontally only: the vertical is left to the drone (its translation is not
    # followed, so neither is the tilt part's vertical share: companion.control.axis_gain).
    # The plate's goal, in the pose each tick used, is the held point in N, E and in D where
    # the base-frame goal frozen at the hold's first tick now is
    from companion.config import Config
    from companion.control.controller import BodyPose, base_from_world, world_from_base

    mount = Config().mount
    mb, mq = mount.base_position_frd_m, mount.q_frd_from_base
    first = next(k for k in ticks if k["mode"] == "HOLD_WORLD" and k["t"] >= t_hold - 1.0)
    frozen = base_from_world(first["goal_w"], BodyPose(0.0, first["pos"], first["q"]), mb, mq)
    for k in hold:
        pose_k = BodyPose(0.0, k["pos"], k["q"])
        at = world_from_base(k["goal_b"], pose_k, mb, mq)
        assert np.allclose(at[:2], k["goal_w"][:2], atol=1e-6), (at, k["goal_w"])
        assert abs(at[2] - world_from_base(frozen, pose_k, mb, mq)[2]) < 1e-6
    # the world error beside the base's motion, for the record (IMU-only misses its goal:
    # docs/service.md, 3c; here ~5 s after settling, not asserted)
    goal = truth.at(np.array([t_hold]))
    err = truth.at(t) - goal
    base = truth.at(t, "base_ned_m")
    print("imu-only rms err", np.sqrt((err**2).mean(axis=0)),
          "base motion rms", np.sqrt(((base - base.mean(axis=0)) ** 2).mean(axis=0)))  # fmt: skip
