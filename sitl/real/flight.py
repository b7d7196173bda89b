"""The ground station's side of a real-SITL flight, on pymavlink, in one thread.

``Gcs.pump(s)`` keeps the link going for s seconds: a HEARTBEAT a second, a TIMESYNC request
every 0.2 s (answers → ``timesync``: host send/receive and FC time, for ``clock.fit_clock``),
the wind schedule (ArduPilot: SIM_WIND_SPD/DIR set every 1–2 s), and it records the
autopilot's heartbeat, altitude, STATUSTEXT and every COMMAND_ACK. ``command`` sends a
COMMAND_LONG (re-sent every 0.5 s) and returns (MAV_RESULT or -1, seconds from the first send
to the ACK).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Gcs", "WindSchedule", "FlightError", "CommandRecord"]

MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
ARDUCOPTER_GUIDED = 4
MSG_LOCAL_POSITION_NED = 32
MSG_HEARTBEAT_ARMED = 128


class FlightError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class CommandRecord:
    target_component: int
    command: int
    result: int
    latency_s: float  # first send → ACK (inf when none came)
    sends: int


class WindSchedule:
    """ArduPilot SITL's mean wind re-drawn every 1–2 s: speed 5 ± 1 m/s (uniform), direction
    a seeded base ± 20° (normal, clipped at 45°); a seeded numpy Generator."""

    def __init__(self, seed: int, speed_m_s: float = 5.0, spread_m_s: float = 1.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.speed_m_s = speed_m_s
        self.spread_m_s = spread_m_s
        self.base_dir_deg = float(self.rng.uniform(0.0, 360.0))
        self.next_s = 0.0
        self.changes: list[tuple[float, float, float]] = []  # (host s, speed, dir)

    def due(self, now_s: float) -> tuple[float, float] | None:
        if now_s < self.next_s:
            return None
        self.next_s = now_s + float(self.rng.uniform(1.0, 2.0))
        spd = self.speed_m_s + float(self.rng.uniform(-self.spread_m_s, self.spread_m_s))
        d = self.base_dir_deg + float(np.clip(self.rng.normal(0.0, 20.0), -45.0, 45.0))
        d %= 360.0
        self.changes.append((now_s, spd, d))
        return spd, d


@dataclass
class _State:
    armed: bool = False
    custom_mode: int = 0
    heard_s: float = 0.0
    alt_m: float = math.nan  # −z of LOCAL_POSITION_NED
    arm_heard_s: float = 0.0
    statustext: list[tuple[float, int, str]] = field(default_factory=list)


class Gcs:
    def __init__(self, url: str, *, connect_timeout_s: float = 60.0) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        end = time.monotonic() + connect_timeout_s
        while True:
            try:
                # pymavlink prints its tcp retries on stdout: keep stdout for the summary
                with contextlib.redirect_stdout(sys.stderr):
                    self.conn = mavutil.mavlink_connection(
                        url, source_system=255, source_component=190, autoreconnect=True
                    )
                break
            except OSError as e:  # tcp: the SITL is not listening yet
                if time.monotonic() > end:
                    raise FlightError(f"cannot connect to {url}: {e}") from e
                time.sleep(0.5)
        self.target_system = 1
        self.state = _State()
        self.timesync: list[tuple[float, float, float]] = []  # (send s, recv s, fc s)
        self._ts_pending: dict[int, float] = {}
        self._next_hb = 0.0
        self._next_ts = 0.0
        self.wind: WindSchedule | None = None
        self.acks: list[tuple[float, int, int, int]] = []  # (recv s, compid, command, result)
        self.commands: list[CommandRecord] = []

    # ---- the link ----------------------------------------------------------------------

    def _periodic(self, now: float) -> None:
        mav = self.conn.mav
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, ACTIVE
        if now >= self._next_ts:
            self._next_ts = now + 0.2
            ts1 = time.monotonic_ns()
            self._ts_pending[ts1] = time.monotonic()
            if len(self._ts_pending) > 50:
                self._ts_pending.pop(next(iter(self._ts_pending)))
            mav.timesync_send(0, ts1)
        if self.wind is not None:
            w = self.wind.due(now)
            if w is not None:
                self.param_set("SIM_WIND_SPD", w[0])
                self.param_set("SIM_WIND_DIR", w[1])

    def _handle(self, m: Any, now: float) -> None:
        t = m.get_type()
        src, comp = m.get_srcSystem(), m.get_srcComponent()
        if t == "TIMESYNC":
            # answers only from the autopilot itself (PX4 forwards other components' ones)
            if m.tc1 != 0 and src == self.target_system and comp == 1:
                sent = self._ts_pending.pop(int(m.ts1), None)
                if sent is not None:
                    self.timesync.append((sent, now, m.tc1 * 1e-9))
        elif t == "HEARTBEAT":
            if comp == 1 and m.type not in (6, 18):  # the autopilot (not a GCS, not the arm)
                self.target_system = src
                self.state.armed = bool(m.base_mode & MSG_HEARTBEAT_ARMED)
                self.state.custom_mode = int(m.custom_mode)
                self.state.heard_s = now
            elif comp == 25:
                self.state.arm_heard_s = now
        elif t == "LOCAL_POSITION_NED" and comp == 1:
            self.state.alt_m = -float(m.z)
        elif t == "STATUSTEXT":
            self.state.statustext.append((now, comp, str(m.text)))
        elif t == "COMMAND_ACK":
            self.acks.append((now, comp, int(m.command), int(m.result)))

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            self._periodic(now)
            if now >= end:
                return
            m = self.conn.recv_match(blocking=True, timeout=min(end - now, 0.05))
            while m is not None:
                self._handle(m, time.monotonic())
                m = self.conn.recv_match(blocking=False)

    def wait(self, what: str, cond: Any, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise FlightError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.pump(0.1)

    def param_set(self, name: str, value: float) -> None:
        self.conn.mav.param_set_send(self.target_system, 1, name.encode(), float(value), 9)

    def command(
        self, comp: int, cmd: int, params: list[float], timeout_s: float = 3.0
    ) -> CommandRecord:
        p = (list(params) + [0.0] * 7)[:7]
        t0 = time.monotonic()
        end = t0 + timeout_s
        next_send = t0
        sends = 0
        seen = len(self.acks)
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_send:
                self.conn.mav.command_long_send(self.target_system, comp, cmd, sends, *p)
                sends += 1
                next_send = now + 0.5
            self.pump(0.01)
            for t_ack, c, command, result in self.acks[seen:]:
                if c == comp and command == cmd and result != 5:  # 5 IN_PROGRESS: wait on
                    rec = CommandRecord(comp, cmd, result, t_ack - t0, sends)
                    self.commands.append(rec)
                    return rec
            seen = len(self.acks)
        rec = CommandRecord(comp, cmd, -1, math.inf, sends)
        self.commands.append(rec)
        return rec

    def request_interval(self, msg_id: int, hz: float) -> None:
        self.command(1, MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, 1e6 / hz])

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001
            pass

    # ---- flying ------------------------------------------------------------------------

    def arm_and_take_off(self, autopilot: str, alt_m: float, timeout_s: float = 150.0) -> float:
        """Arm (retried until the EKF lets it) and take off to alt_m; the seconds it took."""
        t0 = time.monotonic()
        end = t0 + timeout_s
        self.wait("the autopilot's heartbeat", lambda: self.state.heard_s > 0, 60.0)
        self.request_interval(MSG_LOCAL_POSITION_NED, 10.0)
        if autopilot == "px4-sitl":
            self.param_set("MIS_TAKEOFF_ALT", alt_m)
        while True:
            if autopilot == "ardupilot-sitl":
                self.command(1, MAV_CMD_DO_SET_MODE, [1, ARDUCOPTER_GUIDED])
            r = self.command(1, MAV_CMD_COMPONENT_ARM_DISARM, [1])
            if r.result == 0:
                break
            if time.monotonic() > end:
                raise FlightError(f"the autopilot never accepted arming ({self._last_text()})")
            self.pump(2.0)
        r = self.command(
            1, MAV_CMD_NAV_TAKEOFF, [0, 0, 0, math.nan, math.nan, math.nan, alt_m]
            if autopilot == "ardupilot-sitl" else [0, 0, 0, math.nan, math.nan, math.nan, math.nan]
        )  # fmt: skip
        if r.result != 0:
            raise FlightError(f"takeoff refused (MAV_RESULT {r.result}; {self._last_text()})")
        self.wait(f"{alt_m:.0f} m", lambda: self.state.alt_m >= 0.9 * alt_m, 60.0)
        return time.monotonic() - t0

    def land(self, timeout_s: float = 90.0) -> None:
        self.command(1, MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, 0])
        self.wait("landing and disarming", lambda: not self.state.armed, timeout_s)

    def _last_text(self) -> str:
        return " | ".join(t for _, _, t in self.state.statustext[-3:]) or "no STATUSTEXT"
