"""`delta-companion sitl world` and `sitl autopilot`: the simulated world / flight controller.

Both print ONE JSON line on stdout when ready, e.g.
    {"gcs": "udpout:127.0.0.1:14550", "companion": "udpout:127.0.0.1:14540", ...}
(the strings a client passes to pymavlink's ``mavlink_connection``; MAVSDK takes
``udpout://127.0.0.1:PORT``), run in real time until --duration, SIGINT or SIGTERM, and print
one JSON status line (pace error, counters) on stderr at exit.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from companion.cli import float_in, int_in

__all__ = ["register"]

_PORT = int_in(0, 65535)


def _host_port(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (HOST empty: 127.0.0.1), PORT in [1, 65535]; resolved when the link opens."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"must be HOST:PORT with PORT in [1, 65535], got {text!r}")
    return host or "127.0.0.1", int(port)


def _servo_ids(text: str) -> str:
    """Three distinct Dynamixel ids in [0, 252], comma-separated (the text is kept)."""
    try:
        ids = [int(v) for v in text.split(",")]
    except ValueError:
        ids = []
    if len(ids) != 3 or len(set(ids)) != 3 or not all(0 <= i <= 252 for i in ids):
        raise argparse.ArgumentTypeError(
            f"must be three distinct servo ids in [0, 252] like 1,2,3, got {text!r}"
        )
    return text


def _new_file(text: str) -> str:
    """A file to write, in a folder that exists (no folders are made)."""
    from pathlib import Path

    path = Path(text)
    if path.is_dir() or not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"{text}: must be a file in an existing folder")
    return text


def _surface(text: str) -> Any:
    """A ``--surface`` SPEC (``sitl.contact.parse_surface``)."""
    from sitl.contact import SurfaceError, parse_surface

    try:
        return parse_surface(text)
    except SurfaceError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _mount(text: str) -> Any:
    from sitl.world import MountError, parse_mount

    try:
        return parse_mount(text)
    except MountError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--mount ")) from None


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--flavor", choices=("ardupilot", "px4"), default="ardupilot")
    p.add_argument(
        "--wind",
        choices=("calm", "light", "moderate", "gusty", "strong"),
        default="moderate",
        help="wind preset (see sitl/vehicle/wind.py); changeable in flight via SIM_WIND_* params",
    )
    p.add_argument(
        "--seed", type=int_in(0, 2**32 - 1), default=0, help="seed of wind and estimator noise"
    )
    p.add_argument(
        "--duration",
        type=float_in(0.0, math.inf, lo_open=True),
        default=None,
        metavar="S",
        help="exit after S s",
    )
    p.add_argument("--gcs-port", type=_PORT, default=0, help="UDP port of the GCS link (0: free)")
    p.add_argument(
        "--companion-port", type=_PORT, default=0, help="UDP port of the companion link (0: free)"
    )
    p.add_argument(
        "--airborne",
        type=float_in(0.3, 100.0),
        default=None,
        metavar="ALT_M",
        help="start armed and hovering at ALT_M above home (default: on the ground, disarmed)",
    )
    p.add_argument(
        "--mocap-hz",
        type=float_in(0.0, 250.0),
        default=0.0,
        help="send mocap ODOMETRY (compid 197) at this rate (param SIM_MOC_HZ)",
    )
    p.add_argument(
        "--mocap-msg",
        choices=("odometry", "att_pos_mocap", "both"),
        default="odometry",
        help="which mocap message to send: ODOMETRY (estimator_type MOCAP), ATT_POS_MOCAP, "
        "or both (param SIM_MOC_MSG 0/1/2)",
    )
    p.add_argument("--sysid", type=int_in(1, 254), default=1, help="MAVLink system id (1)")
    p.add_argument(
        "--clock-ppm",
        type=float_in(-10_000.0, 10_000.0),
        default=0.0,
        metavar="PPM",
        help="the FC's clock runs this many ppm fast (negative: slow) against the host's, as a "
        "real crystal (tens of ppm) or ArduPilot SITL (~-130 ppm)",
    )
    p.add_argument(
        "--lockstep",
        type=float_in(0.5, 1.0),
        default=1.0,
        metavar="FRACTION",
        help="the FC's clock runs at FRACTION x the host's (PX4 SITL lockstep: ~0.99); "
        "multiplies with --clock-ppm",
    )
    p.add_argument(
        "--gcs-out",
        type=_host_port,
        default=None,
        metavar="HOST:PORT",
        help="also send the GCS link to HOST:PORT from the start (PX4 style: a QGroundControl "
        "listening on 14550 connects by itself); the printed gcs URL becomes udpin:HOST:PORT",
    )
    p.add_argument(
        "--companion-out",
        type=_host_port,
        default=None,
        metavar="HOST:PORT",
        help="the same for the companion link (client uses udpin:HOST:PORT)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    w = subparsers.add_parser(
        "world",
        help="vehicle + autopilot + servo chain + IMU in one process, with a truth log",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_common(w)
    w.add_argument(
        "--truth-log", type=_new_file, default=None, metavar="PATH", help="CSV truth log path"
    )
    w.add_argument(
        "--truth-rate",
        type=float_in(1.0, 500.0),
        default=250.0,
        help="truth log rows per second (≤ 500)",
    )
    w.add_argument(
        "--mount",
        type=_mount,
        default=None,
        metavar="x,y,z[,qw,qx,qy,qz]",
        help="base origin in FRD (m) and q_frd_from_base; default 0,0,0.12,0,1,0,0",
    )
    w.add_argument(
        "--servo-ids", type=_servo_ids, default="1,2,3", help="ids of the simulated servos"
    )
    w.add_argument("--servo-baud", type=int_in(9600, 4_500_000), default=1_000_000)
    w.add_argument(
        "--servo-draw",
        type=int_in(0, 2**31 - 1),
        default=None,
        metavar="SEED",
        help="draw each servo's motor and friction figures from SEED, as `sitl servos --draw` "
        "(default: the datasheet's)",
    )
    w.add_argument("--no-servos", action="store_true", help="no simulated servo chain")
    w.add_argument("--no-imu", action="store_true", help="no simulated IMU")
    w.add_argument(
        "--imu-rate",
        type=float_in(0.0, 2000.0, lo_open=True),
        default=200.0,
        help="simulated IMU output rate (Hz)",
    )
    w.add_argument(
        "--surface",
        type=_surface,
        action="append",
        default=[],
        metavar="SPEC",
        help="a surface the plate can touch (repeatable): 'wall' or 'floor', then optional "
        "'point=N,E,D normal=x,y,z k=N/m c=N*s/m mu=friction radius=m' (NED)",
    )
    w.set_defaults(handler=_world)
    a = subparsers.add_parser(
        "autopilot",
        help="the simulated flight controller alone (MAVLink on UDP)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_common(a)
    a.set_defaults(handler=_autopilot)


def _make_fc(args: argparse.Namespace) -> tuple[Any, Any, list[Any]]:
    """Vehicle, flight controller and its two UDP links; the options were checked by their
    ``type=`` when parsed, so the only failure left is a port that cannot be bound or a host
    that does not resolve (one line, exit 2; nothing left open)."""
    import socket
    import time

    from sitl.autopilot.fc import MOCAP_MESSAGES, AutopilotError, FlightController, open_udp_link
    from sitl.autopilot.flavors import FLAVORS
    from sitl.vehicle import WIND_PRESETS, SimConfig, VehicleSim

    flavor = FLAVORS[args.flavor]
    peers = {}
    for name, out in (("gcs", args.gcs_out), ("companion", args.companion_out)):
        if out is not None:
            try:
                peers[name] = (socket.gethostbyname(out[0]), out[1])
            except OSError as exc:
                raise argparse.ArgumentTypeError(
                    f"--{name}-out {out[0]}:{out[1]}: cannot resolve {out[0]!r} ({exc})"
                ) from None
    sim = VehicleSim(SimConfig(seed=args.seed, wind=WIND_PRESETS[args.wind]))
    if args.airborne is not None:
        sim.start_airborne(args.airborne)
    links: list[Any] = []
    try:
        for name, port in (("gcs", args.gcs_port), ("companion", args.companion_port)):
            streams = flavor.gcs_streams_hz if name == "gcs" else flavor.companion_streams_hz
            links.append(open_udp_link(name, port, default_streams_hz=streams))
    except AutopilotError as exc:
        for link in links:
            link.sock.close()
        raise argparse.ArgumentTypeError(str(exc)) from None
    gcs, comp = links
    fc = FlightController(
        sim, [gcs, comp], flavor, clock=time.monotonic, boot_t_s=time.monotonic(),
        sysid=args.sysid, mocap_hz=args.mocap_hz, mocap_msg=MOCAP_MESSAGES[args.mocap_msg],
        clock_rate=(1.0 + args.clock_ppm * 1e-6) * args.lockstep,
    )  # fmt: skip
    if args.airborne is not None:
        fc.mode = flavor.after_takeoff_mode  # in the air as after a take-off (GUIDED, AUTO.LOITER)
    for link in (gcs, comp):
        if link.name in peers:
            addr = peers[link.name]
            link.peers.append(addr)
            link.fixed_url = f"udpin:{addr[0]}:{addr[1]}"
    return sim, fc, [gcs, comp]


def _finish(stats: Any, fc: Any, extra: dict[str, Any]) -> None:
    status = {"status": "exit", **stats.summary(), **extra}
    status["mavlink_bad_frames"] = fc.bad_frames
    status["mavlink_unknown_dropped"] = fc.unknown_dropped
    status["mavlink_bad_datagrams"] = fc.bad_datagrams
    status["mavlink_handler_errors"] = fc.handler_errors
    status["mavlink_drain_budget_hits"] = fc.drain_budget_hits
    rtts = fc.timesync_rtts_s
    status["timesync_answers"] = len(rtts)
    status["timesync_rtt_median_ms"] = 1e3 * sorted(rtts)[len(rtts) // 2] if rtts else None
    print(json.dumps(status), file=sys.stderr, flush=True)


def _autopilot(args: argparse.Namespace) -> int:
    from sitl.world import World, run_realtime

    sim, fc, links = _make_fc(args)
    world = World(sim, fc, has_arm=False)
    print(json.dumps({"gcs": links[0].url, "companion": links[1].url, "flavor": args.flavor,
                      "boot_monotonic_s": fc.boot_t_s,
                      "clock_rate": fc.clock_rate}), flush=True)  # fmt: skip
    try:
        stats = run_realtime(world, links, duration_s=args.duration)
    finally:
        for link in links:
            link.sock.close()
    _finish(stats, fc, {})
    return 0


def _world(args: argparse.Namespace) -> int:
    from companion.offline.truth import TruthLogger
    from sitl.arm_contact import CONTACT_TRUTH_COLUMNS
    from sitl.world import Mount, World, run_realtime

    mount = args.mount or Mount()
    surfaces = tuple(args.surface)
    sim, fc, links = _make_fc(args)  # the links first: a port taken leaves no truth file
    truth = None
    if args.truth_log:
        try:
            truth = TruthLogger.open(
                args.truth_log, extra_columns=CONTACT_TRUTH_COLUMNS if surfaces else ()
            )
        except OSError as exc:
            for link in links:
                link.sock.close()
            raise argparse.ArgumentTypeError(
                f"--truth-log {args.truth_log}: {exc.strerror}"
            ) from None
    world = World(
        sim, fc, mount=mount, truth=truth, surfaces=surfaces,
        truth_every=max(1, round(1.0 / (args.truth_rate * sim.dt_s))),
    )  # fmt: skip

    def on_param(name: str, value: float) -> None:  # a fault's instant, for the scoring
        ev = world.apply_fault_param(name, value)
        if ev is not None:
            print(json.dumps(ev), file=sys.stderr, flush=True)

    fc.on_param = on_param
    closers: list[Any] = []
    servo_port = None
    imu_port = None
    notes: list[str] = []
    if not args.no_servos:
        from sitl.world import make_servo_chain

        chain, servo_port, note = make_servo_chain(
            world, args.servo_ids, args.servo_baud, serve_in_thread=False, draw=args.servo_draw
        )
        if chain is not None:
            world.servos = chain
            closers.append(chain)
        if note:
            notes.append(note)
    if not args.no_imu:
        from sitl.world import make_imu

        imu, imu_port, note = make_imu(world, rate_hz=args.imu_rate, seed=args.seed)
        if imu is not None:
            world.imu = imu
            closers.append(imu)
        if note:
            notes.append(note)
    ready = {
        "gcs": links[0].url,
        "companion": links[1].url,
        "servo_port": servo_port,
        "imu_port": imu_port,
        "truth_log": args.truth_log,
        "flavor": args.flavor,
        "boot_monotonic_s": fc.boot_t_s,
        "clock_rate": fc.clock_rate,
        "servo_draw": args.servo_draw,
    }
    if notes:
        ready["notes"] = notes
    print(json.dumps(ready), flush=True)
    try:
        stats = run_realtime(world, links, duration_s=args.duration)
    finally:
        for link in links:
            link.sock.close()
        if truth is not None:
            truth.close()
        for c in closers:
            close = getattr(c, "close", None)
            if close is not None:
                try:
                    close()
                except Exception:  # noqa: BLE001 - best effort at exit
                    pass
    _finish(stats, fc, {"truth_rows": truth.rows if truth else 0})
    return 0
