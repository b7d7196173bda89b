"""`delta-companion bench mavlink`: pose ingest latency and flood robustness, vs. mavutil.

What is measured
    A sender process (spawned, its own interpreter) sends ATTITUDE_QUATERNION at
    ``--pose-hz`` to a UDP port, one frame per datagram, each carrying its sequence number in
    time_boot_ms, and records ``time.monotonic_ns()`` just before each ``sendto``.
    CLOCK_MONOTONIC is system-wide, so the receiver compares it with its own
    ``monotonic_ns()`` taken when the decoded :class:`AttitudeSample` is ready:
    latency = sample ready − send call, which is the datagram arrival → sample time plus the
    loopback delivery (a few µs; an upper bound of the ingest time, no SO_TIMESTAMPNS needed,
    and that stamp would be CLOCK_REALTIME anyway). Optionally a flood of ``--flood-rate``
    unrelated messages/s (NAMED_VALUE_FLOAT, SERVO_OUTPUT_RAW, SYS_STATUS) shares the link.

Receivers, side by side in the same run
    fast:     ``AutopilotLink.poll(0.0, until_sample=True)`` called as the service's loop
              does (``poll`` until a call returns nothing, then ``select`` on the socket):
              non-blocking recvfrom, header pre-filter, direct frame → sample decoding of
              the autopilot's pose frames, the sample handed over without the final empty
              read of the drain. Latency is taken when ``poll`` returns the sample.
    baseline: a plain ``mavutil`` loop, ``recv_match(type=..., blocking=True)`` and the same
              sample construction.

Reported: p50/p99/max latency (µs) quiet and flooded, pose samples lost, and the flood's extra
delay (max latency flooded − median latency quiet, ms). The goal: fast p99 ≤ 300 µs, 0 lost,
extra delay ≤ 1 ms.
"""

from __future__ import annotations

import argparse
import gc
import multiprocessing as mp
import os
import select
import socket
import struct
import sys
import time
from typing import Any

from companion.cli import float_in, int_in
from sitl.bench.results import add_output_options, report

__all__ = ["register", "run_bench"]


_KINDS = ("fast", "baseline", "floor")


def _sender(port: int, pose_hz: float, flood_rate: float, duration_s: float, conn: Any) -> None:
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    dst = ("127.0.0.1", port)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    flood = [
        mavlink.MAVLink_named_value_float_message(0, b"flood", 1.5).pack(mav),
        mavlink.MAVLink_servo_output_raw_message(0, 0, *([1500] * 8)).pack(mav),
        mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0).pack(
            mav
        ),
    ]
    n_pose = int(duration_s * pose_hz)
    poses = [
        # the sequence number also in rollspeed (exact in float32): the receiver reads it from
        # the AttitudeSample that AutopilotLink.poll hands out
        mavlink.MAVLink_attitude_quaternion_message(
            i, 1.0, 0.0, 0.0, 0.0, float(i), 0.02, 0.03
        ).pack(mav)
        for i in range(n_pose)
    ]
    for _ in range(5):
        sock.sendto(hb, dst)
        time.sleep(0.05)
    conn.send("ready")
    conn.recv()  # go
    send_ns = [0] * n_pose
    t0 = time.monotonic()
    pose_period = 1.0 / pose_hz
    tick = 0.001  # the flood goes out in 1 ms bursts, as an autopilot's UDP queue drains
    next_pose = t0
    next_tick = t0
    next_hb = t0 + 1.0
    owed = 0.0
    i = k = 0
    while i < n_pose:
        now = time.monotonic()
        if now >= next_tick:
            next_tick += tick
            if flood_rate > 0:
                owed += flood_rate * tick
                while owed >= 1.0:
                    sock.sendto(flood[k % 3], dst)
                    k += 1
                    owed -= 1.0
            now = time.monotonic()
        if now >= next_pose:
            send_ns[i] = time.monotonic_ns()
            sock.sendto(poses[i], dst)
            i += 1
            next_pose += pose_period
        if now >= next_hb:
            sock.sendto(hb, dst)
            next_hb += 1.0
        dt = min(next_pose, next_tick) - time.monotonic()
        if dt > 0:
            time.sleep(dt)
    conn.send({"send_ns": send_ns, "flood_sent": k, "elapsed_s": time.monotonic() - t0})


