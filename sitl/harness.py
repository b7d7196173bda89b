"""The world + companion harness that the demo, the benches and ``sitl.real`` share.

- the processes: :func:`session` starts ``delta-companion sitl world``, reads the endpoints
  it prints, and (given a config) starts ``delta-companion run --config …`` on them; both
  stopped with SIGTERM when the block ends. Every bench and the demo start their worlds
  and companions through it (:func:`start`, :func:`read_json_line`, :func:`stop`,
  :func:`world_status` are its parts);
- a minimal ground station (:class:`GcsClient`: COMMAND_LONG to the arm, wait for the ACK);
- the world's command line with the demo's settings (:func:`world_args`: airborne 5 m, servo
  bus at 4 Mbaud, the demo's mount);
- the companion's configuration, one writer for all (:func:`companion_config` builds the
  tables, :func:`write_config` writes them as TOML with tomli-w; the in-process benches hand
  the same tables to ``companion.config.parse_config``);
- the in-process service of the benches (:func:`build`, :func:`reach_work_point`,
  :func:`shut_down`): built from a config exactly as `delta-companion run` builds it.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "default_out_dir",
    "DEMO_SETTLE_S",
    "HarnessError",
    "GcsClient",
    "MOUNT_FRD_M",
    "Q_FRD_FROM_BASE",
    "WORK_POINT_BASE_M",
    "ARM_COMPID",
    "Session",
    "session",
    "start",
    "stop",
    "read_json_line",
    "world_status",
    "world_args",
    "companion_config",
    "write_config",
    "build",
    "reach_work_point",
    "shut_down",
]

# Every demo run waits this long before its hold (``demo --settle``): the world releases the
# drone into the full wind, which pushes it ~12 cm in its first seconds; the IMU-only attitude
# filter's hover aiding reads that push as 0.3–0.7° of tilt error and works it off in another
# 6–8 s (replayed: with the hold 4–10 s after that push, the tilt part of IMU-only's hold is
# 0.09–0.19 × off's)
DEMO_SETTLE_S = 15.0


def default_out_dir(
    env: Mapping[str, str] | None = None, now: float | None = None, *, kind: str = "demo"
) -> Path:
    """Where `demo` (``kind`` "demo") and ``python -m sitl.real`` ("real") write unless
    ``--out`` says: a fresh folder in the per-user state directory,
    ``$XDG_STATE_HOME/delta-companion/<kind>-<local time>-<pid>`` (XDG_STATE_HOME defaults
    to ~/.local/state), never the folder the command was started in."""
    env = os.environ if env is None else env
    state = env.get("XDG_STATE_HOME") or str(Path(env.get("HOME") or Path.home()) / ".local/state")
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(now))
    return Path(state) / "delta-companion" / f"{kind}-{stamp}-{os.getpid()}"


MOUNT_FRD_M = (0.0, 0.0, 0.12)
Q_FRD_FROM_BASE = (0.0, 1.0, 0.0, 0.0)
WORK_POINT_BASE_M = (0.0, 0.0, -0.24)
ARM_COMPID = 25


class HarnessError(RuntimeError):
    """A process of the harness did not come up (or died) as it should."""


# ------------------------------------------------------------------------------ processes


def start(
    args: list[str], log: Path, env: Mapping[str, str], cwd: str | None = None
) -> subprocess.Popen[str]:
    """``python -m companion ARGS…`` as its own process (session), stderr to ``log``."""
    return subprocess.Popen(
        [sys.executable, "-m", "companion", *args],
        stdout=subprocess.PIPE,
        stderr=log.open("w"),
        text=True,
        env=dict(env),
        cwd=cwd,
        start_new_session=True,
    )


@dataclass(slots=True)
class Session:
    """A running world (and companion): the processes and the world's ready line (its
    endpoints: ``servo_port``, ``companion``, ``gcs`` …)."""

    world: subprocess.Popen[str]
    ready: dict[str, Any]
    companion: subprocess.Popen[str] | None = None
    config_path: Path | None = None

    def companion_config(self, **settings: Any) -> dict[str, Any]:
        """:func:`companion_config` for a companion on this world: its servo chain and the
        autopilot's companion endpoint, the rest as ``settings`` say."""
        return companion_config(
            servo_port=self.ready["servo_port"], autopilot_url=self.ready["companion"], **settings
        )


