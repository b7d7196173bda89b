"""`delta-companion run` with pose source "imu": the MTi is configured (or verified) before
anything is sent to the servos; a device that does not answer, or whose output differs in
verify mode, is one line and exit 1 with the servo port untouched."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
import tty

import pytest

from drivers.imu.mti import OutputItem, output_configuration
from sitl.imu import NOISELESS, SimulatedImu


def _pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def _drain(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 4096)
        except (BlockingIOError, OSError):
            return out
        if not chunk:
            return out
        out += chunk


def _run(tmp_path, servo_port: str, imu_port: str, extra: str = "", timeout: float = 30.0):  # type: ignore[no-untyped-def]
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'[servos]\nport = "{servo_port}"\nbaud = 1000000\n'
        '[autopilot]\nurl = "udpin:127.0.0.1:0"\n'
        '[pose]\nsource = "imu"\n'
        f'[imu]\nport = "{imu_port}"\n{extra}'
        f'[log]\nfolder = "{tmp_path}"\ntlog = false\n'
    )
    return subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(cfg), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, HOME=str(tmp_path)),
    )


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("delta-companion run:")]


def test_an_imu_that_does_not_answer_stops_the_start_before_the_servos(tmp_path) -> None:  # type: ignore[no-untyped-def]
    s_master, s_slave, servo_port = _pty()
    i_master, i_slave, imu_port = _pty()
    try:
        t0 = time.monotonic()
        r = _run(tmp_path, servo_port, imu_port)
        assert r.returncode == 1, r.stderr
        lines = _error_lines(r.stderr)
        assert len(lines) == 1, r.stderr
        assert imu_port in lines[0] and "no answer to GoToConfig (0x30)" in lines[0]
        assert "Traceback" not in r.stderr
        assert time.monotonic() - t0 < 20.0
        assert _drain(s_master) == b""  # nothing sent to the servos
        assert _drain(i_master).startswith(bytes.fromhex("faff3000d1"))  # it did ask the IMU
    finally:
        for fd in (s_master, s_slave, i_master, i_slave):
            os.close(fd)


@pytest.fixture
def streaming_sim():  # type: ignore[no-untyped-def]
    sim = SimulatedImu(noise=NOISELESS, output=(OutputItem(0x2013, 100),))
    stop = threading.Event()

    def run() -> None:
        t = 0.0
        while not stop.is_set():
            sim.feed(t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
            t += 0.005
            time.sleep(0.005)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield sim
    finally:
        stop.set()
        th.join()
        sim.close()


def _config(tmp_path, servo_port: str, imu_port: str, extra: str = ""):  # type: ignore[no-untyped-def]
    from companion.config import load_config

    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f'[servos]\nport = "{servo_port}"\nbaud = 1000000\n'
        '[autopilot]\nurl = "udpin:127.0.0.1:0"\n'
        '[pose]\nsource = "imu"\n'
        f'[imu]\nport = "{imu_port}"\n{extra}'
        f'[log]\nfolder = "{tmp_path}"\ntlog = false\ntick_log = false\n'
    )
    return load_config(cfg)


def test_verify_mode_refuses_another_output_and_configure_mode_sets_it(
    tmp_path, streaming_sim
) -> None:  # type: ignore[no-untyped-def]
    """The composition root (in-process: the exit path is the test above)."""
    from companion.service import ServiceError, build_service

    sim = streaming_sim
    s_master, s_slave, servo_port = _pty()
    try:
        with pytest.raises(ServiceError, match=r"imu configure --rate 200"):
            build_service(_config(tmp_path, servo_port, sim.port, "configure = false\n"))
        assert sim.output == (OutputItem(0x2013, 100),)  # verify mode changes nothing
        assert sim.state == "measurement"
        svc = build_service(_config(tmp_path, servo_port, sim.port, "rate_hz = 100\n"))
        try:
            assert sim.output == output_configuration(100)
            assert sim.state == "measurement"
            # GoToConfig, ReqProductCode, ReqFWRev, ReqDID, SetOutputConfiguration, GoToMeasurement
            assert sim.commands[-6:] == [0x30, 0x1C, 0x12, 0x00, 0xC0, 0x10]
        finally:
            svc._stopped = True  # never started: nothing to stop on the (silent) servo pty
            svc._close_logs()
        assert _drain(s_master) == b""  # building the service sent nothing to the servos
    finally:
        os.close(s_master)
        os.close(s_slave)