def _one_run(kind: str, pose_hz: float, flood_rate: float, duration_s: float) -> dict[str, Any]:
    os.environ.setdefault("MAVLINK20", "1")
    from drivers.mavlink.link import AutopilotLink, open_connection
    from drivers.samples import AttitudeSample

    conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=25)
    port = conn.port.getsockname()[1]
    if kind == "floor":
        # a truly blocking recvfrom (no poll/select first: CPython's settimeout() would add
        # one); SO_RCVTIMEO bounds the wait so a lost datagram cannot hang the run
        conn.port.settimeout(None)
        conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("ll", 0, 10_000))
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_sender, args=(port, pose_hz, flood_rate, duration_s, child))
    proc.start()
    n_pose = int(duration_s * pose_hz)
    recv_ns: dict[int, int] = {}
    try:
        if not parent.poll(30):
            raise RuntimeError("sender did not start")
        parent.recv()
        if kind == "fast":
            link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": pose_hz}, announce=False)
            while not link.found:
                link.poll(0.05)
        elif kind == "baseline":
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        else:  # floor: drop the start-up heartbeats
            try:
                while True:
                    conn.port.recv(65535, socket.MSG_DONTWAIT)
            except BlockingIOError:
                pass
        # as the service does once started (companion/control/loop.py, gc.freeze() at start):
        # long-lived objects out of the collector's way; the same for every receiver
        gc.collect()
        gc.freeze()
        parent.send("go")
        deadline = time.monotonic() + duration_s + 2.0
        mono_ns = time.monotonic_ns
        if kind == "fast":
            link_poll = link.poll
            fds = [link.reader.fileno()]
        sock_recv = conn.port.recv
        while time.monotonic() < deadline and len(recv_ns) < n_pose:
            if kind == "fast":
                # as companion/control/loop.py: poll(0.0) until a call returns nothing,
                # then block in select on the link's socket (the pose hand-over as the
                # service would use it: until_sample, see AutopilotLink.poll)
                got = link_poll(0.0, until_sample=True)
                if got:
                    t_ns = mono_ns()
                    for smp in got:
                        if type(smp) is AttitudeSample:
                            recv_ns[int(smp.rates_frd_rad_s[0])] = t_ns
                else:
                    select.select(fds, [], [], 0.01)
            elif kind == "floor":
                # nothing but the wake-up: stamp first, then only look at the frame's id/seq
                try:
                    data = sock_recv(65535)
                except BlockingIOError:
                    continue
                t_ns = mono_ns()
                if len(data) >= 14 and data[0] == 0xFD and data[7] == 31 and data[8] == 0:
                    recv_ns[int.from_bytes(data[10:14], "little")] = t_ns
            else:
                m = conn.recv_match(type="ATTITUDE_QUATERNION", blocking=True, timeout=0.01)
                if m is None:
                    continue
                rx = time.monotonic()
                AttitudeSample(
                    rx,
                    rx,
                    (m.q1, m.q2, m.q3, m.q4),
                    (m.rollspeed, m.pitchspeed, m.yawspeed),
                    "autopilot",
                )
                recv_ns[m.time_boot_ms] = mono_ns()
        result = parent.recv() if parent.poll(10) else None
    finally:
        gc.unfreeze()
        proc.join(5)
        if proc.is_alive():
            proc.kill()
            proc.join()
        conn.close()
    if result is None:
        raise RuntimeError("sender did not report")
    return {"send_ns": result["send_ns"], "recv_ns": recv_ns, "flood_sent": result["flood_sent"]}


