"""The autopilot link: a connection, its reader, the decode table and the autopilot's state,
assembled into one object (:class:`AutopilotLink`), as cflib's ``Crazyflie`` is.

The parts, one job a module:

- ``drivers.mavlink.connection``: URL → pymavlink transport (MAVLink 2), signing.
- ``drivers.mavlink.reader``: framing and CRC of what arrives, bounded work per read.
- ``drivers.mavlink.decode``: one decoder per message id, message fields → sample.
- ``drivers.mavlink.autopilot``: who the autopilot is, the streams asked and achieved.
- ``drivers.mavlink.timesync``: the autopilot's clock mapped onto ours.

Autopilot (:class:`AutopilotLink`)
    Latches the first HEARTBEAT whose autopilot field is not MAV_AUTOPILOT_INVALID (ArduPilot
    or PX4 detected from it), asks for the configured rates with MAV_CMD_SET_MESSAGE_INTERVAL
    (REQUEST_DATA_STREAM if that is refused or never acknowledged) and asks again every
    ``reask_s`` for any stream arriving at less than half its rate. TIMESYNC maps the
    autopilot's boot-time stamps onto the local clock (``drivers.mavlink.timesync``); until
    the first exchange, and for sources with no usable stamp, ``t_s = rx_t_s``. Samples are
    never dated after their arrival. Nothing heard from the autopilot (no HEARTBEAT and no
    frame of a requested stream) for ``link_timeout_s`` → ``link_lost``.

The pose path (:meth:`AutopilotLink.poll` on UDP)
    :meth:`MessageReader.read_samples` with the decode table's direct decoders: the
    autopilot's unsigned ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED, ODOMETRY and
    HIGHRES_IMU frames, and a mocap relay's unsigned ODOMETRY, ATT_POS_MOCAP and
    VISION_POSITION_ESTIMATE, go from the frame straight to the sample.
    ``poll(until_sample=True)`` hands the sample over as soon as its datagram is decoded,
    before the rest of the drain.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from drivers.mavlink import ids
from drivers.mavlink.autopilot import (
    DEFAULT_RATES_HZ,
    RATE_MESSAGES,
    AutopilotState,
    RateStatus,
    _RateTracker,
)
from drivers.mavlink.connection import (
    LinkError,
    enable_signing,
    load_signing_key,
    mavlink_module,
    open_connection,
)
from drivers.mavlink.decode import (
    AUTOPILOT_SAMPLE_IDS,
    BoundDecoder,
    DecodeContext,
    Sample,
    build_decoders,
    direct_table,
)
from drivers.mavlink.ids import MSG_IDS, SIGNED_ONLY_IDS
from drivers.mavlink.reader import FastMessage, MessageReader
from drivers.mavlink.timesync import TimesyncEstimator
from drivers.samples import HeartbeatSample

__all__ = [
    "LinkError",
    "open_connection",
    "enable_signing",
    "load_signing_key",
    "mavlink_module",
    "MessageReader",
    "FastMessage",
    "AutopilotLink",
    "RateStatus",
    "Sample",
    "DEFAULT_RATES_HZ",
    "RATE_MESSAGES",
    "MSG_IDS",
    "SIGNED_ONLY_IDS",
]

log = logging.getLogger(__name__)


class AutopilotLink:
    """The companion's view of the autopilot (see module docstring).

    ``conn``: from :func:`open_connection`. ``rates_hz``: message name → wanted rate.
    ``other_sink(msg, rx_t_s)`` receives every decoded message this link does not consume
    (e.g. ``ArmComponent.handle_message`` when both share one connection); ``other_ids`` are
    the ids it wants decoded (None = all). ``on_link_change(lost)`` fires on loss/regain.
    ``announce``: send a HEARTBEAT (ONBOARD_CONTROLLER) each second until the autopilot is
    found, so that peers that answer only addresses they have heard (udpout to SITL) talk;
    not when an :class:`ArmComponent` shares the connection (it sends its own heartbeat and
    marks the connection with ``delta_heartbeat_sender``).
    """

    _POSE_IDS = frozenset(
        MSG_IDS[n]
        for n in (
            "HEARTBEAT",
            "ATTITUDE",
            "ATTITUDE_QUATERNION",
            "LOCAL_POSITION_NED",
            "ODOMETRY",
            "HIGHRES_IMU",
            "SCALED_IMU",
            "RAW_IMU",
            "EXTENDED_SYS_STATE",
            "ATT_POS_MOCAP",
            "VISION_POSITION_ESTIMATE",
            "TIMESYNC",
            "COMMAND_ACK",
        )
    )

    def __init__(
        self,
        conn: Any,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        rates_hz: Mapping[str, float] | None = None,
        link_timeout_s: float = 2.0,
        autopilot_system_id: int | None = None,
        reask_s: float = 1.0,
        timesync_period_s: float = 0.5,
        other_sink: Callable[[Any, float], None] | None = None,
        other_ids: Iterable[int] | None = None,
        on_link_change: Callable[[bool], None] | None = None,
        announce: bool = True,
    ) -> None:
        if link_timeout_s <= 0:
            raise ValueError(f"link_timeout_s must be > 0, got {link_timeout_s}")
        self.conn = conn
        self.clock = clock
        self.wall_clock = wall_clock
        self.rates_hz = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self.state = AutopilotState(
            self.rates_hz,
            clock=clock,
            send=self._send,
            autopilot_system_id=autopilot_system_id,
            reask_s=reask_s,
            on_streams_changed=self._make_decoders,
        )
        self.link_timeout_s = link_timeout_s
        self.timesync_period_s = timesync_period_s
        self.other_sink = other_sink
        self.on_link_change = on_link_change
        wanted: set[int] | None = set(self._POSE_IDS)
        if other_sink is not None:
            wanted = None if other_ids is None else set(self._POSE_IDS) | set(other_ids)
        self.reader = MessageReader(
            conn, wanted_ids=wanted, clock=clock, fast_ids=AUTOPILOT_SAMPLE_IDS
        )
        self.timesync = TimesyncEstimator()
        self._lost = False
        self._ts_pending: deque[int] = deque(maxlen=16)
        self._last_ts_sent_s = -math.inf
        self.dropped_samples = 0
        self._next_service_s = -math.inf
        self.announce = announce
        self._next_announce_s = -math.inf
        self._early_ok = True  # the last poll drained the socket (see poll)
        self._decoders: dict[int, BoundDecoder] = {}
        # frame → sample without a message object, for the autopilot's high-rate streams
        # (MessageReader.read_samples); the same decoders as handle_message's
        self._direct: dict[int, tuple[Any, ...]] = {}
        self._make_decoders()

    def _make_decoders(self) -> None:
        """The decode table made for this link; again when a stream changed its message
        (the decoders count arrivals per message id)."""
        ctx = DecodeContext(
            self.timesync, self.state.arrivals_by_id(), self._drop,
            lambda: self.state.autopilot, self.wall_clock,
        )  # fmt: skip
        self._decoders = build_decoders(ctx)
        if self.reader.fast_decoding:  # fastcrc present
            self._direct = direct_table(mavlink_module().mavlink, self._decoders)

    def _drop(self) -> None:
        self.dropped_samples += 1

    # ---- public ----------------------------------------------------------------------
    @property
    def system_id(self) -> int | None:
        return self.state.system_id

    @system_id.setter
    def system_id(self, v: int | None) -> None:
        self.state.system_id = v

    @property
    def component_id(self) -> int | None:
        return self.state.component_id

    @component_id.setter
    def component_id(self, v: int | None) -> None:
        self.state.component_id = v

    @property
    def autopilot(self) -> str | None:
        """ "ardupilot", "px4", "other", or None before the autopilot is found."""
        return self.state.autopilot

    @property
    def reask_s(self) -> float:
        return self.state.reask_s

    @property
    def max_requests(self) -> int:
        return self.state.max_requests

    @max_requests.setter
    def max_requests(self, n: int) -> None:
        self.state.max_requests = n

    @property
    def _rates(self) -> dict[str, _RateTracker]:
        return self.state.rates

    @property
    def link_lost(self) -> bool:
        """True once an autopilot was seen and its heartbeat stopped for link_timeout_s."""
        return self._lost

    @property
    def found(self) -> bool:
        return self.state.found

    def record_frames(self, record: Callable[[bytes], None]) -> None:
        """Give ``record(frame)`` every frame this connection receives (before the id
        filter, so the frames nobody here decodes too) and every frame it sends (the arm
        component's as well, when it shares the connection): a complete .tlog
        (``TlogWriter.record``) that keeps the fast receive path."""
        self.reader.frame_hooks.append(record)
        orig_write = self.conn.write

        def write(buf: bytes) -> Any:
            record(bytes(buf))
            return orig_write(buf)

        self.conn.write = write

    def rate_status(self) -> list[RateStatus]:
        return self.state.rate_status()

    def poll(self, timeout_s: float = 0.0, *, until_sample: bool = False) -> list[Sample]:
        """Wait up to ``timeout_s`` for data, read what is waiting, return its samples.

        By default everything waiting is read (up to ``reader.max_datagrams`` datagrams).

        ``until_sample=True`` (UDP; the service's select loop): the call may return as soon
        as a datagram has yielded a sample — all frames of that datagram handled, the
        messages of the datagrams before it handed to ``other_sink`` in order — so the pose
        reaches the caller without waiting for the rest of the drain (at least its final,
        empty read) and the housekeeping. Only one call in two may do so: the call after an
        early return reads everything waiting and runs :meth:`service`, as the default
        does. So nothing piles up and housekeeping is never starved, even for a caller
        that calls once per wake-up, and a backlog of N pose datagrams costs the caller at
        most one extra round (the oldest pose early, then all the rest), not N. What an
        early return leaves stays in the socket: its fileno stays readable.
        """
        reader = self.reader
        if timeout_s > 0:
            reader.wait(timeout_s)
        out: list[Sample] = []
        if reader.udp_socket is not None and not getattr(self.conn, "message_hooks", None):
            st = self.state
            src = None
            if st.system_id is not None and st.component_id is not None:
                src = (st.system_id, st.component_id)
            early = until_sample and self._early_ok
            if reader.read_samples(self.handle_message, self._direct, src, out, early):
                self._early_ok = False  # the next call drains and does the housekeeping
                return out
            self._early_ok = True
        else:  # streams, or mavutil message hooks (a .tlog) that need message objects
            for msg, rx in reader.read():
                s = self.handle_message(msg, rx)
                if s is not None:
                    out.append(s)
        self.service(self.clock())
        return out

    def service(self, now: float) -> None:
        """Housekeeping: link loss, rate re-asks, TIMESYNC requests (at most every 10 ms)."""
        if now < self._next_service_s:
            return
        self._next_service_s = now + 0.01
        st = self.state
        if st.last_hb_s is not None:
            lost = now - st.last_heard_s() > self.link_timeout_s
            if lost != self._lost:
                self._lost = lost
                log.warning("autopilot link %s", "lost" if lost else "regained")
                if not lost:
                    st.regained()
                if self.on_link_change is not None:
                    self.on_link_change(lost)
        if not st.found and self.announce and now >= self._next_announce_s:
            # udpout/tcp peers (SITL, routers) only talk to whom they have heard: say hello,
            # unless a component on this connection (ArmComponent) sends its own HEARTBEAT
            # with these ids: a second one (status 0, mode 0) would contradict it
            self._next_announce_s = now + 1.0
            if getattr(self.conn, "delta_heartbeat_sender", None) is None:
                self._send(
                    "heartbeat_send",
                    ids.MAV_TYPE_ONBOARD_CONTROLLER,
                    ids.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    0,
                )
        if not st.found or self._lost:
            return
        st.request_rates(now)
        est = self.timesync.estimate
        period = self.timesync_period_s if est is not None and est.n_samples >= 5 else 0.1
        if now - self._last_ts_sent_s >= period:
            self._last_ts_sent_s = now
            t0 = int(now * 1e9)
            self._ts_pending.append(t0)
            self._send_timesync(0, t0, st.system_id, st.component_id)

    def local_time_s(self, remote_us: float, rx_t_s: float) -> float:
        """Local monotonic time of an autopilot boot-time stamp (µs); rx_t_s if unknown."""
        local_ns = self.timesync.remote_to_local_ns(remote_us * 1000.0)
        if local_ns is None:
            return rx_t_s
        t = local_ns * 1e-9
        return t if t <= rx_t_s else rx_t_s

    # ---- decoding ------------------------------------------------------------------------
    def handle_message(self, msg: Any, rx: float) -> Sample | None:
        """Decode one message (already read) into a sample, or None."""
        mid = msg.get_msgId()
        src_sys = msg.get_srcSystem()
        src_comp = msg.get_srcComponent()
        st = self.state
        from_ap = src_sys == st.system_id and src_comp == st.component_id
        if mid == ids.HEARTBEAT:
            return self._heartbeat(msg, rx, src_sys, src_comp, from_ap)
        try:
            if mid == ids.TIMESYNC:
                self._timesync_msg(msg, rx, from_ap)
                return None
            d = self._decoders.get(mid)
            if d is not None:
                decode = d.autopilot if from_ap else d.other
                if decode is not None:
                    s = decode(d.get(msg), rx)
                    if s is not None and not from_ap:  # a mocap source: kept in a backlog
                        self.reader.keep_senders.add(src_sys << 8 | src_comp)
                    return s  # type: ignore[no-any-return]
        except (ValueError, TypeError, OverflowError, AttributeError):
            self.dropped_samples += 1
            return None
        if mid == ids.COMMAND_ACK and from_ap and st.ack(msg):
            return None
        if self.other_sink is not None:
            self.other_sink(msg, rx)
        return None

    def _heartbeat(
        self, msg: Any, rx: float, sys_id: int, comp_id: int, from_ap: bool
    ) -> HeartbeatSample | None:
        mine = self.state.heartbeat(msg, rx, sys_id, comp_id, from_ap)
        if self.other_sink is not None:
            self.other_sink(msg, rx)  # the arm component learns the autopilot's flavour
        if not mine:
            return None
        return HeartbeatSample(
            t_s=rx,
            rx_t_s=rx,
            system_id=sys_id,
            component_id=comp_id,
            autopilot=self.state.autopilot or "other",
            armed=bool(msg.base_mode & ids.MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(msg.custom_mode),
            base_mode=int(msg.base_mode),
            system_status=int(msg.system_status),
        )

    def _timesync_msg(self, m: Any, rx: float, from_ap: bool) -> None:
        tgt_sys = getattr(m, "target_system", 0)
        if tgt_sys not in (0, self.conn.mav.srcSystem):
            return
        if m.tc1 == 0:  # a request: answer with our clock, to whoever asked
            self._send_timesync(int(rx * 1e9), m.ts1, m.get_srcSystem(), m.get_srcComponent())
            return
        if from_ap and m.ts1 in self._ts_pending:
            self._ts_pending.remove(m.ts1)
            self.timesync.add_exchange(int(m.ts1), int(m.tc1), int(rx * 1e9))

    def _send_timesync(self, tc1: int, ts1: int, target_system: int, target_component: int) -> None:
        """TIMESYNC addressed to one component (the MAVLink 2 extension fields
        target_system/target_component), so an autopilot does not forward it to its other
        links (PX4 forwards an untargeted one to the GCS)."""
        try:
            self.conn.mav.send(_timesync_msg(tc1, ts1, target_system, target_component))
        except OSError as e:
            log.debug("send TIMESYNC failed: %s", e)

    def _send(self, fn: str, *args: Any, **kw: Any) -> None:
        try:
            getattr(self.conn.mav, fn)(*args, **kw)
        except OSError as e:  # e.g. udpin before any peer spoke, unplugged serial
            log.debug("send %s failed: %s", fn, e)


def _timesync_msg(tc1: int, ts1: int, target_system: int, target_component: int) -> Any:
    """A TIMESYNC message with the target extension fields of current common.xml, which
    the dialect of pymavlink 2.4.50 lacks: the payload is packed with them appended
    (extensions do not enter CRC_EXTRA; receivers without them ignore the two bytes)."""
    mavlink = mavlink_module().mavlink
    cls = mavlink.MAVLink_timesync_message
    if "target_system" in cls.fieldnames:
        return cls(tc1, ts1, target_system, target_component)
    msg = cls(tc1, ts1)
    ext = bytes((target_system & 0xFF, target_component & 0xFF))

    def pack(mav: Any, force_mavlink1: bool = False) -> bytes:
        payload = msg.unpacker.pack(msg.tc1, msg.ts1) + ext
        return msg._pack(mav, msg.crc_extra, payload, force_mavlink1=force_mavlink1)  # type: ignore[no-any-return]

    msg.pack = pack
    return msg