@contextlib.contextmanager
def session(
    wargs: list[str],
    folder: Path,
    env: Mapping[str, str],
    *,
    config: Callable[[dict[str, Any]], Mapping[str, Any]] | None = None,
    run_args: Sequence[str] = (),
    comment: str = "",
    world_env: Mapping[str, str] | None = None,
    world_cwd: str | None = None,
) -> Iterator[Session]:
    """Start the world (``wargs``: :func:`world_args`), stderr to ``folder/world.err``, and
    read its ready line; with ``config`` (the world's ready line → the companion's config
    tables) write ``folder/companion.toml`` and start ``run --config … RUN_ARGS`` (stderr to
    ``folder/companion.err``). Both are stopped (companion first) when the block ends,
    whatever ends it. ``world_env``/``world_cwd``: the world from another tree."""
    world = start(wargs, folder / "world.err", world_env or env, cwd=world_cwd)
    s: Session | None = None
    try:
        ready = read_json_line(world, 30.0)
        s = Session(world, ready)
        if config is not None:
            if not ready.get("servo_port"):
                raise HarnessError(f"the world has no servo chain: {ready.get('notes')}")
            s.config_path = write_config(folder / "companion.toml", config(ready), comment)
            s.companion = start(
                ["run", "--config", str(s.config_path), *run_args], folder / "companion.err", env
            )
        yield s
    finally:
        stop(s.companion if s is not None else None)
        stop(world)


