"""The `delta-companion` command: one parser, subcommands contributed by each package.

Each entry of COMMAND_MODULES names a module with ``register(subparsers) -> None`` that adds
its own subparsers and sets ``handler=<callable(args) -> int>`` on each. Modules keep heavy
imports (pymavlink, matplotlib, mavsdk) inside their handlers so that `--help` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

__all__ = ["main", "build_parser"]

# (group, module): group None registers top-level commands; "sitl"/"bench" are nested groups.
COMMAND_MODULES: tuple[tuple[str | None, str], ...] = (
    (None, "kinematics.cli"),  # ik, fk, sizing, workspace
    (None, "kinematics.design_cli"),  # design
    (None, "drivers.dynamixel.cli"),  # servos scan|ping|read|write
    (None, "drivers.imu.cli"),  # imu info|configure|read
    (None, "companion.gcs"),  # gcs mode|goal|hold|status
    (None, "companion.service_cli"),  # run, demo, analyze
    (None, "companion.log_cli"),  # export, view
    ("sitl", "sitl.servos.cli"),  # sitl servos
    ("sitl", "sitl.cli"),  # sitl world, sitl autopilot
    ("bench", "kinematics.bench"),  # bench kinematics
    ("bench", "drivers.dynamixel.bench"),  # bench servos
    ("bench", "drivers.mavlink.bench"),  # bench mavlink
    ("bench", "drivers.mavlink.timesync_bench"),  # bench timesync
    ("bench", "estimators.bench"),  # bench estimators
    ("bench", "companion.bench"),  # bench loop
    ("bench", "companion.soak"),  # bench soak
    ("bench", "companion.bench_fuzz"),  # bench fuzz
    ("bench", "sitl.results"),  # bench table (the README's figures from docs/results)
)

GROUP_HELP = {
    "sitl": "simulators: servo chain, autopilot, the whole world",
    "bench": "benchmarks, each against its baseline in the same run (JSON with --json)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="delta-companion",
        description="Hold a drone-mounted Delta arm's end effector still in the world.",
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction[argparse.ArgumentParser]] = {}
    for group, module_name in COMMAND_MODULES:
        if group is None:
            target = top
        else:
            if group not in groups:
                gp = top.add_parser(group, help=GROUP_HELP[group])
                groups[group] = gp.add_subparsers(dest=f"{group}_command", metavar="NAME")
                gp.set_defaults(handler=_group_usage(gp))
            target = groups[group]
        importlib.import_module(module_name).register(target)
    return parser


def _group_usage(gp: argparse.ArgumentParser):  # type: ignore[no-untyped-def]
    def handler(_args: argparse.Namespace) -> int:
        gp.print_help(sys.stderr)
        return 2

    return handler


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
