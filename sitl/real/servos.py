"""The simulated XM430 chain for a real-SITL flight, in its own process (a ground station
parsing an autopilot's full stream set in the same interpreter starves the chain's pty
thread: status packets then miss the companion's 200 Hz deadlines).

``python -m sitl.real.servos THETA_CSV``: the three servos loaded by the arm on a pty
(prints ``{"port": "/dev/pts/N"}``), and the true, unquantised joint angles sampled at
200 Hz into THETA_CSV (``t_s`` host monotonic, ``theta1..3`` thesis θ in rad = servo angle
− π, the driver's default zero), flushed every 0.5 s, until SIGTERM/SIGINT.

``… THETA_CSV --truth-url URL``: a wall beside the chain (``sitl.real.wall``) in the truth
SIM_STATE gives on URL. Lines on stdin: ``{"wall": {"ahead_m": A, "stiffness_n_m": …}}``
places it (answered on stdout with its description, or ``{"error": …}``), ``{"wall": null}``
removes it; THETA_CSV then also has the contact (``f_n, f_e, f_d`` the wall's force on the
plate, NED N; ``depth_m``; ``in_contact``) and the live truth's plate (``plate_n/e/d``, m)
and drone position (``drone_n/e/d``), empty while there is no wall.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main", "read_theta", "read_contact", "CONTACT_COLUMNS"]

RATE_HZ = 200.0


def read_theta(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(host s, (N, 3) θ rad) from a THETA_CSV."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, usecols=(0, 1, 2, 3))
    if a.shape[0] < 2:
        raise ValueError(f"{path}: fewer than 2 joint-angle samples")
    return a[:, 0], a[:, 1:4]


def read_contact(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a THETA_CSV written with a wall (NaN where there was none)."""
    a = np.genfromtxt(path, delimiter=",", skip_header=1, ndmin=2, invalid_raise=False)
    names = ("t_s", "theta1", "theta2", "theta3", *CONTACT_COLUMNS)
    if a.shape[1] != len(names):
        raise ValueError(f"{path}: not a THETA_CSV with the contact's columns")
    return {n: a[:, i] for i, n in enumerate(names)}


CONTACT_COLUMNS = ("f_n", "f_e", "f_d", "depth_m", "in_contact",
                   "plate_n", "plate_e", "plate_d", "drone_n", "drone_e", "drone_d")  # fmt: skip


def _commands(wall: Any, chain: Any) -> None:
    """The stdin lines of the module docstring, answered on stdout (a thread)."""
    for line in sys.stdin:
        try:
            spec = json.loads(line).get("wall")
            if spec is None:
                wall.remove()
                answer: dict[str, Any] = {"wall": None}
            else:
                th = [a - math.pi for a in chain.true_positions_rad()]
                answer = {"wall": wall.place(th, **spec)}
        except Exception as e:  # noqa: BLE001 - answered, the flight decides
            answer = {"error": f"{type(e).__name__}: {e}"}
        sys.stdout.write(json.dumps(answer) + "\n")
        sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    from sitl.servos.arm_load import make_arm_load
    from sitl.servos.chain import SimulatedServoChain

    args = list(sys.argv[1:] if argv is None else argv)
    url = None
    if len(args) == 3 and args[1] == "--truth-url":
        url = args.pop(2)
        args.pop(1)
    if len(args) != 1:
        print("usage: python -m sitl.real.servos THETA_CSV [--truth-url URL]", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    wall = truth = None
    if url is not None:
        from .wall import LiveTruth, Wall

        truth = LiveTruth(url).start()
        wall = Wall(truth)
    load = wall.load if wall is not None else make_arm_load()
    chain = SimulatedServoChain((1, 2, 3), baudrate=4_000_000, load_torque_fn=load)
    chain.start()
    try:
        with open(args[0], "w", encoding="ascii") as f:
            cols = ("t_s", "theta1", "theta2", "theta3") + (CONTACT_COLUMNS if wall else ())
            f.write(",".join(cols) + "\n")
            sys.stdout.write(json.dumps({"port": chain.port}) + "\n")
            sys.stdout.flush()
            if wall is not None:
                threading.Thread(target=_commands, args=(wall, chain), daemon=True).start()
            period = 1.0 / RATE_HZ
            nxt = time.monotonic()
            last_flush = nxt
            while not stop.is_set():
                pos = chain.true_positions_rad()
                now = time.monotonic()
                row = f"{now:.6f}," + ",".join(f"{a - math.pi:.7f}" for a in pos)
                if wall is not None:
                    row += _contact_row(wall, pos, now)
                f.write(row + "\n")
                if now - last_flush > 0.5:
                    f.flush()
                    last_flush = now
                nxt += period
                if nxt < now - 1.0:
                    nxt = now
                stop.wait(max(0.0, nxt - time.monotonic()))
    finally:
        chain.close()
        if truth is not None:
            truth.stop()
    return 0


def _contact_row(wall: Any, pos: tuple[float, ...], now: float) -> str:
    rec = wall.record()
    pose = wall.truth.pose(now)
    if rec is None or pose is None:
        return "," * len(CONTACT_COLUMNS)
    try:
        plate = wall.plate_ned([a - math.pi for a in pos], pose)
    except (ValueError, ArithmeticError):  # FK infeasible (homing)
        return "," * len(CONTACT_COLUMNS)
    vals = (*rec, *plate, *pose[0])
    return "," + ",".join(f"{v:.6f}" for v in vals)


if __name__ == "__main__":
    sys.exit(main())
