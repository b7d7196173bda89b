"""The simulated FC's transport: one bound UDP socket a link, its peers and encoders.

Each ``UdpLink`` is a UDP socket bound on loopback (as ArduPilot SITL's ``--serial`` UDP
servers); clients reach it with pymavlink ``udpout:127.0.0.1:PORT`` or MAVSDK
``udpout://127.0.0.1:PORT``. A link answers every peer address it has heard from (up to
8), so a client must send first.
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass, field
from typing import Any

__all__ = ["AutopilotError", "Stream", "UdpLink", "open_udp_link", "pack"]


class AutopilotError(RuntimeError):
    """Setup error of the simulated autopilot (bad port, bad flavour)."""


def pack(msg: Any, encoder: Any) -> bytes:
    """One frame of ``msg`` from ``encoder``'s ids, advancing its sequence number as
    ``MAVLink.send`` does (a real autopilot numbers its frames; receivers count loss by it)."""
    data: bytes = msg.pack(encoder)
    encoder.seq = (encoder.seq + 1) % 256
    return data


@dataclass(slots=True)
class Stream:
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
    streams: dict[int, Stream] = field(default_factory=dict)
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
    cut: bool = False  # a fault (SIM_LINK_CUT 1): nothing sent, everything read dropped
    withhold_pose: bool = False  # a fault (SIM_LINK_CUT 2): the pose messages not sent

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    @property
    def url(self) -> str:
        """The string a client passes to pymavlink's ``mavlink_connection``."""
        return self.fixed_url or f"udpout:127.0.0.1:{self.port}"

    def send(self, data: bytes) -> None:
        if self.cut:
            self.dropped += 1
            return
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
