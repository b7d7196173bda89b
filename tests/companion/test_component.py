"""ArmComponent over real UDP against a pymavlink client: commands, ACKs, state, bad input."""

from __future__ import annotations

import math
import socket
import time

import pytest

from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame, MavResult
from companion.mavlink.component import ArmComponent
from companion.mavlink.params import ParamStore, default_param_defs
from tests.companion.test_component_fakes import (
    FakeHandler,
    client,
    collect,
    make_arm,
    running,
    wait_for,
)


def _long(c, cmd, *p, target=(1, 25), confirmation=0):
    p = list(p) + [0.0] * (7 - len(p))
    c.mav.command_long_send(target[0], target[1], int(cmd), confirmation, *p)


def _ack(c, cmd, timeout_s=2.0):
    return wait_for(c, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, timeout_s)


@pytest.fixture
def arm():
    a, h, port = make_arm()
    c = client(port)
    with running(a):
        yield a, h, c
    c.close()
    a.conn.close()


def test_every_command_gets_the_right_ack(arm):
    a, h, c = arm
    cases = [
        ((ArmCommand.SET_MODE, 3), MavResult.ACCEPTED),
        ((ArmCommand.SET_MODE, 4), MavResult.ACCEPTED),
        ((ArmCommand.SET_MODE, 9), MavResult.DENIED),  # unknown mode number
        ((ArmCommand.SET_MODE, 2.5), MavResult.DENIED),  # not an integer
        ((ArmCommand.SET_MODE, int(ArmMode.FAULT)), MavResult.DENIED),
        ((ArmCommand.SET_GOAL, 1, 0, 0, 0, 0.05, 0.0, -0.25), MavResult.ACCEPTED),
        ((ArmCommand.SET_GOAL, 0, 0, 0, 0, 0.0, 0.0, 0.30), MavResult.ACCEPTED),
        ((ArmCommand.SET_GOAL, 0, 0, 0, 0, 1000.0, 0.0, 0.3), MavResult.DENIED),  # 1 km
        ((ArmCommand.SET_GOAL, 7, 0, 0, 0, 0.0, 0.0, -0.25), MavResult.DENIED),  # frame
        ((ArmCommand.HOLD_CURRENT,), MavResult.ACCEPTED),
        ((ArmCommand.TRAJECTORY, 1, 0, 10, 0.5), MavResult.ACCEPTED),
        ((ArmCommand.TRAJECTORY, 1, 5, 10, 0.5), MavResult.DENIED),  # unknown kind
        ((ArmCommand.TRAJECTORY, 1, 0, 10, 9.0), MavResult.DENIED),  # scale
        ((ArmCommand.TRAJECTORY, 0), MavResult.ACCEPTED),
        ((ArmCommand.TRAJECTORY, 2), MavResult.DENIED),
        ((ArmCommand.MAINTENANCE, 1), MavResult.DENIED),  # no fault to clear
        ((ArmCommand.MAINTENANCE, 2), MavResult.ACCEPTED),
        ((ArmCommand.MAINTENANCE, 3), MavResult.DENIED),
        ((31999,), MavResult.UNSUPPORTED),
        ((400, 1), MavResult.UNSUPPORTED),  # MAV_CMD_COMPONENT_ARM_DISARM: not ours
    ]
    for args, want in cases:
        _long(c, *args)
        ack = _ack(c, int(args[0]))
        assert ack is not None, args
        assert ack.result == want, (args, ack.result)
        assert (ack.target_system, ack.target_component) == (255, 190)
    assert h.count("set_mode") == 2  # the refused mode numbers never reached the handler
    assert h.count("start_trajectory") == 1
    assert h.goal_base == pytest.approx((0.0, 0.0, -0.25))  # world (0,0,0.30) → base


def test_denied_goal_says_why_in_statustext(arm):
    a, h, c = arm
    _long(c, ArmCommand.SET_GOAL, 0, 0, 0, 0, 1000.0, 0.0, 0.3)
    assert _ack(c, ArmCommand.SET_GOAL).result == MavResult.DENIED
    t = wait_for(c, lambda m: m.get_type() == "STATUSTEXT" and "workspace" in m.text)
    assert t is not None and t.severity == 4


def test_nan_goal_never_reaches_handler(arm):
    a, h, c = arm
    for xyz in ((math.nan, 0, -0.2), (0, math.inf, -0.2), (1e30, 0, 0)):
        _long(c, ArmCommand.SET_GOAL, 1, 0, 0, 0, *xyz)
        assert _ack(c, ArmCommand.SET_GOAL).result == MavResult.DENIED
    assert h.count("set_goal") == 0
    assert h.goal_base is None


