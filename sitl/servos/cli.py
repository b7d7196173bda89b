"""`delta-companion sitl servos`: a simulated XM430 chain on a pty until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from companion.cli import int_in

__all__ = ["register"]


FAULT_COMMANDS = """fault commands (--faults-stdin: one a line on stdin, a JSON line back):
  no_reply ID [COUNT]   the servo ignores its next COUNT packets (default: until clear)
  corrupt ID [COUNT]    its next COUNT replies carry a bad CRC (default 1)
  alarm ID BITS         latch Hardware Error Status bits (0x20 overload, 0x04 overheating,
                        0x01 input voltage, 0x08 encoder, 0x10 electrical shock; REBOOT clears)
  unplug                close the pty, as a pulled USB adapter
  replug                a new pty: prints {"port": "/dev/pts/M"}
  clear                 drop no_reply/corrupt faults"""


def _fault_command(chain, line: str) -> dict[str, object]:  # type: ignore[no-untyped-def]
    """Apply one fault command; the JSON reply."""
    words = line.split()
    if not words:
        return {}
    cmd, rest = words[0].lower(), words[1:]
    try:
        nums = [int(w, 0) for w in rest]
        if cmd == "no_reply" and len(nums) in (1, 2):
            chain.inject_no_reply(nums[0], nums[1] if len(nums) == 2 else None)
        elif cmd == "corrupt" and len(nums) in (1, 2):
            chain.inject_corrupt_reply(nums[0], nums[1] if len(nums) == 2 else 1)
        elif cmd == "alarm" and len(nums) == 2:
            chain.inject_hardware_alarm(nums[0], nums[1])
        elif cmd == "unplug" and not nums:
            chain.unplug()
        elif cmd == "replug" and not nums:
            return {"port": chain.replug()}
        elif cmd == "clear" and not nums:
            chain.clear_faults()
        else:
            return {"error": f"bad command {line.strip()!r}", "help": FAULT_COMMANDS}
    except (ValueError, KeyError) as e:
        return {"error": f"{line.strip()!r}: {e!r}"}
    return {"ok": line.strip()}


def _read_faults(chain, stop: threading.Event) -> None:  # type: ignore[no-untyped-def]
    for line in sys.stdin:
        reply = _fault_command(chain, line)
        if reply:
            sys.stdout.write(json.dumps(reply) + "\n")
            sys.stdout.flush()
        if stop.is_set():
            return


def _run(args: argparse.Namespace) -> int:
    from .chain import SimulatedServoChain

    load = None
    if args.arm_load:
        try:
            from .arm_load import make_arm_load

            load = make_arm_load()
        except Exception as e:  # noqa: BLE001 - optional feature
            print(f"sitl servos: no arm load ({e}); running unloaded", file=sys.stderr)
    motors = None
    if args.draw is not None:
        from .model import draw_motor_params

        motors = draw_motor_params(args.draw, len(args.ids), args.model)
    try:
        chain = SimulatedServoChain(
            args.ids,
            baudrate=args.baud,
            model_number=args.model,
            load_torque_fn=load,
            link_path=args.link,
            motors=motors,
        )
    except ValueError as e:
        print(f"sitl servos: {e}", file=sys.stderr)
        return 2
    senses = {}
    if args.draw is not None:  # Present Current with each servo's own torque law and noise
        from .current import CurrentSense

        for sid, servo in chain.servos.items():
            m = servo.motor
            senses[sid] = servo.current_sense = CurrentSense.draw(
                args.draw, sid, kt_nm_a=m.stall_torque_nm / m.stall_current_a,
                stall_torque_nm=m.stall_torque_nm,
            )  # fmt: skip
    stop = threading.Event()

    def handler(signum, frame):  # type: ignore[no-untyped-def]
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    try:
        chain.start()
    except OSError as e:
        print(f"sitl servos: {e}", file=sys.stderr)
        return 1
    try:
        ready: dict[str, object] = {"port": chain.port}
        if args.link:
            ready["link"] = args.link
        if args.draw is not None:
            ready["draw"] = args.draw
            if args.draw_truth:
                from dataclasses import asdict

                truth = {
                    str(i): asdict(m) | {"kt_nm_a": senses[i].kt_nm_a, "bend": senses[i].bend}
                    for i, m in zip(args.ids, motors or [], strict=True)
                }
                print(json.dumps({"drawn": truth}), file=sys.stderr, flush=True)
        sys.stdout.write(json.dumps(ready) + "\n")
        sys.stdout.flush()
        if args.faults_stdin:
            threading.Thread(target=_read_faults, args=(chain, stop), daemon=True).start()
        while not stop.wait(0.1):
            pass
    finally:
        chain.close()
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sp = subparsers.add_parser(
        "servos",
        help='simulated XM430 servo chain on a pseudo-terminal (prints {"port": ...})',
        description="Serve Dynamixel Protocol 2.0 on a pty with simulated XM430-W210s.",
        epilog=FAULT_COMMANDS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sp.add_argument(
        "--ids", type=int_in(0, 252), nargs="+", default=[1, 2, 3], help="servo ids (default 1 2 3)"
    )
    sp.add_argument(
        "--baud",
        type=int_in(9600, 10_500_000),
        default=4_000_000,
        help="bus baud rate for byte pacing",
    )
    sp.add_argument("--model", type=int, default=1030, help="model number: 1030 W210, 1020 W350")
    sp.add_argument(
        "--arm-load",
        action="store_true",
        help="load the servos with the thesis arm (kinematics.dynamics; zero at 2048 ticks)",
    )
    sp.add_argument(
        "--draw",
        type=int,
        metavar="SEED",
        help="draw each servo's motor, friction and current-torque figures from SEED "
        "(default: the datasheet's)",
    )
    sp.add_argument(
        "--draw-truth",
        action="store_true",
        help="with --draw: print the drawn figures as a JSON line on stderr (for checking a fit)",
    )
    sp.add_argument(
        "--link",
        metavar="PATH",
        help="keep a symlink PATH to the current pty (a stable port name across replugs)",
    )
    sp.add_argument(
        "--faults-stdin",
        action="store_true",
        help="read fault commands from stdin (no_reply, corrupt, alarm, unplug, replug, clear)",
    )
    sp.set_defaults(handler=_run)
