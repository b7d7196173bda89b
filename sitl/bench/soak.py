"""`delta-companion bench soak [--duration S] [--rate HZ] [--flood MSG_S] [--json]`: the
companion holding a world point for a long time, with and without a flood of valid
MAVLink traffic at its socket.

Starts ``delta-companion sitl world`` (drone in wind, autopilot on UDP, servo chain on a pty,
mocap ODOMETRY at 100 Hz), builds the service from a config as `delta-companion run` does
(tick log and .tlog on, so the log writers and their rotation are part of the soak), holds
a world point and runs the real loop. A second process sends ``--flood`` frames a second
(NAMED_VALUE_FLOAT, SERVO_OUTPUT_RAW, SYS_STATUS, as ``bench mavlink``'s flood, from a
system that is not the autopilot) to the companion's socket. The same soak with no flood
runs first, in the same world, as the baseline (``baseline_*`` keys, ``--baseline-duration``
seconds, default min(duration, 60)).

Keys (each phase): ``overrun_fraction`` (ticks started more than a period late),
``max_tick_gap_ms`` (longest time between two tick starts), ``rss_growth_mb`` (resident
memory of this process — the companion — at the end minus after the warm-up),
``poses_lost`` (MAVLink sequence gaps in the frames of the senders of pose messages —
the mocap relay, the autopilot — counted on the raw frames the reader parsed: frames sent
to the companion it never read), ``cpu_fraction`` (CPU time of this process
over wall time; the world and the flood run in their own processes), ``loadavg_1m`` (the
machine's load, os.getloadavg, at the end of the phase), and ``flood_sent``.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.cli import float_in, int_in
from sitl import harness
from sitl.bench.results import add_output_options, run_and_report

__all__ = ["register", "bench_soak"]


def _rss_mb() -> float:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _flood(conn: Any) -> None:
    """Started early (its start-up overlaps the world's); then (port, rate, duration_s) on
    ``conn``: send ``rate`` frames a second (1 ms bursts) to 127.0.0.1:port for duration_s,
    and the number sent back. None: quit."""
    os.environ["MAVLINK20"] = "1"
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    job = conn.recv()
    if job is None:
        return
    port, rate, duration_s = job

    mav = mavlink.MAVLink(None, srcSystem=77, srcComponent=1)
    frames = [
        mavlink.MAVLink_named_value_float_message(0, b"flood", 1.5),
        mavlink.MAVLink_servo_output_raw_message(0, 0, *([1500] * 8)),
        mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0),
    ]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    dst = ("127.0.0.1", port)
    t0 = time.monotonic()
    next_tick, owed, k = t0, 0.0, 0
    while time.monotonic() - t0 < duration_s:
        next_tick += 0.001
        owed += rate * 0.001
        while owed >= 1.0:
            try:
                sock.sendto(frames[k % 3].pack(mav), dst)
            except OSError:
                pass
            k += 1
            owed -= 1.0
        dt = next_tick - time.monotonic()
        if dt > 0:
            time.sleep(dt)
        else:
            next_tick = time.monotonic()
    conn.send(k)


# ODOMETRY, ATT_POS_MOCAP, VISION_POSITION_ESTIMATE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED
_POSE_IDS = frozenset({331, 138, 102, 31, 32})


class _SeqGaps:
    """Counts MAVLink 2 sequence gaps per sender, for the senders of pose messages, from the
    raw frames the link's reader parsed (its frame hooks see every frame before the id
    filter and the direct decoders): a frame the reader never parsed — lost in the kernel's
    socket buffer, or dropped unread during a backlog — is a gap."""

    def __init__(self) -> None:
        self.last: dict[int, int] = {}
        self.pose_senders: set[int] = set()
        self.lost = 0
        self.poses = 0

    def see(self, frame: bytes) -> None:
        if len(frame) < 10 or frame[0] != 0xFD:
            return
        src = frame[5] << 8 | frame[6]
        if (frame[7] | frame[8] << 8 | frame[9] << 16) in _POSE_IDS:
            self.pose_senders.add(src)
            self.poses += 1
        last = self.last.get(src)
        self.last[src] = frame[4]
        if last is not None and src in self.pose_senders:
            self.lost += (frame[4] - last - 1) % 256


def _phase(
    cfg: dict[str, Any], folder: Path, seconds: float, flood_rate: float, flood: Any = None
) -> dict[str, Any]:
    """One soak: build, warm up, hold, run the loop for ``seconds``; ``flood`` (the pipe to
    a waiting :func:`_flood` process) gets the job when flood_rate > 0."""
    svc = harness.build(cfg, folder)
    gaps = _SeqGaps()
    link = svc.link
    link.reader.frame_hooks.append(gaps.see)  # the bench's own instrument, on this instance
    tick = svc.tick
    gap = [0.0, math.nan]  # longest gap, last tick start

    def timed_tick(now: float, *, late: float = 0.0) -> Any:
        if now - gap[1] > gap[0]:  # False while gap[1] is NaN
            gap[0] = now - gap[1]
        gap[1] = now
        return tick(now, late=late)

    try:
        harness.reach_work_point(svc, 2.0 if seconds >= 10.0 else 1.0)
        held = svc.commands.hold_current()
        svc.tick = timed_tick  # type: ignore[method-assign]
        if flood_rate > 0 and flood is not None:
            port = link.reader.udp_socket.getsockname()[1]
            flood.send((port, flood_rate, seconds))
        # the measured window: the real loop, logs on
        gaps.lost, gaps.poses = 0, 0
        ticks0, ovr0 = svc.stats.ticks, svc.stats.overruns
        rss0 = _rss_mb()
        c0, w0 = time.process_time(), time.monotonic()
        svc.run_window(seconds)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        rss1 = _rss_mb()
        n = svc.stats.ticks - ticks0
        sent = 0
        if flood_rate > 0 and flood is not None:
            sent = flood.recv() if flood.poll(10.0) else 0
        return {
            "ticks": n,
            "overrun_fraction": (svc.stats.overruns - ovr0) / max(1, n),
            "max_tick_gap_ms": 1e3 * gap[0],
            "rss_growth_mb": rss1 - rss0,
            "poses_lost": gaps.lost,
            "poses_read": gaps.poses,
            "cpu_fraction": cpu / wall,
            "loadavg_1m": os.getloadavg()[0],
            "flood_sent": sent,
            "mode": svc.modes.mode.name,
            "hold_accepted": bool(held.ok),
            "pose_fresh_at_end": bool(svc.pose_fresh),
            "link_lost_at_end": bool(getattr(link, "link_lost", False)),
            "servo_errors": svc.stats.servo_errors,
            "log_records_dropped": sum(
                w.writer.dropped() for w in (svc.tick_log, svc.tlog) if w is not None
            ),
        }
    finally:
        svc.tick = tick  # type: ignore[method-assign]
        harness.shut_down(svc, 3.0 if seconds >= 10.0 else 1.0)


def bench_soak(
    duration_s: float = 300.0,
    rate_hz: float = 500.0,
    flood_rate: float = 5000.0,
    *,
    baseline_s: float | None = None,
    seed: int = 1,
) -> dict[str, Any]:

    base_s = min(duration_s, 60.0) if baseline_s is None else baseline_s
    ctx = mp.get_context("spawn")
    flood, child = ctx.Pipe()
    flood_proc = ctx.Process(target=_flood, args=(child,), daemon=True)
    flood_proc.start()
    try:
        return _soak(duration_s, rate_hz, flood_rate, base_s, seed, flood)
    finally:
        try:
            flood.send(None)
        except OSError:
            pass
        flood_proc.join(timeout=5)
        if flood_proc.is_alive():
            flood_proc.kill()


def _soak(
    duration_s: float, rate_hz: float, flood_rate: float, base_s: float, seed: int, flood: Any
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as tmp:
        folder = Path(tmp)
        env = dict(os.environ, MAVLINK20="1", HOME=tmp)
        wargs = harness.world_args(seed=seed, duration_s=duration_s + base_s + 60, mocap_hz=100)
        with harness.session(wargs, folder, env) as world:
            cfg = world.companion_config(
                folder=folder,
                pose_source="mocap",
                servo_timeout_s=0.004,  # the default: a lost reply costs one tick, not a FAULT
                rate_hz=rate_hz,
                extra={"log": {"tick_log": True, "tlog": True, "max_file_mb": 16, "max_files": 2}},
            )
            base = _phase(cfg, folder, base_s, 0.0) if base_s > 0 else None
            fl = _phase(cfg, folder, duration_s, flood_rate, flood)
    out: dict[str, Any] = {
        "duration_s": duration_s,
        "rate_hz": rate_hz,
        "flood_msg_s": flood_rate,
    }
    keys = (
        "overrun_fraction",
        "max_tick_gap_ms",
        "rss_growth_mb",
        "poses_lost",
        "cpu_fraction",
        "loadavg_1m",
    )
    for k in keys:
        out[k] = fl[k]
    for k in ("ticks", "poses_read", "flood_sent", "mode", "link_lost_at_end", "servo_errors"):
        out[k] = fl[k]
    out["log_records_dropped"] = fl["log_records_dropped"]
    if base is not None:
        out["baseline_duration_s"] = base_s
        for k in (*keys, "ticks", "poses_read", "servo_errors"):
            out[f"baseline_{k}"] = base[k]
        if base["max_tick_gap_ms"] > 0:
            out["max_tick_gap_ratio_flood_over_baseline"] = round(
                fl["max_tick_gap_ms"] / base["max_tick_gap_ms"], 2
            )
    out["loadavg_start_end"] = list(os.getloadavg())
    return {
        k: (round(v, 6) if isinstance(v, float) and math.isfinite(v) else v) for k, v in out.items()
    }


def _handler(args: argparse.Namespace) -> int:
    import logging

    logging.basicConfig(level=logging.ERROR)

    def run() -> dict[str, Any]:
        return bench_soak(
            args.duration, args.rate, args.flood, baseline_s=args.baseline_duration, seed=args.seed
        )

    return run_and_report(args, "soak", run, width=42)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "soak",
        help="the companion holding for a long time under a MAVLink flood, beside the same "
        "soak with no flood: overruns, tick gaps, RSS growth, poses lost, CPU",
    )
    add_output_options(p)
    p.add_argument("--duration", type=float_in(1.0, 86400.0), default=300.0, help="s")
    p.add_argument("--rate", type=float_in(50.0, 1000.0), default=500.0, help="Hz")
    p.add_argument("--flood", type=float_in(0.0, 100000.0), default=5000.0, help="frames/s")
    p.add_argument(
        "--baseline-duration",
        type=float_in(0.0, 86400.0),
        default=None,
        help="s of the no-flood baseline (default min(duration, 60); 0: none)",
    )
    p.add_argument("--seed", type=int_in(0, 2**32 - 1), default=1)
    p.set_defaults(handler=_handler)
