"""The service loop against the simulated servo chain on a real pty (no MAVLink here;
the closed loop through the simulated world is tests/companion/test_demo.py)."""

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from companion.config import parse_config
from companion.control.arm_api import ArmMode, GoalFrame, MavResult, TrajectoryKind
from companion.logs.ticklog import TickLogWriter, read_ticks
from companion.offline.analyze import tracking_series
from companion.service import build_loop, make_estimator, servos_from_config
from tests.companion._run_proc import refused_config, start_chain, stop_process

dyn = pytest.importorskip("kinematics.dynamics")

from kinematics.geometry import THESIS_GEOMETRY as G  # noqa: E402

STOW = (0.0, 0.0, -0.085)


def _load(pos, vel, acc):
    """Arm inverse dynamics as the servos' load, with the world's joint stops (sitl.world)."""
    th = [p - math.pi for p in pos]
    try:
        tau = list(dyn.joint_torques(G, dyn.Masses(), th, vel, acc))
    except Exception:  # noqa: BLE001 - infeasible pose
        tau = [0.0, 0.0, 0.0]
    out = []
    for t, a, w in zip(tau, th, vel, strict=True):
        t = t if math.isfinite(t) else 0.0
        if a > 1.45:
            t += 20.0 * (a - 1.45) + 0.3 * w
        elif a < -0.6:
            t += 20.0 * (a + 0.6) + 0.3 * w
        out.append(min(3.0, max(-3.0, t)))
    return out


@pytest.fixture
def chain(servo_chain):
    return servo_chain((1, 2, 3), load_torque_fn=_load, initial_positions_rad=[math.pi - 0.4] * 3)


def _service(chain, tmp_path, *, with_filter=False, source="autopilot", **control):
    """A service on the simulated chain; ``with_filter``: with the pose filter the composition
    root gives ours (without it ours reads the raw pose); ``source``: the pose source."""
    cfg = parse_config(
        {
            "pose": {"source": source},
            # the simulated chain shares this process (and 2 cores): its replies can be a
            # scheduler slice late, which real XM430s never are
            "servos": {"port": chain.port, "timeout_s": 0.02},
            "control": {"start_mode": "stowed", **control},
            "log": {"folder": str(tmp_path)},
        }
    )
    tl = TickLogWriter(tmp_path / "ticks.jsonl", header={"test": True})
    estimator = make_estimator(cfg) if with_filter else None
    svc = build_loop(
        cfg, servos_from_config(cfg), tick_log=tl, pose_sync=False, estimator=estimator
    )
    svc.start()
    return svc, tl


def _torque_enable(port: str) -> list[int]:
    """Torque Enable (address 64) of servos 1–3, read with ROBOTIS dynamixel-sdk."""
    from dynamixel_sdk import PacketHandler, PortHandler

    ph, pk = PortHandler(port), PacketHandler(2.0)
    assert ph.openPort() and ph.setBaudRate(4_000_000)
    try:
        out = []
        for i in (1, 2, 3):
            v, res, err = pk.read1ByteTxRx(ph, i, 64)
            assert res == 0 and err == 0, (i, res, err)
            out.append(v)
        return out
    finally:
        ph.closePort()


@pytest.mark.slow
def test_tracking_sinusoid_beats_half_the_thesis(tmp_path):
    # The chain in its own process (`sitl servos --arm-load`), as in flight: a servo is not
    # a thread of the companion. In-process, its physics thread held the GIL long enough on a
    # loaded CI machine for the servos' own bus watchdog (100 ms) to stop them mid-run.
    proc, port = start_chain(tmp_path, arm_load=True)
    try:
        svc, tl = _service(SimpleNamespace(port=port), tmp_path)
        assert svc.commands.start_trajectory(
            TrajectoryKind.SINUSOID, duration_s=0, amplitude_scale=1
        ).ok
        svc.run(3.2, shutdown_timeout_s=3.0)
        ticks = list(read_ticks(tl.path))
        s = tracking_series(ticks, skip_s=1.2).stats()
        assert s.n > 250
        thesis = (0.008081, 0.008716, 0.014721)
        for k in range(3):
            assert s.rmse_m[k] <= 0.5 * thesis[k], s
        # every commanded angle finite, shutdown stowed then torque off
        assert all(all(math.isfinite(c) for c in t["th_cmd"]) for t in ticks)
        assert ticks[-1]["mode"] == "STOWED"
        assert _torque_enable(port) == [0, 0, 0]
    finally:
        stop_process(proc)


