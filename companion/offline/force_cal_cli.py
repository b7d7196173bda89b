"""`delta-companion servos calibrate-force --port PORT [--config FILE] [--mass-kg M]
[--write-config FILE] [--json]`: each servo's torque constant (``companion.offline.
force_cal``) as a command.

Reads the arm (geometry, calibration, work point, servo ids, mount) from ``--config``
(default: the built-in defaults), moves the plate slowly about the work point inside
``--box-m`` (the Goal PWM capped), fits Present Current against the torques the arm's weight
asks (and a known mass's, ``--mass-kg``: the run stops halfway and asks for it on stdin),
prints the report (``--json``: one JSON object) and exits 0 only when every servo's fit is
well conditioned; 1 on a refusal (each servo's reason) or a fault (the arm held); 2 on a
usage or input mistake. ``--write-config FILE`` writes the accepted
``servos.torque_constant_nm_a`` into FILE (checked by the config's own parser before it
replaces the old one). The gravity is the base frame's of a level vehicle: run it with the
drone standing level, the arm free to move. The servos' EEPROM is never written.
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

__all__ = ["register", "write_kt_to_config"]


def write_kt_to_config(path: str | Path, kt_nm_a: list[float]) -> None:
    """Set ``[servos] torque_constant_nm_a`` in the TOML file at ``path`` (created if
    missing), checked by ``parse_config`` before the file is replaced."""
    import tomli_w

    from companion.config import parse_config

    path = Path(path)
    data: dict[str, Any] = tomllib.loads(path.read_text()) if path.exists() else {}
    data.setdefault("servos", {})["torque_constant_nm_a"] = [float(k) for k in kt_nm_a]
    parse_config(data)  # raises ConfigError: the file stays as it was
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        tomli_w.dump(data, f)
    os.replace(tmp, path)


def _text(report: dict[str, Any]) -> str:
    lines = [f"accepted: {report['accepted']}  ({report.get('duration_s', 0.0):.1f} s)"]
    for f in report.get("servos", []):
        lines.append(
            f"servo {f['id']}: K_t {f['kt_nm_a']:.4f} ± {f['kt_std_nm_a']:.4f} N·m/A "
            f"(datasheet {report['datasheet_kt_nm_a']:.4f}), offset {f['offset_a'] * 1e3:.1f} "
            f"mA, torques spanned {f['torque_span_nm']:.3f} N·m over {f['reads']} reads"
            + (f": refused, {f['problem']}" if f["problem"] else "")
        )
    if "written_to_config" in report:
        lines.append(f"written to {report['written_to_config']}")
    if "fault" in report:
        lines.append(f"stopped: {report['fault']} (arm held, RAM values found restored)")
    return "\n".join(lines)


def _wait_for_mass(text: str) -> None:
    print(f"servos calibrate-force: {text}", file=sys.stderr, flush=True)
    if not sys.stdin.readline():
        raise EOFError("stdin closed while waiting for the mass")


def _run(args: argparse.Namespace) -> int:
    from companion.config import Config, ConfigError, load_config, working_pose_of
    from drivers.dynamixel.bus import DynamixelBus, DynamixelError, open_transport
    from kinematics import transforms as tf
    from kinematics.dynamics import GRAVITY_M_S2

    from .force_cal import ForceCalibrator, ForceCalSettings
    from .tune_bus import TuneFault

    prog = "delta-companion servos calibrate-force"
    try:
        cfg = load_config(args.config) if args.config else Config()
    except (ConfigError, OSError) as e:
        for line in getattr(e, "problems", None) or [str(e)]:
            print(f"{prog}: {line}", file=sys.stderr)
        return 2
    for name, v, lo, hi in (
        ("--box-m", args.box_m, 0.01, 0.06),
        ("--speed-m-s", args.speed_m_s, 0.005, 0.1),
        ("--mass-kg", args.mass_kg, 0.0, 1.0),
        ("--torque-cap-nm", args.torque_cap_nm, 0.2, 3.0),
        ("--max-rel-std", args.max_rel_std, 0.001, 0.5),
    ):
        if not (math.isfinite(v) and lo <= v <= hi):
            print(f"{prog}: {name} must be in [{lo}, {hi}], got {v}", file=sys.stderr)
            return 2
    s = cfg.servos
    g_base = tf.rotate(tf.conjugate(cfg.mount.q_frd_from_base), (0.0, 0.0, GRAVITY_M_S2))
    settings = ForceCalSettings(
        ids=s.ids, zero_offset_ticks=s.zero_offset_ticks, direction=s.direction,
        geometry=cfg.geometry, work_point_m=working_pose_of(cfg.control, cfg.geometry),
        gravity_base_m_s2=g_base, stall_torque_nm=s.stall_torque_nm, models=s.model_numbers,
        box_m=args.box_m, speed_m_s=args.speed_m_s, torque_cap_nm=args.torque_cap_nm,
        max_rel_std=args.max_rel_std, mass_kg=args.mass_kg,
    )  # fmt: skip
    port, baud = args.port or s.port, args.baud or s.baud
    try:
        bus = DynamixelBus(open_transport(port, baud), baudrate=baud, timeout_s=args.timeout)
    except (OSError, ValueError, DynamixelError) as e:
        msg = str(e) if str(e).startswith("cannot open") else f"cannot open {port}: {e}"
        print(f"{prog}: --port: {msg}", file=sys.stderr)
        return 2
    log = (lambda m: print(f"servos calibrate-force: {m}", file=sys.stderr)) if args.verbose \
        else (lambda m: None)  # fmt: skip
    cal = ForceCalibrator(bus, settings, wait_for_mass=_wait_for_mass, log=log)
    rc = 0
    try:
        report = cal.run()
        if not report["accepted"]:
            rc = 1
        elif args.write_config:
            try:
                write_kt_to_config(args.write_config, report["torque_constant_nm_a"])
                report["written_to_config"] = str(args.write_config)
            except (ConfigError, OSError, tomllib.TOMLDecodeError) as e:
                report["config_error"] = str(e)
                rc = 1
    except (TuneFault, DynamixelError) as e:
        report = {"accepted": False, "fault": str(e), "duration_s": 0.0}
        rc = 1
    finally:
        bus.close()
    print(json.dumps(report) if args.json else _text(report))
    return rc


def register(servos: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    sp = servos.add_parser(
        "calibrate-force",
        help="measure each servo's torque constant (N·m/A) from the arm's weight in place",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sp.add_argument("--port", help="serial device or pyserial URL (default: the config's)")
    sp.add_argument("--baud", type=int, help="bus baud rate (default: the config's)")
    sp.add_argument("--timeout", type=float, default=0.05, help="reply slack in s (0.05)")
    sp.add_argument("--config", help="the companion's config (geometry, calibration, ids)")
    sp.add_argument("--write-config", metavar="FILE", help="write the accepted K_t to FILE")
    sp.add_argument("--box-m", type=float, default=0.04, help="radius of the moves (m, 0.04)")
    sp.add_argument("--speed-m-s", type=float, default=0.03, help="plate speed (m/s, 0.03)")
    sp.add_argument(
        "--mass-kg", type=float, default=0.0,
        help="a known mass for a second pass (kg; asked for on stdin halfway; 0: none)",
    )  # fmt: skip
    sp.add_argument(
        "--torque-cap-nm", type=float, default=0.8, help="Goal PWM cap while moving (N·m, 0.8)"
    )
    sp.add_argument(
        "--max-rel-std", type=float, default=0.03,
        help="refuse a K_t whose relative standard error is above this (0.03)",
    )  # fmt: skip
    sp.add_argument("--json", action="store_true", help="one JSON object")
    sp.add_argument("-v", "--verbose", action="store_true", help="progress on stderr")
    sp.set_defaults(handler=_run)
