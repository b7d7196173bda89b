"""`delta-companion gcs`: drive the arm from a laptop (MAVSDK 4.x ``mavlink_direct``).

    delta-companion gcs [--url udpin:0.0.0.0:14550] [--target-system 1] [--target-component 25]
        mode disabled|stowed|hold-body|hold-world|track
        goal X Y Z [--frame world|base]        (metres; world = NED, z down)
        hold                                   (hold the current end effector in the world)
        traj start [--kind sinusoid|circle] [--duration S] [--scale K] | traj stop
        clear-fault | reboot-servos
        long CMD [P1 … P7]                     (any COMMAND_LONG, like MAVProxy's long)
        status [--follow] [--json]

Each command waits for the arm's COMMAND_ACK and exits 0 on MAV_RESULT_ACCEPTED, 1 on any
other result (printed with the arm's STATUSTEXT reason when one arrives), 3 when the arm is
not found or does not answer. URLs are pymavlink's (``udpin:H:P``, ``udpout:H:P``,
``tcp:H:P``, ``/dev/ttyUSB0,57600``) and converted for MAVSDK.

MAVSDK writes a cache under ``$HOME/.cache/mavsdk`` and logs in colour to stdout: here the
process's HOME (and XDG_CACHE_HOME) point at a temporary directory removed on exit, and its
log is silenced (``--verbose`` passes warnings and errors to stderr).

MAVSDK's Python wrapper has no MAVLink 2 signing: with ``--signing-key`` (64 hex digits or a
key file) the same commands go through pymavlink instead, signed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from typing import Any

from drivers.cli_args import print_result

__all__ = [
    "register",
    "MODE_NAMES",
    "build_command",
    "check_url",
    "GcsError",
    "StatusTextJoiner",
    "URL_FORMS",
]

MODE_NAMES = {
    "disabled": 0,
    "stowed": 1,
    "hold-body": 2,
    "hold-world": 3,
    "track": 4,
}
_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


_PREFIX = "ARM: "  # companion.mavlink.component.STATUSTEXT_PREFIX (no import: keep --help fast)
# the signed path's own ids, those of a MAVSDK ground station: system 245,
# MAV_COMP_ID_MISSIONPLANNER (acks addressed to it, or to everyone, are ours)
_GCS_SYSTEM_ID = 245
_GCS_COMPONENT_ID = 190


class GcsError(RuntimeError):
    """The arm was not found or did not answer."""


class StatusTextJoiner:
    """Joins MAVLink 2 STATUSTEXT chunks (``id`` ≠ 0, ``chunk_seq`` 0, 1, …; a chunk shorter
    than 50 characters is the last) into whole texts. ``feed(fields)`` takes one message's
    fields (``text``, ``id``, ``chunk_seq``) and returns a completed text or None."""

    def __init__(self) -> None:
        self._parts: dict[int, dict[int, str]] = {}

    def feed(self, d: dict[str, Any]) -> str | None:
        text = str(d.get("text", "")).split("\x00", 1)[0]
        tid = int(d.get("id", 0) or 0)
        if tid == 0:
            return text
        parts = self._parts.setdefault(tid, {})
        parts[int(d.get("chunk_seq", 0) or 0)] = text
        if len(text) >= 50:
            return None
        self._parts.pop(tid)
        return "".join(parts[k] for k in sorted(parts))

    def flush(self) -> list[str]:
        """Whatever is incomplete (a lost last chunk), joined as far as it got."""
        out = ["".join(p[k] for k in sorted(p)) for p in self._parts.values()]
        self._parts.clear()
        return out


def build_command(args: argparse.Namespace) -> tuple[int, list[float]]:
    """(command number, param1..7) for a parsed gcs sub-command. Pure."""
    from companion.control.arm_api import (
        ArmCommand,
        GoalFrame,
        MaintenanceAction,
        TrajectoryKind,
    )

    c = args.gcs_command
    if c == "mode":
        return ArmCommand.SET_MODE, [float(MODE_NAMES[args.name]), 0, 0, 0, 0, 0, 0]
    if c == "goal":
        frame = GoalFrame.BASE if args.frame == "base" else GoalFrame.WORLD_NED
        return ArmCommand.SET_GOAL, [float(frame), 0, 0, 0, args.x, args.y, args.z]
    if c == "hold":
        return ArmCommand.HOLD_CURRENT, [0.0] * 7
    if c == "traj":
        if args.action == "stop":
            return ArmCommand.TRAJECTORY, [0.0] * 7
        kind = TrajectoryKind[args.kind.upper()]
        return ArmCommand.TRAJECTORY, [1.0, float(kind), args.duration, args.scale, 0, 0, 0]
    if c == "touch":
        if args.stop:
            return ArmCommand.TOUCH, [0.0] * 7
        frame = GoalFrame.BASE if args.frame == "base" else GoalFrame.WORLD_NED
        x, y, z = args.direction
        return ArmCommand.TOUCH, [1.0, float(frame), args.force, args.seconds, x, y, z]
    if c == "clear-fault":
        return ArmCommand.MAINTENANCE, [float(MaintenanceAction.CLEAR_FAULT)] + [0.0] * 6
    if c == "long":
        return args.command, (list(args.params) + [0.0] * 7)[:7]
    if c == "reboot-servos":
        return ArmCommand.MAINTENANCE, [float(MaintenanceAction.REBOOT_SERVOS)] + [0.0] * 6
    raise ValueError(f"not a command: {c}")


URL_FORMS = (
    "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, a serial device "
    "/dev/ttyUSB0[,BAUD], or MAVSDK's udpin://HOST:PORT, udpout://, tcpout://, serial://"
)
_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin", "tcpout", "serial")


def check_url(url: str) -> str:
    """``url`` when it is one of ``URL_FORMS`` (a port in [1, 65535]); else ArgumentTypeError
    naming the forms allowed. Nothing is opened."""
    bad = argparse.ArgumentTypeError(f"--url {url!r} is not a MAVLink URL: use {URL_FORMS}")
    if url.startswith(("/", "COM")):  # a serial device, optionally ,BAUD
        _dev, sep, baud = url.partition(",")
        if sep and not (baud.isdigit() and 1200 <= int(baud) <= 12_000_000):
            raise bad
        return url
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in _SCHEMES:
        raise bad
    if scheme == "serial":
        if not rest.removeprefix("//").startswith("/"):
            raise bad
        return url
    host, sep, port = rest.removeprefix("//").rpartition(":")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise bad
    return url


def _mavsdk_url(url: str) -> str:
    if "://" in url:
        return url
    if url.startswith(("udpin:", "udpout:")):
        kind, rest = url.split(":", 1)
        return f"{kind}://{rest}"
    if url.startswith("tcpin:"):
        return "tcpin://" + url[6:]
    if url.startswith("tcp:"):
        return "tcpout://" + url[4:]
    dev, _, baud = url.partition(",")
    return f"serial://{dev}:{baud or 57600}"


class _MavsdkBackend:
    def __init__(self, url: str, target_system: int, target_component: int, verbose: bool):
        # MAVSDK caches component metadata under $HOME/.cache/mavsdk (it ignores
        # XDG_CACHE_HOME): point both at a temporary directory for this process.
        self._tmp = tempfile.TemporaryDirectory(prefix="delta-gcs-")
        os.environ["HOME"] = os.environ["XDG_CACHE_HOME"] = self._tmp.name
        from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe

        def on_log(level: Any, msg: str, _file: Any, _line: int) -> bool:
            if verbose and int(level) >= 2:
                print(f"mavsdk: {msg}", file=sys.stderr)
            return True  # suppress MAVSDK's own coloured output

        log_subscribe(on_log)
        self.ts, self.tc = target_system, target_component
        self.sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        res = self.sdk.add_any_connection(_mavsdk_url(url))
        if int(res) != 0 and getattr(res, "name", "SUCCESS") != "SUCCESS":
            from mavsdk import ConnectionResult

            try:  # the wrapper hands back a bare number: name it (BIND_ERROR, …)
                why = ConnectionResult(int(res)).name
            except ValueError:
                why = str(res)
            self.close()
            raise argparse.ArgumentTypeError(f"--url {url}: MAVSDK cannot open it ({why})")
        self.direct: Any = None
        self._subs: list[Any] = []

    def connect(self, timeout_s: float) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for s in self.sdk.get_systems():
                if s.get_system_id() == self.ts and self.tc in s.component_ids():
                    self.direct = MavlinkDirect(s)
                    return
            time.sleep(0.05)
        raise GcsError(f"no component {self.ts}/{self.tc} heard within {timeout_s:g} s")

    def subscribe(self, name: str, cb: Callable[[str, dict[str, Any]], None]) -> None:
        def on_msg(m: Any, _ud: Any) -> None:
            if m.system_id == self.ts and m.component_id == self.tc:
                cb(m.message_name, json.loads(m.fields_json))

        self._subs.append(self.direct.subscribe_message(name, on_msg))

    def command(self, cmd: int, params: list[float], timeout_s: float) -> int | None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

        fields: dict[str, Any] = {
            "target_system": self.ts,
            "target_component": self.tc,
            "command": int(cmd),
            "confirmation": 0,
        }
        fields.update({f"param{i + 1}": float(v) for i, v in enumerate(params)})
        msg = MavlinkMessage("COMMAND_LONG", 0, 0, self.ts, self.tc, json.dumps(fields))
        try:
            ack = self.direct.send_command(msg)
        except MavlinkDirectError:
            return None
        return int(json.loads(ack.fields_json)["result"])

    def close(self) -> None:
        self.sdk.destroy()
        self._tmp.cleanup()


class _PymavlinkBackend:
    """Signed path: pymavlink with the key (MAVSDK's wrapper cannot sign)."""

    def __init__(
        self, url: str, target_system: int, target_component: int, key: str, verbose: bool = False
    ):
        import logging

        from drivers.mavlink.link import open_connection

        if not verbose:  # one "rejected …" warning per frame signed with another key: no
            logging.getLogger("drivers.mavlink").setLevel(logging.ERROR)

        self.conn = open_connection(
            url, source_system=_GCS_SYSTEM_ID, source_component=_GCS_COMPONENT_ID, signing_key=key
        )
        self.ts, self.tc = target_system, target_component
        self._cbs: dict[str, list[Callable[[str, dict[str, Any]], None]]] = {}
        self._acks: dict[int, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx, daemon=True)
        self._heard = threading.Event()
        self._thread.start()

    def _rx(self) -> None:
        from drivers.mavlink import ids

        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:  # 1 Hz, as a GCS: udpout peers answer whom they hear
                next_hb = now + 1.0
                self.conn.mav.heartbeat_send(ids.MAV_TYPE_GCS, ids.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_srcSystem() != self.ts or m.get_srcComponent() != self.tc:
                continue
            self._heard.set()
            t = m.get_type()
            if t == "COMMAND_ACK" and m.target_system in (0, _GCS_SYSTEM_ID):
                with self._lock:
                    self._acks[m.command] = m.result
            d = m.to_dict()
            for name in (t, ""):
                for cb in self._cbs.get(name, []):
                    cb(t, d)

    def connect(self, timeout_s: float) -> None:
        if not self._heard.wait(timeout_s):
            bad = self.conn.mav.signing.badsig_count
            hint = (
                f" ({bad} messages signed with another key were dropped: check --signing-key)"
                if bad
                else ""
            )
            raise GcsError(f"no component {self.ts}/{self.tc} heard within {timeout_s:g} s{hint}")

    def subscribe(self, name: str, cb: Callable[[str, dict[str, Any]], None]) -> None:
        self._cbs.setdefault(name, []).append(cb)

    def command(self, cmd: int, params: list[float], timeout_s: float) -> int | None:
        with self._lock:
            self._acks.pop(cmd, None)
        for attempt in range(3):  # MAVLink command protocol: resend, confirmation + 1
            self.conn.mav.command_long_send(self.ts, self.tc, int(cmd), attempt, *params)
            deadline = time.monotonic() + timeout_s / 3
            while time.monotonic() < deadline:
                with self._lock:
                    if cmd in self._acks:
                        return self._acks.pop(cmd)
                time.sleep(0.005)
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.conn.close()


def _open(args: argparse.Namespace) -> Any:
    if args.signing_key:
        b: Any = _PymavlinkBackend(
            args.url, args.target_system, args.target_component, args.signing_key, args.verbose
        )
    else:
        b = _MavsdkBackend(args.url, args.target_system, args.target_component, args.verbose)
    try:
        b.connect(args.timeout)
    except Exception:
        b.close()
        raise
    return b


def _run_command(args: argparse.Namespace) -> int:
    cmd, params = build_command(args)
    if not all(math.isfinite(v) for v in params):
        raise argparse.ArgumentTypeError("values must be finite numbers")
    try:
        b = _open(args)
    except GcsError as e:
        print(f"{args._prog}: {e}", file=sys.stderr)
        return 3
    texts: list[str] = []
    joiner = StatusTextJoiner()

    def on_text(_n: str, d: dict[str, Any]) -> None:
        t = joiner.feed(d)
        if t is not None:
            texts.append(t)

    try:
        b.subscribe("STATUSTEXT", on_text)
        result = b.command(cmd, params, args.timeout)
        if result is None:
            hint = (
                ""
                if args.signing_key
                else " (an arm that signs drops unsigned commands: --signing-key)"
            )
            print(f"{args._prog}: no COMMAND_ACK within {args.timeout:g} s{hint}", file=sys.stderr)
            return 3
        if result != 0:
            time.sleep(0.2)  # the reason follows the ACK as STATUSTEXT
        name = _RESULT_NAMES.get(result, str(result))
        texts.extend(joiner.flush())
        reason = "; ".join(
            t.removeprefix(_PREFIX) for t in texts if not t.startswith(_PREFIX + "mode ")
        )
        obj = {"command": int(cmd), "result": name, "reason": reason}
        print_result(args, obj, name + (f": {reason}" if reason and result != 0 else ""))
        return 0 if result == 0 else 1
    finally:
        b.close()


def _run_status(args: argparse.Namespace) -> int:
    from companion.control.arm_api import ArmFault, ArmMode

    try:
        b = _open(args)
    except GcsError as e:
        print(f"{args._prog}: {e}", file=sys.stderr)
        return 3
    state: dict[str, Any] = {}
    lock = threading.Lock()
    joiner = StatusTextJoiner()

    def on(name: str, d: dict[str, Any]) -> None:
        with lock:
            if name == "HEARTBEAT":
                cm = int(d.get("custom_mode", 0))
                try:
                    state["mode"] = ArmMode(cm & 0xFF).name
                except ValueError:
                    state["mode"] = str(cm & 0xFF)
                state["faults"] = [f.name for f in ArmFault if f and (cm >> 8) & f]
                state["system_status"] = d.get("system_status")
            elif name == "DEBUG_VECT":
                state[str(d.get("name", "?")).lower()] = [d.get("x"), d.get("y"), d.get("z")]
            elif name == "ACTUATOR_OUTPUT_STATUS":
                state["joint_angles_rad"] = list(d.get("actuator", [0, 0, 0]))[:3]
            elif name == "STATUSTEXT":
                t = joiner.feed(d)
                if t is not None:
                    state["last_text"] = t

    for n in ("HEARTBEAT", "DEBUG_VECT", "ACTUATOR_OUTPUT_STATUS", "STATUSTEXT"):
        b.subscribe(n, on)
    try:
        deadline = time.monotonic() + args.timeout
        while True:
            time.sleep(0.25 if args.follow else 0.05)
            with lock:
                snap = dict(state)
            complete = "mode" in snap and "joint_angles_rad" in snap
            if complete or time.monotonic() > deadline:
                if not complete and not args.follow:
                    print(
                        f"{args._prog}: incomplete state (no heartbeat/state heard)",
                        file=sys.stderr,
                    )
                    return 3
                if args.json:
                    print(json.dumps(snap), flush=True)
                else:
                    print(_fmt_state(snap), flush=True)
                if not args.follow:
                    return 0
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # `status --follow | head`: the reader has gone
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - no second error at exit
        return 0
    finally:
        b.close()


def _fmt_state(s: dict[str, Any]) -> str:
    def v(key: str) -> str:
        x = s.get(key)
        return "-" if x is None else "(" + ", ".join(f"{c:+.3f}" for c in x) + ")"

    faults = ",".join(s.get("faults", [])) or "none"
    return (
        f"mode {s.get('mode', '?')}  faults {faults}  θ {v('joint_angles_rad')} rad  "
        f"ee_base {v('ee_base')}  ee_ned {v('ee_ned')}  goal_ned {v('goal_ned')}  "
        f"err {v('err_m')}"
    )


def _handler(args: argparse.Namespace) -> int:
    if args.gcs_command is None:
        args.gcs_parser.print_help(sys.stderr)
        return 2
    check_url(args.url)
    if not 1 <= args.target_system <= 255 or not 1 <= args.target_component <= 255:
        raise argparse.ArgumentTypeError("--target-system and --target-component: 1 to 255")
    if not 0.0 < args.timeout <= 600.0:
        raise argparse.ArgumentTypeError(f"--timeout must be in (0, 600] s, got {args.timeout}")
    if args.signing_key:
        from drivers.mavlink.connection import load_signing_key

        try:
            load_signing_key(args.signing_key)
        except (ValueError, OSError) as exc:
            why = str(exc).removeprefix("signing key: ")  # the key itself is never echoed
            why = "must be " + why if why.startswith("64 hex") else why
            raise argparse.ArgumentTypeError(f"--signing-key: {why}") from None
    os.environ.setdefault("MAVLINK20", "1")
    if args.gcs_command == "status":
        return _run_status(args)
    return _run_command(args)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "gcs",
        help="ground station: command the arm over MAVLink (MAVSDK)",
        description="Drive the arm from a laptop: each ACTION sends one MAVLink command to the "
        "arm's component and waits for its COMMAND_ACK (MAVSDK; pymavlink when signing).",
        epilog="Exit status: 0 accepted, 1 the arm refused (its reason is printed), 2 bad "
        "input, 3 the arm was not found or did not answer. --url forms: " + URL_FORMS + ".",
    )
    p.add_argument(
        "--url",
        default="udpin:0.0.0.0:14550",
        help="where the arm's MAVLink is: udpin:HOST:PORT (listen), udpout:HOST:PORT, "
        "tcp:HOST:PORT or a serial device (default udpin:0.0.0.0:14550)",
    )
    p.add_argument("--target-system", type=int, default=1)
    p.add_argument("--target-component", type=int, default=25, help="arm component id")
    p.add_argument("--timeout", type=float, default=5.0, help="discovery / ACK timeout (s)")
    p.add_argument(
        "--signing-key", default=None, help="sign: 64 hex digits, passphrase:TEXT or a key file"
    )
    p.add_argument("--json", action="store_true")
    p.add_argument("--verbose", action="store_true", help="show MAVSDK warnings")
    sub = p.add_subparsers(dest="gcs_command", metavar="ACTION")
    m = sub.add_parser("mode", help="set the arm's mode")
    m.add_argument("name", choices=sorted(MODE_NAMES))
    g = sub.add_parser("goal", help="set the end-effector goal (m)")
    g.add_argument("x", type=float)
    g.add_argument("y", type=float)
    g.add_argument("z", type=float)
    g.add_argument("--frame", choices=("world", "base"), default="world")
    sub.add_parser("hold", help="hold the current end effector in the world")
    t = sub.add_parser("traj", help="start/stop a trajectory")
    t.add_argument("action", choices=("start", "stop"))
    t.add_argument("--kind", choices=("sinusoid", "circle"), default="sinusoid")
    t.add_argument("--duration", type=float, default=0.0, help="s, 0 = until stopped")
    t.add_argument("--scale", type=float, default=1.0, help="amplitude scale (0, 2]")
    tc = sub.add_parser(
        "touch", help="press the plate along a direction at a set force, then retract"
    )
    tc.add_argument("--direction", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    default=(1.0, 0.0, 0.0), help="into the surface (any length)")  # fmt: skip
    tc.add_argument("--frame", choices=("world", "base"), default="world")
    tc.add_argument("--force", type=float, default=2.0, help="set force (N)")
    tc.add_argument("--seconds", type=float, default=5.0, help="time pressing (s)")
    tc.add_argument("--stop", action="store_true", help="let go now")
    sub.add_parser("clear-fault", help="clear a fault")
    sub.add_parser("reboot-servos", help="reboot the servos")
    lg = sub.add_parser("long", help="any COMMAND_LONG: number and up to 7 params")
    lg.add_argument("command", type=int)
    lg.add_argument("params", type=float, nargs="*")
    s = sub.add_parser("status", help="show the arm's state")
    s.add_argument("--follow", action="store_true", help="keep printing (Ctrl-C to stop)")
    p.set_defaults(handler=_handler, gcs_parser=p)
