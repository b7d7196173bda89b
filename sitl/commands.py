"""The commands the ``sitl`` package adds to `delta-companion` (entry-point group
``delta_companion.commands`` in pyproject.toml): `demo`, `sitl …` (the simulators) and
`bench …` (the benchmarks, each against its baseline in the same run). The runtime CLI
(``companion.cli``) reads them through importlib.metadata and never imports this package."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from companion.cli import add_group
from sitl.bench import results

from . import cli as world_cli
from .bench import (
    estimators,
    fuzz,
    imu_hold,
    kinematics,
    loop,
    mavlink,
    servos,
    soak,
    timesync,
    touch,
    tune,
)
from .harness import DEMO_SETTLE_S, default_out_dir
from .servos import cli as servos_cli

__all__ = ["register_demo", "register_sitl", "register_bench", "default_out_dir"]

Subparsers = argparse._SubParsersAction  # type: ignore[type-arg]


def _demo(args: argparse.Namespace) -> int:
    if args.out is None:
        args.out = str(default_out_dir())
    elif not Path(args.out).resolve().parent.is_dir():  # OUT is made, never the folders above
        raise argparse.ArgumentTypeError(f"--out {args.out}: its parent folder does not exist")
    if args.autopilot != "sim":  # a real SITL: the harness in sitl/real, as its own process
        real = ["--autopilot", args.autopilot, "--hold", str(args.duration),
                "--seed", str(args.seed), "--out", args.out]  # fmt: skip
        real += ["--json", "--quiet"] if args.json else []
        return subprocess.call([sys.executable, "-m", "sitl.real", *real])
    from .demo.cli import run_demo_cli

    return run_demo_cli(args)


def register_demo(subparsers: Subparsers) -> None:
    d = subparsers.add_parser(
        "demo",
        help="the thesis's three tests in the simulated world, three controllers side by side",
    )
    d.add_argument("--json", action="store_true", help="print the JSON summary only")
    d.add_argument("--seed", type=int, default=1)
    d.add_argument(
        "--wind",
        default="moderate",
        choices=("calm", "light", "moderate", "gusty", "strong"),
        help="wind preset of `sitl world` (default moderate)",
    )
    d.add_argument(
        "--duration",
        type=float,
        default=25.0,
        help="scored seconds per run (default 25: the hover's slow motion needs ≥ 20 s "
        "windows for ≥ 1 cm RMS per horizontal axis)",
    )
    d.add_argument("--flavor", default="ardupilot", choices=("ardupilot", "px4"))
    d.add_argument(
        "--autopilot",
        default="sim",
        choices=("sim", "ardupilot-sitl", "px4-sitl"),
        help="sim: the simulated world (default); ardupilot-sitl / px4-sitl: one flight against "
        "that real SITL (DELTA_ARDUPILOT_BIN / DELTA_PX4_DIR), the hold-world for --duration s "
        "scored against its own ground truth (docs/sitl.md)",
    )
    d.add_argument(
        "--out",
        default=None,
        help="folder for logs, plots and summary (default: a new folder "
        "$XDG_STATE_HOME/delta-companion/demo-<time>, ~/.local/state unless set; printed)",
    )
    d.add_argument(
        "--scenarios",
        default=None,
        help="comma-separated, from: tracking, fk_vs_truth, hold_world, hold_world_autopilot, "
        "hold_world_imu_only, hold_world_gust_step, touch (default: hold_world, the three "
        "controllers holding a world point on mocap-grade pose; touch: the plate pressed on a "
        "wall at 2 N, then one press per fault, about 4 min in all, not in --all)",
    )
    d.add_argument(
        "--all",
        action="store_true",
        help="every scenario (the thesis's three tests, all pose sources and the gust step: "
        "12 runs where the default makes 3)",
    )
    d.add_argument(
        "--settle",
        type=float,
        default=DEMO_SETTLE_S,
        help="seconds every run waits after the arm is up before its hold or trajectory "
        "(the IMU filter's settling after the world releases the drone into the wind; the "
        "same for all runs so all face the same wind; default 15)",
    )
    gains_help = (
        "the servos' position-loop gains: factory (default: the plain demo within its 3 "
        "minutes), tuned (each controller at the gains `servos tune` chooses for it on a chain "
        "drawn like the world's: hold_world_tuned, tracking_tuned) or both"
    )
    d.add_argument(
        "--gains", default="factory", choices=("factory", "tuned", "both"), help=gains_help
    )
    d.add_argument("--no-plots", action="store_true")
    d.add_argument(
        "--view",
        default=None,
        metavar="[HOST:]PORT",
        help="each run's companion serves the live view here (loopback; runs one at a time)",
    )
    d.add_argument(
        "--foxglove",
        default=None,
        metavar="[HOST:]PORT",
        help="each run's companion streams live to the Foxglove app here (loopback; runs one "
        "at a time)",
    )
    d.add_argument(
        "--log-format",
        default="jsonl",
        choices=("jsonl", "mcap"),
        help="the companions' tick log format (default jsonl)",
    )
    d.set_defaults(handler=_demo)


def register_sitl(subparsers: Subparsers) -> None:
    group = add_group(subparsers, "sitl", "simulators: servo chain, autopilot, the whole world")
    servos_cli.register(group)  # sitl servos
    world_cli.register(group)  # sitl world, sitl autopilot


def register_bench(subparsers: Subparsers) -> None:
    group = add_group(
        subparsers,
        "bench",
        "benchmarks, each against its baseline in the same run (JSON with --json)",
    )
    for module in (
        kinematics,
        servos,
        mavlink,
        timesync,
        estimators,
        imu_hold,
        loop,
        soak,
        fuzz,
        touch,
        tune,
        results,
    ):
        module.register(group)  # results: bench table (the README's figures, docs/results)
