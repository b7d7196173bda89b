"""`delta-companion bench servos`: one control tick over a pty, ours beside dynamixel-sdk.

The simulated chain runs in a separate process (`sitl servos`), pacing bytes at the baud
rate, so the CPU time measured here (``time.process_time``) is the client's alone. Blocks
of ticks alternate between our driver and the SDK doing the same transaction (SYNC_WRITE
of 3 goals + SYNC_READ of the 13-byte state block); medians over blocks are reported.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from typing import Any

from companion.cli import int_in
from sitl.bench.results import add_output_options, report

__all__ = ["register", "run_bench"]


def _start_sim(baud: int) -> tuple[subprocess.Popen[str], str]:
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "sitl", "servos", "--baud", str(baud)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        proc.kill()
        raise RuntimeError("sitl servos did not start")
    return proc, json.loads(line)["port"]


def run_bench(*, ticks: int = 2000, blocks: int = 6, baud: int = 4_000_000) -> dict[str, Any]:
    from dynamixel_sdk import GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

    from drivers.dynamixel.arm import (
        INDIRECT_DATA_1,
        STATE_LEN,
        ArmServos,
        JointCalibration,
        ServoGains,
    )
    from drivers.dynamixel.bus import DynamixelBus, open_transport

    proc, port = _start_sim(baud)
    try:
        bus = DynamixelBus(open_transport(port, baud), baudrate=baud)
        # watchdog long enough that the SDK's blocks (which also talk) never trip it
        arm = ArmServos(
            bus, [JointCalibration(i) for i in (1, 2, 3)], ServoGains(bus_watchdog_s=1.0)
        )
        arm.start()
        sdk_port = PortHandler(port)
        sdk_port.setBaudRate(baud)
        ph = PacketHandler(2.0)
        gsw = GroupSyncWrite(sdk_port, ph, 116, 4)
        gsr = GroupSyncRead(sdk_port, ph, INDIRECT_DATA_1, STATE_LEN)
        for i in (1, 2, 3):
            gsr.addParam(i)
        per_block = max(50, ticks // blocks)
        ours_wall: list[float] = []
        ours_cpu: list[float] = []
        sdk_wall: list[float] = []
        sdk_cpu: list[float] = []
        sdk_fail = 0
        for b in range(blocks):
            goals = (0.1 + 0.01 * b, 0.2, 0.3)
            c0 = time.process_time()
            for _ in range(per_block):
                t0 = time.perf_counter()
                arm.tick(goals)
                ours_wall.append(time.perf_counter() - t0)
            ours_cpu.append((time.process_time() - c0) / per_block)
            gt = arm.goal_ticks(goals)
            c0 = time.process_time()
            for _ in range(per_block):
                t0 = time.perf_counter()
                gsw.clearParam()
                for sid, t in zip((1, 2, 3), gt, strict=True):
                    gsw.addParam(sid, list(t.to_bytes(4, "little")))
                gsw.txPacket()
                if gsr.txRxPacket() != 0:
                    sdk_fail += 1
                else:
                    [gsr.getData(i, INDIRECT_DATA_1 + 7, 4) for i in (1, 2, 3)]
                sdk_wall.append(time.perf_counter() - t0)
            sdk_cpu.append((time.process_time() - c0) / per_block)
        arm.close()
        sdk_port.closePort()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()

    def q(xs: list[float], f: float) -> float:
        s = sorted(xs)
        return s[min(len(s) - 1, int(f * len(s)))]

    cpu = statistics.median(ours_cpu) * 1e6
    sdk = statistics.median(sdk_cpu) * 1e6
    return {
        "tick_ms_p50": round(q(ours_wall, 0.5) * 1e3, 4),
        "tick_ms_p99": round(q(ours_wall, 0.99) * 1e3, 4),
        "cpu_us_per_tick": round(cpu, 1),
        "sdk_cpu_us_per_tick": round(sdk, 1),
        "cpu_ratio": round(cpu / sdk, 3) if sdk else None,
        "sdk_tick_ms_p50": round(q(sdk_wall, 0.5) * 1e3, 4),
        "sdk_tick_ms_p99": round(q(sdk_wall, 0.99) * 1e3, 4),
        "sdk_failed_ticks": sdk_fail,
        "ticks_each": per_block * blocks,
        "baud": baud,
        "goals": {"tick_ms_p50": 1.0, "tick_ms_p99": 2.0, "cpu_ratio": 0.3},
    }


def _run(args: argparse.Namespace) -> int:
    if args.step_response:
        from sitl.servos.step_response import report as step_report

        rows = step_report()
        if args.json:
            print(json.dumps({"step_response": rows}))
        else:
            for r in rows:
                print(
                    f"step {r['step_ticks']:>5} ticks, load {r['load_nm']:.1f} N·m: "
                    f"10-90 % {r['rise_10_90_s'] * 1e3:6.1f} ms "
                    f"(top-speed bound {r['top_speed_bound_s'] * 1e3:5.1f}), "
                    f"peak {r['time_to_peak_s'] * 1e3:5.1f} ms, "
                    f"overshoot {r['overshoot_ticks']:5.1f} ticks, "
                    f"settled {r['settling_2pct_s'] * 1e3:6.1f} ms, "
                    f"final error {r['final_error_ticks']:+.1f} ticks, "
                    f"peak speed {r['peak_speed_rev_min']:.1f} rev/min"
                )
        return 0
    res = run_bench(ticks=args.ticks, blocks=args.blocks, baud=args.baud)
    return report(args, res, width=22)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sp = subparsers.add_parser(
        "servos",
        help="servo control tick over a pty vs dynamixel-sdk (sim in a separate process)",
    )
    add_output_options(sp)
    sp.add_argument(
        "--ticks", type=int_in(1, 10_000_000), default=2000, help="ticks per client (default 2000)"
    )
    sp.add_argument(
        "--blocks", type=int_in(1, 1000), default=6, help="alternating blocks (default 6)"
    )
    sp.add_argument("--baud", type=int_in(9600, 10_500_000), default=4_000_000)
    sp.add_argument(
        "--step-response",
        action="store_true",
        help="instead: the simulated XM430's step response (sitl.servos.step_response)",
    )
    sp.set_defaults(handler=_run)
