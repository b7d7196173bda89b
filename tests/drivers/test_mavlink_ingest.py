"""The lean pose ingest path: direct frame → sample decoding and the early hand-over
(``AutopilotLink.poll(until_sample=True)``), over real UDP sockets."""

from __future__ import annotations

import dataclasses
import math
import os
import select
import socket
import struct

import pytest

os.environ.setdefault("MAVLINK20", "1")

from drivers.mavlink.decode import (  # noqa: E402
    new_attitude,
    new_imu,
    new_odometry,
    new_position,
)
from drivers.mavlink.link import (  # noqa: E402
    AutopilotLink,
    enable_signing,
)
from drivers.samples import (  # noqa: E402
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    OdometrySample,
    PositionSample,
)

RX = 1000.0  # the links' injected clock: both decoding paths see the same arrival time


@pytest.fixture
def rig(udp_conn):
    """A link (udpin, fixed clock) whose autopilot 1/1 is already found, and that peer."""
    from pymavlink.dialects.v20 import common as m

    dst = ("127.0.0.1", udp_conn.port.getsockname()[1])
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    other: list = []
    link = AutopilotLink(
        udp_conn,
        clock=lambda: RX,
        rates_hz={"ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 50, "HIGHRES_IMU": 100},
        announce=False,
        other_sink=lambda msg, rx: other.append(msg),
        other_ids=[253],  # STATUSTEXT (not the flood: NAMED_VALUE_FLOAT)
    )
    peer.sendto(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav), dst)
    _drain(link)
    assert link.found
    other.clear()
    try:
        yield link, peer, dst, mav, m, other
    finally:
        peer.close()


def _drain(link, until_sample=False):
    """Read until the socket is empty; the samples of each call, in order."""
    calls = []
    select.select([link.reader.fileno()], [], [], 1.0)
    while True:
        got = link.poll(0.0, until_sample=until_sample)
        if not got and not _readable(link):
            return calls
        if got:
            calls.append(got)


def _readable(link) -> bool:
    return bool(select.select([link.reader.fileno()], [], [], 0.0)[0])


def _send_all(peer, dst, datagrams):
    for d in datagrams:
        peer.sendto(d, dst)


# ---- the direct decoders give what the generic path gives ----


