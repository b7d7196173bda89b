"""AutopilotLink against a small pymavlink autopilot over real UDP (until the SITL autopilot)."""

from __future__ import annotations

import math
import os
import socket
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from drivers.mavlink.link import AutopilotLink, open_connection  # noqa: E402
from drivers.samples import (  # noqa: E402
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    LandedState,
    LandedStateSample,
    OdometrySample,
    PositionSample,
)

STREAM_MSGS = {1: (105,), 6: (32,), 10: (31,), 2: (245,)}  # MAV_DATA_STREAM → ids


class FakeAutopilot(threading.Thread):
    """Sends HEARTBEAT, answers TIMESYNC and rate requests, streams what was asked for.

    mode: "interval" (honours SET_MESSAGE_INTERVAL), "legacy" (answers it UNSUPPORTED,
    honours REQUEST_DATA_STREAM), "deaf_once" (ignores the first interval request).
    Its boot clock is the local monotonic clock plus ``boot_offset_s``.
    """

    def __init__(self, port: int, *, mode: str = "interval", autopilot: int = 12) -> None:
        super().__init__(daemon=True)
        from pymavlink.dialects.v20 import common as mavlink

        self.mavlink = mavlink
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dst = ("127.0.0.1", port)
        self.mode = mode
        self.autopilot = autopilot
        self.boot_offset_s = 1234.5
        self.heartbeats = True
        self.streams = True
        self.stop_evt = threading.Event()
        self.rates: dict[int, float] = {}
        self.interval_requests: list[tuple[int, float]] = []
        self.stream_requests: list[tuple[int, int]] = []
        self.timesync_requests = 0
        self.sent_att: dict[int, float] = {}  # time_boot_ms → local monotonic send time
        self._deaf = mode == "deaf_once"

    def boot_us(self, now: float) -> int:
        return int((now + self.boot_offset_s) * 1e6)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dst)

    def run(self) -> None:
        m = self.mavlink
        next_hb = 0.0
        due: dict[int, float] = {}
        while not self.stop_evt.is_set():
            now = time.monotonic()
            if self.heartbeats and now >= next_hb:
                next_hb = now + 0.2
                self.send(m.MAVLink_heartbeat_message(2, self.autopilot, 129, 4, 4, 3))
            self._receive(now)
            for mid, hz in list(self.rates.items()) if self.streams else ():
                if now >= due.get(mid, 0.0):
                    due[mid] = now + 1.0 / hz
                    self._stream(mid, now)
            time.sleep(0.001)
        self.sock.close()

    def _stream(self, mid: int, now: float) -> None:
        m = self.mavlink
        ms = self.boot_us(now) // 1000
        if mid == 31:
            self.sent_att[ms] = now
            self.send(m.MAVLink_attitude_quaternion_message(ms, 1, 0, 0, 0, 0.1, 0.2, 0.3))
        elif mid == 32:
            self.send(m.MAVLink_local_position_ned_message(ms, 1, 2, -3, 0.1, 0, 0))
        elif mid == 105:
            self.send(
                m.MAVLink_highres_imu_message(self.boot_us(now), 0, 0, -9.8, 0.01, 0, 0, *[0] * 8)
            )
        elif mid == 245:
            self.send(m.MAVLink_extended_sys_state_message(0, 2))

    def _receive(self, now: float) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                t = msg.get_type()
                if t == "COMMAND_LONG" and msg.command == 511:
                    self.interval_requests.append((int(msg.param1), msg.param2))
                    if self._deaf:
                        self._deaf = False
                        continue
                    res = 3 if self.mode == "legacy" else 0
                    self.send(self.mavlink.MAVLink_command_ack_message(511, res, 0, 0, 25, 1))
                    if res == 0:
                        self.rates[int(msg.param1)] = 1e6 / msg.param2
                elif t == "REQUEST_DATA_STREAM":
                    self.stream_requests.append((msg.req_stream_id, msg.req_message_rate))
                    if self.mode == "legacy":
                        for mid in STREAM_MSGS.get(msg.req_stream_id, ()):
                            self.rates[mid] = float(msg.req_message_rate)
                elif t == "TIMESYNC" and msg.tc1 == 0:
                    self.timesync_requests += 1
                    now_ns = time.monotonic_ns()
                    tc1 = now_ns + int(self.boot_offset_s * 1e9)
                    self.send(self.mavlink.MAVLink_timesync_message(tc1, msg.ts1))


