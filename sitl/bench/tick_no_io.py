"""The tick without I/O, for ``bench loop``: what the loop's own code costs, without the
datagrams, the servo bus and the machine's scheduling.

The loop as ``companion.service.build_loop`` builds it for the mocap pose source (``ours``,
its pose filter, a JSONL tick log on the writer thread), fed by synthetic samples in place
of the MAVLink socket (IMU at 200 Hz, mocap at 100 Hz 6 ms late, a slowly rocking drone)
and servos that reach their goal at once in place of the bus; ticked by hand at 200 Hz of
its own clock (no waiting), holding a world point. It measures the loop thread's CPU per
tick (``time.thread_time``), by stage (``companion.control.tick_cost``), the fastest of
``repeats`` runs of ``ticks`` ticks. What ``bench loop``'s ingest and servo_io cost above
these is the MAVLink decoding and the Dynamixel packets (and their system calls).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

from companion.config import parse_config
from companion.control import tick_cost as tc
from companion.control.arm_api import ArmMode, GoalFrame
from companion.control.pose_source import make_estimator
from companion.logs.ticklog import TickLogWriter
from companion.service import build_loop
from drivers.dynamixel.arm import ArmState
from drivers.dynamixel.control_table import HardwareError
from drivers.samples import ImuSample, OdometrySample

__all__ = ["tick_no_io"]

_PERIOD_S = 0.005
_NO_ERROR = (HardwareError(0), HardwareError(0), HardwareError(0))


class _FollowingServos:
    """Servos that are where they were told to be, at once (no bus)."""

    def __init__(self) -> None:
        self.t_s = 0.0

    def start(self) -> None:
        return None

    def stop(self, policy: Any = None) -> None:
        return None

    def present_theta_rad(self) -> tuple[float, float, float]:
        return (0.5, 0.5, 0.5)

    def tick(self, goal: Any) -> ArmState:
        th = (float(goal[0]), float(goal[1]), float(goal[2]))
        return ArmState(self.t_s, th, (0.0, 0.0, 0.0), (0.1, 0.1, 0.1), (30.0,) * 3, _NO_ERROR)


def tick_no_io(ticks: int = 3000, repeats: int = 3) -> dict[str, Any]:
    """{"cpu_us_per_tick", "stage_cpu_us"}: the fastest of ``repeats`` runs."""
    cfg = parse_config(
        {
            "servos": {"port": "/dev/null"},
            "pose": {"source": "mocap"},
            "control": {"start_mode": "stowed", "rate_hz": 200},
            "safety": {"auto_stow_on_landed": False, "auto_stow_on_disarmed": False},
        }
    )
    servos = _FollowingServos()
    pending: list[Any] = []

    def poll(now: float) -> list[Any]:
        k = 0
        while k < len(pending) and pending[k].rx_t_s <= now:
            k += 1
        out = pending[:k]
        del pending[:k]
        return out

    with tempfile.TemporaryDirectory(prefix="bench-tick-") as tmp:
        log = TickLogWriter(Path(tmp) / "ticks.jsonl", header={"bench": "tick_no_io"})
        svc = build_loop(
            cfg, servos, estimator=make_estimator(cfg), poll_samples=poll, tick_log=log
        )
        svc.cost_window_s = 0.0
        svc.start()

        n = [0]  # ticks so far

        def run(count: int) -> None:
            for _ in range(count):
                k = n[0]
                n[0] += 1
                t = 100.0 + k * _PERIOD_S
                servos.t_s = t
                rock = 0.01 * math.sin(0.7 * t)
                pending.append(
                    ImuSample(
                        t - 0.002, t - 0.001, (0.01, 0.02, -9.8), (rock, 0.02, 0.0), "frd",
                        "autopilot",
                    )
                )  # fmt: skip
                if k % 2 == 0:
                    tm = t - 0.006
                    a = 0.005 * math.sin(0.7 * tm)
                    pending.append(
                        OdometrySample(
                            tm, t - 0.0005, (rock, 0.0, -5.0), (math.cos(a), math.sin(a), 0.0, 0.0),
                            (0.007 * math.cos(0.7 * tm), 0.0, 0.0), (rock, 0.0, 0.0), "mocap",
                        )
                    )  # fmt: skip
                svc.tick(t)

        try:
            run(200)  # the filter settles
            svc.commands.set_goal(GoalFrame.BASE, (0.0, 0.0, -0.22))
            svc.modes.request_mode(ArmMode.HOLD_BODY)
            run(400)  # the arm reaches the goal
            svc.commands.hold_current()
            run(200)
            if svc.modes.mode != ArmMode.HOLD_WORLD:
                raise RuntimeError(f"the no-I/O tick did not hold the world: {svc.modes.mode}")
            best: tuple[float, dict[str, float]] | None = None
            for _ in range(repeats):
                st = tc.StageTimes()
                svc.stage_times = st
                c0 = time.thread_time()
                run(ticks)
                cpu_us = 1e6 * (time.thread_time() - c0) / ticks
                svc.stage_times = None
                if best is None or cpu_us < best[0]:
                    best = (cpu_us, st.cpu_us_per_tick())
        finally:
            log.close()
    assert best is not None
    return {"cpu_us_per_tick": best[0], "stage_cpu_us": best[1], "mode": svc.modes.mode.name}
