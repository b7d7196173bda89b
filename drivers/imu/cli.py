"""`delta-companion imu info|configure|read`: check and set up an Xsens MTi on the bench.

``info``       device id, product code, firmware and the output configuration in force
               (GoToConfig, the requests, GoToMeasurement: the device is left measuring).
``configure``  the output the driver reads (``drivers.imu.mti.output_configuration``) at
               ``--rate`` Hz, stored in the device; checked against its echo.
``read``       N samples as the driver decodes them (frame "imu": x forward, y right,
               z down on the housing), to check the mounting and the rate.

A device that does not answer: one line, exit 1. Bad arguments (a port that does not open
among them): one line, exit 2, before anything is sent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from drivers.cli_args import add_group, int_in, print_result

__all__ = ["register"]

PROG = "delta-companion imu"


def _open(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    import serial

    try:
        return serial.serial_for_url(args.port, baudrate=args.baud, timeout=0.02)
    except (serial.SerialException, OSError, ValueError) as e:  # not there: bad input
        raise argparse.ArgumentTypeError(f"--port: cannot open {args.port}: {e}") from None


def _device(ser, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from .mti import MtiDevice

    return MtiDevice(ser, timeout_s=args.timeout, retries=args.retries)


def _info(args: argparse.Namespace) -> int:
    ser = _open(args)
    try:
        info = _device(ser, args).info()
    finally:
        ser.close()
    obj = {
        "device_id": f"{info.device_id:08X}",
        "product_code": info.product_code,
        "firmware": list(info.firmware),
        "output": [{"data_id": i.data_id, "rate_hz": i.rate_hz} for i in info.output],
    }
    print_result(args, obj, "\n".join(info.lines()))
    return 0


def _configure(args: argparse.Namespace) -> int:
    from .mti import output_configuration

    items = output_configuration(args.rate, precision=args.precision, coordinates=args.coordinates)
    ser = _open(args)
    try:
        took = _device(ser, args).configure(items)
    finally:
        ser.close()
    obj = {"output": [{"data_id": i.data_id, "rate_hz": i.rate_hz} for i in took]}
    text = "\n".join(["configured (stored in the device), measuring:", *(f"  {i}" for i in took)])
    print_result(args, obj, text)
    return 0


def _read(args: argparse.Namespace) -> int:
    import logging

    from drivers.imu.xbus import xdi_name
    from drivers.imu.xsens import XsensImuReader

    quiet = logging.getLogger(XsensImuReader.__module__)
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # its warnings are summed up in one line below
    ser = _open(args)
    got = []
    try:
        reader = XsensImuReader(ser)
        end = time.monotonic() + args.timeout * args.retries + 1.0
        while len(got) < args.count and time.monotonic() < end:
            got += reader.read_samples()
    finally:
        ser.close()
        quiet.setLevel(level)
    got = got[: args.count]
    for s in got:
        row = {
            "t_s": round(s.t_s, 5),
            "accel_m_s2": [round(v, 4) for v in s.accel_m_s2],
            "gyro_rad_s": [round(v, 5) for v in s.gyro_rad_s],
            "q_ned_from_imu": None
            if s.q_orientation is None
            else [round(v, 5) for v in s.q_orientation],
        }
        print(json.dumps(row))
    if len(got) < args.count:
        unused = ", ".join(xdi_name(k) for k in sorted(reader.unused_data_ids)) or "none"
        why = reader.fault or (
            f"{reader.incomplete} MTData2 without acceleration or rate of turn (other data: "
            f"{unused}); run `delta-companion imu configure`"
            if reader.incomplete
            else "no MTData2; run `delta-companion imu configure`"
        )
        print(f"{PROG} read: {len(got)} of {args.count} samples: {why}", file=sys.stderr)
        return 1
    return 0


def _main(args: argparse.Namespace) -> int:
    from .xbus import XbusError

    if not (1 <= args.rate <= 2000):
        print(f"{PROG}: --rate must be in [1, 2000] Hz, got {args.rate}", file=sys.stderr)
        return 2
    if not 4800 <= args.baud <= 4_000_000:
        print(f"{PROG}: --baud must be in [4800, 4000000], got {args.baud}", file=sys.stderr)
        return 2
    if not (0.01 <= args.timeout <= 10.0) or not (1 <= args.retries <= 20):
        print(
            f"{PROG}: --timeout must be in [0.01, 10] s and --retries in [1, 20]", file=sys.stderr
        )
        return 2
    try:
        return int(args.imu_handler(args))
    except (XbusError, OSError, ValueError) as e:
        print(f"{PROG} {args.imu_command}: {args.port}: {e}", file=sys.stderr)
        return 1


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", required=True, help="serial device, pty or pyserial URL")
    p.add_argument("--baud", type=int, default=921_600, help="baud rate (default 921600)")
    p.add_argument("--timeout", type=float, default=0.5, help="seconds per try (default 0.5)")
    p.add_argument("--retries", type=int, default=3, help="tries per command (default 3)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(handler=_main, rate=200)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sub = add_group(subparsers, "imu", "Xsens MTi: info, configure, read")

    s = sub.add_parser("info", help="device id, product code, firmware, output configuration")
    _common(s)
    s.set_defaults(imu_handler=_info)

    s = sub.add_parser("configure", help="set the output the driver reads (stored in the device)")
    _common(s)
    s.add_argument("--rate", type=int, default=200, help="Hz for the inertial data (default 200)")
    s.add_argument(
        "--precision", default="float32", choices=("float32", "fp1220", "fp1632", "float64")
    )
    s.add_argument("--coordinates", default="NED", choices=("NED", "ENU", "NWU"))
    s.set_defaults(imu_handler=_configure)

    s = sub.add_parser("read", help="print N samples as the driver decodes them (JSON lines)")
    _common(s)
    s.add_argument(
        "--count", type=int_in(1, 1_000_000), default=10, help="samples to print (default 10)"
    )
    s.set_defaults(imu_handler=_read)
