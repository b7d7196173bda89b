"""Junk on the autopilot socket costs bounded work per poll, and the poses behind it still
arrive (issue: ~1 MB of 60 kB random datagrams held one poll 358 ms)."""

from __future__ import annotations

import random
import socket
import time

import pytest

from drivers.mavlink.link import AutopilotLink
from sitl.bench.fuzz_junk import KINDS, junk_datagrams


@pytest.fixture
def link(udp_conn):
    from companion.mavlink.component import WANTED_IDS

    return AutopilotLink(
        udp_conn, announce=False, other_sink=lambda m, rx: None, other_ids=WANTED_IDS
    )


def _autopilot(port):
    """The autopilot (system 1, component 1) sending to 127.0.0.1:``port`` from a socket with
    a 1 MB send buffer, its first heartbeat sent: (the dialect, its encoder, the socket, the
    address)."""
    from pymavlink.dialects.v20 import common as m

    ap = m.MAVLink(None, srcSystem=1, srcComponent=1)
    dst = ("127.0.0.1", port)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    s.sendto(m.MAVLink_heartbeat_message(2, 12, 128, 0, 4, 3).pack(ap), dst)
    return m, ap, s, dst


def _poll(link, samples, worst):
    """One poll; the larger of ``worst`` and its CPU time (this thread's: a shared machine's
    preemption is not the poll's work)."""
    t = time.thread_time()
    samples += link.poll(0.0)
    return max(worst, time.thread_time() - t)


@pytest.mark.parametrize("kind", ["random_60k", *KINDS])
def test_each_kind_of_junk_costs_bounded_work_per_poll_and_poses_get_through(link, kind):
    m, ap, s, dst = _autopilot(link.conn.port.getsockname()[1])
    link.poll(0.2)
    assert link.found and (link.system_id, link.component_id) == (1, 1)
    rng = random.Random(7)
    if kind == "random_60k":  # the probe: ~1 MB of 60 kB random datagrams
        junk = [rng.randbytes(60_000) for _ in range(16)]
    else:
        junk = [d for k, d in junk_datagrams(rng, 8 * 120) if k == kind]
    sent, worst_s, samples = 0, 0.0, []
    for i, d in enumerate(junk):
        try:
            s.sendto(d, dst)
            sent += 1
        except OSError:
            pass
        if i % 4 == 3:  # a genuine pose among the junk, then one poll of the loop
            pose = m.MAVLink_attitude_quaternion_message(1000 + i, 1, 0, 0, 0, 0, 0, 0)
            s.sendto(pose.pack(ap), dst)
            worst_s = _poll(link, samples, worst_s)
    for _ in range(10000):  # the rest, as the loop's next polls would take it
        worst_s = _poll(link, samples, worst_s)
        if not link.reader.wait(0.05):
            break
    s.close()
    assert sent > 0
    # the budget is 2 ms a poll; generous for a slow, shared machine (the old code: 0.36 s
    # for the 60 kB datagrams, 3 s for the packed ones)
    assert worst_s < 0.015, f"one poll worked {worst_s * 1e3:.1f} ms"
    poses = [x for x in samples if type(x).__name__ == "AttitudeSample"]
    assert len(poses) >= 0.9 * (len(junk) // 4)  # the genuine poses are all (but a few) used
    assert all(x.q_ned_from_frd == pytest.approx((1.0, 0.0, 0.0, 0.0)) for x in poses)


@pytest.mark.slow
def test_the_autopilot_is_heard_by_its_streams_when_heartbeats_are_dropped(udp_conn):
    """A flood that fills the socket makes the kernel drop most datagrams: losing two 1 Hz
    heartbeats in a row must not be a link loss (a stow) while the pose still arrives."""
    link = AutopilotLink(
        udp_conn, rates_hz={"ATTITUDE_QUATERNION": 50}, link_timeout_s=0.3, announce=False
    )
    m, ap, s, dst = _autopilot(udp_conn.port.getsockname()[1])
    link.poll(0.2)
    assert link.found
    end = time.monotonic() + 0.9  # three link timeouts of pose only, no heartbeat
    k = 0
    while time.monotonic() < end:
        k += 1
        s.sendto(m.MAVLink_attitude_quaternion_message(k, 1, 0, 0, 0, 0, 0, 0).pack(ap), dst)
        link.poll(0.02)
        assert not link.link_lost
    end = time.monotonic() + 0.6  # then silence: lost
    while time.monotonic() < end and not link.link_lost:
        link.poll(0.02)
    assert link.link_lost
    s.close()


def test_during_a_backlog_only_the_autopilots_datagrams_are_decoded(link):
    """A socket full of junk is a FIFO: the pose behind it waits for every datagram before
    it. Once a read runs out of budget, the next ones drop other senders' datagrams unread
    (two header bytes) until the socket is empty, and the pose comes through."""
    m, ap, s, dst = _autopilot(link.conn.port.getsockname()[1])
    link.poll(0.2)
    assert link.found
    other = m.MAVLink(None, srcSystem=6, srcComponent=8)  # a well-formed, busy stranger
    junk = [m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(other) for _ in range(600)]
    for d in junk:
        s.sendto(d, dst)
    s.sendto(m.MAVLink_attitude_quaternion_message(42, 1, 0, 0, 0, 0, 0, 0).pack(ap), dst)
    link.reader.budget_s = 0.0005
    got = []
    for _ in range(200):
        got += [x for x in link.poll(0.0) if type(x).__name__ == "AttitudeSample"]
        if got or not link.reader.wait(0.05):
            break
    s.close()
    assert got and got[0].rx_t_s > 0
    assert link.reader.shed_datagrams >= 300  # dropped unread, not decoded one by one


def test_during_a_backlog_a_known_mocap_senders_poses_still_come_through(link):
    """The pose source may be a mocap relay, not the autopilot: once it has given a pose,
    its datagrams are kept during a backlog as the autopilot's are (a flood shed the mocap
    poses of a hold-world: seen in `bench soak`), while a stranger's are still dropped."""
    m, ap, s, dst = _autopilot(link.conn.port.getsockname()[1])
    relay = m.MAVLink(None, srcSystem=1, srcComponent=197)  # a mocap relay

    def odom(t_us: int) -> bytes:
        nan9 = [float("nan")] * 21
        return m.MAVLink_odometry_message(
            t_us, 20, 12, 0.1, 0.2, -0.3, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan9, nan9
        ).pack(relay)

    s.sendto(odom(1000), dst)
    first = []
    for _ in range(20):
        first += [x for x in link.poll(0.05) if getattr(x, "source", "") == "mocap"]
        if first:
            break
    assert link.found and first, "the relay's first pose is read"
    other = m.MAVLink(None, srcSystem=6, srcComponent=8)
    for _ in range(600):
        s.sendto(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(other), dst)
    s.sendto(odom(2000), dst)
    link.reader.budget_s = 0.0005
    got = []
    for _ in range(200):
        got += [x for x in link.poll(0.0) if getattr(x, "source", "") == "mocap"]
        if got or not link.reader.wait(0.05):
            break
    s.close()
    assert got, "the mocap pose behind the flood was shed"
    assert got[0].position_ned_m == pytest.approx((0.1, 0.2, -0.3))
    assert link.reader.shed_datagrams >= 300  # the stranger's datagrams still dropped unread
