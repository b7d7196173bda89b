"""Start and stop a real autopilot SITL in a scratch folder; its links and truth log.

- ``ardupilot-sitl``: ArduCopter SITL (``$DELTA_ARDUPILOT_BIN``, the ``arducopter`` binary;
  its source tree two levels above ``build/sitl/bin`` gives ``copter.parm``). Ground station
  on tcp 5760 (SERIAL0, it waits for a client there before it starts), the companion on tcp
  5762 (SERIAL1). Truth: the dataflash log (``logs/*.BIN``, LOG_BITMASK 831, LOG_DISARMED 1).
- ``px4-sitl``: PX4 SITL with SIH (``$DELTA_PX4_DIR``, the source tree with
  ``build/px4_sitl_default``), airframe 10040; ground station udp 18570 → 14550, onboard
  link 14580 → 14540. Truth: the ULog's vehicle_*_groundtruth topics (``log/*/*.ulg``,
  written from arming to disarming).
Both bind 0.0.0.0: start them only inside a private network namespace (``sitl.real.netns``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["AUTOPILOTS", "AutopilotSpec", "SitlError", "SitlProcess", "spec_from_env", "start"]

AUTOPILOTS = ("ardupilot-sitl", "px4-sitl")


class SitlError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class AutopilotSpec:
    name: str  # ardupilot-sitl | px4-sitl
    path: Path  # the arducopter binary, or the PX4 source tree


def spec_from_env(name: str) -> AutopilotSpec | None:
    """The build named by DELTA_ARDUPILOT_BIN / DELTA_PX4_DIR, or None when unset."""
    if name == "ardupilot-sitl":
        raw = os.environ.get("DELTA_ARDUPILOT_BIN", "")
        return AutopilotSpec(name, Path(raw)) if raw else None
    if name == "px4-sitl":
        raw = os.environ.get("DELTA_PX4_DIR", "")
        return AutopilotSpec(name, Path(raw)) if raw else None
    raise SitlError(f"autopilot must be one of {AUTOPILOTS}, got {name!r}")


def check(spec: AutopilotSpec) -> str | None:
    """Why this build cannot run (one line), or None."""
    if spec.name == "ardupilot-sitl":
        if not (spec.path.is_file() and os.access(spec.path, os.X_OK)):
            return f"DELTA_ARDUPILOT_BIN={spec.path} is not an executable arducopter binary"
        if not _copter_parm(spec.path).is_file():
            return f"no Tools/autotest/default_params/copter.parm beside {spec.path}"
        return None
    px4 = spec.path / "build/px4_sitl_default/bin/px4"
    if not (px4.is_file() and os.access(px4, os.X_OK)):
        return f"DELTA_PX4_DIR={spec.path} has no build/px4_sitl_default/bin/px4"
    return None


def _copter_parm(binary: Path) -> Path:
    # <tree>/build/sitl/bin/arducopter → <tree>/Tools/autotest/default_params/copter.parm
    return binary.resolve().parents[3] / "Tools/autotest/default_params/copter.parm"


# What the harness sets on top of the defaults: truth logged from boot (SIM2 400 Hz, SIM),
# light turbulence (the mean wind is changed from outside, see flight.WindSchedule).
ARDUPILOT_PARAMS = """LOG_BITMASK 831
LOG_DISARMED 1
SIM_WIND_TURB 0.5
"""


class SitlProcess:
    """A running SITL: ``gcs_url``/``companion_url`` (pymavlink), ``truth_path()`` after
    ``stop()``, ``boot_host_s`` (host monotonic time at start)."""

    def __init__(self, spec: AutopilotSpec, folder: Path) -> None:
        self.spec = spec
        self.folder = folder
        self.proc: subprocess.Popen[bytes] | None = None
        self.boot_host_s = 0.0
        if spec.name == "ardupilot-sitl":
            self.gcs_url = "tcp:127.0.0.1:5760"
            self.companion_url = "tcp:127.0.0.1:5762"
            self.truth_url = "tcp:127.0.0.1:5763"  # SERIAL2: SIM_STATE for sitl.real.wall
        else:
            self.gcs_url = "udpin:127.0.0.1:14550"
            self.companion_url = "udpin:127.0.0.1:14540"
            self.truth_url = ""

    def start(self) -> SitlProcess:
        why = check(self.spec)
        if why:
            raise SitlError(why)
        self.folder.mkdir(parents=True, exist_ok=True)
        log = (self.folder / "autopilot.log").open("wb")
        if self.spec.name == "ardupilot-sitl":
            extra = self.folder / "delta.parm"
            extra.write_text(ARDUPILOT_PARAMS)
            argv = [
                str(self.spec.path), "--model", "+", "--speedup", "1",
                "--defaults", f"{_copter_parm(self.spec.path)},{extra}", "-I0", "-w",
            ]  # fmt: skip
            cwd = self.folder
            env = dict(os.environ)
        else:
            build = self.spec.path / "build/px4_sitl_default"
            rootfs = self.folder / "rootfs"
            rootfs.mkdir(exist_ok=True)
            for old in rootfs.glob("parameters*.bson"):
                old.unlink()
            argv = [str(build / "bin/px4"), "-d", "-w", str(rootfs), str(build / "etc")]
            cwd = rootfs
            env = dict(os.environ, PX4_SYS_AUTOSTART="10040")
        self.boot_host_s = time.monotonic()
        self.proc = subprocess.Popen(
            argv, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, start_new_session=True,
        )  # fmt: skip
        log.close()
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT if self.spec.name == "px4-sitl" else signal.SIGTERM)
                p.wait(timeout=timeout_s)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        return p.wait(timeout=5)

    def truth_path(self) -> Path | None:
        """The newest dataflash (.BIN) or ULog (.ulg) file of this run."""
        pattern = "logs/*.BIN" if self.spec.name == "ardupilot-sitl" else "rootfs/log/*/*.ulg"
        files = sorted(self.folder.glob(pattern), key=lambda p: p.stat().st_mtime)
        return files[-1] if files else None


def start(spec: AutopilotSpec, folder: Path) -> SitlProcess:
    return SitlProcess(spec, folder).start()
