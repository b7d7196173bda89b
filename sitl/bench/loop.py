"""`delta-companion bench loop [--json]`: the control loop with everything running.

Starts ``delta-companion sitl world`` (drone in wind, autopilot on UDP, servo chain on a pty,
mocap ODOMETRY at 100 Hz), builds the service from a config exactly as `delta-companion run`
does (``companion.service.build_service``; the mocap source, so the autopilot streams what
that source asks for: HIGHRES_IMU at 200 Hz, EXTENDED_SYS_STATE), holds a world point, and
measures:

- ``pose_to_servo_ms_p50`` / ``_p99``: from the pose datagram's arrival (the time it was read
  off the socket) to the goal bytes written to the servo port by the tick that used it —
  with the loop waiting in ``select`` and ticking on pose arrival (``pose_sync``); beside it,
  the baseline of a plain fixed-rate loop that picks the pose up at its next tick
  (``baseline_fixed_rate_pose_to_servo_ms_p50`` / ``_p99``);
- ``overrun_fraction_500hz``: ticks started more than a period late, at 500 Hz;
- ``cpu_fraction_200hz``: CPU time of this (companion) process over wall time at 200 Hz
  (the world runs in its own process and is not counted), with the JSONL tick log;
  ``cpu_fraction_200hz_mcap`` the same with the MCAP tick log (``[log] format = "mcap"``,
  written by the log writer's thread, which is counted), and their ratio
  ``cpu_ratio_mcap_to_jsonl_200hz`` (goal ≤ 1.1); ``cpu_ms_per_tick_200hz`` /
  ``_mcap``: the same CPU per tick (comparable when a loaded machine ticks them unequally);
- with ``--foxglove`` (needs foxglove-sdk and websockets), the MCAP phase again with
  ``run --foxglove`` streaming to a subscribed client in another process:
  ``cpu_ratio_foxglove_to_mcap_200hz`` (the whole companion process: loop, log writer,
  publisher and server threads; ≤ 1.1 wanted), ``loop_thread_cpu_ratio_foxglove_to_mcap_200hz``
  (CPU per tick of the loop's own thread, where the stream costs one ``deque.append``) and
  ``overrun_fraction_200hz_mcap`` / ``_mcap_foxglove`` (ticks late, without and with it);
- ``stage_cpu_us_per_tick_200hz`` / ``_mcap``: the CPU per tick by stage, in µs
  (``companion.control.tick_cost``: the loop thread's ingest, estimate, capture, control,
  servo_io, telemetry, logging and wait, then ``log_writers`` — the log writer thread,
  where the records are encoded — and ``other`` — the process's CPU outside those threads);
  ``stage_wall_us_per_tick_200hz`` the loop thread's wall time by stage (servo_io there is
  mostly the wire). The stage timing is on in the two 200 Hz phases only; what it costs is
  ``stage_timing_us_per_tick`` (laps per tick × one lap's CPU), included in their totals;
- ``cpu_us_per_tick_no_io`` / ``stage_cpu_us_per_tick_no_io``: the loop thread's CPU per
  tick, by stage, of the same loop without I/O (``sitl.bench.tick_no_io``: synthetic IMU and
  mocap samples, servos that follow the goal, no waiting): the loop's own code, without the
  MAVLink decoding, the Dynamixel packets, their system calls and the machine's scheduling;
- ``yardstick_loop_5m_s``: CPU seconds of ``for i in range(5_000_000): s += i`` here (the
  fastest of three): the machine's speed, to scale the figures to another board by.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.cli import float_in, int_in
from companion.control.tick_cost import StageTimes, lap_cost_s
from sitl import harness
from sitl.bench.results import add_output_options, run_and_report
from sitl.bench.tick_no_io import tick_no_io

__all__ = ["register", "bench_loop"]


def _pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))]


def yardstick_s(repeats: int = 3) -> float:
    """CPU seconds of ``for i in range(5_000_000): s += i`` (the fastest of ``repeats``)."""
    best = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        s = 0
        for i in range(5_000_000):
            s += i
        best = min(best, time.process_time() - c0)
    return best


def _writers_cpu_s(svc: Any) -> float:
    """CPU seconds of the log writers' threads so far (tick log, .tlog; a thread they share
    counted once)."""
    threads = {}
    for lg in (svc.tick_log, svc.tlog):
        w = getattr(lg, "writer", None)
        if w is not None:
            threads[id(w.thread)] = w.thread
    return sum(t.cpu_s() or 0.0 for t in threads.values())


def _live(svc: Any, cfg: dict[str, Any]) -> Any:
    """``run --foxglove`` on loopback, a free port: the live stream wired as `run` wires it."""
    from companion.config import config_to_dict, parse_config
    from companion.logs.live import FoxgloveLive, LiveTickLog

    live = FoxgloveLive({"config": config_to_dict(parse_config(dict(cfg)))}, "127.0.0.1", 0)
    svc.tick_log = LiveTickLog(svc.tick_log, live.start())
    return live


def _client(url: str, seconds: float) -> Any:
    """The Foxglove client in its own process (its CPU is not the companion's), subscribed."""
    import subprocess

    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.bench.foxglove_client", url, str(seconds + 5.0)],
        stdout=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline() if proc.stdout else ""
    if "subscribed" not in line:
        proc.kill()
        raise RuntimeError(f"foxglove client did not subscribe: {line!r}")
    return proc


def _phase(
    cfg: dict[str, Any],
    folder: Path,
    seconds: float,
    pose_sync: bool,
    foxglove: bool = False,
    stages: bool = False,
) -> dict[str, Any]:
    svc = harness.build(cfg, folder)
    svc.pose_sync = pose_sync
    live = _live(svc, cfg) if foxglove else None
    client = None
    try:
        # warm-up: reach the work point, then hold it in the world
        harness.reach_work_point(svc, 1.5)
        svc.commands.hold_current()
        if live is not None:
            client = _client(live.url, seconds)
        svc.stats.pose_to_write_s.clear()
        svc.stats.compute_s.clear()
        ticks0, ovr0 = svc.stats.ticks, svc.stats.overruns
        sent0 = live.published if live is not None else 0
        st = StageTimes() if stages else None
        svc.stage_times = st
        wr0 = _writers_cpu_s(svc)
        c0, w0, l0 = time.process_time(), time.monotonic(), time.thread_time()
        # run the real loop (no shutdown inside the measured window)
        svc.run_window(seconds)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        loop_cpu = time.thread_time() - l0  # the loop's own thread (it runs in this one)
        wr = _writers_cpu_s(svc) - wr0
        svc.stage_times = None
        n = svc.stats.ticks - ticks0
        staged: dict[str, Any] = {}
        if st is not None:
            cpu_us = st.cpu_us_per_tick()
            cpu_us["log_writers"] = 1e6 * wr / max(1, n)
            cpu_us["other"] = 1e6 * (cpu - loop_cpu - wr) / max(1, n)
            staged = {
                "stage_cpu_us": cpu_us,
                "stage_wall_us": st.wall_us_per_tick(),
                "laps_per_tick": st.laps / max(1, n),
            }
        return {
            **staged,
            "loop_thread_cpu_fraction": loop_cpu / wall,
            "loop_thread_cpu_ms_per_tick": 1e3 * loop_cpu / max(1, n),
            "live_messages_per_s": (live.published - sent0) / wall if live is not None else 0.0,
            "ticks": n,
            "overruns": svc.stats.overruns - ovr0,
            "overrun_fraction": (svc.stats.overruns - ovr0) / max(1, n),
            "cpu_fraction": cpu / wall,
            "cpu_ms_per_tick": 1e3 * cpu / max(1, n),
            "lat_ms": [1e3 * x for x in svc.stats.pose_to_write_s],
            "compute_ms_p50": 1e3 * (_pct(svc.stats.compute_s, 50) or 0.0),
            "mode": svc.modes.mode.name,
            "servo_errors": svc.stats.servo_errors,
            "pose_fresh": svc.pose_fresh,
        }
    finally:
        harness.shut_down(svc, 3.0)
        if client is not None:
            client.kill()
            client.wait(5.0)


def _foxglove_available() -> bool:
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("foxglove", "websockets"))


