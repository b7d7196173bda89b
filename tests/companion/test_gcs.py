"""`delta-companion gcs` (MAVSDK 4.x mavlink_direct, a real client nobody here wrote) against a
real ArmComponent over UDP: every command, the right ACK and exit code."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import pytest

from companion.control.arm_api import ArmMode, GoalFrame, TrajectoryKind
from tests._proc import stop_process
from tests.companion.test_component_fakes import FakeHandler, make_arm, running

KEY_HEX = bytes(range(32)).hex()


def _gcs(tmp_path, url, *args, timeout_s=3.0, extra=()):
    env = dict(os.environ, HOME=str(tmp_path), XDG_CACHE_HOME=str(tmp_path / "cache"))
    cmd = [
        sys.executable,
        "-m",
        "companion",
        "gcs",
        "--url",
        url,
        "--timeout",
        str(timeout_s),
        *extra,
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=30)


@pytest.fixture
def arm(tmp_path):
    a, h, port = make_arm()
    with running(a):
        yield a, h, f"udpout:127.0.0.1:{port}"
    a.conn.close()


def _ns(**kw):
    import argparse

    return argparse.Namespace(**kw)


@pytest.mark.slow
def test_every_command_through_mavsdk(arm, tmp_path, monkeypatch):
    """Every command via MAVSDK's mavlink_direct (the gcs backend, in-process), then the CLI."""
    from companion.offline.gcs import _MavsdkBackend, build_command

    monkeypatch.setenv("HOME", str(tmp_path))  # the backend repoints HOME: restore it after
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    a, h, url = arm
    cases = [
        (_ns(gcs_command="mode", name="hold-world"), "ACCEPTED"),
        (_ns(gcs_command="mode", name="disabled"), "ACCEPTED"),
        (_ns(gcs_command="mode", name="stowed"), "ACCEPTED"),
        (_ns(gcs_command="mode", name="hold-body"), "ACCEPTED"),
        (_ns(gcs_command="mode", name="track"), "ACCEPTED"),
        (_ns(gcs_command="goal", x=0.0, y=0.0, z=0.30, frame="world"), "ACCEPTED"),
        (_ns(gcs_command="goal", x=1000.0, y=0.0, z=0.3, frame="world"), "DENIED"),
        (_ns(gcs_command="goal", x=0.05, y=0.0, z=-0.25, frame="base"), "ACCEPTED"),
        (_ns(gcs_command="hold"), "ACCEPTED"),
        (_ns(gcs_command="traj", action="start", kind="circle", duration=5.0, scale=0.5),
         "ACCEPTED"),
        (_ns(gcs_command="traj", action="stop"), "ACCEPTED"),
        (_ns(gcs_command="clear-fault"), "DENIED"),
        (_ns(gcs_command="reboot-servos"), "ACCEPTED"),
        (_ns(gcs_command="long", command=31999, params=[]), "UNSUPPORTED"),
        (_ns(gcs_command="long", command=31010, params=[9.0]), "DENIED"),  # unknown mode
    ]  # fmt: skip
    names = {0: "ACCEPTED", 2: "DENIED", 3: "UNSUPPORTED"}
    b = _MavsdkBackend(url.replace("udpout:", "udpout://"), 1, 25, verbose=False)
    try:
        b.connect(5.0)
        for ns, want in cases:
            cmd, params = build_command(ns)
            assert names.get(b.command(cmd, params, 3.0)) == want, ns
    finally:
        b.close()
    modes = [c[1] for c in h.calls if c[0] == "set_mode"]
    assert modes == [
        ArmMode.HOLD_WORLD,
        ArmMode.DISABLED,
        ArmMode.STOWED,
        ArmMode.HOLD_BODY,
        ArmMode.TRACK,
    ]
    goals = [c[1:] for c in h.calls if c[0] == "set_goal"]
    assert [g[0] for g in goals] == [GoalFrame.WORLD_NED, GoalFrame.WORLD_NED, GoalFrame.BASE]
    assert ("start_trajectory", TrajectoryKind.CIRCLE, 5.0, 0.5) in h.calls
    assert h.count("reboot_servos") == 1
    # the command line itself: exit codes, the STATUSTEXT reason, no colour, no cache in ~
    r = _gcs(tmp_path, url, "mode", "hold-world")
    assert (r.returncode, r.stdout.strip()) == (0, "ACCEPTED"), r.stderr
    r = _gcs(tmp_path, url, "goal", "2000", "0", "0.3")
    assert r.returncode == 1 and r.stdout.startswith("DENIED") and "workspace" in r.stdout
    assert "\x1b[" not in r.stdout + r.stderr  # MAVSDK's coloured log silenced
    assert not (tmp_path / ".cache").exists()  # MAVSDK's cache kept out of HOME


