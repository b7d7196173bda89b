"""Service parameters (ARM_*): mount live between ticks, ARM_LEAD_S = -1 (measured), the
default mount, STATUSTEXT of events. No servos needed: a stand-in records nothing."""

import dataclasses
import math
import time

import pytest

from companion.config import MountConfig, parse_config
from companion.mavlink.params import ParamStore, default_param_defs
from companion.service import _param_apply, _param_values, build_loop
from kinematics import transforms as tf


class _NoServos:
    def start(self):
        return None

    def tick(self, theta_goal_rad):
        return None

    def stop(self, policy=None):
        return None


def _svc(**tables):
    cfg = parse_config({"servos": {"port": "/dev/null"}, **tables})
    svc = build_loop(cfg, _NoServos(), pose_sync=False)
    store = ParamStore(default_param_defs(_param_apply(svc)), values=_param_values(cfg))
    return svc, store


def test_default_mount_is_the_simulated_worlds():
    sitl_world = pytest.importorskip("sitl.world")
    m, w = MountConfig(), sitl_world.Mount()
    assert m.base_position_frd_m == w.offset_frd_m == tf.BASE_POSITION_FRD_DEFAULT_M
    assert m.q_frd_from_base == w.q_frd_from_base
    d = {p.name: p.default for p in default_param_defs()}
    assert (d["ARM_MNT_X_M"], d["ARM_MNT_Y_M"], d["ARM_MNT_Z_M"]) == pytest.approx(
        m.base_position_frd_m
    )
    q = tf.from_euler_zyx(*(math.radians(d[f"ARM_MNT_{k}_D"]) for k in ("ROLL", "PITCH", "YAW")))
    assert abs(sum(a * b for a, b in zip(q, m.q_frd_from_base, strict=True))) == pytest.approx(1.0)


def test_mount_params_reflect_config_and_apply_atomically_between_ticks():
    q_cfg = tf.normalize(tf.from_euler_zyx(math.radians(170.0), math.radians(5.0), 0.3))
    mount = {"base_position_frd_m": [0.01, 0.0, 0.1], "q_frd_from_base": list(q_cfg)}
    svc, store = _svc(mount=mount)
    assert store.get("ARM_MNT_X_M") == pytest.approx(0.01, abs=1e-6)
    assert store.get("ARM_MNT_ROLL_D") == pytest.approx(170.0, abs=1e-4)
    assert store.get("ARM_MNT_YAW_D") == pytest.approx(math.degrees(0.3), abs=1e-4)
    before = svc.ctl
    store.apply_all()  # start-up path: must not change anything
    svc.tick(0.0)
    assert svc.ctl.base_position_frd_m == pytest.approx(before.base_position_frd_m, abs=1e-6)
    dot = sum(a * b for a, b in zip(svc.ctl.q_frd_from_base, q_cfg, strict=True))
    assert abs(dot) == pytest.approx(1.0, abs=1e-9)
    assert store.set("ARM_MNT_Z_M", 0.2).ok
    assert store.set("ARM_MNT_YAW_D", 90.0).ok
    assert svc.ctl.base_position_frd_m[2] == pytest.approx(0.1)  # not mid-way: next tick
    svc.tick(0.005)
    assert svc.ctl.base_position_frd_m == pytest.approx((0.01, 0.0, 0.2), abs=1e-6)
    yaw = tf.to_euler_zyx(svc.ctl.q_frd_from_base)
    assert math.degrees(yaw[0]) == pytest.approx(170.0, abs=1e-4)
    assert math.degrees(yaw[1]) == pytest.approx(5.0, abs=1e-4)
    assert math.degrees(yaw[2]) == pytest.approx(90.0, abs=1e-4)


def test_mount_rotation_read_only_with_imu_pose_source():
    svc, store = _svc(pose={"source": "imu"}, imu={"port": "/dev/null"})
    r = store.set("ARM_MNT_ROLL_D", 170.0)
    assert not r.ok and "restart" in r.reason
    assert store.set("ARM_MNT_Z_M", 0.1).ok  # the lever arm is live


def test_lead_minus_one_means_measured_and_apply_all_keeps_it():
    svc, store = _svc()  # config default lead_s = -1 (measured)
    assert store.get("ARM_LEAD_S") == -1.0
    store.apply_all()
    assert svc.lead_s is None
    assert store.set("ARM_LEAD_S", 0.03).ok and svc.lead_s == pytest.approx(0.03)
    assert store.set("ARM_LEAD_S", -1.0).ok and svc.lead_s is None
    r = store.set("ARM_LEAD_S", -0.1)  # only -1 means measured
    assert not r.ok and "or -1" in r.reason and svc.lead_s is None
    svc2, store2 = _svc(control={"lead_s": 0.04})
    store2.apply_all()
    assert store2.get("ARM_LEAD_S") == pytest.approx(0.04) and svc2.lead_s == pytest.approx(0.04)


