"""The simulated XM430 chain for a real-SITL flight, in its own process (a ground station
parsing an autopilot's full stream set in the same interpreter starves the chain's pty
thread: status packets then miss the companion's 200 Hz deadlines).

``python -m sitl.real.servos THETA_CSV``: the three servos loaded by the arm on a pty
(prints ``{"port": "/dev/pts/N"}``), and the true, unquantised joint angles sampled at
200 Hz into THETA_CSV (``t_s`` host monotonic, ``theta1..3`` thesis θ in rad = servo angle
− π, the driver's default zero), flushed every 0.5 s, until SIGTERM/SIGINT.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "read_theta"]

RATE_HZ = 200.0


def read_theta(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(host s, (N, 3) θ rad) from a THETA_CSV."""
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if a.shape[0] < 2:
        raise ValueError(f"{path}: fewer than 2 joint-angle samples")
    return a[:, 0], a[:, 1:4]


def main(argv: list[str] | None = None) -> int:
    from sitl.servos.arm_load import make_arm_load
    from sitl.servos.chain import SimulatedServoChain

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m sitl.real.servos THETA_CSV", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    chain = SimulatedServoChain((1, 2, 3), baudrate=4_000_000, load_torque_fn=make_arm_load())
    chain.start()
    try:
        with open(args[0], "w", encoding="ascii") as f:
            f.write("t_s,theta1,theta2,theta3\n")
            sys.stdout.write(json.dumps({"port": chain.port}) + "\n")
            sys.stdout.flush()
            period = 1.0 / RATE_HZ
            nxt = time.monotonic()
            last_flush = nxt
            while not stop.is_set():
                pos = chain.true_positions_rad()
                now = time.monotonic()
                f.write(f"{now:.6f}," + ",".join(f"{a - math.pi:.7f}" for a in pos) + "\n")
                if now - last_flush > 0.5:
                    f.flush()
                    last_flush = now
                nxt += period
                if nxt < now - 1.0:
                    nxt = now
                stop.wait(max(0.0, nxt - time.monotonic()))
    finally:
        chain.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