def test_direct_decoders_equal_the_generic_path(rig):
    """For the directly decoded ids, the sample (and drop count) equals handle_message's on
    pymavlink's decode of the same frame, incl. trimmed payloads, NaN/inf, and a TIMESYNC
    offset (t_s mapped onto the local clock): the autopilot's streams, and the poses of a
    mocap relay (another component) and of the autopilot's ODOMETRY."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    link, peer, dst, mav, m, _ = rig
    assert set(link._direct) == {30, 31, 32, 102, 105, 138, 331}
    relay = m.MAVLink(None, srcSystem=1, srcComponent=197)
    special = st.sampled_from([0.0, -0.0, 1.0, math.nan, math.inf, -math.inf, 1e-30, 3e38])
    fl = st.one_of(special, st.floats(width=32))
    ref_link = AutopilotLink(
        link.conn, clock=lambda: RX, rates_hz={"ATTITUDE_QUATERNION": 100}, announce=False
    )
    ref_link.system_id, ref_link.component_id = 1, 1
    generic: list = []  # messages that took the message-object path instead
    handle = link.handle_message
    link.handle_message = lambda msg, rx: generic.append(msg) or handle(msg, rx)

    @settings(max_examples=80, deadline=None)
    @given(
        st.integers(0, 2**32 - 1),
        st.integers(0, 2**64 - 1),
        st.lists(fl, min_size=13, max_size=13),
        st.booleans(),
        st.sampled_from([1, 20, 0, 8]),  # LOCAL_NED, LOCAL_FRD, other frames
        st.sampled_from([8, 12, 1]),  # BODY_FRD, BODY_FLU?, LOCAL_NED
    )
    def check(tb, tu, f, synced, frame_id, child_id):
        for lk in (link, ref_link):
            lk.timesync.reset()
            if synced:  # remote clock = local + 1234.5 s, exchange RX-ish
                lk.timesync.add_exchange(10**12, 10**12 + 1_234_500_000_000, 10**12 + 2000)
        cov = [math.nan] + [0.0] * 20
        odo = (tu, frame_id, child_id, *f[:3], f[3:7], *f[7:13], cov, cov)
        msgs = (
            (mav, m.MAVLink_attitude_quaternion_message(tb, *f[:7])),
            (mav, m.MAVLink_local_position_ned_message(tb, *f[:6])),
            (mav, m.MAVLink_attitude_message(tb, *f[:6])),
            (mav, m.MAVLink_highres_imu_message(tu, *f[:6], *[0.0] * 7, 0, 0)),
            (mav, m.MAVLink_odometry_message(*odo)),
            (relay, m.MAVLink_odometry_message(*odo)),
            (relay, m.MAVLink_att_pos_mocap_message(tu, f[:4], *f[4:7])),
            (relay, m.MAVLink_vision_position_estimate_message(tu, *f[:6])),
        )
        for sender, msg in msgs:
            frame = msg.pack(sender)
            d0, r0 = link.dropped_samples, ref_link.dropped_samples
            peer.sendto(frame, dst)
            select.select([link.reader.fileno()], [], [], 1.0)
            got = link.poll(0.0)
            ref = ref_link.handle_message(link.conn.mav.decode(bytearray(frame)), RX)
            if ref is None:
                assert got == []
                assert link.dropped_samples - d0 == ref_link.dropped_samples - r0 == 1
            else:
                assert got == [ref] and type(got[0]) is type(ref)
                assert link.dropped_samples == d0

    check()
    assert generic == []  # every one of them went frame → sample directly


def test_direct_path_counts_arrivals_and_bad_crcs(rig):
    link, peer, dst, mav, m, _ = rig
    good = m.MAVLink_attitude_quaternion_message(7, 1, 0, 0, 0, 0.1, 0.2, 0.3).pack(mav)
    bad = bytearray(good)
    bad[-1] ^= 0x01
    zero_tail = m.MAVLink_attitude_quaternion_message(8, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    assert zero_tail[1] < 32  # payload trimmed below the 32 bytes the decoder unpacks
    before = link.reader.bad_frames
    _send_all(peer, dst, [good, bytes(bad), zero_tail])
    out = [s for c in _drain(link) for s in c]
    assert [s.rates_frd_rad_s for s in out] == [
        pytest.approx((0.1, 0.2, 0.3)),
        (0.0, 0.0, 0.0),
    ]
    assert link.reader.bad_frames == before + 1
    # the rate tracker saw both good frames (rate re-asks depend on it)
    assert len(link._rates["ATTITUDE_QUATERNION"].arrivals) == 2


def test_pose_from_another_component_is_not_taken_as_the_autopilots(rig):
    link, peer, dst, _mav, m, other = rig
    gimbal = m.MAVLink(None, srcSystem=1, srcComponent=154)
    peer.sendto(m.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0).pack(gimbal), dst)
    assert [s for c in _drain(link) for s in c] == []


# ---- early hand-over ----


def _mixed_traffic(mav, m, n_pose=40, flood_per_pose=5):
    """Groups of datagrams that arrive together: unrelated flood, a pose (sequence number in
    rollspeed), and after it on every 10th a position, a heartbeat and a STATUSTEXT for the
    other sink, or two frames (IMU + pose) in one datagram."""
    groups = []
    for k in range(n_pose):
        g = [
            m.MAVLink_named_value_float_message(k, b"flood", float(j)).pack(mav)
            for j in range(flood_per_pose)
        ]
        g.append(m.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, k, 0, 0).pack(mav))
        if k % 10 == 3:
            g.append(m.MAVLink_local_position_ned_message(k, 1, 2, 3, 0, 0, 0).pack(mav))
            g.append(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
            g.append(m.MAVLink_statustext_message(6, f"note {k}".encode()).pack(mav))
        if k % 10 == 7:  # two frames, one datagram
            g.append(
                m.MAVLink_highres_imu_message(k, 0, 0, -9.8, 0, 0, 0, *[0.0] * 7, 0, 0).pack(mav)
                + m.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, 1000 + k, 0, 0).pack(mav)
            )
        groups.append(g)
    return groups


def _other(other):
    return [(x.get_type(), getattr(x, "text", "")) for x in other]


def test_until_sample_hands_over_the_pose_early_and_loses_nothing(rig):
    """Polled as the service does (until a call returns nothing, then select): the first
    call of each group returns just its pose, leaving what follows it queued; the next
    call drains the rest. Same samples, same order, as the default poll."""
    link, peer, dst, mav, m, other = rig
    groups = _mixed_traffic(mav, m)
    ref = []
    for g in groups:  # the reference: the default poll (everything per call)
        _send_all(peer, dst, g)
        ref += [s for c in _drain(link) for s in c]
    ref_other = _other(other)
    other.clear()
    early = []
    for k, g in enumerate(groups):
        _send_all(peer, dst, g)
        calls = _drain(link, until_sample=True)
        assert [type(s) for s in calls[0]] == [AttitudeSample]
        assert calls[0][0].rates_frd_rad_s[0] == k  # the pose, handed over first and alone
        assert len(calls) == (2 if k % 10 in (3, 7) else 1)
        early += [s for c in calls for s in c]
    # the reference is in arrival order (the sequence number is in rollspeed) …
    seq = [int(s.rates_frd_rad_s[0]) for s in ref if type(s) is AttitudeSample]
    assert seq == [x for k in range(40) for x in ((k, 1000 + k) if k % 10 == 7 else (k,))]
    assert early == ref  # … and the early hand-over gives the same samples in the same order
    assert _other(other) == ref_other  # the other sink too, in order
    assert ref_other == [
        (t, x) for k in (3, 13, 23, 33) for t, x in (("HEARTBEAT", ""), ("STATUSTEXT", f"note {k}"))
    ]
    assert sum(type(s) is HeartbeatSample for s in early) == 4
    assert (
        sum(type(s) is ImuSample for s in early)
        == sum(type(s) is PositionSample for s in early)
        == 4
    )


def test_until_sample_leaves_the_rest_queued_and_drains_on_the_next_call(rig):
    link, peer, dst, mav, m, _ = rig
    poses = [
        m.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, k, 0, 0).pack(mav) for k in range(6)
    ]
    _send_all(peer, dst, poses)  # a backlog
    select.select([link.reader.fileno()], [], [], 1.0)
    first = link.poll(0.0, until_sample=True)
    assert len(first) == 1 and _readable(link)  # the other five are still queued
    rest = link.poll(0.0, until_sample=True)  # after an early return: the whole drain
    assert [s.rates_frd_rad_s[0] for s in first + rest] == [0, 1, 2, 3, 4, 5]
    assert not _readable(link)
    assert link.poll(0.0, until_sample=True) == []


def test_flood_with_early_hand_over_starves_neither_heartbeats_nor_timesync(rig):
    """A 2,000-datagram flood with heartbeats and TIMESYNC requests among it: every
    heartbeat becomes a sample, every request is answered, housekeeping (our own TIMESYNC
    requests) still runs, and the link is never declared lost."""
    link, peer, dst, mav, m, _ = rig
    now = [RX]
    link.clock = lambda: now[0]
    link.reader.clock = link.clock
    traffic = []
    for k in range(2000):
        traffic.append(m.MAVLink_named_value_float_message(k, b"flood", 1.0).pack(mav))
        if k % 100 == 50:
            traffic.append(m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))
            traffic.append(m.MAVLink_timesync_message(0, 5000 + k).pack(mav))
    peer.setblocking(False)
    hb = 0
    sent = 0
    calls = 0
    while sent < len(traffic) or _readable(link):
        for d in traffic[sent : sent + 50]:
            peer.sendto(d, dst)
        sent += 50
        now[0] += 0.03  # time passes: housekeeping is due on every call
        for _ in range(200):
            calls += 1
            got = link.poll(0.0, until_sample=True)
            hb += sum(type(s) is HeartbeatSample for s in got)
            if not got and not _readable(link):
                break
    assert hb == 20 and not link.link_lost
    answers, requests = [], 0
    from pymavlink.dialects.v20 import common as m2

    parser = m2.MAVLink(None)
    while True:
        try:
            data = peer.recv(65535)
        except BlockingIOError:
            break
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "TIMESYNC":
                if msg.tc1 != 0:
                    answers.append(msg.ts1)
                else:
                    requests += 1
    assert sorted(answers) == [5000 + k for k in range(50, 2000, 100)]
    assert requests >= 5  # the link's own TIMESYNC requests went out during the flood


def test_housekeeping_runs_when_every_call_returns_early(rig):
    """A caller that polls once per wake-up, one pose each: every pose is handed over and
    the housekeeping still runs (link loss detected, TIMESYNC requests sent)."""
    link, peer, dst, mav, m, _ = rig
    now = [RX]
    link.clock = lambda: now[0]
    link.reader.clock = link.clock
    peer.setblocking(False)
    for k in range(60):  # 3 s of poses (a stream not asked for), no heartbeat after the first
        now[0] += 0.05
        peer.sendto(m.MAVLink_attitude_message(k, 0, 0, 0, 0, 0, 0).pack(mav), dst)
        select.select([link.reader.fileno()], [], [], 1.0)
        assert len(link.poll(0.0, until_sample=True)) == 1
    assert link.link_lost
    parser = m.MAVLink(None)
    sent = []
    while True:
        try:
            data = peer.recv(65535)
        except BlockingIOError:
            break
        sent += [x.get_type() for x in parser.parse_buffer(data) or []]
    assert sent.count("TIMESYNC") >= 5  # the link's own requests, every 0.1 s


def test_tlog_hooks_still_see_pose_messages(rig):
    """With mavutil message hooks (the .tlog writer), poll takes the message-object path."""
    link, peer, dst, mav, m, _ = rig
    seen = []
    link.conn.message_hooks.append(lambda _c, msg: seen.append(msg.get_type()))
    peer.sendto(m.MAVLink_attitude_quaternion_message(3, 1, 0, 0, 0, 0, 0, 0).pack(mav), dst)
    out = [s for c in _drain(link, until_sample=True) for s in c]
    assert [type(s) for s in out] == [AttitudeSample] and seen == ["ATTITUDE_QUATERNION"]


def test_signed_only_link_does_not_decode_unsigned_pose_directly(rig):
    link, peer, dst, mav, m, _ = rig
    enable_signing(link.conn, bytes(range(32)), accept_unsigned_telemetry=False)
    peer.sendto(m.MAVLink_attitude_quaternion_message(3, 1, 0, 0, 0, 0, 0, 0).pack(mav), dst)
    assert _drain(link, until_sample=True) == []
    signer = m.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.link_id = 0
    signer.signing.timestamp = link.conn.mav.signing.timestamp + 100_000
    signer.signing.sign_outgoing = True
    frame = m.MAVLink_attitude_quaternion_message(4, 1, 0, 0, 0, 0, 0, 0).pack(signer)
    assert frame[2] & 1
    peer.sendto(frame, dst)
    out = [s for c in _drain(link, until_sample=True) for s in c]
    assert [type(s) for s in out] == [AttitudeSample]


# ---- the sample builder ----


@pytest.mark.parametrize(
    "build,cls,args",
    [
        (
            new_attitude,
            AttitudeSample,
            (1.0, 2.0, (1.0, 0.0, 0.0, 0.0), (0.1, 0.2, 0.3), "autopilot"),
        ),
        (new_position, PositionSample, (1.0, 2.0, (1.0, 2.0, 3.0), None, "autopilot")),
        (new_imu, ImuSample, (1.0, 2.0, (0, 0, -9.8), (0, 0, 0), "frd", "autopilot")),
        (new_imu, ImuSample, (1.0, 2.0, (0, 0, -9.8), (0, 0, 0), "imu", "x", (1.0, 0.0, 0.0, 0.0))),
        (
            new_odometry,
            OdometrySample,
            (1.0, 2.0, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), None, (0.1, 0.2, 0.3), "mocap"),
        ),
    ],
)
def test_builder_makes_the_same_frozen_sample(build, cls, args):
    """The pose path's constructors (slots set directly) make the class's own sample."""
    build = build()
    a, b = build(*args), cls(*args)
    assert type(a) is cls and a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert dataclasses.astuple(a) == dataclasses.astuple(b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.t_s = 5.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        build(*args[:2])  # missing fields are an error, as with the class


def test_builder_refuses_a_class_whose_fields_changed():
    """Written out per class: a sample class whose fields differ fails loudly, at link
    construction, not with a wrong sample."""
    from drivers.mavlink.decode import _slot_setters

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: float

        def __post_init__(self) -> None:
            if self.x < 0:
                raise ValueError("x")

    with pytest.raises(TypeError):
        _slot_setters(Checked, ("x",))
    with pytest.raises(TypeError):
        _slot_setters(AttitudeSample, ("t_s", "rx_t_s"))


def test_core_formats_match_pymavlink():
    """The direct decoders' field layouts are pymavlink's (the wire order of common.xml): a
    message pymavlink packs with a distinct value in every field, unpacked from its frame by
    the row's ``core`` (and ``from_wire``), gives the row's fields as pymavlink has them."""
    from pymavlink.dialects.v20 import common as m

    from drivers.mavlink.decode import DECODE_TABLE

    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    direct = {mid: r for mid, r in DECODE_TABLE.items() if r.core is not None}
    assert set(direct) == {30, 31, 32, 102, 105, 138, 331}
    for mid, row in direct.items():
        cls = m.mavlink_map[mid]
        length = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        kind = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        args, k = [], 1
        for name in cls.fieldnames:  # the constructor's order
            n = length[name] or 1
            vals = [k + j if "int" in kind[name] else k + j + 0.5 for j in range(n)]
            args.append(vals if length[name] else vals[0])
            k += n
        msg = cls(*args)
        frame = msg.pack(mav)
        core = struct.Struct(row.core)
        payload = frame[10:-2] + bytes(max(0, core.size - (len(frame) - 12)))
        got = core.unpack_from(payload)
        if row.from_wire is not None:
            got = row.from_wire(got)
        want = [getattr(msg, f) for f in row.fields]
        assert [tuple(g) if isinstance(g, tuple) else g for g in got] == [
            tuple(w) if isinstance(w, list) else w for w in want
        ], row.name


def test_tlog_gets_every_frame_in_and_out_on_the_fast_path(rig, tmp_path):
    """record_frames: frames the id filter skips (GLOBAL_POSITION_INT), frames decoded
    straight to samples, and what the link sends all reach the .tlog; poll keeps its fast
    path (the sample is handed over early)."""
    from pymavlink import mavutil

    from companion.logs.ticklog import TlogWriter

    link, peer, dst, mav, m, _ = rig
    tlog = TlogWriter(tmp_path / "x.tlog")
    link.record_frames(tlog.record)
    gpi = m.MAVLink_global_position_int_message(5, 1, 2, 3, 4, 0, 0, 0, 0)
    att = m.MAVLink_attitude_quaternion_message(6, 1, 0, 0, 0, 0, 0, 0)
    peer.sendto(gpi.pack(mav) + att.pack(mav), dst)
    out = [s for c in _drain(link, until_sample=True) for s in c]
    assert [type(s) for s in out] == [AttitudeSample]
    assert link.reader.skipped_frames >= 1  # GLOBAL_POSITION_INT was not decoded here
    link.conn.mav.heartbeat_send(18, 8, 0, 0, 4, 3)  # something sent
    tlog.close()
    rd = mavutil.mavlink_connection(str(tmp_path / "x.tlog"))
    seen = []
    while (msg := rd.recv_msg()) is not None:
        seen.append((msg.get_type(), msg.get_srcComponent()))
    assert ("GLOBAL_POSITION_INT", 1) in seen and ("ATTITUDE_QUATERNION", 1) in seen
    assert ("HEARTBEAT", 25) in seen
