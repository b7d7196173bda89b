"""`delta-companion run | demo | analyze`: the service on hardware, the simulated demo, and
the log analysis. Heavy imports stay inside the handlers (fast `--help`)."""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    from .config import ConfigError, load_config

    try:
        cfg = load_config(args.config)
    except ConfigError as exc:
        print(f"delta-companion run: invalid configuration\n{exc}", file=sys.stderr)
        return 2
    view = None
    if args.view is not None:
        from .view.server import ViewAddressError, parse_addr

        try:
            view = parse_addr(args.view, allow_remote=args.view_remote)
        except ViewAddressError as exc:
            print(f"delta-companion run: --view: {exc}", file=sys.stderr)
            return 2
    from .service import run_service

    return run_service(cfg, duration_s=args.duration, log_dir=args.log_dir, view=view)


def _demo(args: argparse.Namespace) -> int:
    if args.autopilot != "sim":  # a real SITL: the harness in sitl/real, as its own process
        import subprocess
        import sys

        real = ["--autopilot", args.autopilot, "--hold", str(args.duration),
                "--seed", str(args.seed), "--out", args.out]  # fmt: skip
        real += ["--json", "--quiet"] if args.json else []
        return subprocess.call([sys.executable, "-m", "sitl.real", *real])
    from .demo import run_demo_cli

    return run_demo_cli(args)


def _analyze(args: argparse.Namespace) -> int:
    from .analyze import analyze_cli

    return analyze_cli(args)


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "run", help="run the companion service (hardware or SITL) from a TOML config"
    )
    p.add_argument("--config", required=True, help="TOML config file (see config/)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--log-dir", default=None, help="override [log] folder")
    p.add_argument(
        "--view",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the live view (browser page) here; loopback only unless --view-remote",
    )
    p.add_argument("--view-remote", action="store_true", help="allow a non-loopback --view HOST")
    p.set_defaults(handler=_run)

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
    d.add_argument("--out", default="demo-out", help="folder for logs, plots and summary")
    d.add_argument(
        "--scenarios",
        default="tracking,fk_vs_truth,hold_world,hold_world_autopilot,hold_world_imu_only",
        help="comma-separated subset",
    )
    d.add_argument(
        "--settle",
        type=float,
        default=8.0,
        help="seconds every run waits after the arm is up before its hold or trajectory "
        "(the IMU filter's settling; the same for all runs so all face the same wind; default 8)",
    )
    d.add_argument("--no-plots", action="store_true")
    d.add_argument(
        "--view",
        default=None,
        metavar="[HOST:]PORT",
        help="each run's companion serves the live view here (loopback; runs one at a time)",
    )
    d.set_defaults(handler=_demo)

    a = subparsers.add_parser(
        "analyze", help="thesis-style error tables (mean, RMSE, std) and plots from a tick log"
    )
    a.add_argument("log", help="tick log (JSONL or MCAP) written by the service")
    a.add_argument("--truth", default=None, help="truth log of `sitl world` (true end effector)")
    a.add_argument("--plots", default=None, help="write PNG plots (figures 6.2–6.10) here")
    a.add_argument("--skip-s", type=float, default=1.0, help="ignore the first S seconds")
    a.add_argument("--json", action="store_true")
    a.set_defaults(handler=_analyze)
