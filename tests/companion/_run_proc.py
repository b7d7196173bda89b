"""`delta-companion run` as a user starts it, against `delta-companion sitl servos` on a pty and
a UDP socket that plays the ground station (what the arm says: HEARTBEAT, STATUSTEXT)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tests._proc import stop_process


def start_chain(
    tmp_path: Path, *, link: Path | None = None, arm_load: bool = False
) -> tuple[subprocess.Popen[str], str]:
    """The simulated servo chain with fault commands on stdin (``arm_load``: loaded with the
    thesis arm's dynamics); (process, port)."""
    cmd = [sys.executable, "-m", "companion", "sitl", "servos", "--faults-stdin"]
    if link is not None:
        cmd += ["--link", str(link)]
    if arm_load:
        cmd += ["--arm-load"]
    p = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=open(tmp_path / "chain.err", "w"),  # noqa: SIM115
        text=True,
    )
    assert p.stdout is not None
    ready = json.loads(p.stdout.readline())
    return p, str(link) if link is not None else ready["port"]


def write_world_config(
    folder: Path, servo_port: str, autopilot_url: str, *, start_mode: str
) -> Path:
    """``folder/companion.toml`` for a companion beside `sitl world` (its default mount)
    flying mocap poses: servos at 4 Mbaud, 200 Hz from ``start_mode``, no auto-stow (the
    world's drone is airborne and armed only as the test says), an MCAP tick log in
    ``folder/logs`` and no tlog."""
    from sitl.harness import companion_config, write_config

    cfg = companion_config(
        servo_port=servo_port,
        autopilot_url=autopilot_url,
        folder=folder / "logs",
        pose_source="mocap",
        servo_timeout_s=0.02,
        mount=False,
        extra={
            "control": {"start_mode": start_mode},
            "safety": {"auto_stow_on_landed": False, "auto_stow_on_disarmed": False},
            "log": {"format": "mcap", "tlog": False},
        },
    )
    return write_config(folder / "companion.toml", cfg)


def chain_command(p: subprocess.Popen[str], line: str) -> dict[str, Any]:
    assert p.stdin is not None and p.stdout is not None
    p.stdin.write(line + "\n")
    p.stdin.flush()
    return json.loads(p.stdout.readline())  # type: ignore[no-any-return]


class Gcs:
    """A UDP socket the companion sends to (``url`` for its [autopilot]); collects STATUSTEXT
    with arrival times."""

    def __init__(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"
        self.mav = mavlink2.MAVLink(None)
        self.mav.robust_parsing = True
        self.texts: list[tuple[float, str]] = []
        self.heartbeats: list[float] = []

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == "STATUSTEXT":
                    self.texts.append((now, m.text))
                elif m.get_type() == "HEARTBEAT":
                    self.heartbeats.append(now)

    def wait_text(self, needle: str, timeout_s: float, after: float = -1.0) -> float | None:
        """Arrival time of the first STATUSTEXT containing needle that arrived after
        ``after`` (pumping until then)."""
        end = time.monotonic() + timeout_s
        while True:
            for t, s in self.texts:
                if needle in s and t > after:
                    return t
            if time.monotonic() >= end:
                return None
            self.pump(0.05)

    def close(self) -> None:
        self.sock.close()


def write_config(path: Path, servo_port: str, url: str, folder: str, extra: str = "") -> Path:
    # servos.timeout_s 20 ms: three replies in a row that late (a FAULT) only on a real fault,
    # not on a loaded test machine
    path.write_text(
        f'[servos]\nport = "{servo_port}"\nbaud = 4000000\ntimeout_s = 0.02\n'
        f'[autopilot]\nurl = "{url}"\n'
        f'[control]\nrate_hz = 200\nstart_mode = "stowed"\n'
        f'[log]\nfolder = "{folder}"\n{extra}'
    )
    return path


def run_once(
    config: Path, tmp_path: Path, *args: str, timeout_s: float = 30.0
) -> subprocess.CompletedProcess[str]:
    """`delta-companion run --config CONFIG ARGS…` to its end (HOME in ``tmp_path``); its
    exit code and output."""
    return subprocess.run(
        [sys.executable, "-m", "companion", "run", "--config", str(config), *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=dict(os.environ, HOME=str(tmp_path)),
    )


def refused_config(tmp_path: Path, toml_text: str) -> str:
    """`delta-companion run` given the config ``toml_text``: it must refuse it (exit 2, no
    traceback); its stderr."""
    config = tmp_path / "refused.toml"
    config.write_text(toml_text)
    proc = run_once(config, tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    return proc.stderr


def run_companion(
    cmd_prefix: list[str], config: Path, duration_s: float, tmp_path: Path
) -> subprocess.Popen[str]:
    env = dict(os.environ, MAVLINK20="1", HOME=str(tmp_path))
    return subprocess.Popen(
        [*cmd_prefix, sys.executable, "-m", "companion", "run", "--config", str(config)]
        + ["--duration", str(duration_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


__all__ = [
    "start_chain",
    "chain_command",
    "Gcs",
    "write_config",
    "write_world_config",
    "run_companion",
    "run_once",
    "refused_config",
    "stop_process",
]
