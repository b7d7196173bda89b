"""One real simulated run through every arm mode, logged as MCAP, shared by the tests of the
log's schemas, its ROS 2 export and the live Foxglove stream.

`sitl world` (airborne, mocap, truth log; its own servos off) and `sitl servos --faults-stdin
--arm-load` on a pty, then `delta-companion run` with an MCAP tick log: DISABLED at start,
STOWED, HOLD_BODY on a base goal, HOLD_WORLD at the current plate, TRACK (the sinusoid),
FAULT (a servo's overload alarm), then SIGTERM. ``extra_args`` go to `run` (e.g. --foxglove);
``during(ns)`` is called once the arm is up, with the run's namespace, and may talk to it."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame, TrajectoryKind
from sitl.harness import GcsClient, read_json_line, start
from tests._proc import stop_process
from tests.companion._run_proc import chain_command, start_chain, write_world_config

ROOT = Path(__file__).resolve().parents[2]
MODES = ("DISABLED", "STOWED", "HOLD_BODY", "HOLD_WORLD", "TRACK", "FAULT")


def run_all_modes(
    folder: Path,
    *,
    extra_args: tuple[str, ...] = (),
    during: Callable[[SimpleNamespace], Any] | None = None,
) -> SimpleNamespace:
    """The run; returns (log, truth CSV, summary, stderr text, what ``during`` returned)."""
    env = dict(os.environ, MAVLINK20="1", HOME=str(folder), PYTHONPATH=str(ROOT))
    world = comp = chain = gcs = None
    truth = folder / "truth.csv"
    try:
        chain, servo_port = start_chain(folder, arm_load=True)
        world = start(
            ["sitl", "world", "--wind", "light", "--seed", "4", "--airborne", "3", "--no-servos",
             "--mocap-hz", "100", "--truth-log", str(truth), "--truth-rate", "100",
             "--duration", "60"],
            folder / "world.err", env,
        )  # fmt: skip
        ready = read_json_line(world, 30.0)
        cfg = write_world_config(folder, servo_port, ready["companion"], start_mode="disabled")
        err = folder / "companion.err"
        comp = subprocess.Popen(
            [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--duration", "50",
             *extra_args],
            stdout=subprocess.PIPE, stderr=err.open("w"), text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        gcs = GcsClient(ready["gcs"])
        assert gcs.wait_arm(20.0), err.read_text()[-800:]
        ns = SimpleNamespace(gcs=gcs, comp=comp, err=err, folder=folder)
        c = ArmCommand
        gcs.pump(0.3)  # DISABLED
        assert gcs.command(c.SET_MODE, [float(ArmMode.STOWED)]) == 0
        gcs.pump(0.6)
        assert gcs.command(c.SET_GOAL, [float(GoalFrame.BASE), 0, 0, 0, 0.03, 0.0, -0.24]) == 0
        assert gcs.command(c.SET_MODE, [float(ArmMode.HOLD_BODY)]) == 0
        gcs.pump(0.6)
        for _ in range(10):  # HOLD_WORLD at the plate; a GCS retries TEMPORARILY_REJECTED
            rc = gcs.command(c.HOLD_CURRENT, [])  # (a pose a moment stale on a loaded machine)
            if rc != 1:
                break
            gcs.pump(0.2)
        assert rc == 0, rc
        gcs.pump(0.6)
        got = during(ns) if during is not None else None
        assert gcs.command(c.TRAJECTORY, [1.0, float(TrajectoryKind.SINUSOID), 1.5, 0.5]) == 0
        gcs.pump(0.9)  # TRACK
        assert "ok" in json.dumps(chain_command(chain, "alarm 1 32"))  # overload: FAULT
        gcs.pump(0.5)
        assert comp.poll() is None, err.read_text()[-1500:]
        comp.send_signal(signal.SIGTERM)  # shut down from FAULT: the arm held, no stow
        out, _ = comp.communicate(timeout=30)
        summary = json.loads(out.strip().splitlines()[-1])
    finally:
        if gcs is not None:
            gcs.close()
        stop_process(comp)
        stop_process(world)  # the truth CSV is complete once the world has exited
        if chain is not None:
            stop_process(chain)
    time.sleep(0.1)
    return SimpleNamespace(
        log=Path(summary["tick_log"]),
        truth=truth,
        summary=summary,
        stderr=err.read_text(),
        during=got,
    )
