"""The simulated flight controller on the wire: MAVLink 2 over UDP, routing, streams, commands.

Links
    Each ``UdpLink`` is a UDP socket bound on loopback (as ArduPilot SITL's ``--serial`` UDP
    servers); clients reach it with pymavlink ``udpout:127.0.0.1:PORT`` or MAVSDK
    ``udpout://127.0.0.1:PORT``. A link answers every peer address it has heard from (up to
    8), so a client must send first (MAVSDK and MAVProxy send HEARTBEATs by themselves; a
    bare pymavlink script sends one HEARTBEAT before waiting for the vehicle's).

Routing (the MAVLink routing rules, as ArduPilot's MAVLink_routing; PX4 flavour: only
between links whose MAV_n_FORWARD is 1, n the link's index: 0 GCS, 1 companion, as PX4
forwards only from and to instances with forwarding on; both default to 1 as in SITL)
    Every (sysid, compid) heard on a link is remembered for that link. A message with
    target_system 0 or no target is a broadcast: handled here and forwarded to all other
    links. A message targeted at another system/component goes only to the links where that
    target was seen (component 0 = any component of the system); one targeted at us
    (system 1, component 1 or 0) is handled here. Message ids the dialect (common.xml) does
    not know cannot be CRC-checked and are dropped, so a custom dialect stays on its link.
    Malformed or truncated frames are skipped by the parser (robust parsing), never raised;
    a datagram is abandoned after MAX_BAD_FRAMES_PER_DATAGRAM bad frames and one drain of a
    socket is bounded by MAX_DRAIN_S, so a flood of junk cannot stall the physics.

Time
    ``clock()`` is the monotonic clock (s); time_boot_ms/time_usec count from the FC's boot
    on the FC's own clock, which runs at ``clock_rate`` × the monotonic clock (``--clock-ppm``,
    ``--lockstep``: a real FC's crystal error, PX4 SITL lockstep's 0.99 × wall clock);
    TIMESYNC answers a request (tc1 = 0) with tc1 = own boot time in ns and ts1 echoed; the FC
    also sends requests (the TIMESYNC stream: PX4 10 Hz on the onboard link, ArduPilot every
    10 s on each link) and keeps the round trips of the answers (``timesync_rtts_s``).
"""

from __future__ import annotations

import math
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink  # MAVLink 2 whatever MAVLINK20 says

from kinematics.transforms import to_euler_zyx
from sitl.autopilot.flavors import Flavor
from sitl.autopilot.params import Param, acceptable, apply_param, make_params
from sitl.vehicle.multirotor import GRAVITY_M_S2, quat_to_matrix
from sitl.vehicle.sim import FlightState, VehicleError, VehicleSim
from sitl.vehicle.wind import WindError

__all__ = [
    "UdpLink",
    "FlightController",
    "open_udp_link",
    "AutopilotError",
    "MOCAP_COMPONENT_ID",
    "MOCAP_MESSAGES",
]

MOCAP_COMPONENT_ID = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
MAX_PEERS = 8
# Bad input must not stall the simulation: a datagram is abandoned after this many frames
# that fail to decode (a real sender puts whole, valid frames in a datagram), and one drain
# of a socket stops after this much time (the rest waits in the socket for the next call),
# as ArduPilot bounds its MAVLink parsing time per loop.
MAX_BAD_FRAMES_PER_DATAGRAM = 8
MAX_DRAIN_S = 0.002
MAX_FRAMES_PER_DATAGRAM = 256
_MAGIC = re.compile(b"[\xfd\xfe]")
# Mocap message choice (param SIM_MOC_MSG): ODOMETRY, ATT_POS_MOCAP, or both.
MOCAP_MESSAGES = {"odometry": 0, "att_pos_mocap": 1, "both": 2}

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

# SYS_STATUS sensor bits: gyro, accel, mag, abs pressure, GPS, motor outputs, AHRS, prearm.
_SENSORS = 0x1 | 0x2 | 0x4 | 0x8 | 0x20 | 0x8000 | 0x200000 | 0x10000000
_GEOFENCE = 0x100000
_MAX_INTERVAL_US = 2**31 - 1
# AUTOPILOT_VERSION capabilities: MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT,
# SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET,
# MAVLINK2, MISSION_FENCE, MISSION_RALLY.
_CAPABILITIES = 1 | 2 | 4 | 8 | 128 | 256 | 64 | 8192 | 16384 | 32768

# Earth model for the geodetic fields (flat earth around home is plenty for a hover).
_EARTH_R_M = 6378137.0
# Magnetic field in NED (gauss), roughly mid-latitude.
_MAG_NED_GAUSS = np.array([0.21, 0.01, 0.43])


def _pack(msg: Any, encoder: Any) -> bytes:
    """One frame of ``msg`` from ``encoder``'s ids, advancing its sequence number as
    ``MAVLink.send`` does (a real autopilot numbers its frames; receivers count loss by it)."""
    data: bytes = msg.pack(encoder)
    encoder.seq = (encoder.seq + 1) % 256
    return data


class AutopilotError(RuntimeError):
    """Setup error of the simulated autopilot (bad port, bad flavour)."""