def test_commands_and_refusals(chain, tmp_path):
    svc, _ = _service(chain, tmp_path)
    now = time.monotonic()
    for k in range(20):
        svc.tick(now + 0.005 * k)
    r = svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.6))
    assert r.result == MavResult.DENIED and "workspace" in r.reason
    assert svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, math.nan)).result == MavResult.DENIED
    # no pose source at all: world commands are temporarily rejected
    assert (
        svc.commands.set_goal(GoalFrame.WORLD_NED, (0, 0, 1)).result
        == MavResult.TEMPORARILY_REJECTED
    )
    assert svc.commands.hold_current().result == MavResult.TEMPORARILY_REJECTED
    assert svc.commands.set_mode(ArmMode.HOLD_WORLD).result == MavResult.TEMPORARILY_REJECTED
    assert svc.commands.set_goal(GoalFrame.BASE, (0.02, 0.0, -0.2)).ok
    assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok
    assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok  # idempotent
    st = svc.commands.state()
    assert st.mode == ArmMode.HOLD_BODY and all(math.isfinite(c) for c in st.joint_angles_rad)
    svc.close()
    assert all(chain.field(i, "torque_enable") == 0 for i in (1, 2, 3))


@pytest.mark.slow
def test_servo_alarm_faults_and_recovers(chain, tmp_path):
    svc, tl = _service(chain, tmp_path)
    now = time.monotonic()
    for k in range(40):
        svc.tick(now + k * 0.005)
    chain.inject_hardware_alarm(2, 0x20)  # overload
    for k in range(40, 50):
        svc.tick(now + k * 0.005)
    assert svc.modes.mode == ArmMode.FAULT
    assert svc.commands.state().faults != 0
    assert svc.commands.set_mode(ArmMode.HOLD_BODY).result == MavResult.DENIED
    # the servo still reports the alarm: clear-fault refused, saying why
    r = svc.commands.clear_fault()
    assert r.result == MavResult.DENIED and "latched" in r.reason and "servo 2" in r.reason
    assert svc.modes.mode == ArmMode.FAULT
    assert svc.commands.reboot_servos().ok
    time.sleep(0.3)
    for _k in range(5):  # the next reads show the alarm gone
        svc.tick(time.monotonic())
        time.sleep(0.004)
    assert svc.commands.clear_fault().ok
    for _k in range(50, 120):
        svc.tick(time.monotonic())
        time.sleep(0.004)
    assert svc.modes.mode == ArmMode.HOLD_BODY
    svc.close()
    events = [e["event"] for e in read_ticks(tl.path, events=True) if "event" in e]
    assert any("FAULT" in e for e in events) and any("cleared" in e for e in events)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_run_sigterm_stows_then_torque_off(chain, tmp_path, sig):
    cfgp = tmp_path / "c.toml"
    cfgp.write_text(
        f'[servos]\nport = "{chain.port}"\ntimeout_s = 0.02\n'
        '[autopilot]\nurl = "udpin:127.0.0.1:0"\n'
        f'[control]\nstart_mode = "hold_body"\n[log]\nfolder = "{tmp_path}"\n'
    )
    env = dict(os.environ, HOME=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion", "run", "--config", str(cfgp)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        # running once the servos hold (the start's imports take longer on a busy machine)
        deadline = time.monotonic() + 20.0
        while not all(chain.field(i, "torque_enable") == 1 for i in (1, 2, 3)):
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the servos were never torqued on"
            time.sleep(0.05)
        time.sleep(1.5)  # ticks in HOLD_BODY (the summary's > 200 ticks)
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=15)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["ticks"] > 200
    assert all(chain.field(i, "torque_enable") == 0 for i in (1, 2, 3))
    th = [p - math.pi for p in chain.true_positions_rad()]
    from companion import kin

    assert math.dist(kin.fk(G, th), STOW) < 0.015  # stowed before torque off
    logs = list(tmp_path.glob("ticks-*.jsonl"))
    assert logs and len(list(read_ticks(logs[0]))) > 200