@pytest.fixture
def link_and_ap(request, udp_conn):
    mode = getattr(request, "param", "interval")
    ap = FakeAutopilot(udp_conn.port.getsockname()[1], mode=mode)
    ap.start()
    events: list[bool] = []
    link = AutopilotLink(
        udp_conn,
        rates_hz={
            "ATTITUDE_QUATERNION": 50,
            "LOCAL_POSITION_NED": 20,
            "HIGHRES_IMU": 50,
            "EXTENDED_SYS_STATE": 5,
        },
        link_timeout_s=0.5,
        reask_s=0.3,
        on_link_change=events.append,
    )
    try:
        yield link, ap, events
    finally:
        ap.stop_evt.set()
        ap.join(2)


def _run(link, seconds, until=None):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        out.extend(link.poll(0.01))
        if until is not None and until(out):
            break
    return out


@pytest.mark.slow
def test_finds_px4_requests_rates_and_decodes(link_and_ap):
    link, ap, _ = link_and_ap
    samples = _run(link, 3.0, until=lambda s: sum(type(x) is AttitudeSample for x in s) > 60)
    assert link.found and link.autopilot == "px4" and (link.system_id, link.component_id) == (1, 1)
    req = dict(ap.interval_requests)
    assert req[31] == pytest.approx(20_000) and req[32] == pytest.approx(50_000)
    assert req[105] == pytest.approx(20_000) and req[245] == pytest.approx(200_000)
    kinds = {type(s) for s in samples}
    assert {AttitudeSample, PositionSample, ImuSample, LandedStateSample, HeartbeatSample} <= kinds
    hb = next(s for s in samples if isinstance(s, HeartbeatSample))
    assert hb.armed and hb.autopilot == "px4" and hb.custom_mode == 4
    pos = next(s for s in samples if isinstance(s, PositionSample))
    assert pos.position_ned_m == (1, 2, -3) and pos.source == "autopilot"
    imu = next(s for s in samples if isinstance(s, ImuSample))
    assert imu.frame == "frd" and imu.accel_m_s2[2] == pytest.approx(-9.8)
    ls = next(s for s in samples if isinstance(s, LandedStateSample))
    assert ls.landed_state == LandedState.IN_AIR
    st = {r.name: r for r in link.rate_status()}
    assert st["ATTITUDE_QUATERNION"].measured_hz > 20


@pytest.mark.slow
def test_timesync_maps_autopilot_stamps_to_local_clock(link_and_ap):
    link, ap, _ = link_and_ap
    samples = _run(link, 3.0, until=lambda s: sum(type(x) is AttitudeSample for x in s) > 80)
    est = link.timesync.estimate
    assert est is not None and ap.timesync_requests >= 5
    # the peer's boot clock is local + 1234.5 s: offset +1234.5 s within the RTT bound
    assert est.offset_ns / 1e9 == pytest.approx(1234.5, abs=0.005)
    late = [s for s in samples if type(s) is AttitudeSample][-40:]
    for s in late:
        assert s.t_s <= s.rx_t_s
        assert s.rx_t_s - s.t_s < 0.05  # age known and small on loopback
    # each sample dated at its send time (time_boot_ms truncates to 1 ms)
    errs = []
    for s in late:
        ms = round((s.t_s + 1234.5) * 1000)
        sent = ap.sent_att.get(ms) or ap.sent_att.get(ms - 1) or ap.sent_att.get(ms + 1)
        if sent is not None:
            errs.append(abs(s.t_s - sent))
    assert errs and max(errs) < 0.003


@pytest.mark.parametrize("link_and_ap", ["legacy"], indirect=True)
def test_falls_back_to_request_data_stream(link_and_ap):
    link, ap, _ = link_and_ap
    samples = _run(link, 3.0, until=lambda s: sum(type(x) is AttitudeSample for x in s) > 20)
    assert ap.stream_requests, "no REQUEST_DATA_STREAM sent"
    assert (10, 50) in ap.stream_requests
    assert any(type(s) is AttitudeSample for s in samples)
    assert {r.method for r in link.rate_status()} == {"data_stream"}