@dataclass(slots=True)
class _Stream:
    interval_s: float
    next_t_s: float
    # PX4's scheduling (quantum_s > 0): checked only at its sample updates (every quantum_s
    # after boot), sent once more than interval − 0.3 ms has passed since last_s; then
    # last_s advances by one interval (fixed rate) unless more than 1.5 intervals passed
    # (MavlinkStream::update). 200 Hz on a 4 ms grid: 8 ms, 125 Hz; 100 Hz: 12/8 ms, 100 Hz.
    quantum_s: float = 0.0
    last_s: float = -math.inf


@dataclass(slots=True)
class UdpLink:
    """One MAVLink channel: a bound UDP socket, its peers, parser, encoders and streams."""

    name: str
    sock: socket.socket
    default_streams_hz: dict[str, float]
    peers: list[tuple[str, int]] = field(default_factory=list)
    seen: set[tuple[int, int]] = field(default_factory=set)
    streams: dict[int, _Stream] = field(default_factory=dict)
    # earliest next_t_s of the streams (tick skips a link with nothing due); -inf after any
    # change to ``streams`` (FlightController._set_stream), recomputed by the next tick
    next_due_s: float = -math.inf
    parser: Any = None
    encoder: Any = None
    mocap_encoder: Any = None
    rx_bytes: int = 0
    tx_msgs: int = 0
    dropped: int = 0
    fixed_url: str | None = None  # set when the link also sends to a fixed address

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    @property
    def url(self) -> str:
        """The string a client passes to pymavlink's ``mavlink_connection``."""
        return self.fixed_url or f"udpout:127.0.0.1:{self.port}"

    def send(self, data: bytes) -> None:
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
            except OSError:
                self.dropped += 1
        self.tx_msgs += 1


