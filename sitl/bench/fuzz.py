"""`delta-companion bench fuzz [--json]`: junk at the companion's MAVLink socket while it holds.

Starts ``delta-companion sitl world`` (drone hovering in wind, autopilot on UDP, servo chain
on a pty), builds the service from a config exactly as `delta-companion run` does
(``companion.service.build_service``; pose from the autopilot: the fast path's direct
ATTITUDE_QUATERNION / LOCAL_POSITION_NED decoding), brings the arm to its work point and
holds it in the world (HOLD_WORLD), then runs the real loop (``run_window``) twice:

- baseline: the hold, nothing else on the socket;
- fuzz: the same hold while a sender process (its own interpreter) sends ``--datagrams``
  junk datagrams at ``--rate`` per second to the companion's socket, the eight kinds of
  ``sitl.bench.fuzz_junk`` in turn (random bytes up to 64 KiB, truncated, bit-flipped, bad
  CRC, unknown ids, valid frames from the wrong source or to the wrong target, bad length
  bytes, MAVLink 1 and 64 KiB datagrams packed with small frames). The sender runs at
  nice 19 (an attacker's CPU is not the companion's; on loopback the kernel's delivery of
  each datagram is still paid on this machine); ``datagrams`` / ``send_seconds`` is the rate
  it achieved.

Keys (fuzz phase; ``baseline_…`` the same for the baseline): ``datagrams`` (sent),
``max_tick_gap_ms`` (largest time between two ticks; the period is 5 ms at 200 Hz),
``overrun_fraction`` (ticks started more than a period late), ``link_lost`` (ticks that saw
the autopilot link lost), ``crashes`` (exceptions out of the loop, plus errors it logged),
``applied_bad_inputs`` (samples the service took that carry the junk's marks — a position
777 m away, a 90° roll, a disarmed heartbeat —, plus a changed world goal, plus parameters
changed), ``mode_changes`` (1 if the hold was left, e.g. stowed on a link loss),
``poses_used`` (pose samples fed to the estimator), ``cpu_fraction`` (this process's CPU
time over wall time: near 1 means the junk costs a whole core), ``world_pace_lag_max_ms``
(how far the simulated world fell behind real time: on a loaded machine its samples are
born late and the pose goes stale through no fault of the companion). Goal: gap ≤ 20 ms, 0 link
losses, 0 crashes, 0 bad inputs applied.
"""

from __future__ import annotations

import argparse
import logging
import math
import multiprocessing as mp
import os
import random
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.cli import float_in, int_in
from sitl import harness
from sitl.bench.results import add_output_options, run_and_report

__all__ = ["register", "bench_fuzz"]


def _sender(port: int, n: int, rate: float, seed: int, ready: Any, go: Any, done: Any) -> None:
    os.environ["MAVLINK20"] = "1"
    try:  # an attacker's CPU is not the companion's: on one machine, let it yield
        os.nice(19)
    except OSError:
        pass
    from sitl.bench.fuzz_junk import junk_datagrams

    junk = junk_datagrams(random.Random(seed), n)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    dst = ("127.0.0.1", port)
    ready.set()
    go.wait(60.0)
    t0 = time.monotonic()
    sent = 0
    for k, (_kind, d) in enumerate(junk):
        due = t0 + k / rate
        while True:
            now = time.monotonic()
            if now >= due:
                break
            time.sleep(min(0.001, due - now))
        try:
            s.sendto(d, dst)
            sent += 1
        except OSError:  # e.g. ENOBUFS: the kernel's own flood limit
            pass
    done.put({"sent": sent, "seconds": time.monotonic() - t0})