def test_pose_stale_is_temporarily_rejected_then_accepted_on_retry(arm):
    a, h, c = arm
    h.pose_stale = True
    _long(c, ArmCommand.HOLD_CURRENT)
    assert _ack(c, ArmCommand.HOLD_CURRENT).result == MavResult.TEMPORARILY_REJECTED
    h.pose_stale = False
    _long(c, ArmCommand.HOLD_CURRENT)  # same bytes: not answered from the cache
    assert _ack(c, ArmCommand.HOLD_CURRENT).result == MavResult.ACCEPTED
    assert h.count("hold_current") == 2


def test_resent_command_is_idempotent(arm):
    a, h, c = arm
    for confirmation in range(3):  # a GCS that lost the ACK re-sends
        _long(c, ArmCommand.SET_MODE, 3, confirmation=confirmation)
        assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    assert h.count("set_mode") == 1
    _long(c, ArmCommand.SET_MODE, 2)  # a different request does run
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    assert h.count("set_mode") == 2 and h.mode == ArmMode.HOLD_BODY


def test_only_retransmissions_are_answered_from_the_cache(arm):
    """mode 3, mode 1, mode 3 must end in mode 3; a fresh request (confirmation 0) runs."""
    a, h, c = arm
    for mode in (3, 1, 3):
        _long(c, ArmCommand.SET_MODE, mode)
        assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    assert h.mode == ArmMode.HOLD_WORLD and h.count("set_mode") == 3
    for _ in range(2):  # "hold here" typed twice: two new hold points, not one cached
        _long(c, ArmCommand.HOLD_CURRENT)
        assert _ack(c, ArmCommand.HOLD_CURRENT).result == MavResult.ACCEPTED
    assert h.count("hold_current") == 2
    # COMMAND_INT has no confirmation field: an identical one right after is a re-send …
    for mode in (2, 2, 4, 2):
        c.mav.command_int_send(1, 25, 1, ArmCommand.SET_MODE, 0, 0, mode, 0, 0, 0, 0, 0, 0)
        assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    # … but only of the latest request: 2, (2 cached), 4, 2
    assert h.count("set_mode") == 6 and h.mode == ArmMode.HOLD_BODY


def test_handler_exception_is_failed_not_a_crash(arm):
    a, h, c = arm
    h.fail_reboot = True
    _long(c, ArmCommand.MAINTENANCE, 2)
    assert _ack(c, ArmCommand.MAINTENANCE).result == MavResult.FAILED
    _long(c, ArmCommand.SET_MODE, 1)  # still alive
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED


def test_command_int_goal_scaling(arm):
    a, h, c = arm
    # x, y in m * 1e4, z in m; param1 = frame
    c.mav.command_int_send(1, 25, 1, ArmCommand.SET_GOAL, 0, 0, 1, 0, 0, 0, 500, -300, -0.2)
    assert _ack(c, ArmCommand.SET_GOAL).result == MavResult.ACCEPTED
    assert h.goal_base == pytest.approx((0.05, -0.03, -0.2))
    c.mav.command_int_send(1, 25, 1, ArmCommand.SET_MODE, 0, 0, 4, 0, 0, 0, 0, 0, 0)
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    assert h.mode == ArmMode.TRACK


def test_commands_for_others_are_ignored(arm):
    a, h, c = arm
    _long(c, ArmCommand.SET_MODE, 3, target=(1, 1))  # the autopilot's
    _long(c, ArmCommand.SET_MODE, 3, target=(2, 25))  # another vehicle's
    _long(c, 400, 1, target=(1, 0))  # broadcast, not our command: the autopilot answers
    assert _ack(c, ArmCommand.SET_MODE, 0.5) is None
    assert _ack(c, 400, 0.3) is None
    _long(c, ArmCommand.SET_MODE, 3, target=(1, 0))  # broadcast of our own command: ours
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED


def test_allow_list_denies_other_systems():
    a, h, port = make_arm(allowed={255})
    good, bad = client(port, sysid=255), client(port, sysid=77)
    with running(a):
        _long(bad, ArmCommand.SET_MODE, 3)
        assert _ack(bad, ArmCommand.SET_MODE).result == MavResult.DENIED
        bad.mav.param_set_send(1, 25, b"ARM_VMAX_M_S", 2.0, 9)
        got = collect(bad, lambda m: m.get_type() in ("PARAM_VALUE", "STATUSTEXT"), 0.4)
        pv = [m for m in got if m.get_type() == "PARAM_VALUE"]
        assert len(pv) == 1 and pv[0].param_value == pytest.approx(0.5)  # unchanged
        texts = [m.text for m in got if m.get_type() == "STATUSTEXT"]
        assert "ARM: ARM_VMAX_M_S: system 77 not allowed" in texts  # and why
        _long(good, ArmCommand.SET_MODE, 3)
        assert _ack(good, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    assert h.count("set_mode") == 1 and a.params.get("ARM_VMAX_M_S") == 0.5
    for x in (good, bad, a.conn):
        x.close()


@pytest.mark.slow
def test_heartbeat_and_state_messages(arm):
    a, h, c = arm
    _long(c, ArmCommand.SET_MODE, 3)
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    _long(c, ArmCommand.SET_GOAL, 1, 0, 0, 0, 0.01, 0.02, -0.25)
    _ack(c, ArmCommand.SET_GOAL)
    msgs = collect(c, lambda m: m.get_srcComponent() == 25, 1.3)
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert 1 <= len(hbs) <= 3
    hb = hbs[-1]
    assert hb.type == 18 and hb.autopilot == 8  # ONBOARD_CONTROLLER, AUTOPILOT_INVALID
    assert hb.custom_mode & 0xFF == ArmMode.HOLD_WORLD and hb.system_status == 4  # ACTIVE
    aos = [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    assert len(aos) >= 15  # 20 Hz configured, 1.3 s
    assert aos[-1].actuator[:3] == pytest.approx([0.1, 0.2, 0.3])
    vec = {m.name: (m.x, m.y, m.z) for m in msgs if m.get_type() == "DEBUG_VECT"}
    assert vec["EE_BASE"] == pytest.approx((0, 0, -0.24))
    assert vec["GOAL_BASE"] == pytest.approx((0.01, 0.02, -0.25))
    assert "EE_NED" not in vec  # unknown without a pose: not sent as zeros


def test_fault_mode_is_critical_and_statustext_rate_limited():
    h = FakeHandler()
    a, h, port = make_arm(handler=h)
    c = client(port)
    h.mode = ArmMode.FAULT
    with running(a):
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        hb = wait_for(c, lambda m: m.get_type() == "HEARTBEAT" and m.system_status == 5)
        assert hb is not None
        for _ in range(20):  # a burst of refused commands: STATUSTEXT is rate limited
            _long(c, ArmCommand.SET_MODE, 99)
        texts = collect(c, lambda m: m.get_type() == "STATUSTEXT", 0.6)
    replies = [t for t in texts if "unknown mode" in t.text]
    assert 1 <= len(replies) <= 10 < 20  # the reply budget: 2 x burst (5) a second
    assert len(texts) - len(replies) <= 1  # the "mode FAULT" notice at most
    c.close()
    a.conn.close()


def test_malformed_frames_never_crash(arm):
    a, h, c = arm
    good = c.mav.command_long_encode(1, 25, ArmCommand.SET_MODE, 0, 2, 0, 0, 0, 0, 0, 0)
    frame = bytearray(good.pack(c.mav))
    bad_crc = bytearray(frame)
    bad_crc[-1] ^= 0xFF
    truncated = bytes(frame[:-5])
    bad_len = bytearray(frame)
    bad_len[1] = 200
    unknown = bytearray(frame)
    unknown[7:10] = b"\x99\x99\x00"  # unknown message id 0x9999
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dst = ("127.0.0.1", a.conn.port.getsockname()[1])
    for junk in (
        b"",
        b"\x00",
        b"\xfd",
        b"\xfd\x09",
        bytes(range(256)),
        b"\xfe\x09\x00\x01\x01\x00" + bytes(11),  # MAVLink 1
        bytes(bad_crc),
        truncated,
        bytes(bad_len),
        bytes(unknown),
        b"\xfd" * 300,
    ):
        s.sendto(junk, dst)
    time.sleep(0.2)
    assert h.count("set_mode") == 0  # no corrupted frame was taken as a command
    assert a.reader.bad_frames >= 4
    _long(c, ArmCommand.SET_MODE, 2)
    assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED
    s.close()


def test_connection_ids_must_match_component_ids():
    from drivers.mavlink.link import open_connection

    conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    with pytest.raises(ValueError, match="open it with these ids"):
        ArmComponent(
            conn,
            system_id=1,
            component_id=25,
            handler=FakeHandler(),
            params=ParamStore(default_param_defs()),
        )
    conn.close()


def test_fake_handler_satisfies_protocol():
    from companion.control.arm_api import ArmCommandHandler

    assert isinstance(FakeHandler(), ArmCommandHandler)
    assert GoalFrame.BASE == 1


def test_fuzzed_commands_never_crash_or_reach_handler_invalid():
    """Random field values (valid CRC) and random byte flips: the component survives, and the
    handler only ever sees finite goals and valid enum members."""
    import random

    from companion.control.arm_api import TrajectoryKind

    rng = random.Random(5)
    specials = [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, -1.0, 0.5]
    a, h, port = make_arm()
    c = client(port)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dst = ("127.0.0.1", port)
    with running(a):
        for k in range(300):
            cmd = rng.choice([31010, 31011, 31011, 31011, 31012, 31013, 31014, 31015, 0, 65535])
            p = [rng.choice(specials) if rng.random() < 0.7 else rng.uniform(-10, 10)
                 for _ in range(7)]  # fmt: skip
            if k % 3 == 0:
                lim = rng.choice([2**31 - 1, 5000])
                x, y = rng.randint(-lim, lim), rng.randint(-lim, lim)
                m = c.mav.command_int_encode(1, 25, 1, cmd, 0, 0, *p[:4], x, y, p[6])
            else:
                m = c.mav.command_long_encode(1, 25, cmd, 0, *p)
            frame = bytearray(m.pack(c.mav))
            if k % 5 == 0:  # and some corrupted copies
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            s.sendto(bytes(frame), dst)
            if k % 7 == 0:
                name = bytes(rng.randrange(256) for _ in range(16))
                c.mav.param_set_send(1, 25, name, rng.choice(specials), rng.randrange(12))
        collect(c, lambda m: False, 0.6)  # drain the fuzz's answers
        _long(c, ArmCommand.SET_MODE, 2, 0, 0, 0, 0, 0, 0.125)  # unlike any fuzzed command
        assert _ack(c, ArmCommand.SET_MODE).result == MavResult.ACCEPTED  # still alive
    assert h.count("set_mode") >= 3 and h.count("set_goal") >= 3  # the fuzz did get through
    for call in h.calls:
        if call[0] == "set_mode":
            assert isinstance(call[1], ArmMode) and call[1] != ArmMode.FAULT
        elif call[0] == "set_goal":
            assert isinstance(call[1], GoalFrame) and all(math.isfinite(v) for v in call[2])
        elif call[0] == "start_trajectory":
            kind, dur, scale = call[1:]
            assert isinstance(kind, TrajectoryKind) and 0 <= dur <= 86400 and 0 < scale <= 2
    assert a.params.as_dict() == ParamStore(default_param_defs()).as_dict()
    s.close()
    c.close()
    a.conn.close()


def test_long_reason_arrives_whole_in_statustext_chunks(arm):
    """A reason longer than one STATUSTEXT (50 bytes) is sent in MAVLink 2 chunks, not cut."""
    a, h, c = arm
    h.reason_tail = " (radius 0.15 m around the centre of the base frame workspace)"
    _long(c, ArmCommand.SET_GOAL, GoalFrame.BASE, 0, 0, 0, 1.0, 0, -0.24)
    assert _ack(c, ArmCommand.SET_GOAL).result == MavResult.DENIED
    texts = collect(c, lambda m: m.get_type() == "STATUSTEXT", 0.4)
    parts = [m for m in texts if m.id != 0]  # not the "mode DISABLED" notice
    assert len(parts) >= 2 and len({p.id for p in parts}) == 1
    assert [p.chunk_seq for p in parts] == list(range(len(parts)))
    assert all(len(p.text) == 50 for p in parts[:-1]) and len(parts[-1].text) < 50
    text = "".join(p.text for p in parts)
    assert text == "ARM: goal 1.00 m outside workspace" + h.reason_tail


def test_statustext_prefix_is_not_doubled(arm):
    a, _h, c = arm
    c.mav.heartbeat_send(6, 8, 0, 0, 0)
    time.sleep(0.1)
    assert a.statustext("ARM: mode HOLD_WORLD by command")
    assert a.statustext("servo 2 hot")
    got = [m.text for m in collect(c, lambda m: m.get_type() == "STATUSTEXT", 0.4)]
    assert "ARM: mode HOLD_WORLD by command" in got and "ARM: servo 2 hot" in got
    assert not any(t.startswith("ARM: ARM: ") for t in got)


@pytest.mark.slow
def test_shared_link_does_not_send_a_second_contradicting_heartbeat():
    """Before the autopilot is found, the link's hello HEARTBEAT (status 0, mode 0) must not
    interleave with the arm's own (STOWED → STANDBY) on the same ids."""
    from companion.mavlink.component import WANTED_IDS
    from drivers.mavlink.link import AutopilotLink
    from tests._threads import repeating

    h = FakeHandler()
    h.mode = ArmMode.STOWED
    a, h, port = make_arm(handler=h)
    link = AutopilotLink(a.conn, other_sink=a.handle_message, other_ids=WANTED_IDS)
    c = client(port)

    def loop():
        link.poll(0.005)
        a.service()

    with repeating(loop):
        c.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS, not an autopilot: the link keeps looking
        hbs = collect(c, lambda m: m.get_type() == "HEARTBEAT", 2.3)
    assert not link.found and len(hbs) >= 2
    assert {(m.system_status, m.custom_mode) for m in hbs} == {(3, int(ArmMode.STOWED))}
    c.close()
    a.conn.close()