def test_pose_keeper_sources_and_staleness():
    from companion.service import PoseKeeper
    from drivers.samples import AttitudeSample, ImuSample, OdometrySample

    q = (1.0, 0.0, 0.0, 0.0)
    pk = PoseKeeper("mocap", None, stale_s=0.1)
    pk.feed(OdometrySample(1.0, 1.001, (9.0, 9.0, 9.0), q, None, None, "autopilot"))
    assert pk.raw_pose(1.01) == (None, False)  # the autopilot's odometry is not the mocap
    pk.feed(OdometrySample(1.0, 1.002, (1.0, 2.0, -3.0), q, None, None, "mocap"))
    pose, fresh = pk.raw_pose(1.05)
    assert fresh and pose.position_ned_m == (1.0, 2.0, -3.0)
    assert pk.raw_pose(1.2)[1] is False  # older than stale_s
    assert pk.new_pose and pk.last_rx_s == 1.002
    # IMU only: the autopilot's attitude is the thesis's raw attitude; a second IMU stream
    # (frame "frd" when the external IMU is the source) is ignored
    pi = PoseKeeper("imu", None, stale_s=0.1, imu_frame="imu")
    pi.feed(AttitudeSample(2.0, 2.0, q, (0.0, 0.0, 0.0), "autopilot"))
    pi.feed(ImuSample(2.0, 2.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "frd", "autopilot"))
    assert pi.n_samples == 0 and pi.raw_pose(2.01)[0] is None
    pi.feed(ImuSample(2.0, 2.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "imu", "xsens"))
    assert pi.n_samples == 1 and pi.raw_pose(2.01)[1]


def test_pose_keeper_keeps_to_the_configured_source_attitude():
    """Issue 14: the autopilot's ATTITUDE_QUATERNION between mocap samples (or between an
    external IMU's orientation outputs) must not replace the configured source's attitude."""
    from companion.service import PoseKeeper
    from drivers.samples import AttitudeSample, ImuSample, OdometrySample
    from kinematics import transforms as tf

    q_mocap = tf.from_euler_zyx(0.02, -0.01, 0.5)
    q_ap = tf.from_euler_zyx(-0.03, 0.04, 0.45)  # the autopilot's (different) estimate
    pk = PoseKeeper("mocap", None, stale_s=0.1)
    pk.feed(OdometrySample(1.0, 1.0, (1.0, 2.0, -3.0), q_mocap, None, None, "mocap"))
    pk.feed(AttitudeSample(1.005, 1.005, q_ap, (0.0, 0.0, 0.0), "autopilot"))
    pose, fresh = pk.raw_pose(1.006)
    assert fresh and pose.q_ned_from_frd == q_mocap and pose.t_s == 1.0
    # IMU only with an IMU that sends its orientation: that orientation, never the autopilot's
    pi = PoseKeeper("imu", None, stale_s=0.1, imu_frame="imu")
    pi.feed(ImuSample(2.0, 2.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "imu", "xsens", q_mocap))
    pi.feed(AttitudeSample(2.002, 2.002, q_ap, (0.0, 0.0, 0.0), "autopilot"))
    pose, _ = pi.raw_pose(2.003)
    assert pose.q_ned_from_frd == pytest.approx(q_mocap, abs=1e-12)
    # the autopilot's own IMU (no orientation in HIGHRES_IMU): its attitude is the IMU's
    pa = PoseKeeper("imu", None, stale_s=0.1, imu_frame="frd")
    pa.feed(ImuSample(3.0, 3.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), "frd", "autopilot"))
    pa.feed(AttitudeSample(3.001, 3.001, q_ap, (0.0, 0.0, 0.0), "autopilot"))
    assert pa.raw_pose(3.002)[0].q_ned_from_frd == q_ap


