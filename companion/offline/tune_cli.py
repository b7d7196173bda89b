"""`delta-companion servos tune --port PORT [--config FILE] [--write-config FILE]
[--write-ram] [--json]`: the servo tuner (``companion.offline.tune``) as a command.

Reads the arm (geometry, calibration, work point, servo ids) from ``--config`` (default:
the built-in defaults), tunes, prints the report (``--json``: one JSON object) and exits
0 only when the tuned gains were verified and accepted; 1 on a fault (the arm held) or a
rejection; 2 on a usage or input mistake. ``--write-config FILE`` writes the accepted
gains into FILE's ``[servos]`` table (per servo, in id order; FILE is checked with the
config's own parser before it replaces the old one, so nothing is half-written).
``--write-ram`` leaves the accepted gains in the servos' RAM (else the gains found are
put back). The EEPROM is never written.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tomllib
from pathlib import Path
from typing import Any

__all__ = [
    "add_bus_args",
    "load_config_or_none",
    "open_bus_or_none",
    "ranges_ok",
    "register",
    "run_and_report",
    "tune_settings",
    "update_config_file",
    "write_gains_to_config",
]

GAIN_KEYS = (
    "position_p_gain",
    "position_i_gain",
    "position_d_gain",
    "feedforward_1st_gain",
    "feedforward_2nd_gain",
    "profile_velocity",
)


def write_gains_to_config(path: str | Path, gains: list[dict[str, int]]) -> None:
    """Set ``[servos]`` gains (lists in id order; ours' ``servo_lag_s``, chosen on the
    verification sinusoid, as ``[control] servo_lag_track_s``, the hold's τ₁ left to the
    service, b/K of these gains) in the TOML file at ``path`` (created if missing), checked
    by ``parse_config`` before the file is replaced."""

    def put(data: dict[str, Any]) -> None:
        _put_gains(data, gains)

    update_config_file(path, put)


def _put_gains(data: dict[str, Any], gains: list[dict[str, int]]) -> None:
    servos = data.setdefault("servos", {})
    for key in GAIN_KEYS:
        servos[key] = [int(g[key]) for g in gains]
    servos["profile_acceleration"] = 0  # the gains were verified with a rectangular profile
    # a τ₁ chosen for other gains would not fit these: the service derives the hold's again
    # from them (b/K); ours' lag on a trajectory, chosen with its gains, is its own key
    data.get("control", {}).pop("servo_lag_s", None)
    if "servo_lag_s" in gains[0]:
        data.setdefault("control", {})["servo_lag_track_s"] = float(gains[0]["servo_lag_s"])
    else:
        data.get("control", {}).pop("servo_lag_track_s", None)


def update_config_file(path: str | Path, change: Any) -> None:
    """``change(data)`` on the TOML mapping of the file at ``path`` (created if missing),
    checked by ``parse_config`` before the file is replaced (atomically): a ConfigError
    leaves it as it was."""
    import tomli_w

    from companion.config import parse_config

    path = Path(path)
    data: dict[str, Any] = tomllib.loads(path.read_text()) if path.exists() else {}
    change(data)
    parse_config(data)  # raises ConfigError: the file stays as it was
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        tomli_w.dump(data, f)
    os.replace(tmp, path)


def load_config_or_none(prog: str, path: str | None) -> Any:
    """The config at ``path`` (the defaults without one), or None after printing each
    problem as ``prog: …`` on stderr (the caller exits 2)."""
    from companion.config import Config, ConfigError, load_config

    try:
        return load_config(path) if path else Config()
    except (ConfigError, OSError) as e:
        for line in getattr(e, "problems", None) or [str(e)]:
            print(f"{prog}: {line}", file=sys.stderr)
        return None


def ranges_ok(prog: str, checks: tuple[tuple[str, float, float, float], ...]) -> bool:
    """Each (option, value, lo, hi) finite and in [lo, hi]; else one line on stderr and
    False (the caller exits 2)."""
    for name, v, lo, hi in checks:
        if not (math.isfinite(v) and lo <= v <= hi):
            print(f"{prog}: {name} must be in [{lo}, {hi}], got {v}", file=sys.stderr)
            return False
    return True


def open_bus_or_none(prog: str, port: str, baud: int, timeout_s: float) -> Any:
    """The bus on ``port``, or None after one line on stderr: a port that is not there is a
    usage mistake, as in the other servos commands (the caller exits 2)."""
    from drivers.dynamixel.bus import DynamixelBus, DynamixelError, open_transport

    try:
        return DynamixelBus(open_transport(port, baud), baudrate=baud, timeout_s=timeout_s)
    except (OSError, ValueError, DynamixelError) as e:
        msg = str(e) if str(e).startswith("cannot open") else f"cannot open {port}: {e}"
        print(f"{prog}: --port: {msg}", file=sys.stderr)
        return None


def _text(report: dict[str, Any]) -> str:
    lines = [f"accepted: {report['accepted']}  ({report['duration_s']:.1f} s)"]
    for f in report.get("identified", []):
        lines.append(
            f"servo {f['id']}: J {f['rotor_inertia_kg_m2']:.2e}±{f['rotor_inertia_std_kg_m2']:.1e} "
            f"kg·m², viscous {f['viscous_nm_s']:.3f}±{f['viscous_std_nm_s']:.3f} N·m·s/rad, "
            f"Coulomb {f['friction_nm']:.3f}±{f['friction_std_nm']:.3f} N·m, "
            f"delay {f['command_delay_s'] * 1e3:.1f} ms"
        )
    for g in report.get("gains", []):
        lines.append(
            f"servo {g['id']}: P {g['position_p_gain']} I {g['position_i_gain']} "
            f"D {g['position_d_gain']} FF1 {g['feedforward_1st_gain']} "
            f"FF2 {g['feedforward_2nd_gain']}"
        )
    for test, blocks in report.get("verified", {}).items():
        for which, b in blocks.items():
            mm = ", ".join(f"{v * 1e3:.2f}" for v in b["rmse_m"])
            pm = ", ".join(f"{v * 1e3:.2f}" for v in b["predicted_rmse_m"])
            lines.append(f"{test} at {which} gains: RMSE x/y/z {mm} mm (predicted {pm})")
    if "fault" in report:
        lines.append(f"stopped: {report['fault']} (arm held, gains found restored)")
    return "\n".join(lines)


def tune_settings(
    cfg: Any,
    controller: str = "thesis",
    *,
    box_m: float = 0.02,
    ident_s: float = 1.0,
    ident_torque_nm: float = 1.2,
    verify_factory: bool = True,
    max_deviation_rad: float = 0.2,
) -> Any:
    """The tuner's ``TuneSettings`` for the arm of config ``cfg`` (ids, calibration,
    geometry, work point, servo figures), the gains chosen for ``controller`` (ours: its
    feed-forward at each candidate's gains, ``servo_model_ff``)."""
    from companion.config import working_pose_of

    from .tune import TuneSettings

    s = cfg.servos
    feedforward = None
    if controller == "ours":
        from dataclasses import replace

        from companion.control.servo_ff import servo_model_ff

        def feedforward(gains: Any) -> dict[str, float]:
            sv = replace(
                s,
                position_p_gain=tuple(g.position_p_gain for g in gains),
                feedforward_1st_gain=tuple(g.feedforward_1st_gain for g in gains),
                profile_velocity=tuple(g.profile_velocity for g in gains),
            )
            return servo_model_ff(replace(cfg, servos=sv))

    return TuneSettings(
        ids=s.ids,
        zero_offset_ticks=s.zero_offset_ticks,
        direction=s.direction,
        geometry=cfg.geometry,
        work_point_m=working_pose_of(cfg.control, cfg.geometry),
        stall_torque_nm=s.stall_torque_nm,
        no_load_speed_rpm=s.no_load_speed_rpm,
        box_m=box_m,
        ident_s=ident_s,
        ident_torque_nm=ident_torque_nm,
        verify_factory=verify_factory,
        max_deviation_rad=max_deviation_rad,
        models=s.model_numbers,
        controller=controller,
        feedforward=feedforward,
    )


def _run(args: argparse.Namespace) -> int:
    from .tune import Tuner

    cfg = load_config_or_none("servos tune", args.config)
    if cfg is None:
        return 2
    if not ranges_ok("servos tune", (
        ("--box-m", args.box_m, 0.002, 0.05),
        ("--ident-s", args.ident_s, 0.4, 10.0),
        ("--ident-torque-nm", args.ident_torque_nm, 0.1, 4.0),
    )):  # fmt: skip
        return 2
    s = cfg.servos
    settings = tune_settings(
        cfg,
        args.controller,
        box_m=args.box_m,
        ident_s=args.ident_s,
        ident_torque_nm=args.ident_torque_nm,
        verify_factory=not args.no_factory,
        max_deviation_rad=args.max_deviation_rad,
    )
    port = args.port or s.port
    baud = args.baud or s.baud
    bus = open_bus_or_none("delta-companion servos tune", port, baud, args.timeout)
    if bus is None:
        return 2
    log = (
        (lambda m: print(f"servos tune: {m}", file=sys.stderr))
        if args.verbose
        else (lambda m: None)
    )
    tuner = Tuner(bus, settings, log=log)
    return run_and_report(
        bus, lambda: tuner.run(write_ram=args.write_ram), args.write_config,
        lambda path, rep: write_gains_to_config(path, rep["gains"]), args.json, _text,
    )  # fmt: skip


def run_and_report(
    bus: Any, run: Any, write_config: str | None, write: Any, as_json: bool, text: Any
) -> int:
    """``run()`` (a procedure's report, ``accepted`` in it); an accepted one written with
    ``write(write_config, report)`` when asked; the report printed (JSON or ``text``); the
    bus closed. 0 accepted (and written), 1 a refusal, a fault or a write that failed."""
    from companion.config import ConfigError
    from drivers.dynamixel.bus import DynamixelError

    from .tune_bus import TuneFault

    rc = 0
    try:
        report = run()
        if not report["accepted"]:
            rc = 1
        elif write_config:
            try:
                write(write_config, report)
                report["written_to_config"] = str(write_config)
            except (ConfigError, OSError, tomllib.TOMLDecodeError) as e:
                report["config_error"] = str(e)
                rc = 1
    except (TuneFault, DynamixelError) as e:
        report = {"accepted": False, "fault": str(e), "duration_s": 0.0}
        rc = 1
    finally:
        bus.close()
    print(json.dumps(report) if as_json else text(report))
    return rc


def add_bus_args(sp: argparse.ArgumentParser, what: str) -> None:
    """--port, --baud, --timeout, --config, --write-config (``what`` is written)."""
    sp.add_argument("--port", help="serial device or pyserial URL (default: the config's)")
    sp.add_argument("--baud", type=int, help="bus baud rate (default: the config's)")
    sp.add_argument("--timeout", type=float, default=0.05, help="reply slack in s (0.05)")
    sp.add_argument("--config", help="the companion's config (geometry, calibration, ids)")
    sp.add_argument("--write-config", metavar="FILE", help=f"write the accepted {what} to FILE")


def register(servos: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sp = servos.add_parser(
        "tune",
        help="identify each joint in place, choose and verify its position-loop gains",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bus_args(sp, "gains")
    sp.add_argument("--write-ram", action="store_true", help="leave the accepted gains in RAM")
    sp.add_argument("--box-m", type=float, default=0.02, help="half-size of the safe box (m)")
    sp.add_argument("--ident-s", type=float, default=1.0, help="identification length (s)")
    sp.add_argument(
        "--ident-torque-nm", type=float, default=1.2, help="torque cap while identifying (N·m)"
    )
    sp.add_argument(
        "--max-deviation-rad",
        type=float,
        default=0.2,
        help="stop when a joint is this far (plus half its predicted tracking error) from "
        "where the model predicted it (0.2)",
    )
    sp.add_argument(
        "--controller",
        choices=("thesis", "ours"),
        default="thesis",
        help="the controller the gains are for: the thesis's way streams the goals as they "
        "are, ours adds its feed-forward (default: thesis)",
    )
    sp.add_argument(
        "--no-factory", action="store_true", help="verify the tuned gains only (a re-run)"
    )
    sp.add_argument("--json", action="store_true", help="one JSON object")
    sp.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    sp.set_defaults(handler=_run)
