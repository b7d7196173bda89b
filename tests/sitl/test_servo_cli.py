"""`delta-companion sitl servos` as a real subprocess, driven by the SDK and `servos` CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests._proc import stop_process

ROOT = Path(__file__).resolve().parents[2]

# every test here starts real processes or runs a closed loop for seconds
pytestmark = pytest.mark.slow


CLI = [sys.executable, "-m", "companion.cli"]  # ``delta-companion`` from the source tree


def _start(*args: str, stdin: int | None = None) -> subprocess.Popen[str]:
    """``delta-companion ARGS`` started, its stdout a text pipe."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [*CLI, *args], stdin=stdin, stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    """``delta-companion ARGS`` run to its end (stdout, stderr kept)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [*CLI, *args], capture_output=True, text=True, env=env, cwd=ROOT, timeout=30
    )


@pytest.fixture
def sim_process():  # type: ignore[no-untyped-def]
    proc = _start("sitl", "servos", "--ids", "4", "5", "--baud", "1000000")
    try:
        yield proc
    finally:
        stop_process(proc)


def test_sitl_servos_prints_port_serves_and_stops_on_sigterm(sim_process) -> None:  # type: ignore[no-untyped-def]
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    line = sim_process.stdout.readline()
    port = json.loads(line)["port"]
    assert port.startswith("/dev/pts/")
    ph = PacketHandler(2.0)
    sdk = PortHandler(port)
    assert sdk.setBaudRate(1_000_000)
    try:
        assert ph.ping(sdk, 4)[:2] == (1030, COMM_SUCCESS)
    finally:
        sdk.closePort()
    b = ("--port", port, "--baud", "1000000")
    out = _run("servos", "scan", *b, "--last", "6", "--timeout", "0.005", "--json")
    assert out.returncode == 0, out.stderr
    assert [d["id"] for d in json.loads(out.stdout)] == [4, 5]
    out = _run("servos", "read", "5", "present_position", *b, "--json")
    assert json.loads(out.stdout)["raw"] == 2048
    sim_process.send_signal(signal.SIGTERM)
    assert sim_process.wait(timeout=5) == 0


def test_sitl_servos_fault_commands_on_stdin(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from dynamixel_sdk import (
        COMM_RX_CORRUPT,
        COMM_RX_TIMEOUT,
        COMM_SUCCESS,
        PacketHandler,
        PortHandler,
    )

    link = str(tmp_path / "bus")
    proc = _start(
        *("sitl", "servos", "--ids", "1", "2", "--baud", "1000000", "--link", link),
        "--faults-stdin",
        stdin=subprocess.PIPE,
    )
    assert proc.stdin is not None and proc.stdout is not None

    def cmd(line: str) -> dict:  # type: ignore[type-arg]
        proc.stdin.write(line + "\n")  # type: ignore[union-attr]
        proc.stdin.flush()  # type: ignore[union-attr]
        return json.loads(proc.stdout.readline())  # type: ignore[union-attr]

    ph = PacketHandler(2.0)
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["link"] == link and os.path.realpath(link) == ready["port"]
        sdk = PortHandler(link)
        assert sdk.setBaudRate(1_000_000)
        assert cmd("no_reply 2 1") == {"ok": "no_reply 2 1"}
        assert ph.ping(sdk, 2)[1] == COMM_RX_TIMEOUT
        assert ph.ping(sdk, 2)[1] == COMM_SUCCESS
        cmd("corrupt 1")
        assert ph.read1ByteTxRx(sdk, 1, 65)[1] == COMM_RX_CORRUPT
        cmd("alarm 1 0x20")
        value, result, error = ph.read1ByteTxRx(sdk, 1, 70)
        assert (value, result) == (0x20, COMM_SUCCESS) and error & 0x80
        assert cmd("unplug") == {"ok": "unplug"}
        assert not os.path.lexists(link)
        sdk.closePort()
        port = cmd("replug")["port"]
        assert os.path.realpath(link) == port
        sdk = PortHandler(link)
        assert sdk.setBaudRate(1_000_000)
        assert ph.ping(sdk, 1)[:2] == (1030, COMM_SUCCESS)
        sdk.closePort()
        assert "error" in cmd("explode 1")
    finally:
        rc = stop_process(proc)
    assert rc == 0
    assert not os.path.lexists(link)


def test_link_never_replaces_a_real_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    target = tmp_path / "ttyUSB0"
    target.write_text("not a symlink")
    out = _run("sitl", "servos", "--link", str(target))
    assert out.returncode == 1 and "not a symlink" in out.stderr
    assert target.read_text() == "not a symlink"
