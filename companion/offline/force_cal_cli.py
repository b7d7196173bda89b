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
import sys
from pathlib import Path
from typing import Any

from .tune_cli import (
    add_bus_args,
    load_config_or_none,
    open_bus_or_none,
    ranges_ok,
    update_config_file,
)

__all__ = ["register", "write_kt_to_config"]


def write_kt_to_config(path: str | Path, kt_nm_a: list[float]) -> None:
    """Set ``[servos] torque_constant_nm_a`` in the TOML file at ``path`` (created if
    missing), checked by ``parse_config`` before the file is replaced."""

    def put(data: dict[str, Any]) -> None:
        data.setdefault("servos", {})["torque_constant_nm_a"] = [float(k) for k in kt_nm_a]

    update_config_file(path, put)


def _servo_line(f: dict[str, Any], datasheet_kt_nm_a: float) -> str:
    refused = f": refused, {f['problem']}" if f["problem"] else ""
    span = f"torques spanned {f['torque_span_nm']:.3f} N·m over {f['reads']} reads"
    return (f"servo {f['id']}: K_t {f['kt_nm_a']:.4f} ± {f['kt_std_nm_a']:.4f} N·m/A "
            f"(datasheet {datasheet_kt_nm_a:.4f}), offset {f['offset_a'] * 1e3:.1f} mA, "
            f"{span}{refused}")  # fmt: skip


def _text(report: dict[str, Any]) -> str:
    ds = report.get("datasheet_kt_nm_a", 0.0)
    out = [f"accepted: {report['accepted']}  ({report.get('duration_s', 0.0):.1f} s)"]
    out += [_servo_line(f, ds) for f in report.get("servos", [])]
    if "written_to_config" in report:
        out.append(f"written to {report['written_to_config']}")
    if "fault" in report:
        out.append(f"stopped: {report['fault']} (the arm held, the RAM values found put back)")
    return "\n".join(out)


def _wait_for_mass(text: str) -> None:
    print(f"servos calibrate-force: {text}", file=sys.stderr, flush=True)
    if not sys.stdin.readline():
        raise EOFError("stdin closed while waiting for the mass")


def _run(args: argparse.Namespace) -> int:
    from companion.config import working_pose_of
    from kinematics import transforms as tf
    from kinematics.dynamics import GRAVITY_M_S2

    from .force_cal import ForceCalibrator, ForceCalSettings
    from .tune_cli import run_and_report

    prog = "delta-companion servos calibrate-force"
    cfg = load_config_or_none(prog, args.config)
    limits = (
        ("--box-m", args.box_m, 0.01, 0.06), ("--speed-m-s", args.speed_m_s, 0.005, 0.1),
        ("--mass-kg", args.mass_kg, 0.0, 1.0), ("--torque-cap-nm", args.torque_cap_nm, 0.2, 3.0),
        ("--max-rel-std", args.max_rel_std, 0.001, 0.5),
    )  # fmt: skip
    if cfg is None or not ranges_ok(prog, limits):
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
    bus = open_bus_or_none(prog, port, baud, args.timeout)
    if bus is None:
        return 2
    log = (lambda m: print(f"servos calibrate-force: {m}", file=sys.stderr)) if args.verbose \
        else (lambda m: None)  # fmt: skip
    cal = ForceCalibrator(bus, settings, wait_for_mass=_wait_for_mass, log=log)
    return run_and_report(
        bus, cal.run, args.write_config,
        lambda path, rep: write_kt_to_config(path, rep["torque_constant_nm_a"]), args.json, _text,
    )  # fmt: skip


def register(servos: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    what = "measure each servo's torque constant (N·m/A) from the arm's weight in place"
    sp = servos.add_parser("calibrate-force", help=what, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_bus_args(sp, "K_t")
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
