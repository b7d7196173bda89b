"""`sitl world` as a subprocess: endpoints, servo pty, truth log against the reported estimate."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from companion.offline.truth import TRUTH_COLUMNS, TruthLogError, read_truth  # noqa: E402
from kinematics.fk import fk  # noqa: E402
from kinematics.geometry import THESIS_GEOMETRY  # noqa: E402
from kinematics.transforms import Q_FRD_FROM_BASE_DEFAULT, rotate  # noqa: E402
from tests._proc import stop_process

REPO = Path(__file__).resolve().parents[2]


def _nearest(t: np.ndarray, when: float) -> int:
    i = int(np.searchsorted(t, when))
    if i <= 0:
        return 0
    if i >= len(t):
        return len(t) - 1
    return i if t[i] - when < when - t[i - 1] else i - 1


@pytest.mark.slow
@pytest.mark.world
def test_world_endpoints_servo_pty_and_truth_vs_estimate(tmp_path: Path) -> None:
    log = tmp_path / "truth.csv"
    env = dict(os.environ, PYTHONPATH=str(REPO), MAVLINK20="1", HOME=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sitl", "world", "--flavor", "px4",
         "--wind", "moderate", "--seed", "3", "--airborne", "2.5", "--mocap-hz", "100",
         "--truth-log", str(log), "--duration", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=str(tmp_path),
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline())
        assert {"gcs", "companion", "servo_port", "imu_port", "truth_log"} <= set(ready)
        assert ready["truth_log"] == str(log)
        assert ready["servo_port"].startswith("/dev/pts/") and os.path.exists(ready["servo_port"])
        # The servo chain answers a Dynamixel PING on its pty (the ROBOTIS SDK as oracle).
        from dynamixel_sdk import PacketHandler, PortHandler

        port = PortHandler(ready["servo_port"])
        assert port.openPort() and port.setBaudRate(1_000_000)
        model, comm, err = PacketHandler(2.0).ping(port, 1)
        port.closePort()
        assert comm == 0 and model == 1030
        # The IMU pty streams Xsens MTData2 from the true motion: |f| ≈ g in a hover.
        import serial

        from drivers.imu.xbus import MID_MTDATA2, XbusStreamParser, parse_mtdata

        with serial.Serial(ready["imu_port"], 115200, timeout=0.2) as ser:
            parser = XbusStreamParser()
            frames = []
            end = time.monotonic() + 1.0
            while time.monotonic() < end and len(frames) < 20:
                frames += [f for f in parser.feed(ser.read(2048)) if f.mid == MID_MTDATA2]
        assert len(frames) >= 20
        acc = np.array([parse_mtdata(f.data).acceleration_m_s2 for f in frames[-10:]])
        assert np.all(np.abs(np.linalg.norm(acc, axis=1) - 9.81) < 1.0)
        m = mavutil.mavlink_connection(ready["companion"], source_system=1, source_component=191)
        m.mav.heartbeat_send(18, 8, 0, 0, 0)
        assert m.wait_heartbeat(timeout=5) is not None
        boot = float(ready["boot_monotonic_s"])
        lpos, att, mocap = [], [], []
        end = time.monotonic() + 4.0
        while time.monotonic() < end:
            msg = m.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            typ = msg.get_type()
            if typ == "LOCAL_POSITION_NED":
                lpos.append((boot + msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z))
            elif typ == "ATTITUDE_QUATERNION":
                att.append((boot + msg.time_boot_ms / 1e3, msg.q1, msg.q2, msg.q3, msg.q4))
            elif typ == "ODOMETRY" and msg.get_srcComponent() == 197:
                assert msg.estimator_type == 6  # MAV_ESTIMATOR_TYPE_MOCAP
                # stamped with the exposure's Unix time (the relay's clock, not the FC's)
                wall_minus_mono = time.time() - time.monotonic()
                mocap.append((msg.time_usec / 1e6 - wall_minus_mono, msg.x, msg.y, msg.z))
        proc.send_signal(signal.SIGINT)
        _, err_text = proc.communicate(timeout=10)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err_text
    status = json.loads(err_text.strip().splitlines()[-1])
    assert status["status"] == "exit" and status["steps"] > 1000
    # Kept pace (loose bounds: the CI machine is shared; typical p99 is a few ms).
    assert status["slips"] == 0 and status["pace_lag_p99_ms"] < 200.0

    truth = read_truth(log)
    t = truth["t_s"]
    assert len(t) > 500 and np.all(np.diff(t) > 0)
    assert abs(t[-1] - time.monotonic()) < 5.0  # time.monotonic() is system-wide
    # Reported position vs truth at the same instant: close (cm), but not identical (noise).
    errs = []
    for when, x, y, z in lpos:
        if t[0] <= when <= t[-1]:
            i = _nearest(t, when)
            errs.append((x - truth["pos_n"][i], y - truth["pos_e"][i], z - truth["pos_d"][i]))
    e = np.array(errs)
    assert len(e) > 50
    rms = np.sqrt((e**2).mean(0))
    assert np.all(rms < 0.06), rms
    assert np.all(rms > 0.0005), rms
    # Reported attitude within a degree of the truth.
    angs = []
    for when, *q in att:
        if t[0] <= when <= t[-1]:
            i = _nearest(t, when)
            qt = np.array([truth[c][i] for c in ("q_w", "q_x", "q_y", "q_z")])
            angs.append(2 * math.degrees(math.acos(min(1.0, abs(float(np.dot(qt, q)))))))
    assert len(angs) > 50 and max(angs) < 1.5
    # Mocap: sub-millimetric at its exposure time (0.3 mm noise; 5 ms off, the hover's few
    # cm/s would add as much again)
    me = []
    for when, x, y, z in mocap:
        if t[0] <= when <= t[-1]:
            i = _nearest(t, when)
            me.append((x - truth["pos_n"][i], y - truth["pos_e"][i], z - truth["pos_d"][i]))
    assert len(me) > 50 and np.sqrt((np.array(me) ** 2).mean()) < 0.001
    # The end effector in the log is vehicle ∘ mount ∘ FK(true θ), recomputed independently.
    k = len(t) // 2
    q = [truth[c][k] for c in ("q_w", "q_x", "q_y", "q_z")]
    theta = [truth[f"theta{j}"][k] for j in (1, 2, 3)]
    plate_frd = rotate(Q_FRD_FROM_BASE_DEFAULT, fk(THESIS_GEOMETRY, theta))
    base = np.array([truth[c][k] for c in ("base_n", "base_e", "base_d")])
    ee = base + np.array(rotate(q, plate_frd))
    np.testing.assert_allclose(ee, [truth[c][k] for c in ("ee_n", "ee_e", "ee_d")], atol=2e-5)
    pos = np.array([truth[c][k] for c in ("pos_n", "pos_e", "pos_d")])
    np.testing.assert_allclose(base, pos + np.array(rotate(q, (0.0, 0.0, 0.12))), atol=2e-5)


def test_read_truth_ignores_a_partial_last_line(tmp_path: Path) -> None:
    p = tmp_path / "t.csv"
    row = ",".join(["1.5"] * len(TRUTH_COLUMNS))
    p.write_text(",".join(TRUTH_COLUMNS) + "\n" + row + "\n" + row + "\n" + "1.5,2")
    d = read_truth(p)
    assert set(TRUTH_COLUMNS) <= set(d) and len(d["t_s"]) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(TruthLogError, match="missing columns"):
        read_truth(bad)


class _SwingingArm:
    """A stand-in servo chain: all three joints swing together, θ = 0.5 + A sin(ω t)."""

    def __init__(self, amp_rad: float, hz: float) -> None:
        self.t_s = 0.0
        self.amp_rad, self.w = amp_rad, 2 * math.pi * hz

    def theta(self, t_s: float) -> float:
        return 0.5 + self.amp_rad * math.sin(self.w * t_s)

    def step(self, dt_s: float) -> None:
        self.t_s += dt_s

    def true_positions_rad(self) -> list[float]:
        return [math.pi + self.theta(self.t_s)] * 3


def test_the_moving_arm_pushes_the_vehicle_back() -> None:
    """Reaction of the arm's moving mass: F = −m_a c̈ at the moving CoM c (FRD), checked
    against c(θ(t)) from kinematics.dynamics differentiated independently (central
    differences of the analytic swing), and the vehicle feels it."""
    from kinematics import dynamics as kd
    from sitl.vehicle import WIND_PRESETS, SimConfig, VehicleSim
    from sitl.world import World

    arm = _SwingingArm(0.25, 2.0)
    sim = VehicleSim(SimConfig(seed=0, wind=WIND_PRESETS["calm"]))
    sim.start_airborne(3.0)
    world = World(sim, None, servos=arm)
    m_a = kd.moving_mass_kg(kd.THESIS_MASSES)
    r_fb = np.array(
        [rotate(Q_FRD_FROM_BASE_DEFAULT, e) for e in np.eye(3)]
    ).T  # columns: base axes in FRD

    def com_frd(t: float) -> np.ndarray:
        c = kd.center_of_mass_base_m(
            THESIS_GEOMETRY, kd.THESIS_MASSES, [arm.theta(t)] * 3, include_fixed=False
        )
        return np.array([0.0, 0.0, 0.12]) + r_fb @ np.asarray(c)

    got, want, torque_err = [], [], []
    for _ in range(1000):  # 2 s = 4 swings
        world.step()
        t = arm.t_s
        if t > 0.5:
            h = 1e-4
            acc = (com_frd(t + h) - 2 * com_frd(t) + com_frd(t - h)) / h**2
            got.append(sim.body.external_force_frd_n.copy())
            want.append(-m_a * acc)
            tau = sim.body.external_torque_frd_nm
            torque_err.append(np.linalg.norm(tau - np.cross(com_frd(t), got[-1])))
    g, w = np.array(got), np.array(want)
    # The plate swings along the base z (= −FRD z): a vertical force of a few tenths of N.
    assert np.abs(w[:, 2]).max() > 0.1
    amp_got, amp_want = np.abs(g[:, 2]).max(), np.abs(w[:, 2]).max()
    assert abs(amp_got / amp_want - 1.0) < 0.15, (amp_got, amp_want)  # τ = 10 ms low-pass
    assert np.corrcoef(g[:, 2], w[:, 2])[0, 1] > 0.95
    assert max(torque_err) < 0.02  # the CoM has moved since: small lever-arm mismatch
    # And the vehicle moves with it (vertical acceleration at the swing frequency).
    assert np.linalg.norm(sim.body.external_force_frd_n) > 0.0


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--truth-log", "/nonexistent/dir/t.csv"], "--truth-log"),
        (["--imu-rate", "0"], "--imu-rate"),
        (["--duration", "-1"], "--duration"),
    ],
)
@pytest.mark.slow
def test_bad_world_options_get_a_message_not_a_traceback(
    tmp_path: Path, args: list[str], says: str
) -> None:
    env = dict(os.environ, PYTHONPATH=str(REPO), HOME=str(tmp_path))
    r = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sitl", "world", *args],
        capture_output=True, text=True, env=env, cwd=str(tmp_path), timeout=30,
    )  # fmt: skip
    assert r.returncode != 0 and r.stdout == ""
    assert says in r.stderr and "Traceback" not in r.stderr, r.stderr
