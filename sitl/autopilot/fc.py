"""The simulated flight controller on the wire: routing, streams, commands, flight modes.

The parts it is made of, one job a module: ``transport`` (UDP links, peers, encoders),
``params`` (the SIM_* table and the flavour's parameters), ``telemetry`` (one builder per
message), ``flavors`` (what differs between ArduPilot and PX4, as data). Here: routing,
the streams' scheduling, the command table (``_COMMANDS``, keyed by MAV_CMD) and the
flight modes over ``VehicleSim``.

Links
    See ``sitl.autopilot.transport``: a client must send first (MAVSDK and MAVProxy send
    HEARTBEATs by themselves; a bare pymavlink script sends one HEARTBEAT before waiting
    for the vehicle's).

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
    ``wall_clock()`` is the Unix-epoch time (s) read beside ``clock()``: SYSTEM_TIME and the
    mocap's exposure stamps (a simulated clock passes one that follows it).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink  # MAVLink 2 whatever MAVLINK20 says

from sitl.autopilot.flavors import Flavor
from sitl.autopilot.params import Param, acceptable, apply_param, make_params
from sitl.autopilot.telemetry import Telemetry
from sitl.autopilot.transport import AutopilotError, Stream, UdpLink, open_udp_link, pack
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
# what the FC sends only once its EKF has an origin (SIM_NO_ORIGIN 0), as real ArduPilot
ORIGIN_MESSAGES = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"})
# what SIM_LINK_CUT 2 withholds on the companion link: every message a pose source reads
POSE_MESSAGES = frozenset(
    ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY", "GLOBAL_POSITION_INT")
)
MAX_PEERS = 8
# Bad input must not stall the simulation: a datagram is abandoned after this many frames
# that fail to decode (a real sender puts whole, valid frames in a datagram), and one drain
# of a socket stops after this much time (the rest waits in the socket for the next call),
# as ArduPilot bounds its MAVLink parsing time per loop.
MAX_BAD_FRAMES_PER_DATAGRAM = 8
MAX_DRAIN_S = 0.002
MAX_FRAMES_PER_DATAGRAM = 256
_MAGIC = re.compile(b"[\xfd\xfe]")  # PROTOCOL_MARKER_V2, PROTOCOL_MARKER_V1
_STX_V2 = mavlink.PROTOCOL_MARKER_V2
# Mocap message choice (param SIM_MOC_MSG): ODOMETRY, ATT_POS_MOCAP, or both.
MOCAP_MESSAGES = {"odometry": 0, "att_pos_mocap": 1, "both": 2}

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

_MAX_INTERVAL_US = 2**31 - 1

# SET_POSITION_TARGET_*: the type_mask bits that ignore the position, and the yaw
_POSITION_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_YAW_IGNORED = mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
# the global frames a position target may use; the first two are AMSL, the others
# relative to home (the terrain is flat at home's altitude)
_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
_GLOBAL_FRAMES = (
    *_AMSL_FRAMES,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
)

# Earth model for the geodetic fields (flat earth around home is plenty for a hover).
_EARTH_R_M = 6378137.0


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
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if not 0.5 <= clock_rate <= 2.0:
            raise AutopilotError(f"clock_rate must be in [0.5, 2], got {clock_rate}")
        self.clock_rate = clock_rate
        self.sim = sim
        self.links = links
        self.flavor = flavor
        self.clock = clock
        self.wall_clock = wall_clock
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
        self.telemetry = Telemetry(self)
        self._builders: dict[str, Callable[[], Any]] = self.telemetry.builders()
        self._streamable = {_MSG_IDS[n]: n for n in self._builders if n != "AUTOPILOT_VERSION"}
        for name in flavor.unstreamable:  # SET_MESSAGE_INTERVAL answers DENIED for these
            self._streamable.pop(_MSG_IDS[name], None)
        if not flavor.streams_sim_state:
            self._streamable.pop(_MSG_IDS["SIM_STATE"], None)
        self._now = boot_t_s
        self._cache: dict[str, Any] = {}
        # called after a parameter is set (name, value): the world's faults (sitl.world)
        self.on_param: Callable[[str, float], None] | None = None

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
        if name == "SIM_LINK_CUT":
            for link in self.links:
                if link.name == "companion":
                    link.cut = param.value == 1.0
                    link.withhold_pose = param.value == 2.0
        if self.on_param is not None:
            self.on_param(name, param.value)
        return True

    def _param_value_msg(self, name: str) -> Any:
        names = list(self.params)
        return mavlink.MAVLink_param_value_message(
            name.encode(), self.params[name].value, 9, len(names), names.index(name)
        )

    # ------------------------------------------------------------------ streams
    def _set_stream(self, link: UdpLink, msg_id: int, stream: Stream | None) -> None:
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
                self._set_stream(link, _MSG_IDS[name], Stream(1.0 / hz, t_s))

    def set_message_interval(self, link: UdpLink, msg_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on one link; returns the MAV_RESULT."""
        if msg_id not in self._streamable or not math.isfinite(interval_us):
            return DENIED
        if interval_us == -1:
            self._set_stream(link, msg_id, None)
            return ACCEPTED
        if interval_us == 0:
            hz = link.default_streams_hz.get(self._streamable[msg_id], 0.0)
            self._set_stream(link, msg_id, Stream(1.0 / hz, self._now) if hz > 0 else None)
            return ACCEPTED
        if interval_us < 0 or interval_us > _MAX_INTERVAL_US:
            return DENIED  # MESSAGE_INTERVAL.interval_us is an int32
        if self.flavor.max_interval_hz and interval_us < 1e6 / self.flavor.max_interval_hz:
            return DENIED  # ArduCopter 4.6.3 SITL refused 400 Hz (accepted 200 Hz)
        # Capped at the loop rate (the physics step), as ArduPilot caps at its loop rate.
        interval_s = max(interval_us * 1e-6, self.sim.dt_s)
        self._set_stream(link, msg_id, Stream(interval_s, self._now, self.flavor.stream_quantum_s))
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
                    name = self._streamable[msg_id]
                    if not (link.withhold_pose and name in POSE_MESSAGES) and not (
                        name in ORIGIN_MESSAGES and self.params["SIM_NO_ORIGIN"].value
                    ):
                        self._send(link, name)
            link.next_due_s = min((x.next_t_s for x in streams.values()), default=math.inf)
        mocap_hz = self.params["SIM_MOC_HZ"].value
        if mocap_hz > 0 and t_s + 1e-9 >= self._mocap_next_t_s:
            self._mocap_next_t_s += 1.0 / mocap_hz
            if self._mocap_next_t_s < t_s:
                self._mocap_next_t_s = t_s + 1.0 / mocap_hz
            msgs = self.telemetry.mocap_messages()
            for link in self.links:
                if link.peers and not link.withhold_pose:
                    for msg in msgs:
                        link.send(pack(msg, link.mocap_encoder))
            if t_s >= self._mocap_hb_next_t_s:
                self._mocap_hb_next_t_s = t_s + 1.0
                hb = mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink.MAV_STATE_ACTIVE,
                    3,  # MAVLink version
                )
                for link in self.links:
                    if link.peers:
                        link.send(pack(hb, link.mocap_encoder))

    def _px4_reschedule(self, stream: Stream, t_s: float) -> None:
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
        link.send(pack(msg, link.encoder))

    def _send_msg(self, link: UdpLink, msg: Any) -> None:
        link.send(pack(msg, link.encoder))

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
            if link.cut:  # the radio gone: nothing heard
                continue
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
            if b == _STX_V2:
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
            if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and not (
                msg.type_mask & _POSITION_IGNORED
            ):
                yaw = msg.yaw if not msg.type_mask & _YAW_IGNORED else None
                self._goto(np.array([msg.x, msg.y, msg.z]), yaw)
        elif mtype == "SET_POSITION_TARGET_GLOBAL_INT":
            if not (msg.type_mask & _POSITION_IGNORED) and msg.coordinate_frame in _GLOBAL_FRAMES:
                ned = self._geodetic_to_ned(
                    msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt, msg.coordinate_frame
                )
                self._goto(ned, msg.yaw if not msg.type_mask & _YAW_IGNORED else None)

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
            stream = Stream(1.0 / min(rate, 1.0 / self.sim.dt_s), self._now) if on else None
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
    def ned_to_geodetic(self, ned: np.ndarray) -> tuple[float, float, float]:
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
        # GLOBAL, GLOBAL_INT: AMSL; GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT: from home
        d = -(alt - self.home_alt_m) if frame in _AMSL_FRAMES else -alt
        return np.array([n, e, d])

    # ------------------------------------------------------------------ builders
    @property
    def now_s(self) -> float:
        """The monotonic time of the current step (``tick``'s t_s; boot_t_s before the
        first): the time every message built in this step describes."""
        return self._now

    def note_timesync_sent(self, ts1: int) -> None:
        """Remember a TIMESYNC request with this ts1 as sent now (``clock()``): its answer
        gives a round trip in ``timesync_rtts_s``. The newest 64 are kept."""
        sent = self._ts_sent
        sent[ts1] = self.clock()
        if len(sent) > 64:
            sent.pop(next(iter(sent)))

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


def _timesync_target(frame: bytes) -> tuple[int, int]:
    """target_system/component of a MAVLink 2 TIMESYNC frame: the extension bytes 16, 17 of
    the payload (current common.xml; pymavlink 2.4.50's dialect lacks them), 0 when absent
    (trimmed zeros, an old sender)."""
    if len(frame) < 12 or frame[0] != _STX_V2:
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