def test_the_measured_lead_is_the_median_of_the_last_50_ticks_however_many_ran():
    import random

    from companion.control.loop import LoopStats

    rng = random.Random(5)
    stats = LoopStats()
    assert stats.recent_compute_median_s() is None
    seen = []
    for k in range(400):  # drifting and repeating compute times, ties included
        s = round(rng.uniform(0.0002, 0.0004) + (0.001 if 150 <= k < 260 else 0.0), 5)
        stats.add_compute(s)
        seen.append(s)
        last = sorted(seen[-50:])
        assert stats.recent_compute_median_s() == last[len(last) // 2], k


def test_event_statustext_goes_whole_to_the_component():
    svc, _ = _svc()
    sent = []

    class Comp:
        def statustext(self, text, *a, **k):
            sent.append(text)
            return True

    svc.component = Comp()
    long = "servo alarm: leg 2 overload (0x20); torque off, clear with MAV_CMD_USER_1" * 2
    svc._event(0.0, long)
    assert sent == [long]  # the component prefixes and chunks; nothing cut here


def test_every_config_value_survives_into_the_params():
    # a config value outside a parameter's range used to be dropped for the parameter's
    # default, which apply_all (or the next restart with params.toml) then applied
    svc, store = _svc(
        control={"rate_hz": 20, "max_accel_m_s2": 100.0, "max_speed_m_s": 3.0, "lead_s": 0.15},
        safety={"pose_stale_s": 5.0},
    )
    assert store.get("ARM_LOOP_HZ") == 20
    assert store.get("ARM_AMAX_M_S2") == pytest.approx(100.0)
    assert store.get("ARM_VMAX_M_S") == pytest.approx(3.0)
    assert store.get("ARM_LEAD_S") == pytest.approx(0.15)
    assert store.get("ARM_POSE_TMO_S") == pytest.approx(5.0)
    store.apply_all()
    assert svc.ctl.max_accel_m_s2 == pytest.approx(100.0) and svc.lead_s == pytest.approx(0.15)
    assert svc.pose.stale_s == pytest.approx(5.0)


# ------------------------------------------------------------------ over the real component


@pytest.fixture
def wired(tmp_path):
    """A service with the real AutopilotLink and ArmComponent on one UDP connection, wired
    by ``attach_component`` as ``build_service`` does (with its estimator); a pymavlink GCS
    and an 'autopilot' socket. Yields (svc, comp, gcs, pump, beat): pump(s) runs ticks for s
    seconds, beat() sends one autopilot HEARTBEAT (beat(msg): that message instead)."""
    import socket

    from pymavlink.dialects.v20 import common as mavlink2

    from companion import kin
    from companion.control.controller import initial_state
    from companion.mavlink.component import WANTED_IDS
    from companion.service import attach_component, make_estimator
    from drivers.mavlink.link import AutopilotLink, open_connection
    from tests.companion.test_component_fakes import client

    cfg = parse_config({"servos": {"port": "/dev/null"}, "mavlink": {"state_rate_hz": 5}})
    conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=25)
    holder = {}
    link = AutopilotLink(
        conn,
        rates_hz={},
        link_timeout_s=cfg.autopilot.link_timeout_s,
        other_sink=lambda m, rx: holder["comp"].handle_message(m, rx),
        other_ids=WANTED_IDS,
    )
    svc = build_loop(
        cfg,
        _NoServos(),
        poll_samples=lambda _now: link.poll(0.0),
        link=link,
        estimator=make_estimator(cfg),
        pose_sync=False,
    )
    comp = attach_component(svc, cfg, conn)
    holder["comp"] = comp
    svc.ctl_state = initial_state(
        svc.ctl, kin.ik_least_travel(cfg.geometry, cfg.control.stow_position_m)
    )
    port = conn.port.getsockname()[1]
    gcs = client(port)
    ap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)  # the vehicle's autopilot (PX4)

    def beat(msg=None):
        if msg is None:
            msg = mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
        ap_sock.sendto(msg.pack(ap), ("127.0.0.1", port))

    def pump(seconds, every=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if every is not None:
                every()
            svc.tick(time.monotonic())
            time.sleep(0.004)

    try:
        yield svc, comp, gcs, pump, beat
    finally:
        gcs.close()
        ap_sock.close()
        conn.close()


def _drain(c, kind):
    n = 0
    while (m := c.recv_match(blocking=False)) is not None:
        n += m.get_type() == kind
    return n


def _set(gcs, name, value, ptype=9):
    gcs.mav.param_set_send(1, 25, name.encode(), float(value), ptype)


@pytest.mark.slow
def test_state_rate_param_changes_the_telemetry_rate(wired):
    svc, comp, gcs, pump, _ = wired
    assert comp.state_rate_hz == pytest.approx(5.0)  # the config's
    gcs.mav.heartbeat_send(6, 8, 0, 0, 0)  # let the arm know its GCS (udpout: first packet)
    pump(0.3)
    _drain(gcs, "ACTUATOR_OUTPUT_STATUS")
    pump(1.0)
    slow = _drain(gcs, "ACTUATOR_OUTPUT_STATUS")
    _set(gcs, "ARM_STATE_HZ", 50, 6)
    pump(0.2)
    assert comp.state_rate_hz == pytest.approx(50.0) and comp.params.get("ARM_STATE_HZ") == 50
    _drain(gcs, "ACTUATOR_OUTPUT_STATUS")
    pump(1.0)
    fast = _drain(gcs, "ACTUATOR_OUTPUT_STATUS")
    assert slow <= 7 and fast >= 25 and fast >= 4 * slow, (slow, fast)


@pytest.mark.slow
def test_link_timeout_param_changes_when_the_link_is_lost(wired):
    from companion.control.arm_api import ArmFault

    svc, comp, gcs, pump, beat = wired
    pump(0.3, every=beat)  # the autopilot is found
    assert svc.link.found and not svc.link.link_lost
    pump(0.8)  # silent for 0.8 s: within the config's 2 s
    assert not svc.link.link_lost and not svc.commands.state().faults & ArmFault.LINK_LOST
    _set(gcs, "ARM_LINK_TMO_S", 0.3)
    pump(0.1)
    assert svc.link.link_timeout_s == pytest.approx(0.3)
    assert svc.link.link_lost and svc.commands.state().faults & ArmFault.LINK_LOST
    pump(0.2, every=beat)  # heard again
    assert not svc.link.link_lost


def _odometry(t_s):
    from pymavlink.dialects.v20 import common as mavlink2

    nan9 = [math.nan] * 21
    return mavlink2.MAVLink_odometry_message(
        int(t_s * 1e6), 1, 12, 0.1, -0.2, -1.5, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan9, nan9
    )


@pytest.mark.slow
def test_pose_timeout_param_reaches_the_filter(wired):
    # controller "ours": the pose is the filter's, so its own staleness limit is the one that
    # counts; a PARAM_SET must change it (it used to change only the raw pose's)
    svc, comp, gcs, pump, beat = wired
    assert svc.controller_kind == "ours" and svc.pose.estimator is svc.estimator
    assert svc.estimator.stale_after_s == pytest.approx(0.2)  # the config's, as the param
    t0 = time.monotonic()

    def stream():
        beat()
        beat(_odometry(time.monotonic() - t0))

    pump(0.3, every=stream)
    assert svc.link.found and svc.pose.n_samples > 5 and svc.pose_fresh
    _set(gcs, "ARM_POSE_TMO_S", 0.03)
    pump(0.1, every=stream)
    assert comp.params.get("ARM_POSE_TMO_S") == pytest.approx(0.03)
    assert svc.estimator.stale_after_s == pytest.approx(0.03) and svc.pose.stale_s == 0.03
    # pose silences of 0.12 s: every tick sees the pose fresh up to 0.03 s after the last
    # sample and stale beyond (the old 0.2 s, or the filter's covariance limit at ~0.09 s,
    # would keep it fresh well past 0.03 s)
    seen = []  # (age of the pose at the evaluated time, fresh)

    def record():
        svc.tick(time.monotonic())
        if svc.body_pose is not None:
            seen.append((svc.body_pose.t_s - svc.pose.last_rx_s, svc.pose_fresh))

    for _ in range(4):
        pump(0.05, every=stream)
        end = time.monotonic() + 0.12
        while time.monotonic() < end:
            record()
            time.sleep(0.003)
    late_fresh = [a for a, f in seen if f and a > 0.03]
    assert not late_fresh, late_fresh
    assert any(f for a, f in seen if a <= 0.03)  # fresh right after a sample
    assert sum(1 for a, f in seen if 0.035 < a < 0.08) >= 3  # the window was exercised
    assert any(a > 0.03 and not f for a, f in seen)
    # a long timeout: the estimate itself is stale only after it (its covariance makes the
    # pose unhealthy sooner, which is the filter's own limit, not the timeout)
    _set(gcs, "ARM_POSE_TMO_S", 1.0)
    pump(0.1, every=stream)
    assert comp.params.get("ARM_POSE_TMO_S") == pytest.approx(1.0)
    t_last = svc.pose.last_rx_s
    assert not svc.estimator.estimate_at(t_last + 0.9).stale
    assert svc.estimator.estimate_at(t_last + 1.1).stale


def test_pose_timeout_param_reaches_the_imu_filter():
    from companion.service import make_estimator

    cfg = parse_config(
        {
            "servos": {"port": "/dev/null"},
            "pose": {"source": "imu"},
            "safety": {"pose_stale_s": 0.3},
        }
    )
    est = make_estimator(cfg)
    assert est.stale_after_s == pytest.approx(0.3)  # what ARM_POSE_TMO_S shows, from the start
    svc = build_loop(cfg, _NoServos(), estimator=est, pose_sync=False)
    store = ParamStore(default_param_defs(_param_apply(svc)), values=_param_values(cfg))
    assert store.set("ARM_POSE_TMO_S", 2.0).ok
    assert est.stale_after_s == pytest.approx(2.0) and svc.pose.stale_s == pytest.approx(2.0)
    assert est.attitude.stale_after_s == pytest.approx(2.0)


def test_read_only_params_refused_with_old_value_and_reason(wired):
    svc, comp, gcs, pump, _ = wired
    for name, value, want, why in (
        ("ARM_LOOP_HZ", 400, 200, "set control.rate_hz in the config and restart"),
        ("ARM_STOW_ON_LOSS", 0, 1, "always stows"),
    ):
        _set(gcs, name, value, 6)
        got = []
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not (
            any(m.get_type() == "PARAM_VALUE" for m in got)
            and any(m.get_type() == "STATUSTEXT" for m in got)
        ):
            pump(0.02)
            while (m := gcs.recv_match(blocking=False)) is not None:
                if m.get_type() in ("PARAM_VALUE", "STATUSTEXT"):
                    got.append(m)
        pv = [m for m in got if m.get_type() == "PARAM_VALUE" and m.param_id == name]
        assert pv and pv[0].param_value == want
        texts = "".join(m.text for m in got if m.get_type() == "STATUSTEXT")  # 50-byte chunks
        assert f"{name} is read-only" in texts and why in texts, texts
        assert comp.params.get(name) == want
    assert svc.period_s == pytest.approx(1 / 200)


def test_stored_values_apply_at_restart_and_read_only_ones_are_ignored(tmp_path):
    from companion.mavlink.params import TomlParamFile
    from companion.service import attach_component
    from drivers.mavlink.link import AutopilotLink, open_connection

    cfg_path = tmp_path / "arm.toml"
    cfg_path.write_text("")
    TomlParamFile(tmp_path / "params.toml")(
        {"ARM_STATE_HZ": 40, "ARM_LINK_TMO_S": 0.5, "ARM_LOOP_HZ": 400, "ARM_GAIN_P": 2.5}
    )
    cfg = parse_config({"servos": {"port": "/dev/null"}})
    cfg = dataclasses.replace(cfg, source_path=str(cfg_path))
    conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=25)
    try:
        link = AutopilotLink(conn, rates_hz={}, link_timeout_s=cfg.autopilot.link_timeout_s)
        svc = build_loop(cfg, _NoServos(), link=link, pose_sync=False)
        comp = attach_component(svc, cfg, conn)
        assert comp.state_rate_hz == pytest.approx(40.0)
        assert link.link_timeout_s == pytest.approx(0.5)
        assert comp.params.get("ARM_LOOP_HZ") == 200  # what the loop runs at, not the file's
        assert svc.period_s == pytest.approx(1 / 200)
        assert "ARM_GAIN_P" not in comp.params
    finally:
        conn.close()


def test_no_dead_params():
    # every parameter is live (an apply function) or read-only (a reason), nothing else
    svc, store = _svc()
    live = set(_param_apply(svc))
    for d in default_param_defs():
        assert (d.name in live) != bool(d.read_only), d.name


def test_the_capture_fits_the_mocap_vertical_over_its_own_span():
    from estimators.pose_smoother import SMOOTH_HALF_WINDOW_S

    mocap, _ = _svc(pose={"source": "mocap", "mocap_capture_vertical_half_window_s": 0.25})
    assert mocap.pose.smooth_vertical_half_window_s == 0.25
    # the autopilot's EKF output keeps the whole window, whatever the mocap's says
    ap, _ = _svc(pose={"source": "autopilot", "mocap_capture_vertical_half_window_s": 0.25})
    assert ap.pose.smooth_vertical_half_window_s == SMOOTH_HALF_WINDOW_S