def bench_loop(seconds: float = 4.0, seed: int = 1, foxglove: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-loop-") as tmp:
        folder = Path(tmp)
        env = dict(os.environ, MAVLINK20="1", HOME=tmp)
        wargs = harness.world_args(seed=seed, duration_s=6 * seconds + 40, mocap_hz=100)
        with harness.session(wargs, folder, env) as world:

            def cfg(
                rate: int, timeout_s: float = 0.01, log_format: str = "jsonl"
            ) -> dict[str, Any]:
                return world.companion_config(
                    folder=folder,
                    pose_source="mocap",
                    servo_timeout_s=timeout_s,
                    rate_hz=rate,
                    extra={"log": {"tick_log": True, "tlog": True, "format": log_format}},
                )

            p200 = _phase(cfg(200), folder, seconds, pose_sync=True, stages=True)
            mcap = _phase(cfg(200, log_format="mcap"), folder, seconds, True, stages=True)
            fox = None
            if foxglove:
                fox = _phase(cfg(200, log_format="mcap"), folder, seconds, True, foxglove=True)
            base = _phase(cfg(200), folder, seconds, pose_sync=False)
            # at 500 Hz a late servo reply must not cost several periods: 1.5 ms slack
            p500 = _phase(cfg(500, 0.0015), folder, seconds, pose_sync=True)
    out["pose_to_servo_ms_p50"] = _pct(p200["lat_ms"], 50)
    out["pose_to_servo_ms_p99"] = _pct(p200["lat_ms"], 99)
    out["baseline_fixed_rate_pose_to_servo_ms_p50"] = _pct(base["lat_ms"], 50)
    out["baseline_fixed_rate_pose_to_servo_ms_p99"] = _pct(base["lat_ms"], 99)
    out["overrun_fraction_500hz"] = p500["overrun_fraction"]
    out["cpu_fraction_200hz"] = p200["cpu_fraction"]
    out["cpu_fraction_200hz_mcap"] = mcap["cpu_fraction"]  # the same, MCAP tick log
    out["cpu_ratio_mcap_to_jsonl_200hz"] = mcap["cpu_fraction"] / p200["cpu_fraction"]
    # the same per tick: fair when a loaded machine lets the two phases tick differently
    out["cpu_ms_per_tick_200hz"] = p200["cpu_ms_per_tick"]
    out["cpu_ms_per_tick_200hz_mcap"] = mcap["cpu_ms_per_tick"]
    if fox is not None:  # the same as mcap, streaming live to a subscribed Foxglove client
        out["cpu_fraction_200hz_mcap_foxglove"] = fox["cpu_fraction"]
        out["cpu_ratio_foxglove_to_mcap_200hz"] = fox["cpu_fraction"] / mcap["cpu_fraction"]
        out["cpu_ms_per_tick_200hz_mcap_foxglove"] = fox["cpu_ms_per_tick"]
        out["loop_thread_cpu_ms_per_tick_200hz_mcap"] = mcap["loop_thread_cpu_ms_per_tick"]
        out["loop_thread_cpu_ms_per_tick_200hz_mcap_foxglove"] = fox["loop_thread_cpu_ms_per_tick"]
        # per tick: what one tick costs the loop's thread, fair when a loaded machine lets
        # the two phases tick unequally
        out["loop_thread_cpu_ratio_foxglove_to_mcap_200hz"] = (
            fox["loop_thread_cpu_ms_per_tick"] / mcap["loop_thread_cpu_ms_per_tick"]
        )
        out["overrun_fraction_200hz_mcap"] = mcap["overrun_fraction"]
        out["overrun_fraction_200hz_mcap_foxglove"] = fox["overrun_fraction"]
        out["ticks_200hz_mcap_foxglove"] = fox["ticks"]
        out["foxglove_messages_per_s"] = fox["live_messages_per_s"]
    out["stage_cpu_us_per_tick_200hz"] = p200["stage_cpu_us"]
    out["stage_cpu_us_per_tick_200hz_mcap"] = mcap["stage_cpu_us"]
    out["stage_wall_us_per_tick_200hz"] = p200["stage_wall_us"]
    out["stage_timing_us_per_tick"] = 1e6 * lap_cost_s() * p200["laps_per_tick"]
    no_io = tick_no_io(ticks=max(200, int(500 * seconds)))
    out["cpu_us_per_tick_no_io"] = no_io["cpu_us_per_tick"]
    out["stage_cpu_us_per_tick_no_io"] = no_io["stage_cpu_us"]
    out["yardstick_loop_5m_s"] = yardstick_s()
    out["cpu_fraction_200hz_baseline_fixed_rate"] = base["cpu_fraction"]
    out["cpu_fraction_500hz"] = p500["cpu_fraction"]
    out["tick_compute_ms_p50_200hz"] = p200["compute_ms_p50"]
    out["ticks_200hz"] = p200["ticks"]
    out["ticks_200hz_mcap"] = mcap["ticks"]
    out["ticks_500hz"] = p500["ticks"]
    out["servo_errors_200hz"] = p200["servo_errors"]
    out["servo_errors_500hz"] = p500["servo_errors"]
    out["latency_samples"] = len(p200["lat_ms"])
    out["mode_during_measure"] = p200["mode"]
    out["seconds_per_phase"] = seconds
    return out


def _handler(args: argparse.Namespace) -> int:
    import logging

    logging.basicConfig(level=logging.WARNING)
    if args.foxglove and not _foxglove_available():
        print(
            "delta-companion bench loop: --foxglove needs foxglove-sdk and websockets "
            "(pip install 'delta-companion[foxglove]' websockets)",
            file=sys.stderr,
        )
        return 2
    return run_and_report(
        args, "loop", lambda: bench_loop(args.seconds, args.seed, args.foxglove), width=45
    )


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "loop", help="the control loop with everything running: latency, overruns, CPU"
    )
    add_output_options(p)
    p.add_argument(
        "--seconds",
        type=float_in(0.0, 3600.0, lo_open=True),
        default=4.0,
        help="measured seconds per phase",
    )
    p.add_argument("--seed", type=int_in(0, 2**32 - 1), default=1)
    p.add_argument(
        "--foxglove",
        action="store_true",
        help="also the MCAP phase streaming live to a subscribed Foxglove client",
    )
    p.set_defaults(handler=_handler)
