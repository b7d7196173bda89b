"""Test helpers that keep something going on a thread while a test runs.

- :func:`repeating`: call a step over and over until the block ends; what it raised is
  re-raised at the end (a background failure fails the test, not silently the thread).
- :func:`streaming_imu`: a simulated MTi fed a sample every 5 ms (still and level unless
  told otherwise).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any


@contextmanager
def repeating(step: Callable[[], None], *, period_s: float = 0.0) -> Iterator[None]:
    """``step()`` again and again on a daemon thread (``period_s`` of sleep between) until
    the block ends; the first exception it raised is raised when the block ends."""
    stop = threading.Event()
    errors: list[BaseException] = []

    def run() -> None:
        try:
            while not stop.is_set():
                step()
                if period_s:
                    time.sleep(period_s)
        except BaseException as e:  # noqa: BLE001 - re-raised in the test's thread
            errors.append(e)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join(2.0)
    if errors:
        raise errors[0]


@contextmanager
def streaming_imu(
    sim: Any,
    gyro_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    accel_m_s2: Sequence[float] = (0.0, 0.0, -9.80665),
    period_s: float = 0.005,
) -> Iterator[Any]:
    """``sim`` (a ``sitl.imu.SimulatedImu``) fed ``accel_m_s2`` and ``gyro_rad_s`` (IMU
    frame) at attitude identity every ``period_s`` of its clock (at rest and level by
    default), while the block runs."""
    t = [0.0]
    gyro, accel = tuple(gyro_rad_s), tuple(accel_m_s2)

    def feed() -> None:
        sim.feed(t[0], accel, gyro, (1.0, 0.0, 0.0, 0.0))
        t[0] += period_s

    with repeating(feed, period_s=period_s):
        yield sim
