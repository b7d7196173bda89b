"""`delta-companion servos scan|ping|read|write|reboot`: bench work on a real (or simulated)
bus. Raw control-table units; what is written stays written (torque too): this is not the
arm driver (``ArmServos``), which switches torque off on every exit.

Bad input (an id, a field, a value outside the field's range, a port that does not open):
one line, exit 2, checked before anything is sent. A servo that does not answer or refuses:
one line, exit 1."""

from __future__ import annotations

import argparse
import sys

from drivers.cli_args import add_group, float_in, int_in, print_result

__all__ = ["register"]


def _bus(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from .bus import DynamixelBus, PortGoneError, open_transport

    try:
        transport = open_transport(args.port, args.baud)
    except PortGoneError as e:  # a port that is not there is bad input, not a failure
        raise argparse.ArgumentTypeError(f"--port: {e}") from None
    return DynamixelBus(transport, baudrate=args.baud, timeout_s=args.timeout)


def _field(name: str):  # type: ignore[no-untyped-def]
    from .control_table import XM430

    try:
        return XM430.by_name(name.replace("-", "_").lower())
    except KeyError as e:
        raise argparse.ArgumentTypeError(e.args[0]) from None


_ID = int_in(0, 252)  # 253 is reserved, 254 is the broadcast id


def _scan(args: argparse.Namespace) -> int:
    bus = _bus(args)
    try:
        found = bus.scan(range(args.first, args.last + 1))
    finally:
        bus.close()
    print_result(
        args,
        [{"id": i, "model": m, "firmware": f} for i, (m, f) in found.items()],
        "\n".join(f"id {i}: model {m}, firmware {f}" for i, (m, f) in found.items())
        or "no servo answered",
    )
    return 0 if found else 1


def _ping(args: argparse.Namespace) -> int:
    from .bus import DynamixelError

    bus = _bus(args)
    rc = 0
    try:
        for sid in args.ids:
            try:
                m, f = bus.ping(sid)
                print_result(
                    args,
                    {"id": sid, "model": m, "firmware": f},
                    f"id {sid}: model {m}, firmware {f}",
                )
            except DynamixelError as e:
                print(f"delta-companion servos ping: {e}", file=sys.stderr)
                rc = 1
    finally:
        bus.close()
    return rc


def _warn_alarm(bus, servo_id: int) -> None:  # type: ignore[no-untyped-def]
    """On the bench a latched alarm must not hide the table (least of all Hardware Error
    Status itself): say so on stderr and carry on."""
    from .bus import DynamixelError

    try:
        bits = bus.hardware_error(servo_id)
    except DynamixelError:
        return
    if bits:
        print(
            f"servo {servo_id}: hardware alarm latched: {bits!r} "
            f"(torque stays off for the Shutdown bits; `servos reboot {servo_id}` clears it)",
            file=sys.stderr,
        )


def _read(args: argparse.Namespace) -> int:
    from .control_table import decode_value

    f = _field(args.field)
    bus = _bus(args)
    try:
        v = decode_value(f, bus.read(args.id, f.address, f.size, check_alert=False))
        _warn_alarm(bus, args.id)
    finally:
        bus.close()
    si = v * f.si_per_unit
    print_result(
        args,
        {"id": args.id, "field": f.name, "raw": v, "unit": f.unit, "si": si},
        f"{f.name} = {v} ({f.unit})",
    )
    return 0


def _write(args: argparse.Namespace) -> int:
    f = _field(args.field)
    lo, hi = f.value_range
    if not f.writable:
        raise argparse.ArgumentTypeError(f"{f.name} is read-only")
    if not lo <= args.value <= hi:
        raise argparse.ArgumentTypeError(
            f"{f.name} takes raw values in [{lo}, {hi}] ({f.unit}), got {args.value}"
        )
    bus = _bus(args)
    try:
        try:
            bus.write_field(args.id, f, args.value, check_alert=False)
        finally:
            _warn_alarm(bus, args.id)
    finally:
        bus.close()
    obj = {"id": args.id, "field": f.name, "raw": args.value}
    print_result(args, obj, f"{f.name} := {args.value}")
    return 0


def _reboot(args: argparse.Namespace) -> int:
    import time

    bus = _bus(args)
    try:
        for sid in args.ids:
            bus.reboot(sid)
        time.sleep(0.5)  # the servo boots for a few hundred ms before it answers again
        for sid in args.ids:
            m, _ = bus.ping(sid)
            print_result(args, {"id": sid, "model": m, "rebooted": True}, f"id {sid}: rebooted")
    finally:
        bus.close()
    return 0


def _common(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--port", default="/dev/ttyUSB0", help="serial device or pyserial URL")
    sp.add_argument(
        "--baud",
        type=int_in(9600, 4_500_000),
        default=57600,
        help="bus baud rate (factory 57600)",
    )
    sp.add_argument(
        "--timeout",
        type=float_in(0.0, 10.0, lo_open=True),
        default=0.05,
        help="reply slack in s (default 0.05)",
    )
    sp.add_argument("--json", action="store_true", help="JSON output")


def _main(args: argparse.Namespace) -> int:
    from .bus import DynamixelError

    if args.servos_command == "scan" and args.first > args.last:
        raise argparse.ArgumentTypeError(f"--first {args.first} is above --last {args.last}")
    try:
        return int(args.servos_handler(args))
    except (DynamixelError, ValueError) as e:  # the bus or a servo failed
        print(f"delta-companion servos {args.servos_command}: {e}", file=sys.stderr)
        return 1


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sub = add_group(subparsers, "servos", "Dynamixel bus: scan, ping, read, write, reboot")

    s = sub.add_parser("scan", help="ping ids FIRST..LAST")
    _common(s)
    s.add_argument("--first", type=_ID, default=0)
    s.add_argument("--last", type=_ID, default=252)
    s.set_defaults(handler=_main, servos_handler=_scan)

    s = sub.add_parser("ping", help="ping ids")
    _common(s)
    s.add_argument("ids", type=_ID, nargs="+")
    s.set_defaults(handler=_main, servos_handler=_ping)

    s = sub.add_parser("read", help="read a control-table field (e.g. present_position)")
    _common(s)
    s.add_argument("id", type=_ID)
    s.add_argument("field")
    s.set_defaults(handler=_main, servos_handler=_read)

    s = sub.add_parser("write", help="write a control-table field (raw units)")
    _common(s)
    s.add_argument("id", type=_ID)
    s.add_argument("field")
    s.add_argument("value", type=int)
    s.set_defaults(handler=_main, servos_handler=_write)

    s = sub.add_parser("reboot", help="REBOOT ids (clears a latched hardware alarm)")
    _common(s)
    s.add_argument("ids", type=_ID, nargs="+")
    s.set_defaults(handler=_main, servos_handler=_reboot)
