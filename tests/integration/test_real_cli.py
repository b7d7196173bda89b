"""The real-SITL entry points refuse bad input with one line and exit 2 (no SITL needed)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

# every test here starts real processes or runs a closed loop for seconds
pytestmark = pytest.mark.slow


def _run(args: list[str], **env: str) -> subprocess.CompletedProcess[str]:
    e = {k: v for k, v in os.environ.items() if k not in ("DELTA_ARDUPILOT_BIN", "DELTA_PX4_DIR")}
    return subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, timeout=60, env={**e, **env}
    )


def test_demo_autopilot_needs_a_build_named() -> None:
    r = _run(["companion", "demo", "--autopilot", "px4-sitl", "--duration", "10"])
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["sitl.real: set DELTA_PX4_DIR to a px4-sitl build"]


def test_bad_build_path_and_bad_hold_are_one_line(tmp_path) -> None:  # type: ignore[no-untyped-def]
    r = _run(["companion", "demo", "--autopilot", "ardupilot-sitl"],
             DELTA_ARDUPILOT_BIN=str(tmp_path / "arducopter"))  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not an executable arducopter binary" in lines[0]
    r = _run(["sitl.real", "--autopilot", "ardupilot-sitl", "--hold", "1"],
             DELTA_ARDUPILOT_BIN=str(tmp_path / "arducopter"))  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip() == "sitl.real: --hold must be in [5, 900] s"