class _Watch:
    """Wraps the service's tick and pose intake to record gaps, link state and bad poses."""

    def __init__(self, svc: Any) -> None:
        from drivers.samples import AttitudeSample, OdometrySample, PositionSample
        from sitl.bench.fuzz_junk import MARK_POSITION_M

        self.svc = svc
        self.ticks: list[float] = []
        self.link_lost = 0
        self.bad_poses = 0
        self.bad_heartbeats = 0
        self.mark = MARK_POSITION_M
        tick, feed = svc.tick, svc.pose.feed

        def watched_tick(now: float, *, late: float = 0.0) -> Any:
            self.ticks.append(now)
            if svc.link is not None and svc.link.link_lost:
                self.link_lost += 1
            return tick(now, late=late)

        def watched_feed(s: Any) -> None:
            keeper = svc.pose
            feed(s)
            # what the service took (the keeper's raw pose; the estimator is fed the same)
            if getattr(s, "armed", None) is False and keeper.armed is False:
                self.bad_heartbeats += 1  # the world's vehicle is armed all along: a spoof
            if not isinstance(s, (AttitudeSample, PositionSample, OdometrySample)):
                return
            p, q = keeper.raw_p, keeper.raw_q
            if p is not None and any(abs(abs(c) - self.mark) < 1.0 for c in p):
                self.bad_poses += 1
            elif q is not None and abs(abs(q[1]) - math.sqrt(0.5)) < 1e-3:
                self.bad_poses += 1  # the junk's 90° roll (the hover never tilts so)

        self.mode_events: list[str] = []

        def watched_enter(mode: Any, why: str) -> None:  # why the hold was left, for the report
            self.mode_events.append(f"{mode.name}: {why}")

        svc.tick = watched_tick
        svc.pose.feed = watched_feed
        svc.modes.on_enter = watched_enter

    def reset(self) -> None:
        self.ticks.clear()
        self.link_lost = self.bad_poses = self.bad_heartbeats = 0
        self.mode_events.clear()