def test_pose_keeper_keeps_the_configured_source_samples_for_a_capture():
    """Issue 14: the samples a capture is smoothed from are the configured source's only (the
    autopilot's odometry and attitude are not the mocap's; a second IMU stream is not the
    autopilot's), the newest SAMPLE_HISTORY_S of them, through the rings' wrap-around."""
    from companion.control.pose_source import SAMPLE_HISTORY_S, PoseKeeper, SampleRing
    from drivers.samples import AttitudeSample, ImuSample, OdometrySample

    q = (1.0, 0.0, 0.0, 0.0)
    pk = PoseKeeper("mocap", None, stale_s=0.1)
    for k in range(300):  # 3 s at 100 Hz, of which the last SAMPLE_HISTORY_S are kept
        t = 0.01 * k
        pk.feed(OdometrySample(t, t, (t, 0.0, 0.0), q, None, None, "mocap"))
        pk.feed(OdometrySample(t, t, (9.0, 9.0, 9.0), q, None, None, "autopilot"))
        pk.feed(AttitudeSample(t, t, (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 0.0), "autopilot"))
        pk.feed(ImuSample(t, t, (0.0, 0.0, -9.8), (0.0, 0.0, 0.1), "frd", "autopilot"))
        pk.feed(ImuSample(t, t, (1.0, 0.0, -9.8), (0.0, 0.0, 0.0), "imu", "xsens"))
    pos, att, imu = pk.position_rows.rows(), pk.attitude_rows.rows(), pk.imu_rows.rows()
    assert pos[:, 1] == pytest.approx(pos[:, 0])  # the mocap's positions only
    assert np.all(att[:, 1] == 1.0)  # the mocap's attitude, never the autopilot's
    assert np.all(imu[:, 1] == 0.0) and np.all(imu[:, 6] == 0.1)  # the autopilot's IMU only
    for rows in (pos, att, imu):
        assert rows[-1, 0] == pytest.approx(2.99)
        assert rows[0, 0] == pytest.approx(2.99 - SAMPLE_HISTORY_S, abs=0.011)
    # a ring that wrapped: still the newest rows, oldest first
    ring = SampleRing(2, 8)
    for k in range(21):
        ring.append((0.1 * k, float(k)))
    assert list(ring.rows()[:, 1]) == list(range(13, 21))
    ring.clear()
    assert len(ring.rows()) == 0


def test_exception_in_the_loop_torques_off_even_with_stop_policy_hold(chain, tmp_path):
    cfg = parse_config(
        {
            "servos": {"port": chain.port, "stop_policy": "hold"},
            "control": {"start_mode": "hold_body"},
            "log": {"folder": str(tmp_path)},
        }
    )
    svc = build_loop(cfg, servos_from_config(cfg), pose_sync=False)
    svc.start()
    real_tick, n = svc.tick, [0]

    def tick(now, **kw):
        n[0] += 1
        if n[0] > 30:
            raise RuntimeError("boom")
        return real_tick(now, **kw)

    svc.tick = tick
    with pytest.raises(RuntimeError, match="boom"):
        svc.run(5.0)
    assert all(chain.field(i, "torque_enable") == 0 for i in (1, 2, 3))


def test_no_nan_reaches_a_servo(chain, tmp_path, monkeypatch):
    import companion.control.loop as service_mod
    from companion.control.controller import step as real_step

    svc, _ = _service(chain, tmp_path)
    sent = []
    real_servo_tick = svc.servos.tick

    def servo_tick(goal):
        sent.append(tuple(goal))
        return real_servo_tick(goal)

    svc.servos.tick = servo_tick
    now = time.monotonic()
    for k in range(20):
        svc.tick(now + 0.005 * k)
    assert svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.2)).ok
    assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok

    def nan_step(*a, **kw):  # a controller bug: NaN out of the limiter
        st, cmd = real_step(*a, **kw)
        return st, dataclasses.replace(cmd, theta_goal_rad=(math.nan, 0.5, 0.5))

    monkeypatch.setattr(service_mod, "step", nan_step)
    for k in range(20, 60):
        svc.tick(now + 0.005 * k)
    svc.close()
    assert len(sent) >= 60
    assert all(all(math.isfinite(c) for c in g) for g in sent)
    assert svc.stats.nonfinite_goals == 40


@pytest.mark.slow
def test_invalid_config_exits_2_one_line_per_problem_servos_untouched(chain, tmp_path):
    err = refused_config(
        tmp_path,
        f'[servos]\nport = "{chain.port}"\nbaud = 12\njoint_min_rad = 2.0\n'
        '[control]\nrate_hz = -5\n[pose]\nsource = "gps"\n[bogus]\nx = 1\n',
    )
    problems = [ln for ln in err.splitlines() if ln.strip().startswith("- ")]
    assert len(problems) >= 5, err
    for word in ("baud", "joint_min_rad", "rate_hz", "gps", "bogus"):
        assert sum(word in ln for ln in problems) >= 1, (word, err)
    assert chain.packets_served == 0  # not one byte to the servos


