"""The `delta-companion` command: one parser, subcommands contributed by each package.

Each runtime module of RUNTIME_COMMANDS has ``register(subparsers) -> None`` that adds its own
subparsers and sets ``handler=<callable(args) -> int>`` on each. Commands that run the
simulators or benchmarks (`demo`, `sitl …`, `bench …`) are not imported from here: the
``sitl`` package contributes them through the entry-point group ``delta_companion.commands``
(pyproject.toml), read with importlib.metadata, so the runtime packages never import the
simulators. Modules keep heavy imports (pymavlink, matplotlib, mavsdk) inside their handlers
so that `--help` stays fast.

One error boundary (README, "Exit codes"): 0 done, 1 a runtime failure (a device or peer that
does not answer, a run that could not be scored), 2 bad input (an argument, file, port, key or
log), 130 interrupted. Bad input is one line on stderr, ``PROG: what: why``, and nothing is
opened or written before it is found. argparse's own errors print that one line (``_Parser``);
a handler that finds bad input after parsing raises ``argparse.ArgumentTypeError(message)``,
the exception argparse's ``type=`` functions raise (the standard library's, so the drivers'
CLIs raise it without importing upward), and ``main`` prints it. Anything else that
escapes a handler is a runtime failure: one line, exit 1, and the traceback only with
``DELTA_COMPANION_TRACEBACK=1``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points

from companion import run_cli
from companion.deploy import cli as config_cli
from companion.offline import design_cli, force_cal_cli, gcs, kinematics_cli, log_cli, tune_cli
from drivers.cli_args import add_group, float_in, int_in  # re-exported: the commands' pieces
from drivers.dynamixel import cli as servos_cli
from drivers.imu import cli as imu_cli

__all__ = [
    "main",
    "build_parser",
    "add_group",
    "COMMANDS_ENTRY_POINT_GROUP",
    "int_in",
    "float_in",
    "EXIT_RUNTIME",
    "EXIT_INPUT",
]

EXIT_RUNTIME = 1  # a device or peer did not answer, a run failed
EXIT_INPUT = 2  # a bad argument, file, port, key or log: nothing was done

Register = Callable[["argparse._SubParsersAction[argparse.ArgumentParser]"], None]

RUNTIME_COMMANDS: tuple[Register, ...] = (
    kinematics_cli.register,  # ik, fk, sizing, workspace
    design_cli.register,  # design
    servos_cli.register,  # servos scan|ping|read|write
    imu_cli.register,  # imu info|configure|read
    gcs.register,  # gcs mode|goal|hold|status
    run_cli.register,  # run, analyze
    log_cli.register,  # export, view
    config_cli.register,  # config example
)

# Packages above the runtime (sitl: demo, sitl …, bench …) add their commands here.
COMMANDS_ENTRY_POINT_GROUP = "delta_companion.commands"


class _Parser(argparse.ArgumentParser):
    """argparse with its usage error as one line (``PROG: MESSAGE (PROG --help)``), exit 2,
    and the command's name in the namespace (``_prog``) for ``main``'s messages. Every
    subparser is one of these (``add_subparsers`` makes its parsers of its parser's class)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.set_defaults(_prog=self.prog)  # the innermost command's wins

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_INPUT, f"{self.prog}: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="delta-companion",
        description="Hold a drone-mounted Delta arm's end effector still in the world.",
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    for register in RUNTIME_COMMANDS:
        register(top)
    tune_cli.register(_subcommands(top, "servos"))  # servos tune: the companion's tool
    force_cal_cli.register(_subcommands(top, "servos"))  # servos calibrate-force
    for ep in entry_points(group=COMMANDS_ENTRY_POINT_GROUP):
        ep.load()(top)
    return parser


def _subcommands(
    top: argparse._SubParsersAction[argparse.ArgumentParser], name: str
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """The subcommand group of command NAME (to add a subcommand from another package)."""
    for action in top.choices[name]._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    raise LookupError(f"command {name} has no subcommands")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status (the module docstring's error boundary)."""
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error, already printed (2)
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    if extra:  # named by the command they were given to, not by the top parser
        prog = getattr(args, "_prog", parser.prog)
        print(
            f"{prog}: unrecognized arguments: {' '.join(extra)} (see {prog} --help)",
            file=sys.stderr,
        )
        return EXIT_INPUT
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return EXIT_INPUT
    prog = getattr(args, "_prog", parser.prog)
    # SIGTERM (systemd, `timeout`, a test's terminate) unwinds like Ctrl-C, so that the
    # command's finally blocks stop the processes it started; `run` and `sitl world` put
    # their own handler in for the time they run
    in_main_thread = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, _interrupt) if in_main_thread else None
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        return 130
    except argparse.ArgumentTypeError as exc:  # bad input a handler found
        print(f"{prog}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INPUT
    except Exception as exc:  # noqa: BLE001 - the boundary: one line, not a traceback
        if os.environ.get("DELTA_COMPANION_TRACEBACK"):
            raise
        print(f"{prog}: failed: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_RUNTIME
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, old_term)


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
