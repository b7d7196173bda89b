"""The simulated flight controller on real UDP sockets, as a subprocess, with real clients."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

REPO = Path(__file__).resolve().parents[2]

# every test here starts real processes or runs a closed loop for seconds
pytestmark = pytest.mark.slow


def _start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen[str], dict[str, str]]:
    env = dict(os.environ, PYTHONPATH=str(REPO), MAVLINK20="1", HOME=str(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sitl", "autopilot", "--duration", "120", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=str(tmp_path),
    )
    line = proc.stdout.readline() if proc.stdout else ""
    if not line:
        proc.kill()
        raise RuntimeError(f"autopilot did not start: {proc.communicate()[1]}")
    return proc, json.loads(line)


def _stop(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        proc.terminate()
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


@pytest.fixture
def autopilot(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[dict[str, str]]:
    args = getattr(request, "param", ())
    proc, info = _start(tmp_path, *args)
    try:
        yield info
    finally:
        err = _stop(proc)
        assert proc.returncode == 0, err  # SIGTERM: clean exit with a status line
        assert '"status": "exit"' in err
        # No message raised inside the FC (it would be swallowed, and its ACK lost).
        assert json.loads(err.strip().splitlines()[-1])["mavlink_handler_errors"] == 0, err


def _client(url: str, sysid: int = 255, compid: int = 190):  # type: ignore[no-untyped-def]
    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
    m.mav.heartbeat_send(6, 8, 0, 0, 0)  # a UDP peer must speak first
    hb = m.wait_heartbeat(timeout=5)
    assert hb is not None, "no heartbeat from the simulated autopilot"
    return m


def _ack(m, command: int, timeout: float = 2.0):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if msg is not None and msg.command == command:
            return msg
    return None


def _collect(m, seconds: float) -> dict[str, list]:  # type: ignore[no-untyped-def]
    out: dict[str, list] = {}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.2)
        if msg is not None:
            out.setdefault(msg.get_type(), []).append(msg)
    return out


@pytest.mark.parametrize(
    ("autopilot", "flavor"),
    [(("--flavor", "ardupilot"), "ardupilot"), (("--flavor", "px4"), "px4")],
    indirect=["autopilot"],
)  # fmt: skip
def test_heartbeat_streams_and_version(autopilot: dict[str, str], flavor: str) -> None:
    m = _client(autopilot["companion"], sysid=1, compid=191)
    got = _collect(m, 1.5)
    hb = [h for h in got["HEARTBEAT"] if h.get_srcComponent() == 1][0]
    assert hb.type == 13  # MAV_TYPE_HEXAROTOR
    if flavor == "ardupilot":
        assert hb.autopilot == 3 and hb.custom_mode == 0  # ARDUPILOTMEGA, STABILIZE
        for name in ("SIM_STATE", "RAW_IMU", "SCALED_IMU", "ATTITUDE", "GLOBAL_POSITION_INT",
                     "LOCAL_POSITION_NED", "SYS_STATUS", "EXTENDED_SYS_STATE"):  # fmt: skip
            assert name in got, name
        assert "ODOMETRY" not in got and "HIGHRES_IMU" not in got
    else:
        assert hb.autopilot == 12 and hb.custom_mode == 3 << 16  # PX4, POSCTL
        for name in ("ODOMETRY", "HIGHRES_IMU", "ATTITUDE_QUATERNION", "ATTITUDE",
                     "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "SYS_STATUS"):  # fmt: skip
            assert name in got, name
        assert "SIM_STATE" not in got
        assert len(got["ATTITUDE"]) > 80  # onboard mode: 100 Hz
    # The FC numbers its frames, as a real autopilot does (receivers count loss by it):
    # the autopilot component's frames advance by one each, modulo 256, nothing lost on
    # the loopback (pymavlink keeps the per-source count of gaps it saw)
    fc_frames = [x for v in got.values() for x in v if x.get_srcComponent() == 1]
    assert len({x.get_seq() for x in fc_frames}) == min(256, len(fc_frames)) > 50
    assert m.mav_loss == 0, m.mav_loss
    m.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE
    av = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=2)
    assert av is not None and av.capabilities & 8192  # MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert _ack(m, 512).result == 0
    # TIMESYNC: tc1 = 0 is a request, answered with our ts1 echoed and the FC's time in tc1.
    m.mav.timesync_send(0, 123456789)
    ts = _wait_for(m, lambda t: t.get_type() == "TIMESYNC" and t.tc1 != 0, timeout=2.0)
    assert ts is not None and ts.ts1 == 123456789 and ts.tc1 > 0
    # And the FC asks too, as the real ones do: PX4 at 10 Hz on the onboard (companion) link.
    if flavor == "px4":
        reqs = [t for t in got.get("TIMESYNC", []) if t.tc1 == 0]
        assert 10 <= len(reqs) <= 20, len(reqs)
        assert 0 < reqs[-1].ts1 - reqs[0].ts1 < 2e9  # FC boot time in ns


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", [("--flavor", "ardupilot")], indirect=True)
def test_message_interval_honoured_at_200_hz(autopilot: dict[str, str]) -> None:
    m = _client(autopilot["companion"], sysid=1, compid=191)
    m.mav.command_long_send(1, 1, 511, 0, 31, 5000, 0, 0, 0, 0, 0)  # ATTITUDE_QUATERNION, 5 ms
    assert _ack(m, 511).result == 0
    m.mav.command_long_send(1, 1, 511, 0, 32, 4000, 0, 0, 0, 0, 0)  # LOCAL_POSITION_NED, 250 Hz
    assert _ack(m, 511).result == 0
    _collect(m, 0.5)  # drain what queued up before the window
    got = _collect(m, 3.0)
    for name, hz in (("ATTITUDE_QUATERNION", 200.0), ("LOCAL_POSITION_NED", 250.0)):
        msgs = got[name]
        span_s = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1e3
        rate = (len(msgs) - 1) / span_s
        assert abs(rate - hz) / hz < 0.05, (name, rate)
        assert abs(len(msgs) / 3.0 - hz) / hz < 0.10, (name, len(msgs))  # on the receive clock
    # GET_MESSAGE_INTERVAL reports it; -1 stops it.
    m.mav.command_long_send(1, 1, 510, 0, 31, 0, 0, 0, 0, 0, 0)
    mi = m.recv_match(type="MESSAGE_INTERVAL", blocking=True, timeout=2)
    assert mi is not None and mi.interval_us == 5000
    m.mav.command_long_send(1, 1, 511, 0, 31, -1, 0, 0, 0, 0, 0)
    assert _ack(m, 511).result == 0
    time.sleep(0.2)
    assert "ATTITUDE_QUATERNION" not in _collect(m, 0.5)


@pytest.mark.parametrize("autopilot", [("--airborne", "3", "--wind", "moderate")], indirect=True)
def test_params_change_the_weather_in_flight(autopilot: dict[str, str]) -> None:
    m = _client(autopilot["gcs"])
    m.mav.param_request_read_send(1, 1, b"SIM_WIND_SPD", -1)
    pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
    assert pv is not None and pv.param_id == "SIM_WIND_SPD" and pv.param_value == 5.0
    hud = [h.airspeed for h in _collect(m, 1.0).get("VFR_HUD", [])]
    assert hud and 3.5 < sum(hud) / len(hud) < 6.5
    m.mav.param_set_send(1, 1, b"SIM_WIND_SPD", 12.0, 9)
    pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
    assert pv.param_id == "SIM_WIND_SPD" and pv.param_value == 12.0
    time.sleep(1.0)
    hud = [h.airspeed for h in _collect(m, 1.0).get("VFR_HUD", [])]
    assert hud and sum(hud) / len(hud) > 9.0  # the drone now holds against 12 m/s
    # Out of range: refused, the echo carries the value still in force.
    m.mav.param_set_send(1, 1, b"SIM_WIND_SPD", 100.0, 9)
    pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
    assert pv.param_value == 12.0
    m.mav.param_request_list_send(1, 1)
    names = {p.param_id for p in _collect(m, 0.5).get("PARAM_VALUE", [])}
    assert {"SIM_WIND_TURB", "SIM_EST_POS_NSE", "SIM_MOC_HZ"} <= names


def test_position_streams_wait_for_the_ekf_origin_as_real_ardupilot(autopilot) -> None:
    # real ArduCopter SITL accepts LOCAL_POSITION_NED at boot and sends nothing until its EKF
    # has an origin, tens of seconds later (the companion must take the stream when it comes)
    m = _client(autopilot["gcs"])
    m.mav.param_set_send(1, 1, b"SIM_NO_ORIGIN", 1.0, 9)
    assert m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2).param_value == 1.0
    m.mav.command_long_send(1, 1, 511, 0, 32, 20_000, 0, 0, 0, 0, 0)  # LOCAL_POSITION_NED 50 Hz
    assert _ack(m, 511).result == 0  # accepted
    got = _collect(m, 0.5)
    assert "LOCAL_POSITION_NED" not in got and "GLOBAL_POSITION_INT" not in got, got.keys()
    assert got.get("ATTITUDE")  # the rest of the telemetry flows
    m.mav.param_set_send(1, 1, b"SIM_NO_ORIGIN", 0.0, 9)
    n = len(_collect(m, 0.5).get("LOCAL_POSITION_NED", []))
    assert 15 <= n <= 30, n  # the origin set: the stream at the rate asked


@pytest.mark.parametrize("autopilot", [("--flavor", "ardupilot", "--wind", "calm")], indirect=True)
def test_commands_and_bad_input(autopilot: dict[str, str]) -> None:
    m = _client(autopilot["gcs"])
    m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 31999).result == 3  # UNSUPPORTED
    m.mav.command_long_send(1, 1, 511, 0, 9999, 5000, 0, 0, 0, 0, 0)
    assert _ack(m, 511).result == 2  # DENIED: not a message we can stream
    m.mav.command_long_send(1, 1, 400, 0, 5, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 400).result == 2  # arm with param1 = 5
    m.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 2.0)
    assert _ack(m, 22).result == 4  # ArduPilot: takeoff outside GUIDED fails
    m.mav.command_long_send(1, 1, 511, 0, math.nan, math.nan, 0, 0, 0, 0, 0)
    assert _ack(m, 511).result == 2
    # REQUEST_DATA_STREAM (ArduPilot's stream groups): EXTRA1 (ATTITUDE, SIM_STATE) at 20 Hz.
    m.mav.request_data_stream_send(1, 1, 10, 20, 1)
    _collect(m, 0.3)
    n = len(_collect(m, 1.0).get("ATTITUDE", []))
    assert 15 <= n <= 25, n
    # Junk on the wire: garbage, a truncated frame, a bad CRC, an unknown message id.
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = int(autopilot["gcs"].rsplit(":", 1)[1])
    good = m.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m.mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    unknown = bytes([0xFD, 4, 0, 0, 7, 255, 190, 0x10, 0xA4, 0x00, 1, 2, 3, 4, 0x12, 0x34])
    for junk in (os.urandom(300), good[:9], bad_crc, unknown, b"\xfd" * 50):
        sock.sendto(junk, ("127.0.0.1", port))
    sock.close()
    assert _ack(m, 400, timeout=0.5) is None  # the corrupted ARM was not executed
    # Targeted at another component of our system: not ours to answer.
    m.mav.command_long_send(1, 99, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 400, timeout=0.5) is None
    # Still alive and flying the protocol: SET_MODE GUIDED, arm, takeoff.
    m.mav.set_mode_send(1, 1, 4)
    m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 400).result == 0
    m.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 2.0)
    assert _ack(m, 22).result == 0
    end = time.monotonic() + 8.0
    alt = 0.0
    while time.monotonic() < end and alt < 1.8:
        gp = m.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.5)
        if gp is not None:
            alt = gp.relative_alt / 1e3
    assert alt >= 1.8
    m.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 400).result == 4  # disarm in the air refused (FAILED on ArduPilot)


def _peer(url: str, sysid: int, compid: int):  # type: ignore[no-untyped-def]
    m = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
    m.mav.heartbeat_send(18 if compid == 191 else 6, 8, 0, 0, 0)
    assert m.wait_heartbeat(timeout=5) is not None
    return m


def _wait_for(m, pred, timeout: float = 2.0):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.1)
        if msg is not None and pred(msg):
            return msg
    return None


@pytest.mark.parametrize(
    "autopilot",
    [
        (
            "--flavor",
            "px4",
        )
    ],
    indirect=True,
)
def test_routing_between_companion_and_gcs(autopilot: dict[str, str]) -> None:
    gcs = _peer(autopilot["gcs"], 255, 190)
    comp = _peer(autopilot["companion"], 1, 191)
    time.sleep(0.2)  # both heartbeats seen, routes known
    # Companion → GCS (targeted at the GCS's sysid): reaches it, not acked by the FC.
    comp.mav.command_long_send(255, 190, 31010, 0, 7, 0, 0, 0, 0, 0, 0)
    got = _wait_for(gcs, lambda m: m.get_type() == "COMMAND_LONG" and m.command == 31010)
    assert got is not None and got.get_srcComponent() == 191 and got.param1 == 7
    # GCS → companion component.
    gcs.mav.command_long_send(1, 191, 31011, 0, 8, 0, 0, 0, 0, 0, 0)
    got = _wait_for(comp, lambda m: m.get_type() == "COMMAND_LONG" and m.command == 31011)
    assert got is not None and got.get_srcSystem() == 255
    # A command for the autopilot does not leak to the companion.
    gcs.mav.command_long_send(1, 1, 31012, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(gcs, 31012).result == 3
    assert _wait_for(comp, lambda m: m.get_type() == "COMMAND_LONG", timeout=0.5) is None
    # To all components of system 1: handled by the FC and passed on to the companion.
    gcs.mav.command_long_send(1, 0, 31013, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(gcs, 31013).result == 3
    got = _wait_for(comp, lambda m: m.get_type() == "COMMAND_LONG" and m.command == 31013)
    assert got is not None
    # Broadcast from the companion reaches the GCS; so does the companion's heartbeat.
    comp.mav.named_value_float_send(1234, b"ee_err", 0.5)
    got = _wait_for(gcs, lambda m: m.get_type() == "NAMED_VALUE_FLOAT")
    assert got is not None and got.name == "ee_err"
    # A message id the FC does not know (custom dialect) stays on its link.
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = int(autopilot["companion"].rsplit(":", 1)[1])
    frame = bytes([0xFD, 4, 0, 0, 9, 1, 191, 0x10, 0xA4, 0x00, 1, 2, 3, 4, 0x12, 0x34])
    sock.sendto(frame, ("127.0.0.1", port))
    sock.close()
    assert _wait_for(gcs, lambda m: m.get_msgId() == 42000, timeout=0.5) is None
    # PX4 forwards only between instances that both have MAV_n_FORWARD on (0 GCS link,
    # 1 companion link): off on either side, a command for the companion stays put
    for off in ("MAV_1_FORWARD", "MAV_0_FORWARD"):
        gcs.mav.param_set_send(1, 1, off.encode(), 0.0, 9)
        pv = _wait_for(gcs, lambda m, n=off: m.get_type() == "PARAM_VALUE" and m.param_id == n)
        assert pv is not None and pv.param_value == 0.0
        gcs.mav.command_long_send(1, 191, 31014, 0, 1, 0, 0, 0, 0, 0, 0)
        got = _wait_for(comp, lambda m: m.get_type() == "COMMAND_LONG", timeout=0.5)
        assert got is None, off
        gcs.mav.param_set_send(1, 1, off.encode(), 1.0, 9)
        assert _wait_for(gcs, lambda m, n=off: m.get_type() == "PARAM_VALUE" and m.param_id == n)
    gcs.mav.command_long_send(1, 191, 31014, 0, 2, 0, 0, 0, 0, 0, 0)
    got = _wait_for(comp, lambda m: m.get_type() == "COMMAND_LONG" and m.command == 31014)
    assert got is not None and got.param1 == 2  # both on again: forwarded


def _mavsdk_session(url: str, takeoff_alt_m: float) -> dict[str, float]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    ms = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        return _fly(ms, url, takeoff_alt_m, Action, Telemetry)
    finally:
        ms.destroy()


def _fly(ms, url: str, takeoff_alt_m: float, Action, Telemetry) -> dict[str, float]:  # type: ignore[no-untyped-def]  # noqa: N803
    assert int(ms.add_any_connection("udpout://" + url.split(":", 1)[1])) == 0
    system = ms.first_autopilot(5.0)
    assert system is not None, "MAVSDK discovered no autopilot"
    tel, act = Telemetry(system), Action(system)
    end = time.monotonic() + 5.0
    # as a ground-station script does: wait for health and for the first position (health can
    # turn ok from SYS_STATUS a moment before the first GLOBAL_POSITION_INT has arrived)
    while time.monotonic() < end and not (
        tel.health_all_ok() and math.isfinite(tel.position().latitude_deg)
    ):
        time.sleep(0.1)
    out = {"health_ok": float(tel.health_all_ok()), "lat": tel.position().latitude_deg}
    act.arm()
    act.set_takeoff_altitude(takeoff_alt_m)
    act.takeoff()
    end = time.monotonic() + 10.0
    while time.monotonic() < end and tel.position().relative_altitude_m < takeoff_alt_m - 0.2:
        time.sleep(0.1)
    out["alt_m"] = tel.position().relative_altitude_m
    out["in_air"] = float(tel.in_air())
    act.land()
    end = time.monotonic() + 12.0
    while time.monotonic() < end and tel.armed():
        time.sleep(0.1)
    out["armed_after_land"] = float(tel.armed())
    out["alt_after_land_m"] = tel.position().relative_altitude_m
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "autopilot",
    [("--flavor", "ardupilot", "--wind", "light"), ("--flavor", "px4", "--wind", "light")],
    indirect=True,
)  # fmt: skip
def test_mavsdk_connects_arms_takes_off_and_lands(
    autopilot: dict[str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))  # MAVSDK writes ~/.cache/mavsdk
    r = _mavsdk_session(autopilot["gcs"], 1.5)
    assert r["health_ok"] == 1.0
    assert abs(r["lat"]) > 1.0  # a real position fix
    assert r["alt_m"] > 1.2 and r["in_air"] == 1.0
    assert r["armed_after_land"] == 0.0 and abs(r["alt_after_land_m"]) < 0.2


def test_gcs_out_sends_to_a_listening_ground_station(tmp_path: Path) -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    proc, info = _start(tmp_path, "--gcs-out", f"127.0.0.1:{port}")
    try:
        assert info["gcs"] == f"udpin:127.0.0.1:{port}"
        m = mavutil.mavlink_connection(info["gcs"], source_system=255, source_component=190)
        assert m.wait_heartbeat(timeout=5) is not None  # without speaking first
        m.mav.command_long_send(1, 1, 511, 0, 30, 20000, 0, 0, 0, 0, 0)
        assert _ack(m, 511).result == 0  # and replies come back to it
        m.close()
    finally:
        err = _stop(proc)
    assert proc.returncode == 0, err


def test_crafted_junk_flood_does_not_stall_the_simulation(tmp_path: Path) -> None:
    """Datagrams full of frames that fail their CRC cost a decode each: the FC gives up on a
    datagram after a few and bounds each drain, so the physics keeps its pace (unbounded, each
    datagram would stall it ~90 ms)."""
    proc, info = _start(tmp_path, "--flavor", "px4", "--wind", "calm")
    try:
        m = _client(info["gcs"])
        port = int(info["gcs"].rsplit(":", 1)[1])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        junk = (b"\xfd" + bytes(11)) * 5400  # a HEARTBEAT header with a bad CRC every 12 bytes
        unknown = bytes([0xFD, 4, 0, 0, 7, 255, 190, 0x10, 0xA4, 0x00, 1, 2, 3, 4, 0x12, 0x34])
        for k in range(30):
            sock.sendto(junk, ("127.0.0.1", port))
            if k % 10 == 0:
                sock.sendto(unknown * 4000, ("127.0.0.1", port))
        sock.close()
        t0 = time.monotonic()
        m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = _ack(m, 31999, timeout=3.0)
        assert ack is not None and ack.result == 3
        assert time.monotonic() - t0 < 1.0
    finally:
        err = _stop(proc)
    assert proc.returncode == 0, err
    status = json.loads(err.strip().splitlines()[-1])
    assert status["mavlink_bad_datagrams"] >= 30
    assert status["slips"] == 0 and status["pace_lag_max_ms"] < 400.0, status


@pytest.mark.parametrize("autopilot", [("--flavor", "px4", "--airborne", "3")], indirect=True)
def test_fuzzed_fields_and_wrong_targets_never_crash_or_stall(autopilot: dict[str, str]) -> None:
    """Every message the FC handles, with NaN/inf/huge fields and wrong targets, over UDP."""
    import random

    m = _client(autopilot["gcs"])
    rng = random.Random(6)
    nasty = [math.nan, math.inf, -math.inf, 1e30, -1e30, -1.0, 0.0, 65535.0, 2.5e9]

    def f() -> float:
        return rng.choice(nasty) if rng.random() < 0.7 else rng.uniform(-1e4, 1e4)

    cmds = [400, 22, 21, 20, 17, 176, 192, 511, 510, 512, 520, 410, 246, 0, 65535]
    for _ in range(400):
        tgt_sys = rng.choice([1, 1, 1, 0, 2, 255])
        tgt_comp = rng.choice([1, 1, 0, 99, 191])
        kind = rng.randrange(8)
        if kind == 0:
            m.mav.command_long_send(
                tgt_sys, tgt_comp, rng.choice(cmds), 0, *[f() for _ in range(7)]
            )
        elif kind == 1:
            m.mav.command_int_send(
                tgt_sys, tgt_comp, rng.randrange(12), rng.choice(cmds), 0, 0, f(), f(), f(), f(),
                rng.randrange(-(2**31), 2**31), rng.randrange(-(2**31), 2**31), f(),
            )  # fmt: skip
        elif kind == 2:
            name = rng.choice([b"SIM_WIND_SPD", b"SIM_MOC_MSG", b"SIM_EST_POS_LAT", b"NOPE", b""])
            m.mav.param_set_send(tgt_sys, tgt_comp, name, f(), 9)
        elif kind == 3:
            m.mav.param_request_read_send(
                tgt_sys, tgt_comp, b"\xff\x00junk", rng.randrange(-1, 32767)
            )
        elif kind == 4:
            m.mav.set_position_target_local_ned_send(
                0, tgt_sys, tgt_comp, rng.randrange(256), rng.randrange(65536),
                *[f() for _ in range(11)],
            )  # fmt: skip
        elif kind == 5:
            m.mav.set_position_target_global_int_send(
                0, tgt_sys, tgt_comp, rng.randrange(256), rng.randrange(65536),
                rng.randrange(-(2**31), 2**31), rng.randrange(-(2**31), 2**31),
                *[f() for _ in range(9)],
            )  # fmt: skip
        elif kind == 6:
            m.mav.set_mode_send(tgt_sys, rng.randrange(256), rng.randrange(2**32))
        else:
            m.mav.request_data_stream_send(
                tgt_sys, tgt_comp, rng.randrange(256), rng.randrange(65536), rng.randrange(3)
            )
        if rng.random() < 0.1:
            time.sleep(0.005)
    # A huge interval (beyond MESSAGE_INTERVAL's int32) is refused, and GET still answers.
    m.mav.command_long_send(1, 1, 511, 0, 30, 2.5e9, 0, 0, 0, 0, 0)
    assert _ack(m, 511).result == 2
    m.mav.command_long_send(1, 1, 511, 0, 30, 1e30, 0, 0, 0, 0, 0)
    assert _ack(m, 511).result == 2
    m.mav.command_long_send(1, 1, 510, 0, 30, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 510) is not None
    # Alive, answering, and still flying the protocol at its pace.
    _collect(m, 0.3)
    m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
    assert _ack(m, 31999).result == 3
    m.mav.param_request_read_send(1, 1, b"SIM_MOC_MSG", -1)
    pv = _wait_for(m, lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "SIM_MOC_MSG")
    assert pv is not None and pv.param_value in (0.0, 1.0, 2.0)  # 1.5, NaN... were refused
    hb = _wait_for(m, lambda x: x.get_type() == "HEARTBEAT" and x.get_srcComponent() == 1, 2.5)
    assert hb is not None


def test_ardupilot_sends_timesync_requests_and_times_the_answers(tmp_path: Path) -> None:
    proc, info = _start(tmp_path, "--flavor", "ardupilot", "--wind", "calm")
    try:
        m = _client(info["companion"], sysid=1, compid=191)
        req = _wait_for(m, lambda x: x.get_type() == "TIMESYNC" and x.tc1 == 0, timeout=3.0)
        assert req is not None and req.ts1 % 1000 == 1  # ArduPilot: boot ns + its sysid
        m.mav.timesync_send(int(time.monotonic() * 1e9), req.ts1)  # answer it
        m.mav.timesync_send(5, 12345)  # an answer to nothing we sent: ignored
        time.sleep(0.3)
    finally:
        err = _stop(proc)
    status = json.loads(err.strip().splitlines()[-1])
    assert status["timesync_answers"] == 1
    assert 0.0 < status["timesync_rtt_median_ms"] < 300.0


@pytest.mark.parametrize(
    "autopilot", [("--airborne", "2", "--mocap-hz", "50", "--mocap-msg", "both")], indirect=True
)
def test_mocap_as_att_pos_mocap_and_odometry(autopilot: dict[str, str]) -> None:
    m = _client(autopilot["companion"], sysid=1, compid=191)
    got = _collect(m, 1.0)
    apm = [x for x in got.get("ATT_POS_MOCAP", []) if x.get_srcComponent() == 197]
    odo = [x for x in got.get("ODOMETRY", []) if x.get_srcComponent() == 197]
    assert 35 <= len(apm) <= 65 and 35 <= len(odo) <= 65, (len(apm), len(odo))
    a = apm[-1]
    assert abs(a.z + 2.0) < 0.1 and abs(math.hypot(*a.q) - 1.0) < 1e-4
    assert a.covariance[0] < 1e-5  # mocap-grade (0.3 mm)
    # Switch to ATT_POS_MOCAP only through the parameter.
    m.mav.param_set_send(1, 1, b"SIM_MOC_MSG", 1.0, 9)
    pv = _wait_for(m, lambda x: x.get_type() == "PARAM_VALUE" and x.param_id == "SIM_MOC_MSG")
    assert pv is not None and pv.param_value == 1.0
    _collect(m, 0.2)
    got = _collect(m, 0.6)
    assert got.get("ATT_POS_MOCAP") and not [
        x for x in got.get("ODOMETRY", []) if x.get_srcComponent() == 197
    ]