def open_udp_link(
    name: str, port: int = 0, *, host: str = "127.0.0.1", default_streams_hz: dict[str, float]
) -> UdpLink:
    """Bind a UDP link on host:port (0 = a free port)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise AutopilotError(f"cannot bind the {name} link on {host}:{port}: {exc}") from exc
    sock.setblocking(False)
    return UdpLink(name=name, sock=sock, default_streams_hz=dict(default_streams_hz))


_MSG_IDS: dict[str, int] = {cls.msgname: mid for mid, cls in mavlink.mavlink_map.items()}
_ON = Param(1.0, 0.0, 1.0)


class FlightController:
    """The autopilot: flight modes over ``VehicleSim`` and the MAVLink side over its links.

    ``handle_readable(link)`` drains a link's socket; ``tick(t_s)`` sends the streams that
    are due at monotonic time t_s. Neither blocks.
    """

    def __init__(
        self,
        sim: VehicleSim,
        links: list[UdpLink],
        flavor: Flavor,
        *,
        clock: Callable[[], float],
        boot_t_s: float,
        sysid: int = 1,
        compid: int = 1,
        home_lat_deg: float | None = None,
        home_lon_deg: float | None = None,
        home_alt_m: float | None = None,
        mocap_hz: float = 0.0,
        mocap_msg: int = 0,
        truth_fn: Callable[[], dict[str, Any]] | None = None,
        clock_rate: float = 1.0,
    ) -> None:
        if not 0.5 <= clock_rate <= 2.0:
            raise AutopilotError(f"clock_rate must be in [0.5, 2], got {clock_rate}")
        self.clock_rate = clock_rate
        self.sim = sim
        self.links = links
        self.flavor = flavor
        self.clock = clock
        self.boot_t_s = boot_t_s
        self.sysid = sysid
        self.compid = compid
        h_lat, h_lon, h_alt = flavor.home
        self.home_lat_deg = home_lat_deg if home_lat_deg is not None else h_lat
        self.home_lon_deg = home_lon_deg if home_lon_deg is not None else h_lon
        self.home_alt_m = home_alt_m if home_alt_m is not None else h_alt
        self.mode = flavor.boot_mode
        self.truth_fn = truth_fn
        self.unknown_dropped = 0
        self.bad_frames = 0
        self.bad_datagrams = 0
        self.drain_budget_hits = 0
        self.handler_errors = 0  # a message that raised while handled (a bug: should be 0)
        # TIMESYNC requests we sent (ts1 → monotonic send time) and the answers' round trips.
        self._ts_sent: dict[int, float] = {}
        self.timesync_rtts_s: list[float] = []
        self._last_flight_state = sim.flight_state
        for link in links:
            link.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            link.parser.robust_parsing = True
            link.encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            link.mocap_encoder = mavlink.MAVLink(
                None, srcSystem=sysid, srcComponent=MOCAP_COMPONENT_ID
            )
            self._reset_streams(link, boot_t_s)
        self.params: dict[str, Param] = make_params(
            sim, flavor, n_links=len(links), sysid=sysid, mocap_hz=mocap_hz, mocap_msg=mocap_msg
        )
        self._mocap_next_t_s = boot_t_s
        self._mocap_hb_next_t_s = boot_t_s
        self._builders: dict[str, Callable[[], Any]] = {
            "HEARTBEAT": self._heartbeat,
            "SYS_STATUS": self._sys_status,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
            "ATTITUDE": self._attitude,
            "ATTITUDE_QUATERNION": self._attitude_quaternion,
            "LOCAL_POSITION_NED": self._local_position_ned,
            "GLOBAL_POSITION_INT": self._global_position_int,
            "GPS_RAW_INT": self._gps_raw_int,
            "HOME_POSITION": self._home_position,
            "VFR_HUD": self._vfr_hud,
            "SYSTEM_TIME": self._system_time,
            "AUTOPILOT_VERSION": self._autopilot_version,
            "HIGHRES_IMU": self._highres_imu,
            "SCALED_IMU": self._scaled_imu,
            "RAW_IMU": self._raw_imu,
            "ODOMETRY": self._odometry,
            "SIM_STATE": self._sim_state,
            "TIMESYNC": self._timesync_request,
        }
        self._streamable = {_MSG_IDS[n]: n for n in self._builders if n != "AUTOPILOT_VERSION"}
        for name in flavor.unstreamable:  # SET_MESSAGE_INTERVAL answers DENIED for these
            self._streamable.pop(_MSG_IDS[name], None)
        if not flavor.streams_sim_state:
            self._streamable.pop(_MSG_IDS["SIM_STATE"], None)
        self._now = boot_t_s
        self._cache: dict[str, Any] = {}

    # ------------------------------------------------------------------ params
    def set_param(self, name: str, value: float) -> bool:
        """Set a parameter and apply it; False (nothing changed) when out of range/unknown."""
        if not acceptable(self.params, name, value):
            return False
        param = self.params[name]
        old = param.value
        param.value = float(value)
        try:
            apply_param(self.sim, self.flavor, self.params, name)
        except (WindError, ValueError):
            param.value = old
            return False
        return True

    def _param_value_msg(self, name: str) -> Any:
        names = list(self.params)
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params[name].value, 9, len(names), names.index(name)
        )

    # ------------------------------------------------------------------ streams
    def _set_stream(self, link: UdpLink, msg_id: int, stream: _Stream | None) -> None:
        """Start (or re-time) one stream of a link, or stop it (None)."""
        if stream is None:
            link.streams.pop(msg_id, None)
        else:
            link.streams[msg_id] = stream
        link.next_due_s = -math.inf

    def _reset_streams(self, link: UdpLink, t_s: float) -> None:
        link.streams.clear()
        link.next_due_s = -math.inf
        for name, hz in link.default_streams_hz.items():
            if hz > 0 and name in _MSG_IDS:
                self._set_stream(link, _MSG_IDS[name], _Stream(1.0 / hz, t_s))

    def set_message_interval(self, link: UdpLink, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on one link; returns the MAV_RESULT."""
        if msg_id not in self._streamable or not math.isfinite(interval_us):
            return DENIED
        if interval_us == -1:
            self._set_stream(link, msg_id, None)
            return ACCEPTED
        if interval_us == 0:
            hz = link.default_streams_hz.get(self._streamable[msg_id], 0.0)
            self._set_stream(link, msg_id, _Stream(1.0 / hz, self._now) if hz > 0 else None)
            return ACCEPTED
        if interval_us < 0 or interval_us > _MAX_INTERVAL_US:
            return DENIED  # MESSAGE_INTERVAL.interval_us is an int32
        if self.flavor.max_interval_hz and interval_us < 1e6 / self.flavor.max_interval_hz:
            return DENIED  # ArduCopter 4.6.3 SITL refused 400 Hz (accepted 200 Hz)
        # Capped at the loop rate (the physics step), as ArduPilot caps at its loop rate.
        interval_s = max(interval_us * 1e-6, self.sim.dt_s)
        self._set_stream(link, msg_id, _Stream(interval_s, self._now, self.flavor.stream_quantum_s))
        return ACCEPTED

    def tick(self, t_s: float) -> None:
        """Send everything that is due at monotonic time t_s (call once per physics step)."""
        self._now = t_s
        self._cache.clear()
        self._follow_flight_state()
        for link in self.links:
            if not link.peers:
                continue
            if t_s + 1e-9 < link.next_due_s:
                continue  # nothing due on this link (the same test as below, on the minimum)
            streams = link.streams
            for msg_id, stream in streams.items():
                if t_s + 1e-9 >= stream.next_t_s:
                    if stream.quantum_s > 0:
                        self._px4_reschedule(stream, t_s)
                    else:
                        stream.next_t_s += stream.interval_s
                        if stream.next_t_s < t_s:
                            stream.next_t_s = t_s + stream.interval_s
                    self._send(link, self._streamable[msg_id])
            link.next_due_s = min((x.next_t_s for x in streams.values()), default=math.inf)
        mocap_hz = self.params["SIM_MOC_HZ"].value
        if mocap_hz > 0 and t_s + 1e-9 >= self._mocap_next_t_s:
            self._mocap_next_t_s += 1.0 / mocap_hz
            if self._mocap_next_t_s < t_s:
                self._mocap_next_t_s = t_s + 1.0 / mocap_hz
            msgs = self._mocap_messages()
            for link in self.links:
                if link.peers:
                    for msg in msgs:
                        link.send(_pack(msg, link.mocap_encoder))
            if t_s >= self._mocap_hb_next_t_s:
                self._mocap_hb_next_t_s = t_s + 1.0
                hb = mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3)
                for link in self.links:
                    if link.peers:
                        link.send(_pack(hb, link.mocap_encoder))

    def _px4_reschedule(self, stream: _Stream, t_s: float) -> None:
        """After a send at t_s: PX4's next send time on its sample-update grid."""
        iv, q = stream.interval_s, stream.quantum_s
        fixed_rate = t_s - stream.last_s < 1.5 * iv
        stream.last_s = stream.last_s + iv if fixed_rate else t_s
        due = stream.last_s + iv - 3e-4 - self.boot_t_s  # sent when more than this passed
        stream.next_t_s = self.boot_t_s + (math.floor(due / q + 1e-9) + 1) * q

    def _send(self, link: UdpLink, name: str) -> None:
        msg = self._cache.get(name)
        if msg is None:
            msg = self._builders[name]()
            self._cache[name] = msg
        link.send(_pack(msg, link.encoder))

    def _send_msg(self, link: UdpLink, msg: Any) -> None:
        link.send(_pack(msg, link.encoder))

    # ------------------------------------------------------------------ receive
    def handle_readable(self, link: UdpLink) -> None:
        """Drain the link's socket: parse, route, handle. Never raises on bad input, and
        returns after MAX_DRAIN_S even under a flood (the rest is read on the next call)."""
        t_end = self.clock() + MAX_DRAIN_S
        for _ in range(256):
            if self.clock() > t_end:
                self.drain_budget_hits += 1
                return
            try:
                data, addr = link.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            link.rx_bytes += len(data)
            frames = self._frames(link, data)
            if frames and addr not in link.peers:  # a peer is whoever sent valid MAVLink
                link.peers.append(addr)
                if len(link.peers) > MAX_PEERS:
                    link.peers.pop(0)
            for msg in frames:
                try:
                    self._on_message(link, msg)
                except Exception:  # noqa: BLE001 - a bad message must not stop the FC
                    self.handler_errors += 1

    def _frames(self, link: UdpLink, data: bytes) -> list[Any]:
        """Decode the frames of one datagram (UDP carries whole frames; nothing is kept
        across datagrams). A frame with a bad CRC or a truncated one is skipped by resyncing
        on the next byte, so junk never swallows the good frames after it."""
        out = []
        i, n = 0, len(data)
        bad = attempts = 0
        while i < n:
            if bad >= MAX_BAD_FRAMES_PER_DATAGRAM:
                self.bad_datagrams += 1
                break
            found = _MAGIC.search(data, i)
            if found is None:
                break
            i = found.start()
            b = data[i]
            if b == 0xFD:
                if i + 3 > n:
                    break
                length = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            else:  # 0xFE: MAVLink 1
                if i + 2 > n:
                    break
                length = 8 + data[i + 1]
            attempts += 1
            if attempts > MAX_FRAMES_PER_DATAGRAM:
                self.bad_datagrams += 1
                break
            if i + length > n:
                self.bad_frames += 1
                bad += 1
                i += 1
                continue
            try:
                msg = link.parser.decode(bytearray(data[i : i + length]))
            except Exception:  # noqa: BLE001 - bad CRC, bad length, bad flags
                self.bad_frames += 1
                bad += 1
                i += 1
                continue
            i += length
            if msg is not None:
                out.append(msg)
        return out

    def _on_message(self, link: UdpLink, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
            self.unknown_dropped += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == self.sysid and src[1] in (self.compid, MOCAP_COMPONENT_ID):
            return  # our own echo
        link.seen.add(src)
        tsys = getattr(msg, "target_system", 0) if "target_system" in msg.fieldnames else 0
        tcomp = getattr(msg, "target_component", 0) if "target_component" in msg.fieldnames else 0
        if mtype == "TIMESYNC" and "target_system" not in msg.fieldnames:
            tsys, tcomp = _timesync_target(msg.get_msgbuf())
        for_us = tsys == 0 or (tsys == self.sysid and tcomp in (0, self.compid))
        # Forward to the other links: broadcasts everywhere, targeted messages where the
        # target was seen (component 0: any component of that system). We never appear in
        # `seen` (our own echoes are ignored), so messages for us alone stay here.
        raw = msg.get_msgbuf()
        fwd = self._forwarding
        for k, other in enumerate(self.links):
            if other is link or not other.peers or not (fwd[k] and fwd[self.links.index(link)]):
                continue
            if tsys == 0 or any(s == tsys and (tcomp == 0 or c == tcomp) for s, c in other.seen):
                other.send(raw)
        if for_us:
            self._handle(link, msg, mtype, src)

    def _handle(self, link: UdpLink, msg: Any, mtype: str, src: tuple[int, int]) -> None:
        if mtype == "COMMAND_LONG":
            self._command(link, msg, src, is_int=False)
        elif mtype == "COMMAND_INT":
            self._command(link, msg, src, is_int=True)
        elif mtype == "TIMESYNC":
            now_s = self.clock()
            if msg.tc1 == 0:  # a request: answer with our boot time (ns), ts1 echoed
                now_ns = int(self.fc_time_s(now_s) * 1e9)
                # No target fields: pymavlink 2.4.50's common.xml has none (as ArduPilot's
                # GCS_MAVLINK::handle_timesync answers); it goes back on the asking link.
                self._send_msg(link, mavlink.MAVLink_timesync_message(now_ns, msg.ts1))
            else:  # an answer to one of our requests: keep the round trip
                sent_s = self._ts_sent.pop(int(msg.ts1), None)
                if sent_s is not None:
                    self.timesync_rtts_s.append(now_s - sent_s)
                    del self.timesync_rtts_s[:-1000]
        elif mtype == "PARAM_REQUEST_LIST":
            for name in self.params:
                self._send_msg(link, self._param_value_msg(name))
        elif mtype == "PARAM_REQUEST_READ":
            name = _param_name(msg.param_id)
            if msg.param_index >= 0:
                names = list(self.params)
                if msg.param_index < len(names):
                    self._send_msg(link, self._param_value_msg(names[msg.param_index]))
            elif name in self.params:
                self._send_msg(link, self._param_value_msg(name))
        elif mtype == "PARAM_SET":
            name = _param_name(msg.param_id)
            if name in self.params:
                self.set_param(name, float(msg.param_value))
                # Echo the value now in force (unchanged when rejected), as both autopilots do.
                self._send_msg(link, self._param_value_msg(name))
        elif mtype == "REQUEST_DATA_STREAM":
            self._request_data_stream(link, msg)
        elif mtype == "SET_MODE":
            self._set_mode_custom(int(msg.base_mode), int(msg.custom_mode))
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.coordinate_frame == 1 and not (msg.type_mask & 0x7):
                self._goto(
                    np.array([msg.x, msg.y, msg.z]), msg.yaw if not msg.type_mask & 0x400 else None
                )
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            if not (msg.type_mask & 0x7) and msg.coordinate_frame in (5, 6, 0, 11):
                ned = self._geodetic_to_ned(
                    msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, msg.coordinate_frame
                )
                self._goto(ned, msg.yaw if not msg.type_mask & 0x400 else None)

    def _request_data_stream(self, link: UdpLink, msg: Any) -> None:
        groups = self.flavor.data_stream_groups
        if not groups:
            return  # PX4 ignores REQUEST_DATA_STREAM
        sid = int(msg.req_stream_id)
        names: tuple[str, ...]
        if sid == 0:
            names = tuple(n for g in groups.values() for n in g)
        elif sid in groups:
            names = groups[sid]
        else:
            return
        rate = int(msg.req_message_rate)
        for n in names:
            mid = _MSG_IDS[n]
            on = msg.start_stop and rate > 0
            stream = _Stream(1.0 / min(rate, 1.0 / self.sim.dt_s), self._now) if on else None
            self._set_stream(link, mid, stream)

    # ------------------------------------------------------------------ commands
    def _command(self, link: UdpLink, msg: Any, src: tuple[int, int], *, is_int: bool) -> None:
        cmd = int(msg.command)
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            p += [msg.x * 1e-7, msg.y * 1e-7, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        try:
            result = self._run_command(link, cmd, p)
        except VehicleError:
            result = self.flavor.refused_result
        ack = mavlink.MAVLink_command_ack_message(cmd, result, 0, 0, src[0], src[1])
        self._send_msg(link, ack)

    def _run_command(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        handler = _COMMANDS.get(cmd)
        return UNSUPPORTED if handler is None else handler(self, link, cmd, p)

    def _cmd_arm_disarm(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        sim = self.sim
        if p[0] == 1.0:
            if sim.armed:
                return ACCEPTED
            if self.mode in ("LAND", "RTL", "AUTO.LAND", "AUTO.RTL"):
                return self.flavor.refused_result
            sim.arm()
            return ACCEPTED
        if p[0] == 0.0:
            sim.disarm(force=p[1] == 21196.0)  # the magic number of a forced disarm
            return ACCEPTED
        return DENIED

    def _cmd_takeoff(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        sim = self.sim
        need = self.flavor.takeoff_needs_mode
        if need and self.mode not in need:
            return FAILED
        if not sim.armed:
            return self.flavor.refused_result
        alt = p[6]
        if self.flavor.takeoff_alt_is_amsl:
            alt_rel = (alt - self.home_alt_m) if math.isfinite(alt) else None
        else:
            alt_rel = alt if math.isfinite(alt) and alt > 0 else None
        if sim.in_air and sim.flight_state is not FlightState.LAND:
            return self.flavor.takeoff_in_air_result
        sim.takeoff(alt_rel)
        self.mode = self.flavor.takeoff_mode
        return ACCEPTED

    def _cmd_land_or_rtl(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        if not self.sim.armed:
            return DENIED
        self.sim.land()
        land = cmd == mavlink.MAV_CMD_NAV_LAND
        self.mode = self.flavor.land_mode if land else self.flavor.rtl_mode
        return ACCEPTED

    def _cmd_loiter_unlim(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        self.sim.hold()
        self.mode = self.flavor.loiter_mode
        return ACCEPTED

    def _cmd_do_set_mode(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        if not all(math.isfinite(v) for v in p[:3]):
            return DENIED
        if self.flavor.px4_custom_mode:
            custom = (int(p[1]) << 16) | (int(p[2]) << 24)
        else:
            custom = int(p[1])
        return ACCEPTED if self._set_mode_custom(int(p[0]), custom) else DENIED

    def _cmd_do_reposition(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        """lat, lon (deg), alt AMSL."""
        if not (math.isfinite(p[4]) and math.isfinite(p[5])):
            return DENIED
        alt = p[6] if math.isfinite(p[6]) else self.home_alt_m - self.sim.estimate.position_ned_m[2]
        ned = self._geodetic_to_ned(p[4], p[5], alt, 0)
        self._goto(ned, math.radians(p[3]) if math.isfinite(p[3]) else None)
        return ACCEPTED

    def _cmd_set_message_interval(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        if not math.isfinite(p[0]):
            return DENIED
        return self.set_message_interval(link, int(p[0]), p[1])

    def _cmd_get_message_interval(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        mid = int(p[0]) if math.isfinite(p[0]) else -1
        if mid not in self._streamable:
            return DENIED
        s = link.streams.get(mid)
        us = min(int(round(s.interval_s * 1e6)), _MAX_INTERVAL_US) if s else -1
        self._send_msg(link, mavlink.MAVLink_message_interval_message(mid, us))
        return ACCEPTED

    def _cmd_request_message(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        """REQUEST_MESSAGE (param1: the id), REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION."""
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
        elif cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            mid = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        else:
            mid = mavlink.MAVLINK_MSG_ID_HOME_POSITION
        name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else None
        if name not in self._builders:
            return UNSUPPORTED
        if name == "SIM_STATE" and not self.flavor.streams_sim_state:
            return UNSUPPORTED
        self._send_msg(link, self._builders[name]())
        return ACCEPTED

    def _cmd_denied(self, link: UdpLink, cmd: int, p: list[float]) -> int:
        return DENIED

    def _set_mode_custom(self, base_mode: int, custom_mode: int) -> bool:
        if not base_mode & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return False
        name = self.flavor.mode_name(custom_mode)
        if name is None:
            return False
        sim = self.sim
        if name in (self.flavor.land_mode, "RTL", "AUTO.RTL"):
            if sim.armed:
                sim.land()
        elif name in self.flavor.hold_modes or name == "AUTO.TAKEOFF":
            if sim.in_air:
                sim.hold()
        self.mode = name
        return True

    def _goto(self, ned: np.ndarray, yaw: float | None) -> None:
        if not self.sim.in_air:
            return
        try:
            self.sim.hold(ned, yaw)
        except VehicleError:
            return
        if self.flavor.reposition_mode is not None and self.mode not in ("OFFBOARD",):
            self.mode = self.flavor.reposition_mode

    def _follow_flight_state(self) -> None:
        st = self.sim.flight_state
        if st is self._last_flight_state:
            return
        if self._last_flight_state is FlightState.TAKEOFF and st is FlightState.HOLD:
            self.mode = self.flavor.after_takeoff_mode
        elif st is FlightState.DISARMED and self.flavor.disarmed_mode is not None:
            self.mode = self.flavor.disarmed_mode  # PX4: Land → Hold once disarmed on the ground
        self._last_flight_state = st

    # ------------------------------------------------------------------ geodesy
    def _ned_to_geodetic(self, ned: np.ndarray) -> tuple[float, float, float]:
        lat = self.home_lat_deg + math.degrees(ned[0] / _EARTH_R_M)
        lon = self.home_lon_deg + math.degrees(
            ned[1] / (_EARTH_R_M * math.cos(math.radians(self.home_lat_deg)))
        )
        return lat, lon, self.home_alt_m - ned[2]

    def _geodetic_to_ned(self, lat: float, lon: float, alt: float, frame: int) -> np.ndarray:
        n = math.radians(lat - self.home_lat_deg) * _EARTH_R_M
        e = (
            math.radians(lon - self.home_lon_deg)
            * _EARTH_R_M
            * math.cos(math.radians(self.home_lat_deg))
        )
        # frame 0/5 (GLOBAL, GLOBAL_INT) AMSL; 6/11 relative to home.
        d = -(alt - self.home_alt_m) if frame in (0, 5) else -alt
        return np.array([n, e, d])

    # ------------------------------------------------------------------ builders
    def fc_time_s(self, t_s: float) -> float:
        """The FC's own clock (s since boot) at monotonic time t_s: it runs at ``clock_rate``
        × the monotonic clock (a crystal's ppm error, or PX4 lockstep's ~0.99)."""
        return (t_s - self.boot_t_s) * self.clock_rate

    def monotonic_of_fc_s(self, fc_s: float) -> float:
        """The truth: the monotonic time at which the FC's clock read fc_s."""
        return self.boot_t_s + fc_s / self.clock_rate

    @property
    def _forwarding(self) -> list[bool]:
        """Per link: does it take part in forwarding (PX4 MAV_n_FORWARD; ArduPilot: all)."""
        p = self.params
        return [p.get(f"MAV_{i}_FORWARD", _ON).value != 0 for i in range(len(self.links))]

    def _boot_ms(self) -> int:
        return int(self.fc_time_s(self._now) * 1e3) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return int(self.fc_time_s(self._now) * 1e6)

    def _heartbeat(self) -> Any:
        sim = self.sim
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        if sim.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if sim.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            self.flavor.mav_type,
            self.flavor.autopilot,
            base,
            self.flavor.modes[self.mode],
            state,
            3,
        )

    def _sys_status(self) -> Any:
        health = _SENSORS | (_GEOFENCE if self.flavor.geofence_healthy else 0)
        return mavlink.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            health,
            200,
            16000,
            1200 if self.sim.armed else 50,
            80,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _extended_sys_state(self) -> Any:
        st = self.sim.flight_state
        if not self.sim.in_air:
            landed = 1
        elif st is FlightState.TAKEOFF:
            landed = 3
        elif st is FlightState.LAND:
            landed = 4
        else:
            landed = 2
        return mavlink.MAVLink_extended_sys_state_message(0, landed)

    def _euler(self) -> tuple[float, float, float]:
        return to_euler_zyx(self.sim.estimate.q_ned_from_frd)

    def _attitude(self) -> Any:
        r, p, y = self._euler()
        w = self.sim.estimate.rates_frd_rad_s
        return mavlink.MAVLink_attitude_message(self._boot_ms(), r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self) -> Any:
        q = self.sim.estimate.q_ned_from_frd
        w = self.sim.estimate.rates_frd_rad_s
        return mavlink.MAVLink_attitude_quaternion_message(
            self._boot_ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def _local_position_ned(self) -> Any:
        p = self.sim.estimate.position_ned_m
        v = self.sim.estimate.velocity_ned_m_s
        return mavlink.MAVLink_local_position_ned_message(
            self._boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2]
        )

    def _global_position_int(self) -> Any:
        p = self.sim.estimate.position_ned_m
        v = self.sim.estimate.velocity_ned_m_s
        lat, lon, alt = self._ned_to_geodetic(p)
        hdg = int(math.degrees(self._euler()[2]) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1e3)),
            int(round(-p[2] * 1e3)),
            int(round(v[0] * 100)),
            int(round(v[1] * 100)),
            int(round(v[2] * 100)),
            hdg,
        )

    def _gps_raw_int(self) -> Any:
        p = self.sim.body.state.position_ned_m
        lat, lon, alt = self._ned_to_geodetic(p)
        v = self.sim.body.state.velocity_ned_m_s
        gs = math.hypot(v[0], v[1])
        cog = int(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000
        return mavlink.MAVLink_gps_raw_int_message(
            self._boot_us(),
            6,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1e3),
            70,
            90,
            int(gs * 100),
            cog,
            18,
            int(alt * 1e3),
            20,
            30,
            10,
            0,
            0,
        )

    def _home_position(self) -> Any:
        return mavlink.MAVLink_home_position_message(
            int(self.home_lat_deg * 1e7),
            int(self.home_lon_deg * 1e7),
            int(self.home_alt_m * 1e3),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._boot_us(),
        )

    def _vfr_hud(self) -> Any:
        e = self.sim.estimate
        v = e.velocity_ned_m_s
        hdg = int(math.degrees(self._euler()[2]) % 360.0)
        thr = float(np.sum(self.sim.body.state.motor_thrust_n)) / (
            6 * self.sim.config.params.motor_max_thrust_n
        )
        air = self.sim.body.state.velocity_ned_m_s - self.sim.wind.wind_ned_m_s
        return mavlink.MAVLink_vfr_hud_message(
            float(math.hypot(air[0], air[1])),
            float(math.hypot(v[0], v[1])),
            hdg,
            int(thr * 100),
            float(self.home_alt_m - e.position_ned_m[2]),
            float(-v[2]),
        )

    def _system_time(self) -> Any:
        import time

        return mavlink.MAVLink_system_time_message(int(time.time() * 1e6), self._boot_ms())

    def _autopilot_version(self) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            self.flavor.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            self.flavor.usb_ids[0],
            self.flavor.usb_ids[1],
            0x53494D4C0001,
        )

    def _mag_frd(self) -> np.ndarray:
        r = quat_to_matrix(self.sim.body.state.q_ned_from_frd)
        return r.T @ _MAG_NED_GAUSS

    def _pressure_hpa(self) -> float:
        alt = self.home_alt_m - self.sim.body.state.position_ned_m[2]
        return 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588

    def _highres_imu(self) -> Any:
        e = self.sim.estimate
        a, g, m = e.accel_frd_m_s2, e.gyro_frd_rad_s, self._mag_frd()
        pa = self._pressure_hpa()
        return mavlink.MAVLink_highres_imu_message(
            self._boot_us(),
            a[0],
            a[1],
            a[2],
            g[0],
            g[1],
            g[2],
            m[0],
            m[1],
            m[2],
            pa,
            0.0,
            float(self.home_alt_m - self.sim.body.state.position_ned_m[2]),
            35.0,
            0x1FFF,
            0,
        )

    def _imu_ints(self) -> tuple[list[int], list[int], list[int]]:
        e = self.sim.estimate
        acc = [int(round(v * 1000.0 / GRAVITY_M_S2)) for v in e.accel_frd_m_s2]
        gyr = [int(round(v * 1000.0)) for v in e.gyro_frd_rad_s]
        mag = [int(round(v * 1000.0)) for v in self._mag_frd()]
        clip = lambda v: max(-32768, min(32767, v))  # noqa: E731
        return [clip(v) for v in acc], [clip(v) for v in gyr], [clip(v) for v in mag]

    def _scaled_imu(self) -> Any:
        a, g, m = self._imu_ints()
        return mavlink.MAVLink_scaled_imu_message(self._boot_ms(), *a, *g, *m, 3500)

    def _raw_imu(self) -> Any:
        a, g, m = self._imu_ints()
        return mavlink.MAVLink_raw_imu_message(self._boot_us(), *a, *g, *m, 0, 3500)

    def _timesync_request(self) -> Any:
        """TIMESYNC request (tc1 = 0, ts1 = our boot time in ns), as both autopilots send:
        PX4 streams it at 10 Hz on an onboard link, ArduPilot every 10 s on every link
        (its ts1 carries the sysid in the last digits). Answers give ``timesync_rtts_s``."""
        ts1 = int(self.fc_time_s(self._now) * 1e9) // 1000 * 1000
        if self.flavor.timesync_ts1_sysid:
            ts1 += self.sysid
        self._ts_sent[ts1] = self.clock()
        if len(self._ts_sent) > 64:
            self._ts_sent.pop(next(iter(self._ts_sent)))
        return mavlink.MAVLink_timesync_message(0, ts1)

    def _odometry(self) -> Any:
        e = self.sim.estimate
        return _odometry_msg(
            self._boot_us(),
            e.position_ned_m,
            e.q_ned_from_frd,
            e.velocity_ned_m_s,
            e.rates_frd_rad_s,
            self.sim.estimator.settings.pos_noise_m,
            8,
        )

    def _mocap_messages(self, which: int | None = None) -> list[Any]:
        """One mocap sample as ODOMETRY (estimator_type MOCAP) and/or ATT_POS_MOCAP
        (param SIM_MOC_MSG: 0 ODOMETRY, 1 ATT_POS_MOCAP, 2 both), from compid 197."""
        est = self.sim.estimator
        pos, q, vel, rates = est.mocap()
        kind = int(self.params["SIM_MOC_MSG"].value) if which is None else which
        t_us = self._boot_us()
        out = []
        if kind in (0, 2):
            sigma = est.settings.mocap_pos_noise_m
            out.append(_odometry_msg(t_us, pos, q, vel, rates, sigma, 6))
        if kind in (1, 2):
            pv = max(est.settings.mocap_pos_noise_m, 1e-4) ** 2
            av = max(math.radians(est.settings.mocap_att_noise_deg), 1e-4) ** 2
            cov = [float("nan")] * 21
            for i, val in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av), strict=True):
                cov[i] = val
            out.append(
                mavlink.MAVLink_att_pos_mocap_message(
                    t_us, [q[0], q[1], q[2], q[3]], pos[0], pos[1], pos[2], cov
                )
            )
        return out

    def _sim_state(self) -> Any:
        s = self.sim.body.state
        q = s.q_ned_from_frd
        roll, pitch, yaw = to_euler_zyx(q)
        lat, lon, alt = self._ned_to_geodetic(s.position_ned_m)
        f, g, v = s.specific_force_frd_m_s2, s.rates_frd_rad_s, s.velocity_ned_m_s
        return mavlink.MAVLink_sim_state_message(
            q[0],
            q[1],
            q[2],
            q[3],
            roll,
            pitch,
            yaw,
            f[0],
            f[1],
            f[2],
            g[0],
            g[1],
            g[2],
            lat,
            lon,
            alt,
            0.0,
            0.0,
            v[0],
            v[1],
            v[2],
            int(lat * 1e7),
            int(lon * 1e7),
        )


def _odometry_msg(
    t_us: int,
    p: np.ndarray,
    q: np.ndarray,
    v_ned: np.ndarray,
    w: np.ndarray,
    pos_sigma_m: float,
    estimator_type: int,
) -> Any:
    # Velocity in the child frame (body FRD), as PX4 sends it.
    v_frd = quat_to_matrix(q).T @ v_ned
    pv = max(pos_sigma_m, 1e-4) ** 2
    av = math.radians(0.1) ** 2
    cov = [float("nan")] * 21
    for i, val in zip((0, 6, 11, 15, 18, 20), (pv, pv, pv, av, av, av), strict=True):
        cov[i] = val
    vcov = [float("nan")] * 21
    for i in (0, 6, 11, 15, 18, 20):
        vcov[i] = 1e-4
    return mavlink.MAVLink_odometry_message(
        t_us,
        1,
        12,
        p[0],
        p[1],
        p[2],
        [q[0], q[1], q[2], q[3]],
        v_frd[0],
        v_frd[1],
        v_frd[2],
        w[0],
        w[1],
        w[2],
        cov,
        vcov,
        0,
        estimator_type,
        100,
    )


def _timesync_target(frame: bytes) -> tuple[int, int]:
    """target_system/component of a MAVLink 2 TIMESYNC frame: the extension bytes 16, 17 of
    the payload (current common.xml; pymavlink 2.4.50's dialect lacks them), 0 when absent
    (trimmed zeros, an old sender)."""
    if len(frame) < 12 or frame[0] != 0xFD:
        return 0, 0
    plen = frame[1]
    p = frame[10 : 10 + plen]
    return (p[16] if plen > 16 else 0), (p[17] if plen > 17 else 0)


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


# The command table: MAV_CMD → handler(fc, link, command, params 1..7) → MAV_RESULT.
_COMMANDS: dict[int, Callable[[FlightController, UdpLink, int, list[float]], int]] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: FlightController._cmd_arm_disarm,
    mavlink.MAV_CMD_NAV_TAKEOFF: FlightController._cmd_takeoff,
    mavlink.MAV_CMD_NAV_LAND: FlightController._cmd_land_or_rtl,
    mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: FlightController._cmd_land_or_rtl,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM: FlightController._cmd_loiter_unlim,
    mavlink.MAV_CMD_DO_SET_MODE: FlightController._cmd_do_set_mode,
    mavlink.MAV_CMD_DO_REPOSITION: FlightController._cmd_do_reposition,
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: FlightController._cmd_set_message_interval,
    mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: FlightController._cmd_get_message_interval,
    mavlink.MAV_CMD_REQUEST_MESSAGE: FlightController._cmd_request_message,
    mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: FlightController._cmd_request_message,
    mavlink.MAV_CMD_GET_HOME_POSITION: FlightController._cmd_request_message,
    mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: FlightController._cmd_denied,
}
