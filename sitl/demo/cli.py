"""``delta-companion demo``: arguments checked, the plan run, the report printed."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..harness import (
    HarnessError,
)
from .plan import parallel_from_env, run_demo
from .report import print_tables
from .runs import ALL_SCENARIOS, DEFAULT_SCENARIOS, SCENARIOS


def run_demo_cli(args: argparse.Namespace) -> int:
    if args.all and args.scenarios is not None:
        print("delta-companion demo: --all and --scenarios: give one of them", file=sys.stderr)
        return 2
    if args.all:
        scen = ALL_SCENARIOS
    elif args.scenarios is None:
        scen = DEFAULT_SCENARIOS
    else:
        scen = tuple(s.strip() for s in args.scenarios.split(",") if s.strip())
    if not scen:
        print(f"delta-companion demo: --scenarios is empty; choose from {SCENARIOS}",
              file=sys.stderr)  # fmt: skip
        return 2
    bad = [s for s in scen if s not in SCENARIOS]
    if bad:
        print(f"delta-companion demo: unknown scenario(s) {bad}; choose from {SCENARIOS}",
              file=sys.stderr)  # fmt: skip
        return 2
    if not 2.0 <= args.duration <= 120.0:
        print("delta-companion demo: --duration must be in [2, 120] s", file=sys.stderr)
        return 2
    if not 0.0 <= args.settle <= 60.0:
        print("delta-companion demo: --settle must be in [0, 60] s", file=sys.stderr)
        return 2

    view = getattr(args, "view", None)
    if view is not None:
        from companion.view.server import ViewAddressError, parse_addr

        try:
            host, port = parse_addr(view)
        except ViewAddressError as e:
            print(f"delta-companion demo: --view: {e}", file=sys.stderr)
            return 2
        if not args.json:
            print(f"live view: http://{host}:{port}/ (runs one at a time)", file=sys.stderr)

    foxglove = getattr(args, "foxglove", None)
    if foxglove is not None:
        import importlib.util

        from companion.view.server import ViewAddressError, parse_addr

        if importlib.util.find_spec("foxglove") is None:
            print("delta-companion demo: --foxglove needs foxglove-sdk "
                  "(pip install 'delta-companion[foxglove]')", file=sys.stderr)  # fmt: skip
            return 2
        try:
            host, port = parse_addr(foxglove)
        except ViewAddressError as e:
            why = str(e).replace("`run --view-remote` / `view --remote`", "`run`")
            print(f"delta-companion demo: --foxglove: {why}", file=sys.stderr)
            return 2
        if not args.json:
            print(f"foxglove: ws://{host}:{port} (runs one at a time)", file=sys.stderr)

    def progress(msg: str) -> None:
        if not args.json:
            print(msg, file=sys.stderr, flush=True)

    try:
        s = run_demo(
            seed=args.seed,
            wind=args.wind,
            duration_s=args.duration,
            flavor=args.flavor,
            out=Path(args.out),
            scenarios=scen,
            progress=progress,
            plots=not args.no_plots,
            parallel=parallel_from_env(),
            imu_settle_s=args.settle,
            view=view,
            foxglove=foxglove,
            log_format=args.log_format,
            gains=args.gains,
        )
    except HarnessError as e:
        print(f"delta-companion demo: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(s))
        print(f"delta-companion demo: logs, plots and summary.json in {args.out}/", file=sys.stderr)
    else:
        print_tables(s)
        print(f"\nlogs, plots and summary.json in {args.out}/")
        left = [x for x in SCENARIOS if x not in scen]
        if left:
            print(f"not run: {', '.join(left)} (`delta-companion demo --all` runs every one "
                  "but touch: `--scenarios touch`)")  # fmt: skip
    return 0