@pytest.mark.parametrize("link_and_ap", ["deaf_once"], indirect=True)
def test_reasks_until_stream_arrives(link_and_ap):
    link, ap, _ = link_and_ap
    samples = _run(link, 3.0, until=lambda s: sum(type(x) is AttitudeSample for x in s) > 10)
    att = [r for r in ap.interval_requests if r[0] == 31]
    assert len(att) >= 2  # asked again after the first request went unanswered
    assert any(type(s) is AttitudeSample for s in samples)


def test_link_loss_and_regain(link_and_ap):
    link, ap, events = link_and_ap
    _run(link, 2.0, until=lambda s: link.found)
    assert not link.link_lost
    ap.heartbeats = ap.streams = False  # silent: no heartbeat and none of the streams
    _run(link, 2.0, until=lambda s: link.link_lost)
    assert link.link_lost and events == [True]
    ap.heartbeats = ap.streams = True
    _run(link, 2.0, until=lambda s: not link.link_lost)
    assert not link.link_lost and events == [True, False]


def _peer(port, sysid, compid):
    from pymavlink.dialects.v20 import common as mavlink

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return s, mav, mavlink, ("127.0.0.1", port)


def test_autopilot_detection_ignores_gcs_and_components(udp_conn):
    port = udp_conn.port.getsockname()[1]
    s, mav, m, dst = _peer(port, 255, 190)
    s.sendto(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav), dst)  # a GCS
    s2, mav2, _, _ = _peer(port, 1, 154)
    s2.sendto(m.MAVLink_heartbeat_message(26, 8, 0, 0, 0, 3).pack(mav2), dst)  # a gimbal
    link = AutopilotLink(udp_conn, rates_hz={"ATTITUDE_QUATERNION": 10})
    _run(link, 0.3)
    assert not link.found
    s3, mav3, _, _ = _peer(port, 1, 1)
    s3.sendto(m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav3), dst)  # ArduPilot
    _run(link, 0.5, until=lambda _s: link.found)
    assert link.autopilot == "ardupilot" and link.component_id == 1
    for x in (s, s2, s3):
        x.close()


def test_mocap_sources_and_odometry_frames(udp_conn):
    port = udp_conn.port.getsockname()[1]
    ap, apmav, m, dst = _peer(port, 1, 1)
    mc, mcmav, _, _ = _peer(port, 1, 197)
    link = AutopilotLink(udp_conn, rates_hz={"ATTITUDE_QUATERNION": 10})
    ap.sendto(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(apmav), dst)
    _run(link, 0.5, until=lambda _s: link.found)
    q90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # yaw 90°: body x → east
    nan = float("nan")
    mc.sendto(m.MAVLink_att_pos_mocap_message(0, q90, 1, 2, 3).pack(mcmav), dst)
    mc.sendto(m.MAVLink_vision_position_estimate_message(0, 4, 5, 6, 0, 0, 0).pack(mcmav), dst)
    # ODOMETRY with body-frame velocity 1 m/s forward, from the mocap relay
    mc.sendto(
        m.MAVLink_odometry_message(
            0, 1, 12, 7, 8, 9, q90, 1, 0, 0, 0, 0, 0.5, [nan] * 21, [nan] * 21
        ).pack(mcmav),
        dst,
    )
    # ODOMETRY from the autopilot, NED velocity (child frame LOCAL_NED)
    ap.sendto(
        m.MAVLink_odometry_message(
            0, 1, 1, 1, 1, 1, (1, 0, 0, 0), 0, 2, 0, nan, nan, nan, [nan] * 21, [nan] * 21
        ).pack(apmav),
        dst,
    )
    # a bad frame id and a zero quaternion: dropped
    mc.sendto(
        m.MAVLink_odometry_message(
            0, 8, 12, 0, 0, 0, (1, 0, 0, 0), 0, 0, 0, 0, 0, 0, [nan] * 21, [nan] * 21
        ).pack(mcmav),
        dst,
    )
    mc.sendto(m.MAVLink_att_pos_mocap_message(0, (0, 0, 0, 0), 1, 2, 3).pack(mcmav), dst)
    out = [s for s in _run(link, 0.5, until=lambda s: len(s) >= 4) if type(s) is OdometrySample]
    assert [s.source for s in out] == ["mocap", "mocap", "mocap", "autopilot"]
    assert out[0].position_ned_m == (1, 2, 3) and out[0].q_ned_from_frd == pytest.approx(q90)
    assert out[1].position_ned_m == (4, 5, 6) and out[1].q_ned_from_frd == pytest.approx(
        (1, 0, 0, 0)
    )
    assert out[2].velocity_ned_m_s == pytest.approx((0, 1, 0), abs=1e-6)  # rotated into NED
    assert out[2].rates_frd_rad_s == pytest.approx((0, 0, 0.5))
    assert out[3].velocity_ned_m_s == pytest.approx((0, 2, 0)) and out[3].rates_frd_rad_s is None
    assert link.dropped_samples == 2
    for x in (ap, mc):
        x.close()