@pytest.mark.slow
def test_failed_and_temporarily_rejected(tmp_path):
    h = FakeHandler()
    h.pose_stale = True
    h.fail_reboot = True
    a, h, port = make_arm(handler=h)
    url = f"udpout:127.0.0.1:{port}"
    with running(a):
        r = _gcs(tmp_path, url, "hold")
        assert (r.returncode, r.stdout.split(":")[0].strip()) == (1, "TEMPORARILY_REJECTED")
        r = _gcs(tmp_path, url, "--json", "reboot-servos")
        assert r.returncode == 1 and json.loads(r.stdout)["result"] == "FAILED"
        h.reason_tail = " (radius 0.15 m around the centre of the base frame workspace)"
        r = _gcs(tmp_path, url, "goal", "1", "0", "-0.24", "--frame", "base")
        # a reason longer than one STATUSTEXT arrives whole (MAVLink 2 chunks, joined)
        assert r.returncode == 1, r.stderr
        assert r.stdout.strip() == "DENIED: goal 1.00 m outside workspace" + h.reason_tail
        r = _gcs(tmp_path, url, "--json", "status")
        assert r.returncode == 0, r.stderr
        st = json.loads(r.stdout)
        assert st["mode"] == "DISABLED" and st["joint_angles_rad"] == pytest.approx([0.1, 0.2, 0.3])
        assert st["ee_base"] == pytest.approx([0, 0, -0.24])
        # `status --follow | head -1`: the reader goes away; a quiet exit, no traceback
        env = dict(os.environ, HOME=str(tmp_path), XDG_CACHE_HOME=str(tmp_path / "cache"))
        cmd = [sys.executable, "-m", "companion", "gcs", "--url", url, "--json", "status"]
        p = subprocess.Popen(
            [*cmd, "--follow"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
        )
        try:
            assert json.loads(p.stdout.readline())["mode"] == "DISABLED"
            p.stdout.close()
            assert p.wait(10) == 0
            assert b"Traceback" not in p.stderr.read()
        finally:
            stop_process(p)
    a.conn.close()


def _udp_socket() -> tuple[socket.socket, int]:
    """A UDP socket bound to a free port of 127.0.0.1, and the port."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


@pytest.mark.slow
def test_gcs_listening_udpin_default_style(tmp_path):
    """The usual set-up: the GCS listens (udpin), the vehicle side sends to it."""
    s, port = _udp_socket()
    s.close()  # a free port for the GCS to listen on
    from companion.mavlink.component import ArmComponent
    from companion.mavlink.params import ParamStore, default_param_defs
    from drivers.mavlink.link import open_connection

    conn = open_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=25)
    h = FakeHandler()
    a = ArmComponent(
        conn, system_id=1, component_id=25, handler=h, params=ParamStore(default_param_defs())
    )
    with running(a):
        r = _gcs(tmp_path, f"udpin:127.0.0.1:{port}", "mode", "track")
    assert r.returncode == 0, r.stderr
    assert h.mode == ArmMode.TRACK
    conn.close()


@pytest.mark.slow
def test_signed_gcs_path(tmp_path):
    a, h, port = make_arm(signing_key=bytes.fromhex(KEY_HEX))
    url = f"udpout:127.0.0.1:{port}"
    with running(a):
        r = _gcs(tmp_path, url, "mode", "track", extra=("--signing-key", KEY_HEX))
        assert r.returncode == 0 and r.stdout.startswith("ACCEPTED"), r.stderr
        r = _gcs(tmp_path, url, "mode", "stowed", timeout_s=1.5)  # MAVSDK, unsigned
        assert r.returncode == 3  # heard the arm, but no ACK: the command was dropped
        assert "--signing-key" in r.stderr  # … and says why that may be
        r = _gcs(
            tmp_path, url, "mode", "stowed", timeout_s=1.5, extra=("--signing-key", "passphrase:x")
        )
        # signed with another key: the arm's (signed) messages are dropped here; one clear
        # line, not a warning per dropped frame
        assert r.returncode == 3 and "another key" in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1, r.stderr
    assert [c[1] for c in h.calls if c[0] == "set_mode"] == [ArmMode.TRACK]
    a.conn.close()


@pytest.mark.slow
def test_no_arm_is_exit_3(tmp_path):
    s, port = _udp_socket()  # bound: a peer that never answers
    r = _gcs(tmp_path, f"udpout:127.0.0.1:{port}", "hold", timeout_s=0.5)
    s.close()
    assert r.returncode == 3 and "no component" in r.stderr


def test_build_command_is_pure():
    import argparse

    from companion.offline.gcs import build_command

    ns = argparse.Namespace(gcs_command="goal", x=1.0, y=2.0, z=3.0, frame="base")
    assert build_command(ns) == (31011, [1.0, 0, 0, 0, 1.0, 2.0, 3.0])
    ns = argparse.Namespace(gcs_command="mode", name="hold-world")
    assert build_command(ns) == (31010, [3.0, 0, 0, 0, 0, 0, 0])


@pytest.mark.slow
def test_mavsdk_param_plugin_lists_and_sets(tmp_path, monkeypatch):
    """MAVSDK's own parameter client (PX4-style bytewise integers) on the arm component."""
    monkeypatch.setenv("HOME", str(tmp_path))
    from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
    from mavsdk.plugins.param import Param, ParamError, ProtocolVersion

    from companion.mavlink.params import ParamStore, default_param_defs

    log_subscribe(lambda *_a: True)
    holder = {}
    # ARM_STATE_HZ wired to the component as the service wires it (companion.service)
    live = {"ARM_STATE_HZ": lambda v: holder["arm"].set_state_rate_hz(v)}
    a, h, port = make_arm(params=ParamStore(default_param_defs(live)))
    holder["arm"] = a
    a.param_encoding = "bytewise"
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        with running(a):
            sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
            deadline = time.monotonic() + 5
            systems = []
            while time.monotonic() < deadline:
                systems = [s for s in sdk.get_systems() if 25 in s.component_ids()]
                if systems:
                    break
                time.sleep(0.05)
            assert systems
            p = Param(systems[0])
            try:
                p.select_component(25, ProtocolVersion.V1)
            except Exception:  # noqa: BLE001 - this wrapper reports UNKNOWN on success
                pass
            allp = p.get_all_params()
            ints = {x.name: x.value for x in allp.int_params}
            floats = {x.name: x.value for x in allp.float_params}
            assert set(ints) | set(floats) == set(a.params.names())
            assert ints["ARM_LOOP_HZ"] == 200 and floats["ARM_LEAD_S"] == pytest.approx(-1.0)
            p.set_param_int("ARM_STATE_HZ", 40)  # live: the component's state rate
            p.set_param_float("ARM_LEAD_S", 0.05)
            assert a.state_rate_hz == pytest.approx(40.0)
            # read-only: the old value comes back, which MAVSDK reports as a failed set
            with pytest.raises(ParamError):
                p.set_param_int("ARM_LOOP_HZ", 400)
        assert a.params.get("ARM_STATE_HZ") == 40 and a.params.get("ARM_LEAD_S") == 0.05
        assert a.params.get("ARM_LOOP_HZ") == 200
    finally:
        sdk.destroy()
        a.conn.close()


def test_statustext_joiner():
    from companion.offline.gcs import StatusTextJoiner

    j = StatusTextJoiner()
    assert j.feed({"text": "ARM: mode TRACK", "id": 0, "chunk_seq": 0}) == "ARM: mode TRACK"
    a, b = "x" * 50, "y" * 50
    assert j.feed({"text": b, "id": 7, "chunk_seq": 1}) is None  # out of order
    assert j.feed({"text": a, "id": 7, "chunk_seq": 0}) is None
    assert j.feed({"text": "end", "id": 9, "chunk_seq": 0}) == "end"  # another id meanwhile
    assert j.feed({"text": "", "id": 7, "chunk_seq": 2}) == a + b  # empty last chunk
    assert j.feed({"text": a, "id": 8, "chunk_seq": 0}) is None
    assert j.flush() == [a] and j.flush() == []
