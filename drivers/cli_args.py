"""The argument pieces every `delta-companion` command is built of, from the lowest layer
that has a command (the drivers' `servos` and `imu`) up to the simulators and benches:

- :func:`int_in`, :func:`float_in`: argparse ``type=`` functions for a number in a range;
  a value outside it is argparse's one-line usage error naming the option and the range;
- :func:`add_group`: a nested command group (`delta-companion NAME ACTION`) whose bare
  NAME prints its usage and exits 2;
- :func:`print_result`: a command's result, as one JSON line with ``--json``, else as text.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable

__all__ = ["int_in", "float_in", "add_group", "print_result"]


def add_group(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser], name: str, help_text: str
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """A nested command group (`delta-companion NAME SUBCOMMAND`); bare NAME prints its usage."""
    gp = subparsers.add_parser(name, help=help_text)
    group = gp.add_subparsers(dest=f"{name}_command", metavar="NAME")
    gp.set_defaults(handler=_group_usage(gp))
    return group


def _group_usage(gp: argparse.ArgumentParser) -> Callable[[argparse.Namespace], int]:
    def handler(_args: argparse.Namespace) -> int:
        gp.print_help(sys.stderr)
        return 2

    return handler


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse ``type=``: an integer in [lo, hi] (hi None: no upper bound)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if v < lo or (hi is not None and v > hi):
            want = f"in [{lo}, {hi}]" if hi is not None else f">= {lo}"
            raise argparse.ArgumentTypeError(f"must be an integer {want}, got {v}")
        return v

    return parse


def float_in(lo: float, hi: float, *, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: a finite number in [lo, hi] ((lo, hi] with ``lo_open``; hi may
    be ``math.inf``: no upper bound)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi):
            if math.isinf(hi):
                want = f"{'>' if lo_open else '>='} {lo:g}"
            else:
                want = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
            raise argparse.ArgumentTypeError(f"must be a finite number {want}, got {text}")
        return v

    return parse


def print_result(args: argparse.Namespace, obj: object, text: str) -> None:
    """``obj`` as one JSON line when the command was given ``--json``, else ``text``."""
    print(json.dumps(obj) if args.json else text)