def test_bad_input_never_crashes_and_good_frames_still_decode(udp_conn):
    port = udp_conn.port.getsockname()[1]
    s, mav, m, dst = _peer(port, 1, 1)
    link = AutopilotLink(udp_conn, rates_hz={"ATTITUDE_QUATERNION": 10})
    s.sendto(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav), dst)
    _run(link, 0.5, until=lambda _s: link.found)
    good = m.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x55
    nan_q = m.MAVLink_attitude_quaternion_message(2, *[float("nan")] * 4, 0, 0, 0).pack(mav)
    junk = [
        b"",
        b"\xfd",
        bytes(bad_crc),
        good[:-3],
        good[:5],
        b"\xfe" + good[1:],
        bytes(range(256)) * 4,
        b"\xfd\xff\x00" + bytes(20),
        nan_q,
        good + good[:7],  # a good frame then a truncated one in one datagram
    ]
    for j in junk:
        s.sendto(j, dst)
    s.sendto(good, dst)
    out = [x for x in _run(link, 0.5) if type(x) is AttitudeSample]
    assert len(out) == 2  # the good frame alone and the one followed by junk
    assert link.reader.bad_frames >= 4 and link.dropped_samples == 1
    s.close()


def test_fast_decoder_matches_pymavlink(udp_conn):
    """The fast path must decode exactly what pymavlink does (incl. trimmed payloads)."""
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from pymavlink.dialects.v20 import common as m

    from drivers.mavlink.link import MessageReader

    mav = m.MAVLink(None, srcSystem=3, srcComponent=4)
    reader = MessageReader(udp_conn, fast_ids=[31, 32, 105, 331, 138])
    fl = st.floats(allow_nan=False, width=32)

    @settings(max_examples=60, deadline=None)
    @given(st.integers(0, 2**32 - 1), st.lists(fl, min_size=7, max_size=7), st.integers(0, 255))
    def check(tb, f, b):
        for msg in (
            m.MAVLink_attitude_quaternion_message(tb, *f),
            m.MAVLink_local_position_ned_message(tb, *f[:6]),
            m.MAVLink_odometry_message(
                tb, 1, 12, *f[:3], f[3:7], *f[:6], [f[0]] * 21, [0.0] * 21, b, 0, 0
            ),
            m.MAVLink_att_pos_mocap_message(tb, f[:4], *f[4:7]),
        ):
            frame = msg.pack(mav)
            ref = udp_conn.mav.decode(bytearray(frame))
            mid = msg.get_msgId()
            fast = reader._fast_decode(reader._fast[mid], frame, 0, frame[1], mid)
            assert fast is not None
            assert (fast.get_srcSystem(), fast.get_srcComponent()) == (3, 4)
            for name in ref.get_fieldnames():
                assert getattr(fast, name) == getattr(ref, name), name

    check()


def test_serial_stream_path_over_a_pty():
    """A serial device URL (pty here): the stream parser, frames split across reads."""
    import tty

    from pymavlink.dialects.v20 import common as m

    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    conn = open_connection(f"{name},115200", source_system=1, source_component=25)
    try:
        mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
        link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": 10}, announce=False)
        stream = m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav)
        for k in range(5):
            stream += m.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        stream = b"\x00garbage" + stream
        for i in range(0, len(stream), 7):  # odd chunks: frames cut anywhere
            os.write(master, stream[i : i + 7])
        out = []
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline and sum(type(s) is AttitudeSample for s in out) < 5:
            out.extend(link.poll(0.02))
        assert link.found and link.autopilot == "ardupilot"
        assert sum(type(s) is AttitudeSample for s in out) == 5
    finally:
        conn.close()
        os.close(master)
        os.close(slave)