@pytest.mark.slow
def test_hold_current_holds_what_was_commanded_not_the_sagged_plate(chain, tmp_path):
    """`off` (and every controller): HOLD_CURRENT takes the commanded plate, so the plate does
    not drop by its sag under load once more (1.1 mm in z)."""
    from companion.control.controller import world_from_base
    from drivers.samples import AttitudeSample, PositionSample

    svc, _ = _service(chain, tmp_path, controller="off")
    goal_b = (0.02, 0.0, -0.2)
    q = (1.0, 0.0, 0.0, 0.0)
    assert (
        svc.commands.set_goal(GoalFrame.BASE, goal_b).ok
        and svc.commands.set_mode(ArmMode.HOLD_BODY).ok
    )
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:
        now = time.monotonic()
        svc.pose.feed(AttitudeSample(now, now, q, (0.0, 0.0, 0.0), "autopilot"))
        svc.pose.feed(PositionSample(now, now, (0.0, 0.0, -5.0), (0.0, 0.0, 0.0), "autopilot"))
        svc.tick(now)
        time.sleep(0.004)
    sag = math.dist(svc.fk_base, goal_b)
    assert sag > 2e-4, sag  # the load pulls the plate off its command: the case that matters
    assert svc.commands.hold_current().ok
    pose = svc.body_pose
    want = world_from_base(goal_b, pose, svc.ctl.base_position_frd_m, svc.ctl.q_frd_from_base)
    assert math.dist(svc.modes.goal_world_ned_m, want) < 2e-5
    svc.close()


def test_achieved_stream_rates_in_state_and_run_summary(chain, tmp_path):
    """The rate each autopilot stream arrives at (PX4 SIH: 200 Hz asked, ~123 Hz given) is
    in the state report and the run summary, beside what was asked."""
    from companion.service import _stream_report
    from drivers.mavlink.link import RateStatus

    class Link:
        link_lost = False

        def rate_status(self):
            return [RateStatus("HIGHRES_IMU", 200.0, 123.4, 1, "interval", "HIGHRES_IMU", 200.0,
                               "ok")]  # fmt: skip

    cfg = parse_config({"servos": {"port": chain.port}, "log": {"folder": str(tmp_path)}})
    svc = build_loop(cfg, servos_from_config(cfg), link=Link(), pose_sync=False)
    assert svc.commands.state().extra["rate_HIGHRES_IMU_hz"] == pytest.approx(123.4)
    rep = _stream_report(svc.link)
    assert rep == {"HIGHRES_IMU": {"message": "HIGHRES_IMU", "asked_hz": 200.0,
                                   "measured_hz": 123.4, "state": "ok"}}  # fmt: skip
    svc.close()


def test_ours_tracks_with_the_tuned_track_lag_and_holds_with_b_over_k(chain, tmp_path):
    """``[control] servo_lag_track_s`` (the τ₁ the tuner chose on the sinusoid) is ours' lead
    while it follows a trajectory; a hold keeps b/K of the gains, and a goal moving in TRACK
    is led by τ₁·θ̇ with that τ₁ (the other terms: τ₂θ̈ and the load through K)."""
    svc, _ = _service(chain, tmp_path, controller="ours", servo_lag_track_s=0.05)
    b_over_k = svc.ctl.servo_lag_s
    assert 0.0 < b_over_k < 0.05  # P 800: about 27 ms
    now = time.monotonic()
    for k in range(5):
        svc.tick(now + 0.005 * k)
    assert svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.24)).ok
    assert svc.commands.set_mode(ArmMode.HOLD_BODY).ok
    assert svc._ctl_for_mode().servo_lag_s == b_over_k
    assert svc.commands.start_trajectory(
        TrajectoryKind.SINUSOID, duration_s=0, amplitude_scale=1
    ).ok
    lead = []
    for k in range(5, 60):
        svc.tick(now + 0.005 * k)
        c = svc.last_cmd
        if svc.modes.mode == ArmMode.TRACK and c is not None:
            lead.append((c.theta_goal_rad[2] - c.theta_ref_rad[2], c.theta_dot_rad_s[2]))
    assert svc._ctl_for_mode().servo_lag_s == 0.05
    # the lead grows with θ̇ at about τ₁ (a fit over the ticks: the load terms change slowly)
    d, w = np.array(lead).T
    slope = np.polyfit(w, d, 1)[0]
    assert slope == pytest.approx(0.05, abs=0.01), slope