def stop(proc: subprocess.Popen[Any] | None, timeout_s: float = 10.0) -> int | None:
    """SIGTERM, wait up to ``timeout_s`` for a clean exit, then SIGKILL; the exit status
    (None when there was no process). The tests stop what they start with it too."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.wait(timeout=5)


def read_json_line(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    """The first stdout line that is a JSON object (a simulator's endpoints)."""
    import selectors

    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise HarnessError(f"process exited with {proc.returncode} before it was ready")
        if sel.select(timeout=0.2):
            line = proc.stdout.readline()
            if line.strip().startswith("{"):
                return json.loads(line)  # type: ignore[no-any-return]
    raise HarnessError("timed out waiting for the ready line")


def world_status(folder: Path) -> dict[str, Any] | None:
    """The world's exit line (its last JSON line in ``folder/world.err``): pace, CPU."""
    try:
        lines = (folder / "world.err").read_text().strip().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.startswith("{"):
            try:
                return json.loads(line)  # type: ignore[no-any-return]
            except json.JSONDecodeError:
                return None
    return None


def world_args(
    *,
    seed: int,
    duration_s: float,
    wind: str = "moderate",
    flavor: str | None = None,
    truth_log: Path | None = None,
    mocap_hz: float | None = None,
    mount: bool = True,
    imu: bool = True,
    surfaces: Sequence[str] = (),
    truth_rate_hz: float | None = None,
    servo_draw: int | None = None,
) -> list[str]:
    """`sitl world` with the demo's settings: airborne 5 m, servo bus at 4 Mbaud, the demo's
    mount (``mount=False``: the world's default), ``--duration`` as given; ``surfaces``: the
    ``--surface`` specs the plate can touch; ``servo_draw``: the servos' figures drawn from
    that seed (``--servo-draw``)."""
    args = ["sitl", "world"]
    if flavor is not None:
        args += ["--flavor", flavor]
    args += ["--wind", wind, "--seed", str(seed), "--airborne", "5", "--servo-baud", "4000000"]
    if truth_log is not None:
        args += ["--truth-log", str(truth_log)]
    if mocap_hz is not None:
        args += ["--mocap-hz", f"{mocap_hz:g}"]
    if not imu:
        args += ["--no-imu"]
    for spec in surfaces:
        args += ["--surface", spec]
    if truth_rate_hz is not None:
        args += ["--truth-rate", f"{truth_rate_hz:g}"]
    if servo_draw is not None:
        args += ["--servo-draw", str(servo_draw)]
    if mount:
        args += ["--mount", ",".join(str(v) for v in (*MOUNT_FRD_M, *Q_FRD_FROM_BASE))]
    return [*args, "--duration", str(duration_s)]


# ------------------------------------------------------------------------------ config


def _number(v: float) -> int | float:
    """An integral rate as TOML writes it by hand (``500``, not ``500.0``)."""
    return int(v) if float(v).is_integer() else float(v)


def companion_config(
    *,
    servo_port: str,
    autopilot_url: str,
    folder: Path,
    pose_source: str,
    servo_timeout_s: float,
    rate_hz: float = 200,
    mount: bool = True,
    extra: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The companion's config tables for a simulated (or SITL) drone: the servo chain at
    4 Mbaud on ``servo_port``, the autopilot at ``autopilot_url``, the demo's mount, start
    stowed, logs in ``folder``; ``extra`` adds or overrides keys table by table
    (``{"control": {"controller": "ours"}, "autopilot.rates_hz": {...}}``)."""
    cfg: dict[str, Any] = {}
    if mount:
        cfg["mount"] = {
            "base_position_frd_m": list(MOUNT_FRD_M),
            "q_frd_from_base": list(Q_FRD_FROM_BASE),
        }
    cfg["servos"] = {"port": servo_port, "baud": 4000000, "timeout_s": servo_timeout_s}
    cfg["autopilot"] = {"url": autopilot_url}
    cfg["pose"] = {"source": pose_source}
    cfg["control"] = {"rate_hz": _number(rate_hz), "start_mode": "stowed"}
    cfg["log"] = {"folder": str(folder)}
    for path, keys in (extra or {}).items():
        table = cfg
        for part in path.split("."):
            table = table.setdefault(part, {})
        table.update(keys)
    return cfg


def write_config(path: Path, cfg: Mapping[str, Any], comment: str = "") -> Path:
    """``cfg`` as a TOML file (tomli-w), after a ``# comment`` line if given."""
    import tomli_w

    head = "".join(f"# {line}\n" for line in comment.splitlines())
    path.write_text(head + tomli_w.dumps(dict(cfg)))
    return path


# ------------------------------------------------------------------------------ GCS side


class GcsClient:
    """A minimal ground station on pymavlink: COMMAND_LONG to the arm, wait for the ACK.

    ``cancel`` (a ``threading.Event``): once set, every wait of the client raises
    :class:`HarnessError` within 0.2 s, so a script driving the arm ends (and its processes
    are stopped) when its caller is interrupted."""

    def __init__(
        self,
        url: str,
        *,
        target_system: int = 1,
        target_component: int = ARM_COMPID,
        cancel: Any = None,
    ):
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.ts = target_system
        self.tc = target_component
        self._last_hb = 0.0
        self._cancel = cancel

    def _heartbeat(self) -> None:
        if self._cancel is not None and self._cancel.is_set():
            raise HarnessError("cancelled")
        now = time.monotonic()
        if now - self._last_hb >= 0.5:
            self._last_hb = now
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, AUTOPILOT_INVALID

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            self._heartbeat()
            rem = end - time.monotonic()
            if rem <= 0:
                return
            self.conn.recv_match(blocking=True, timeout=min(rem, 0.2))

    def wait_arm(self, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self._heartbeat()
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcComponent() == self.tc:
                return True
        return False

    def command(self, cmd: int, params: list[float], timeout_s: float = 3.0) -> int:
        """Send (and re-send every 0.5 s) until a COMMAND_ACK for cmd comes back: MAV_RESULT,
        or -1 on timeout."""
        p = (list(params) + [0.0] * 7)[:7]
        end = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_send:
                self.conn.mav.command_long_send(self.ts, self.tc, cmd, 0, *p)
                next_send = now + 0.5
            self._heartbeat()
            m = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if m is not None and m.command == cmd and m.get_srcComponent() == self.tc:
                return int(m.result)
        return -1

    def command_until_accepted(self, cmd: int, params: list[float], seconds: float) -> int:
        """:meth:`command` again every 0.3 s until ACCEPTED (0) or ``seconds`` pass (the arm
        answers TEMPORARILY_REJECTED while its pose is stale): the last MAV_RESULT, -1 if
        none came."""
        end = time.monotonic() + seconds
        r = -1
        while time.monotonic() < end:
            r = self.command(cmd, params)
            if r == 0:
                return r
            self.pump(0.3)
        return r

    def wait_text(self, needle: str | tuple[str, ...], seconds: float) -> float | None:
        """When (monotonic s) a STATUSTEXT containing ``needle`` (or one of them) arrived
        within ``seconds``, else None."""
        needles = (needle,) if isinstance(needle, str) else needle
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._heartbeat()
            m = self.conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.1)
            if m is not None and any(n in str(m.text) for n in needles):
                return time.monotonic()
        return None

    def param_set(self, name: str, value: float, timeout_s: float = 3.0) -> bool:
        """PARAM_SET to the autopilot (component 1), re-sent every 0.5 s until its
        PARAM_VALUE echoes the value; False on timeout."""
        end = time.monotonic() + timeout_s
        next_send = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_send:
                self.conn.mav.param_set_send(self.ts, 1, name.encode(), float(value), 9)
                next_send = now + 0.5
            self._heartbeat()
            m = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
            if m is not None and str(m.param_id).rstrip("\x00") == name:
                if abs(float(m.param_value) - float(value)) < 1e-3:
                    return True
        return False

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass


# ------------------------------------------------------------------------------ in-process


def build(cfg: Mapping[str, Any], folder: Path) -> Any:
    """The service from config tables, as `delta-companion run` builds it (not started)."""
    from companion.config import parse_config
    from companion.service import build_service

    return build_service(parse_config(dict(cfg)), log_dir=str(folder))


def reach_work_point(svc: Any, seconds: float) -> None:
    """Start the service, send the arm to the work point in HOLD_BODY and tick for
    ``seconds`` (the caller then holds the world point with ``svc.commands.hold_current()``)."""
    from companion.control.arm_api import ArmMode, GoalFrame

    svc.start()
    svc.commands.set_goal(GoalFrame.BASE, WORK_POINT_BASE_M)
    svc.modes.request_mode(ArmMode.HOLD_BODY)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        svc.tick(time.monotonic())
        time.sleep(svc.period_s)


def shut_down(svc: Any, seconds: float) -> None:
    """Stow (ticking for up to ``seconds`` until the shutdown completes), then close."""
    svc.request_stop()
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not svc.modes.shutdown_complete(svc.fk_base):
            svc.tick(time.monotonic())
            time.sleep(svc.period_s)
    finally:
        svc.close()