def test_serial_stream_drops_mavlink1_frames():
    """MAVLink 2 only on streams too: pymavlink's parser would decode 0xFE frames."""
    import tty

    from pymavlink.dialects.v20 import common as m

    master, slave = os.openpty()
    tty.setraw(slave)
    conn = open_connection(f"{os.ttyname(slave)},115200", source_system=1, source_component=25)
    try:
        mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
        link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": 10}, announce=False)
        hb = m.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
        att = m.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0)
        os.write(master, hb.pack(mav, force_mavlink1=True) + att.pack(mav, force_mavlink1=True))
        out = []
        deadline = time.monotonic() + 0.4
        while time.monotonic() < deadline:
            out.extend(link.poll(0.02))
        assert out == [] and not link.found and link.reader.v1_frames == 2
        os.write(master, hb.pack(mav) + att.pack(mav))  # the same as MAVLink 2: taken
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and not any(type(s) is AttitudeSample for s in out):
            out.extend(link.poll(0.02))
        assert link.found and any(type(s) is AttitudeSample for s in out)
    finally:
        conn.close()
        os.close(master)
        os.close(slave)


@pytest.mark.slow
def test_tcp_waits_for_an_autopilot_that_listens_later(caplog):
    """`tcp:` to an autopilot not listening yet: retried with back-off and logged, not given
    up after two refusals (a companion often boots before the autopilot). The listener
    comes up 2.3 s later; the link then finds the autopilot on that connection."""
    import logging

    from pymavlink.dialects.v20 import common as mavlink

    probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # a free port nobody listens on (yet)
    served = threading.Event()

    def autopilot_later():
        time.sleep(2.3)
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        srv.settimeout(10)
        try:
            c, _ = srv.accept()
        except OSError:
            srv.close()
            return
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        for _ in range(30):
            c.sendall(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
            if served.wait(0.1):
                break
        c.close()
        srv.close()

    th = threading.Thread(target=autopilot_later, daemon=True)
    th.start()
    caplog.set_level(logging.WARNING, logger="drivers.mavlink")
    t0 = time.monotonic()
    conn = open_connection(f"tcp:127.0.0.1:{port}", source_system=1, source_component=25)
    try:
        assert time.monotonic() - t0 >= 2.0
        refusals = [r for r in caplog.records if "retrying" in r.getMessage()]
        assert len(refusals) >= 3 and "attempt" in refusals[0].getMessage()
        link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": 10})
        _run(link, 2.0, until=lambda _s: link.found)
        assert link.found and link.autopilot == "px4"
    finally:
        served.set()
        conn.close()
        th.join(5)


def test_a_stream_that_comes_after_the_requests_gave_up_is_ok_again(caplog):
    """ArduPilot accepts LOCAL_POSITION_NED's interval at boot but sends none until its EKF
    has an origin (tens of seconds later): the requests give up (one warning), and once the
    stream arrives it is "ok" again and its rate is said once, not left as "gave_up"."""
    from drivers.mavlink.autopilot import MSG_IDS, AutopilotState

    t = [0.0]
    st = AutopilotState({"LOCAL_POSITION_NED": 50}, clock=lambda: t[0],
                        send=lambda *_a: None, autopilot_system_id=1)  # fmt: skip
    st.component_id = 1
    for k in range(100):  # 10 s of nothing
        t[0] = k * 0.1
        st.request_rates(t[0])
    assert [r.state for r in st.rate_status()] == ["gave_up"]
    arrivals = st.arrivals_by_id()[MSG_IDS["LOCAL_POSITION_NED"]]
    with caplog.at_level("INFO", logger="drivers.mavlink.autopilot"):
        for k in range(150):  # then 3 s at 50 Hz
            t[0] = 10.0 + k * 0.02
            arrivals.append(t[0])
            st.request_rates(t[0])
    assert [r.state for r in st.rate_status()] == ["ok"]
    said = [r.getMessage() for r in caplog.records if "arrives at" in r.getMessage()]
    assert len(said) == 1 and "LOCAL_POSITION_NED" in said[0]
