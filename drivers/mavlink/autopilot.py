"""The autopilot's state as the link sees it: who it is, the streams asked and achieved.

Identity
    Latches the first HEARTBEAT whose autopilot field is not MAV_AUTOPILOT_INVALID and whose
    type is not a GCS (ArduPilot or PX4 detected from it); with ``autopilot_system_id`` only
    that system's.

Streams
    Asks for the configured rates with MAV_CMD_SET_MESSAGE_INTERVAL (REQUEST_DATA_STREAM if
    that is refused or never acknowledged) and asks again every ``reask_s`` for any stream
    arriving at less than half its rate. A DENIED: half the rate (down to 50 Hz), then the
    message's alternative (:data:`ALTERNATIVE`), then one STATUSTEXT. Never a whole
    REQUEST_DATA_STREAM group at another rate.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from drivers.mavlink import ids
from drivers.mavlink.ids import MSG_IDS

__all__ = ["AutopilotState", "RateStatus", "DEFAULT_RATES_HZ", "RATE_MESSAGES", "STREAM_OF"]

# the link's one logger (configurations and tests name it)
log = logging.getLogger(__name__)

DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE_QUATERNION": 100.0,
    "LOCAL_POSITION_NED": 50.0,
    "HIGHRES_IMU": 100.0,
    "EXTENDED_SYS_STATE": 2.0,
}

# REQUEST_DATA_STREAM fallback: which MAV_DATA_STREAM carries each message (ArduPilot).
STREAM_OF = {
    "ATTITUDE_QUATERNION": ids.MAV_DATA_STREAM_EXTRA1,
    "ATTITUDE": ids.MAV_DATA_STREAM_EXTRA1,
    "LOCAL_POSITION_NED": ids.MAV_DATA_STREAM_POSITION,
    "ODOMETRY": ids.MAV_DATA_STREAM_POSITION,
    "HIGHRES_IMU": ids.MAV_DATA_STREAM_RAW_SENSORS,
    "SCALED_IMU": ids.MAV_DATA_STREAM_RAW_SENSORS,
    "RAW_IMU": ids.MAV_DATA_STREAM_RAW_SENSORS,
    "EXTENDED_SYS_STATE": ids.MAV_DATA_STREAM_EXTENDED_STATUS,
}
# The messages whose rate the link can ask for ([autopilot.rates_hz] names).
RATE_MESSAGES = frozenset(STREAM_OF)

# A message's own alternative, asked when the autopilot answers DENIED for it (ArduPilot
# has no ODOMETRY stream; ATTITUDE is ArduPilot's default attitude; SCALED_IMU its IMU).
ALTERNATIVE = {
    "ODOMETRY": "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION": "ATTITUDE",
    "HIGHRES_IMU": "SCALED_IMU",
}

_FLAVOUR = {ids.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", ids.MAV_AUTOPILOT_PX4: "px4"}


@dataclass(frozen=True, slots=True)
class RateStatus:
    """One configured stream: ``name``/``requested_hz`` as configured; ``message``/``asked_hz``
    what is asked for now (another message or a lower rate after a DENIED); ``measured_hz``
    what arrives (the achieved rate, over the last 2 s); ``state``: "asking", "ok" (at least
    half the asked rate arrives), "denied" (the autopilot refused it and its alternative, or
    the alternative is configured already), "gave_up" (asked ``max_requests`` times, never
    arrived at half the rate)."""

    name: str
    requested_hz: float
    measured_hz: float
    requests_sent: int
    method: str  # "interval", "data_stream"
    message: str = ""
    asked_hz: float = 0.0
    state: str = "asking"


class _RateTracker:
    def __init__(self, name: str, hz: float) -> None:
        self.name = name
        self.hz = hz
        self.msg = name  # the message asked for now (an alternative after a DENIED)
        self.ask_hz = hz
        self.arrivals: deque[float] = deque(maxlen=max(8, int(hz * 2) + 2))
        self.requests = 0
        self.total_requests = 0
        self.last_request_s = -math.inf
        self.method = "interval"
        self.acked = False
        self.state = "asking"
        self.reported = False  # the achieved rate was logged once

    def measured_hz(self, now: float, window_s: float = 2.0) -> float:
        # arrivals are rx stamps of one monotonic clock, hence sorted: a bisection, not a scan
        # of up to 2 s of samples (22 µs at 250 Hz, every 10 ms, in the receive loop)
        n = len(self.arrivals) - bisect.bisect_left(self.arrivals, now - window_s)
        return n / window_s


class AutopilotState:
    """Identity and streams of the autopilot (see module docstring).

    ``send(fn, *args)`` calls ``conn.mav.<fn>`` (errors logged, not raised); ``clock`` is the
    link's. ``on_streams_changed()`` fires when a DENIED switched a stream to another
    message (the link rebuilds its decoders: they count arrivals per message id).
    """

    def __init__(
        self,
        rates_hz: Mapping[str, float],
        *,
        clock: Callable[[], float],
        send: Callable[..., None],
        autopilot_system_id: int | None = None,
        reask_s: float = 1.0,
        on_streams_changed: Callable[[], None] = lambda: None,
    ) -> None:
        for name, hz in rates_hz.items():
            if name not in STREAM_OF or not (0 < hz <= 1000):
                raise ValueError(
                    f"rates_hz[{name!r}]={hz}: need one of {sorted(STREAM_OF)} "
                    "at a rate in (0, 1000] Hz"
                )
        self.clock = clock
        self._send = send
        self.reask_s = reask_s
        self.max_requests = 5
        self.on_streams_changed = on_streams_changed
        self.system_id: int | None = autopilot_system_id
        self.component_id: int | None = None
        self.autopilot: str | None = None
        self._forced_sysid = autopilot_system_id is not None
        self.last_hb_s: float | None = None
        self.rates = {n: _RateTracker(n, hz) for n, hz in rates_hz.items()}
        self.id_to_rate = {MSG_IDS[n]: r for n, r in self.rates.items()}
        self._asked: deque[tuple[_RateTracker, float]] = deque()  # SET_MESSAGE_INTERVAL sent

    # ---- identity ------------------------------------------------------------------------
    @property
    def found(self) -> bool:
        return self.system_id is not None and self.component_id is not None

    def heartbeat(self, msg: Any, rx: float, sys_id: int, comp_id: int, from_ap: bool) -> bool:
        """A HEARTBEAT: True if it is the autopilot's (latched now or before; its time is
        kept), False for anyone else's."""
        if not from_ap:
            if self.component_id is not None or msg.autopilot == ids.MAV_AUTOPILOT_INVALID:
                return False
            if msg.type == ids.MAV_TYPE_GCS or (self._forced_sysid and sys_id != self.system_id):
                return False
            self.system_id, self.component_id = sys_id, comp_id
            self.autopilot = _FLAVOUR.get(msg.autopilot, "other")
            log.info("autopilot %s at %d/%d", self.autopilot, sys_id, comp_id)
        self.last_hb_s = rx
        return True

    def last_heard_s(self) -> float:
        """When the autopilot was last heard: its latest HEARTBEAT or the latest frame of a
        requested stream from it (their arrival times are kept for the rate check anyway).
        A 1 Hz heartbeat alone is fragile: when a flood fills the socket and the kernel
        drops most datagrams, two lost heartbeats in a row would be a "link loss" while
        the pose still arrives at 100 Hz."""
        heard = self.last_hb_s
        assert heard is not None
        for r in self.rates.values():
            a = r.arrivals
            if a and a[-1] > heard:
                heard = a[-1]
        return heard

    # ---- streams -------------------------------------------------------------------------
    def arrivals_by_id(self) -> dict[int, deque[float]]:
        """Message id → the arrivals deque of the stream asked as that message now."""
        return {mid: r.arrivals for mid, r in self.id_to_rate.items()}

    def rate_status(self) -> list[RateStatus]:
        now = self.clock()
        out = []
        for r in self.rates.values():
            hz = r.measured_hz(now)
            state = "ok" if r.state == "asking" and hz >= 0.5 * r.ask_hz else r.state
            out.append(
                RateStatus(
                    r.name, r.hz, hz, r.total_requests, r.method, r.msg, r.ask_hz, state
                )  # fmt: skip
            )
        return out

    def regained(self) -> None:
        """The link came back: the autopilot may have rebooted, ask for everything again."""
        for r in self.rates.values():
            r.last_request_s = -math.inf
            r.requests = 0
            if r.state == "gave_up":
                r.state = "asking"

    def ack(self, m: Any) -> bool:
        """A COMMAND_ACK from the autopilot: True if it answered a rate request."""
        if m.command != ids.MAV_CMD_SET_MESSAGE_INTERVAL:
            return False
        if m.get_srcSystem() != self.system_id:
            return False
        # COMMAND_ACK does not say which message: the oldest request still unanswered (the
        # autopilot answers in order; a request older than 1 s counts as lost)
        now = self.clock()
        while self._asked and now - self._asked[0][1] > 1.0:
            self._asked.popleft()
        if not self._asked:
            return True
        r = self._asked.popleft()[0]
        if m.result == ids.MAV_RESULT_ACCEPTED:
            if not r.acked and (r.msg, r.ask_hz) != (r.name, r.hz):
                self._notice(f"{r.name} {r.hz:g} Hz denied; {r.msg} {r.ask_hz:g} Hz")
            r.acked = True
        elif m.result == ids.MAV_RESULT_DENIED:  # a lower rate, then the message's alternative
            self._denied(r)
        elif m.result == ids.MAV_RESULT_UNSUPPORTED:  # (the command): the old protocol
            r.method = "data_stream"
            r.last_request_s = -math.inf
        return True

    def _denied(self, r: _RateTracker) -> None:
        """The autopilot refused (r.msg, r.ask_hz): ask half the rate (down to 50 Hz), then
        the message's alternative at the configured rate, then stop with one STATUSTEXT.
        Never a whole REQUEST_DATA_STREAM group at another rate."""
        r.requests = 0
        r.last_request_s = -math.inf
        r.acked = False
        if r.ask_hz > 50.0:
            r.ask_hz = max(50.0, r.ask_hz / 2.0)
            return
        alt = ALTERNATIVE.get(r.msg)
        if alt is not None and r.msg == r.name:
            if alt in self.rates or any(x.msg == alt for x in self.rates.values()):
                r.state = "denied"
                self._notice(f"{r.name} denied by the autopilot; {alt} is used")
                return
            r.msg, r.ask_hz = alt, r.hz
            self.id_to_rate = {MSG_IDS[x.msg]: x for x in self.rates.values()}
            r.arrivals.clear()
            self.on_streams_changed()
            return
        r.state = "denied"
        what = r.name if r.msg == r.name else f"{r.name} and {r.msg}"
        self._notice(f"{what} denied by the autopilot")

    def _notice(self, text: str) -> None:
        """A WARNING in the log and one STATUSTEXT (severity WARNING) to the GCS."""
        log.warning("autopilot streams: %s", text)
        self._send(
            "statustext_send", ids.MAV_SEVERITY_WARNING, text.encode("ascii", "replace")[:50]
        )

    def request_rates(self, now: float) -> None:
        for r in self.rates.values():
            if r.state == "gave_up" and r.measured_hz(now) >= 0.5 * r.ask_hz:
                # it came after all: ArduPilot accepts LOCAL_POSITION_NED's interval at boot
                # but sends none until its EKF has an origin, tens of seconds later
                r.state, r.reported = "asking", False
                r.last_request_s = min(r.last_request_s, now - 3.0)  # said below, at once
            if r.state != "asking":
                continue
            # over the time since the last request when shorter than 2 s: a stream that
            # started 1 s ago is not at half its rate
            achieved = r.measured_hz(now, min(2.0, max(0.25, now - r.last_request_s)))
            if achieved >= 0.5 * r.ask_hz and r.requests > 0:
                if not r.reported and now - r.last_request_s >= 3.0:
                    # the achieved rate, once (PX4 SIH gives 200 Hz asked as ~123 Hz)
                    r.reported = True
                    log.info(
                        "autopilot stream %s: asked %g Hz, arrives at %.1f Hz",
                        r.msg, r.ask_hz, achieved,
                    )  # fmt: skip
                continue
            if now - r.last_request_s < self.reask_s:
                continue
            if r.requests >= self.max_requests:
                r.state = "gave_up"
                self._notice(f"{r.msg} asked {r.ask_hz:g} Hz, gets {achieved:.0f} Hz")
                continue
            if r.method == "interval" and r.requests >= 3 and not r.acked:
                r.method = "data_stream"  # never acknowledged: try the old protocol
            r.last_request_s = now
            r.requests += 1
            r.total_requests += 1
            if r.method == "interval":
                self._asked.append((r, now))
                self._send(
                    "command_long_send",
                    self.system_id,
                    self.component_id,
                    ids.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    float(MSG_IDS[r.msg]),
                    1e6 / r.ask_hz,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            else:
                self._send(
                    "request_data_stream_send",
                    self.system_id,
                    self.component_id,
                    STREAM_OF.get(r.msg, 0),
                    max(1, int(round(r.ask_hz))),
                    1,
                )