class _Errors(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.count += 1


def _phase(svc: Any, watch: _Watch, seconds: float) -> dict[str, Any]:
    from companion.control.arm_api import ArmMode

    errors = _Errors()
    logging.getLogger().addHandler(errors)
    params0 = {d: svc.component.params.get(d) for d in svc.component.params.names()}
    watch.reset()
    ticks0, ovr0 = svc.stats.ticks, svc.stats.overruns
    goal0 = svc.modes.goal_world_ned_m
    used0 = svc.pose.n_samples
    c0, w0 = time.process_time(), time.monotonic()
    crashes = 0
    crash_text = None
    mode_changes = 0
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                svc.run_window(min(0.25, end - time.monotonic()))
            except Exception as e:  # noqa: BLE001 - counted: the figure is "crashes"
                crashes += 1
                crash_text = repr(e)
            if svc.modes.mode != ArmMode.HOLD_WORLD and not mode_changes:
                mode_changes = 1  # left the hold (why: link_lost, or a bad input counted)
    finally:
        logging.getLogger().removeHandler(errors)
    cpu, wall = time.process_time() - c0, time.monotonic() - w0
    params1 = {d: svc.component.params.get(d) for d in svc.component.params.names()}
    goal_changed = int(svc.modes.goal_world_ned_m != goal0)
    params = sum(params0[k] != params1[k] for k in params0)
    n = svc.stats.ticks - ticks0
    gaps = [b - a for a, b in zip(watch.ticks, watch.ticks[1:], strict=False)]
    return {
        "ticks": n,
        "max_tick_gap_ms": 1e3 * max(gaps) if gaps else None,
        "overrun_fraction": (svc.stats.overruns - ovr0) / max(1, n),
        "link_lost": watch.link_lost,
        "crashes": crashes + errors.count,
        "crash": crash_text,
        "applied_bad_inputs": watch.bad_poses + watch.bad_heartbeats + goal_changed + params,
        "bad_inputs": {
            "poses": watch.bad_poses,
            "heartbeats": watch.bad_heartbeats,
            "goal": goal_changed,
            "params": params,
        },
        "mode_changes": mode_changes,
        "mode_events": list(watch.mode_events)[:5],
        "poses_used": svc.pose.n_samples - used0,
        "cpu_fraction": cpu / wall,
        "mode": svc.modes.mode.name,
    }


def bench_fuzz(
    *, datagrams: int = 10_000, rate: float = 7000.0, hold_s: float = 3.0, seed: int = 1
) -> dict[str, Any]:
    """The two phases (see the module docstring); the JSON figures."""

    from companion.control.arm_api import ArmMode, GoalFrame

    fuzz_s = datagrams / rate + 0.5
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="bench-fuzz-") as tmp:
        folder = Path(tmp)
        env = dict(os.environ, MAVLINK20="1", HOME=tmp)
        wargs = harness.world_args(
            seed=seed, duration_s=hold_s + fuzz_s + 60, wind="light", mount=False, imu=False
        )
        with harness.session(wargs, folder, env) as world:
            cfg = world.companion_config(
                folder=folder,
                pose_source="autopilot",
                servo_timeout_s=0.01,
                mount=False,
                extra={"log": {"tick_log": False, "tlog": False}},
            )
            svc = harness.build(cfg, folder)
            try:
                svc.start()
                svc.commands.set_goal(GoalFrame.BASE, harness.WORK_POINT_BASE_M)
                svc.modes.request_mode(ArmMode.HOLD_BODY)
                end = time.monotonic() + 20.0
                while time.monotonic() < end:  # to the work point, pose fresh
                    svc.run_window(0.1)
                    fk = svc.fk_base
                    if svc.pose_fresh and fk is not None and math.dist(fk, (0, 0, -0.24)) < 0.01:
                        break
                res = svc.commands.hold_current()
                if svc.modes.mode != ArmMode.HOLD_WORLD:
                    raise RuntimeError(f"could not hold the world point: {res}")
                svc.run_window(0.5)
                watch = _Watch(svc)
                base = _phase(svc, watch, hold_s)
                port = svc.link.conn.port.getsockname()[1]
                ctx = mp.get_context("spawn")
                r_ev, go_ev, q = ctx.Event(), ctx.Event(), ctx.Queue()
                p = ctx.Process(target=_sender, args=(port, datagrams, rate, seed, r_ev, go_ev, q))
                p.start()
                try:
                    if not r_ev.wait(60.0):
                        raise RuntimeError("the junk sender did not start")
                    go_ev.set()
                    fuzz = _phase(svc, watch, fuzz_s)
                    sent = q.get(timeout=30.0)
                finally:
                    p.join(10.0)
                    if p.is_alive():
                        p.kill()
                reader = svc.link.reader
                counters = {
                    "bad_frames": reader.bad_frames,
                    "junk_runs": reader.junk_runs,
                    "v1_frames": reader.v1_frames,
                    "budget_stops": reader.budget_stops,
                    "budget_frames_dropped": reader.budget_frames_dropped,
                    "shed_datagrams": reader.shed_datagrams,
                }
            finally:
                harness.shut_down(svc, 3.0)
        world_stats = harness.world_status(folder) or {}
    out["datagrams"] = sent["sent"]
    out["send_seconds"] = round(sent["seconds"], 3)
    for k in (
        "max_tick_gap_ms",
        "overrun_fraction",
        "link_lost",
        "crashes",
        "applied_bad_inputs",
        "poses_used",
        "ticks",
        "mode_changes",
        "cpu_fraction",
    ):
        out[k] = fuzz[k]
        out[f"baseline_{k}"] = base[k]
    out["crash"] = fuzz["crash"]
    out["bad_inputs"] = fuzz["bad_inputs"]
    out["mode_after"] = fuzz["mode"]
    out["mode_events"] = fuzz["mode_events"]
    out["reader"] = counters
    out["fuzz_seconds"] = round(fuzz_s, 3)
    out["baseline_seconds"] = hold_s
    # the simulated world's own pacing (its samples are born late when it falls behind:
    # a stale pose is then the world's, not the companion's)
    out["world_pace_lag_max_ms"] = world_stats.get("pace_lag_max_ms")
    out["world_late_over_5ms_fraction"] = world_stats.get("late_over_5ms_fraction")
    out["loadavg_1min"] = os.getloadavg()[0]
    out["goal_met"] = bool(
        fuzz["max_tick_gap_ms"] is not None
        and fuzz["max_tick_gap_ms"] <= 20.0
        and fuzz["link_lost"] == 0
        and fuzz["crashes"] == 0
        and fuzz["applied_bad_inputs"] == 0
    )
    return out


def _handler(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.WARNING)
    if args.datagrams < 1 or not 1.0 <= args.rate <= 1e6 or not 0.5 <= args.hold <= 600:
        print(
            "delta-companion bench fuzz: --datagrams >= 1, --rate in [1, 1e6], "
            "--hold in [0.5, 600]",
            file=sys.stderr,
        )
        return 2
    return run_and_report(
        args,
        "fuzz",
        lambda: bench_fuzz(
            datagrams=args.datagrams, rate=args.rate, hold_s=args.hold, seed=args.seed
        ),
        width=32,
    )


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "fuzz", help="junk datagrams at the companion's socket while it holds: gaps, losses"
    )
    add_output_options(p)
    p.add_argument(
        "--datagrams", type=int_in(1, 10_000_000), default=10_000, help="junk datagrams to send"
    )
    p.add_argument(
        "--rate", type=float_in(1.0, 100_000.0), default=7000.0, help="junk datagrams per second"
    )
    p.add_argument(
        "--hold",
        type=float_in(0.0, 600.0, lo_open=True),
        default=3.0,
        help="seconds of the baseline hold",
    )
    p.add_argument("--seed", type=int_in(0, 2**32 - 1), default=1)
    p.set_defaults(handler=_handler)
