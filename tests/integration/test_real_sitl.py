"""Fly the real autopilot SITLs with the simulated servo chain and the companion: arm, take
off, hold-world, stow, land; the hold scored against the SITL's own ground truth.

Runs only when a build is named (skipped instantly otherwise, as the hardware tests are):

    DELTA_ARDUPILOT_BIN=/path/to/ardupilot/build/sitl/bin/arducopter \\
    DELTA_PX4_DIR=/path/to/PX4-Autopilot \\
        python -m pytest -q tests/integration

Each flight runs ``python -m sitl.real`` as a user would; it re-executes itself inside a
private network namespace (``unshare -n``, loopback up: both SITLs bind 0.0.0.0 on fixed
ports). ArduPilot: ~40 s until its EKF lets it arm, 5 ± 1 m/s wind re-drawn every 1–2 s;
PX4 SIH: lockstep clock (≈ 0.99 × wall time). About 1.5–2 min per autopilot.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

HOLD_S = 20.0

pytestmark = [pytest.mark.slow, pytest.mark.world]


def _fly(autopilot: str, out: Path) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "sitl.real", "--autopilot", autopilot, "--hold", str(HOLD_S),
         "--out", str(out), "--json", "--quiet"],
        capture_output=True, text=True, timeout=480,
        env=dict(os.environ, MAVLINK20="1"),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _common_checks(s: dict) -> None:
    # the flight: arm, takeoff, hold, stow, land all acknowledged by whom they went to
    results = {(c["comp"], c["cmd"]): c["result"] for c in s["commands"]}
    assert results[(25, 31012)] == 0, s["commands"]  # HOLD_CURRENT accepted
    assert results[(25, 31010)] == 0  # the last SET_MODE (STOWED) accepted
    assert results[(1, 21)] == 0  # LAND accepted (fly() waited for the disarm)
    arm = s["arm_commands"]
    assert arm["acked"] == arm["n"] >= 4
    # every command through the autopilot acknowledged at once (the goal is 50 ms, met on a
    # quiet machine; a loaded one delays the companion's loop: 57 ms seen at load 19)
    assert arm["latency_median_ms"] <= 50.0, s["commands"]
    assert arm["latency_max_ms"] <= 150.0, s["commands"]
    # poses fresh from the start (HOLD_CURRENT accepted at the first try; without a clock-rate
    # model PX4's poses were judged stale and it was refused 23 times) and for the whole
    # hold: no stale tick, the arm never left HOLD_WORLD
    assert s["hold_current_tries"] == 1, s["commands"]
    t = s["ticks"]
    assert t["ticks"] > 10 * HOLD_S  # 200 Hz on a quiet machine; 38–52 Hz seen at load 15–19
    assert t["stale_ticks"] == 0, t
    assert t["not_hold_world_ticks"] == 0, t
    # the clock fit saw the whole hold
    assert s["clock"]["used"] >= 8
    assert s["hold"]["window_s"] > HOLD_S - 2.0


def test_ardupilot_sitl_hold_world_in_wind(tmp_path: Path) -> None:
    if not os.environ.get("DELTA_ARDUPILOT_BIN"):
        pytest.skip("needs an ArduCopter SITL build: set DELTA_ARDUPILOT_BIN")
    s = _fly("ardupilot-sitl", tmp_path)
    _common_checks(s)
    h = s["hold"]
    assert s["wind_changes"] >= HOLD_S / 2.0
    # the companion adds (almost) nothing to the estimate's own error, on every axis (the
    # issue's goal; 1.01/1.01/0.98 over a 300 s hold; a 1 cm σ on the estimate gave 1.17–1.22)
    assert all(r <= 1.1 for r in h["ratio_ours_to_estimate"]), h
    # and it holds much better than no compensation horizontally
    assert all(r < 0.6 for r in h["ratio_ours_to_off"][:2]), h
    # the ArduPilot SITL clock runs within 0.1 % of the host's
    assert abs(s["clock"]["rate_error_ppm"]) < 1000.0


def test_px4_sih_hold_world(tmp_path: Path) -> None:
    if not os.environ.get("DELTA_PX4_DIR"):
        pytest.skip("needs a PX4 SITL build: set DELTA_PX4_DIR")
    pytest.importorskip("pyulog", reason="PX4's ground truth is in its ULog: pip install pyulog")
    s = _fly("px4-sitl", tmp_path)
    _common_checks(s)
    h = s["hold"]
    # SIH's EKF wanders decimetres from its truth (GPS-grade): the arm runs into its workspace
    # and the hold can only beat no compensation, not the estimate's own error
    ours, off = h["ours_rmse_m"], h["off_rmse_m"]
    assert math.hypot(ours[0], ours[1]) < math.hypot(off[0], off[1]), h
    # lockstep: PX4's clock runs ~1 % slower than the host's, and the fit follows it
    assert s["clock"]["rate"] > 1.002