def _stats(send_ns: list[int], recv_ns: dict[int, int]) -> dict[str, Any]:
    import numpy as np

    lat = np.array([recv_ns[i] - send_ns[i] for i in recv_ns if 0 <= i < len(send_ns)]) / 1e3
    if lat.size == 0:
        return {"n": 0, "lost": len(send_ns)}
    return {
        "n": int(lat.size),
        "lost": len(send_ns) - int(lat.size),
        "p50_us": float(np.percentile(lat, 50)),
        "p99_us": float(np.percentile(lat, 99)),
        "max_us": float(lat.max()),
    }


def _throughput(n_msgs: int = 4000, pose_every: int = 20) -> dict[str, float]:
    """Sustained decode rate: a socket pre-filled with n_msgs datagrams (1 in ``pose_every`` a
    pose, the rest the flood), drained by each receiver; messages read per second."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    from drivers.mavlink.link import AutopilotLink, open_connection
    from drivers.samples import AttitudeSample

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    flood = mavlink.MAVLink_named_value_float_message(0, b"flood", 1.5).pack(mav)
    pose = mavlink.MAVLink_attitude_quaternion_message(1, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    frames = [pose if k % pose_every == 0 else flood for k in range(n_msgs)]
    out: dict[str, float] = {}
    for kind in ("fast", "baseline"):
        conn = open_connection("udpin:127.0.0.1:0", source_system=1, source_component=25)
        dst = ("127.0.0.1", conn.port.getsockname()[1])
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.sendto(hb, dst)
        link = AutopilotLink(conn, rates_hz={"ATTITUDE_QUATERNION": 50}, announce=False)
        if kind == "fast":
            while not link.found:
                link.poll(0.05)
        else:
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
        for f in frames:
            tx.sendto(f, dst)
        n_pose = 0
        n_read = 0
        t0 = time.perf_counter()
        if kind == "fast":
            skipped0 = link.reader.skipped_frames
            while True:
                got = link.poll(0.0)
                if not got:
                    break
                n_pose += sum(type(x) is AttitudeSample for x in got)
            n_read = link.reader.skipped_frames - skipped0 + n_pose
        else:
            while True:
                m = conn.recv_match(blocking=False)
                if m is None:
                    break
                n_read += 1
                if m.get_type() == "ATTITUDE_QUATERNION":
                    AttitudeSample(0.0, 0.0, (m.q1, m.q2, m.q3, m.q4), (0.0, 0.0, 0.0), "x")
                    n_pose += 1
        dt = time.perf_counter() - t0
        tx.close()
        conn.close()
        pre = "" if kind == "fast" else "baseline_"
        out[f"{pre}decode_rate_msg_s"] = round(n_read / dt)
        out[f"{pre}decode_rate_msgs_read"] = n_read  # the kernel buffer may drop some
    out["decode_rate_ratio_fast_over_baseline"] = round(
        out["decode_rate_msg_s"] / out["baseline_decode_rate_msg_s"], 2
    )
    return out


def run_bench(
    *,
    pose_hz: float = 250.0,
    flood_rate: float = 5000.0,
    duration_s: float = 2.0,
    repeat: int = 3,
) -> dict[str, Any]:
    """``repeat`` rounds of four runs (fast / baseline × quiet / flooded, interleaved so both
    see the same machine load). Latencies: median over rounds of each round's p50 / p99 (µs).
    Flood: pose samples lost summed over rounds; extra delay = worst round's max latency
    flooded − that round's median quiet latency (ms)."""
    import statistics

    out: dict[str, Any] = {
        "method": "latency = receiver monotonic_ns when the AttitudeSample is ready − sender "
        "monotonic_ns just before sendto (same system-wide CLOCK_MONOTONIC; includes loopback "
        "delivery and the receiver's wake-up)",
        "pose_hz": pose_hz,
        "flood_rate_msg_s": flood_rate,
        "duration_s": duration_s,
        "repeat": repeat,
        "cpu_count": os.cpu_count(),
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }
    rounds: list[dict[str, dict[str, Any]]] = []
    for _ in range(repeat):
        res: dict[str, dict[str, Any]] = {}
        for kind in _KINDS:
            for flooded in (False, True):
                r = _one_run(kind, pose_hz, flood_rate if flooded else 0.0, duration_s)
                st = _stats(r["send_ns"], r["recv_ns"])
                st["flood_sent"] = r["flood_sent"]
                res[f"{kind}_{'flood' if flooded else 'quiet'}"] = st
        rounds.append(res)
    nan = float("nan")

    def med(key: str, field: str) -> float:
        return round(float(statistics.median(r[key].get(field, nan) for r in rounds)), 1)

    for kind in _KINDS:
        pre = "" if kind == "fast" else f"{kind}_"
        q, f = f"{kind}_quiet", f"{kind}_flood"
        out[f"{pre}pose_ingest_us_p50"] = med(q, "p50_us")
        out[f"{pre}pose_ingest_us_p99"] = med(q, "p99_us")
        out[f"{pre}flood_pose_ingest_us_p50"] = med(f, "p50_us")
        out[f"{pre}flood_pose_ingest_us_p99"] = med(f, "p99_us")
        out[f"{pre}flood_pose_lost"] = sum(r[f]["lost"] for r in rounds)
        out[f"{pre}flood_max_extra_delay_ms"] = round(
            max((r[f].get("max_us", nan) - r[q].get("p50_us", nan)) / 1e3 for r in rounds), 3
        )
        out[f"{pre}flood_msgs_sent_per_round"] = rounds[0][f]["flood_sent"]
    # how much of ours is the machine's wake-up (floor) and how much our read + decode
    for q in ("p50", "p99"):
        out[f"pose_ingest_over_floor_us_{q}"] = round(
            out[f"pose_ingest_us_{q}"] - out[f"floor_pose_ingest_us_{q}"], 1
        )
        out[f"flood_pose_ingest_over_floor_us_{q}"] = round(
            out[f"flood_pose_ingest_us_{q}"] - out[f"floor_flood_pose_ingest_us_{q}"], 1
        )
    out["p99_ratio_baseline_over_fast"] = round(
        out["baseline_pose_ingest_us_p99"] / out["pose_ingest_us_p99"], 2
    )
    out["flood_p99_ratio_baseline_over_fast"] = round(
        out["baseline_flood_pose_ingest_us_p99"] / out["flood_pose_ingest_us_p99"], 2
    )
    out.update(_throughput())
    out["goal_met"] = bool(
        out["pose_ingest_us_p99"] <= 300
        and out["flood_pose_lost"] == 0
        and out["flood_max_extra_delay_ms"] <= 1.0
    )
    out["rounds"] = rounds
    return out


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("mavlink", help="pose ingest latency and flood, vs mavutil")
    add_output_options(p)
    p.add_argument("--pose-hz", type=float_in(1.0, 2000.0), default=250.0)
    p.add_argument(
        "--flood-rate", type=float_in(0.0, 100_000.0), default=5000.0, help="unrelated messages/s"
    )
    p.add_argument(
        "--duration",
        type=float_in(0.0, 600.0, lo_open=True),
        default=2.0,
        help="s per run (4 runs a round)",
    )
    p.add_argument("--repeat", type=int_in(1, 100), default=3, help="rounds; medians are reported")
    p.set_defaults(handler=_handler)


def _handler(args: argparse.Namespace) -> int:
    r = run_bench(
        pose_hz=args.pose_hz,
        flood_rate=args.flood_rate,
        duration_s=args.duration,
        repeat=max(1, args.repeat),
    )
    return report(args, r, text=lambda r: (f"{k:38s} {v}" for k, v in r.items() if k != "rounds"))


if __name__ == "__main__":
    sys.exit(0)
