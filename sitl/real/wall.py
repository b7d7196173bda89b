"""A simulated wall beside the simulated servo chain of a real-SITL flight, placed in the
autopilot's own true world (ArduPilot SITL's live SIM_STATE).

``LiveTruth`` reads SIM_STATE (message 108) on a link of its own (ArduPilot SERIAL2, tcp
5763), asked for at ``rate_hz`` with MAV_CMD_SET_MESSAGE_INTERVAL: the true attitude (q1..q4,
NED from FRD, w,x,y,z), velocity (vn, ve, vd, m/s) and position (lat_int/lon_int in 1e-7°,
alt in m). Its horizontal position is quantised to 1e-7° (≈ 1.1 cm north, 0.9 cm east at
the SITL's home): the position used is the true velocity integrated over the host's arrival
times, pulled toward the quantised fix with a time constant of ``fix_tau_s`` (the
quantisation's ±5 mm then averages out); down is −alt, which ArduPilot 4.6 SITL sends in
1 cm steps, smoothed the same way. NED is a flat-earth frame about the first fix
(ArduPilot's 1e-7° = 0.011131884502145034 m, longitude scaled by cos lat). ``pose(t)``
extrapolates the last sample to host time t with its velocity.

``Wall`` places a ``sitl.contact.Surface`` ``ahead_m`` beyond the true plate along the
drone's true heading (horizontal, normal back toward the drone), and is the chain's
``load_torque_fn``: the arm's own load (``sitl.servos.arm_load``) plus the contact's joint
torques (``sitl.arm_contact.ArmContact``: −Jᵀ F at every 0.5 ms sub-step, the drone's pose
refreshed every 2 ms). The reaction on the drone is not applied: ArduPilot SITL takes no
external force from outside (2 N at the plate against a ~1.5 kg copter in 5 m/s wind).
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["LiveTruth", "Wall", "LOCATION_SCALING_M"]

LOCATION_SCALING_M = 0.011131884502145034  # m per 1e-7 degree of latitude (ArduPilot's)
MSG_SIM_STATE = 108
MAV_CMD_SET_MESSAGE_INTERVAL = 511

Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Pose = tuple[tuple[float, float, float], tuple[float, float, float], Mat3, float]


def _rot(q: Sequence[float]) -> Mat3:
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


class LiveTruth:
    """The SITL's true pose, live (module docstring); ``pose(t)`` or None before the first."""

    def __init__(
        self, url: str, *, rate_hz: float = 100.0, fix_tau_s: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:  # fmt: skip
        self.url = url
        self.rate_hz = rate_hz
        self.fix_tau_s = fix_tau_s
        self.clock = clock
        self.samples = 0
        self._origin: tuple[int, int, float] | None = None
        self._cos_lat = 1.0
        self._last: tuple[float, list[float], tuple[float, float, float], Mat3, float] | None
        self._last = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error = ""

    def start(self) -> LiveTruth:
        self._thread = threading.Thread(target=self._run, name="live-truth", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=3.0)

    def pose(self, t_s: float) -> Pose | None:
        """(position NED m, velocity NED m/s, R_ned_from_frd, yaw rad) at host time t_s."""
        last = self._last
        if last is None:
            return None
        t0, p, v, r, yaw = last
        dt = min(max(t_s - t0, 0.0), 0.1)
        return (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt), v, r, yaw

    def _ned(self, lat: int, lon: int, alt_m: float) -> tuple[float, float, float]:
        assert self._origin is not None
        lat0, lon0, alt0 = self._origin
        return ((lat - lat0) * LOCATION_SCALING_M,
                (lon - lon0) * LOCATION_SCALING_M * self._cos_lat, -(alt_m - alt0))  # fmt: skip

    def feed(self, now_s: float, m: Any) -> None:
        """One SIM_STATE received at host time now_s."""
        lat, lon = int(m.lat_int), int(m.lon_int)
        if lat == 0 and lon == 0:  # a MAVLink 1 frame (no extensions): the float fields
            lat, lon = int(round(m.lat)), int(round(m.lon))
        if self._origin is None:
            self._origin = (lat, lon, float(m.alt))
            self._cos_lat = math.cos(math.radians(lat * 1e-7))
        fix = self._ned(lat, lon, float(m.alt))
        v = (float(m.vn), float(m.ve), float(m.vd))
        r = _rot((m.q1, m.q2, m.q3, m.q4))
        last = self._last
        if last is None:
            p = list(fix)
        else:
            t0, p0, v0, _, _ = last
            dt = min(max(now_s - t0, 0.0), 0.1)
            a = min(1.0, dt / self.fix_tau_s)
            p = [p0[i] + 0.5 * (v0[i] + v[i]) * dt for i in range(3)]
            p = [p[i] + a * (fix[i] - p[i]) for i in range(3)]
        self._last = (now_s, p, v, r, float(m.yaw))
        self.samples += 1

    def _run(self) -> None:
        from pymavlink import mavutil

        conn = None
        end = self.clock() + 60.0
        while conn is None and not self._stop.is_set():
            try:
                with contextlib.redirect_stdout(sys.stderr):  # pymavlink's tcp retries
                    conn = mavutil.mavlink_connection(
                        self.url, source_system=254, source_component=191, autoreconnect=True
                    )
            except OSError as e:
                if self.clock() > end:
                    self.error = f"cannot connect to {self.url}: {e}"
                    return
                time.sleep(0.5)
        assert conn is not None
        next_hb = 0.0
        next_req = 0.0
        try:
            while not self._stop.is_set():
                now = self.clock()
                if now >= next_hb:
                    next_hb = now + 1.0
                    conn.mav.heartbeat_send(6, 8, 0, 0, 4)
                # asked again until it flows (ArduPilot answers a link once it heard it)
                if now >= next_req and self.samples == 0:
                    next_req = now + 1.0
                    us = 1e6 / self.rate_hz
                    conn.mav.command_long_send(
                        1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_SIM_STATE, us, 0, 0, 0, 0, 0
                    )
                m = conn.recv_match(type="SIM_STATE", blocking=True, timeout=0.1)
                if m is not None:
                    self.feed(self.clock(), m)
        finally:
            conn.close()


class Wall:
    """The chain's load: the arm's own plus a wall's, once ``place`` put one (module
    docstring). ``record()`` is the contact's state for the log."""

    POSE_PERIOD_S = 0.002

    def __init__(self, truth: LiveTruth, clock: Callable[[], float] = time.monotonic) -> None:
        from kinematics.geometry import THESIS_GEOMETRY
        from sitl.harness import MOUNT_FRD_M, Q_FRD_FROM_BASE
        from sitl.servos.arm_load import make_arm_load

        self.truth = truth
        self.clock = clock
        self.geometry = THESIS_GEOMETRY
        self.mount_frd_m = MOUNT_FRD_M
        self.r_frd_from_base = _rot(Q_FRD_FROM_BASE)
        self.arm_load = make_arm_load()
        self.contact: Any = None  # sitl.arm_contact.ArmContact once placed
        self._t_pose = -math.inf
        self.plate_ned_m: tuple[float, float, float] | None = None

    def plate_ned(self, theta_rad: Sequence[float], pose: Pose) -> tuple[float, float, float]:
        """The true plate (NED, m): p + R·(o + R_fb·FK(θ))."""
        from kinematics.fk import fk

        p_base = fk(self.geometry, theta_rad)
        rb = self.r_frd_from_base
        o = self.mount_frd_m
        r_frd = [sum(rb[i][j] * p_base[j] for j in range(3)) + o[i] for i in range(3)]
        p, _, r, _ = pose
        return tuple(p[i] + sum(r[i][j] * r_frd[j] for j in range(3)) for i in range(3))  # type: ignore[return-value]

    def place(self, theta_rad: Sequence[float], ahead_m: float, **surface: float) -> dict[str, Any]:
        """A wall ``ahead_m`` beyond the true plate along the true heading; its description."""
        from sitl.arm_contact import ArmContact
        from sitl.contact import Surface

        pose = self.truth.pose(self.clock())
        if pose is None:
            raise RuntimeError(f"no SIM_STATE from {self.truth.url} {self.truth.error}".strip())
        yaw = pose[3]
        d = (math.cos(yaw), math.sin(yaw), 0.0)
        plate = self.plate_ned(theta_rad, pose)
        point = tuple(plate[i] + ahead_m * d[i] for i in range(3))
        s = Surface(point_ned_m=point, normal_ned=(-d[0], -d[1], 0.0), radius_m=5.0,  # type: ignore[arg-type]
                    **surface)  # fmt: skip
        self._t_pose = -math.inf
        self.contact = ArmContact([s], self.geometry, self.mount_frd_m, self.r_frd_from_base)
        return {"direction_ned": d, "plate_ned_m": plate, "point_ned_m": point,
                "stiffness_n_m": s.stiffness_n_m, "damping_n_s_m": s.damping_n_s_m,
                "friction": s.friction}  # fmt: skip

    def remove(self) -> None:
        self.contact = None

    def load(self, pos: Sequence[float], vel: Sequence[float], acc: Sequence[float]) -> Any:
        """``load_torque_fn`` (servo-frame angles: θ = angle − π, the driver's default zero)."""
        tau = list(self.arm_load(pos, vel, acc))
        c = self.contact
        if c is None:
            return tau
        th = [a - math.pi for a in pos]
        now = self.clock()
        if now - self._t_pose >= self.POSE_PERIOD_S:
            pose = self.truth.pose(now)
            if pose is None:
                return tau
            self._t_pose = now
            c.begin_step(pose[0], pose[1], pose[2], th)
        ct = c.joint_torques_nm(th, vel, now - self._t_pose)  # the drone moved on since
        from sitl.servos.arm_load import MAX_LOAD_NM

        return [min(MAX_LOAD_NM, max(-MAX_LOAD_NM, t + x)) for t, x in zip(tau, ct, strict=True)]

    def record(self) -> tuple[float, ...] | None:
        """(F on the plate NED N ×3, depth m, in contact 0/1) or None without a wall."""
        c = self.contact
        if c is None:
            return None
        return (*c.force_ned_n, c.depth_m, 1.0 if c.in_contact else 0.0)
