"""The reader: MAVLink 2 framing of one connection, bounded work per read.

For UDP we read the socket ourselves: non-blocking ``recvfrom`` until empty, then walk the
MAVLink 2 frames of each datagram by their header (magic 0xFD, length, signed flag, 24-bit
message id). Frames nobody wants cost a few header reads, not a decode, so an unrelated
flood cannot delay the pose. Unsigned pose/IMU frames are decoded here (CRC-16/MCRF4XX with
the message's CRC_EXTRA via fastcrc, then one ``struct`` unpack into a :class:`FastMessage`
with pymavlink's field names; ~4x cheaper than ``mav.decode``); everything else (commands,
signed frames) goes to ``mav.decode`` (CRC, signature and replay checks are pymavlink's).
Bytes that are not a frame are skipped to the next magic byte (``bytearray.find``, not a
Python walk: a 64 KiB junk datagram costs microseconds), MAVLink 1 frames by their length.
Each read stops after ``budget_s`` (2 ms) of work, the rest left queued, so no flood holds
the caller longer (a defence against junk floods). Streams (serial, TCP) always use
``mav.parse_buffer``. Each message gets ``rx_t_s``: the local clock when its datagram was
read.

The pose path (:meth:`MessageReader.read_samples`, used by ``AutopilotLink.poll`` on UDP)
    Datagrams land in one preallocated buffer (``recvfrom_into``); the autopilot's unsigned
    ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED and HIGHRES_IMU frames, and the
    unsigned ODOMETRY, ATT_POS_MOCAP and VISION_POSITION_ESTIMATE frames of anyone (a mocap
    relay), go from the frame straight to the sample (CRC, one ``struct.unpack_from`` of
    the fields used, the sample built by setting its slots where the decoder does; the
    decoders are ``drivers.mavlink.decode``'s): no message object, no field dict. Everything
    else takes the path above, in arrival order.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import socket
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from drivers.mavlink.connection import mavlink_module

__all__ = ["FastMessage", "MessageReader"]

# the link's one logger (configurations and tests name it)
log = logging.getLogger(__name__)

# pymavlink decodes (~15 µs each) per datagram: a full 1500-byte bundle of small frames is
# ~70 frames, mostly taken by the direct path; beyond this a datagram is junk (e.g. 64 KiB
# packed with one small frame) and its rest is dropped
_MAX_DECODES_PER_DATAGRAM = 64


class FastMessage:
    """A decoded message from the fast path: the same field attributes as pymavlink's."""

    def __init__(
        self,
        msg_id: int,
        name: str,
        src_sys: int,
        src_comp: int,
        fields: dict[str, Any],
        frame: bytes = b"",
    ):
        self.__dict__.update(fields)
        self._msg_id = msg_id
        self._type = name
        self._src = (src_sys, src_comp)
        self._frame = frame

    def get_msgbuf(self) -> bytes:
        return self._frame

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self._msg_id

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:  # noqa: N802
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src[1]


def _fast_table(mavlink: Any, ids: Iterable[int]) -> dict[int, tuple[Any, ...]]:
    """Per message id: (name, crc_extra byte, unpacker, size, [(field, start, length)]).

    Only for messages without char fields (no string decoding needed)."""
    table: dict[int, tuple[Any, ...]] = {}
    for mid in ids:
        cls = mavlink.mavlink_map.get(mid)
        if cls is None or "s" in cls.unpacker.format:
            continue
        slices = []
        pos = 0
        for name, n in zip(cls.ordered_fieldnames, cls.lengths, strict=True):
            slices.append((name, pos, n))
            pos += n
        table[mid] = (cls.msgname, bytes([cls.crc_extra]), cls.unpacker, cls.unpacker.size, slices)
    return table


def _keep(msg: Any, rx: float) -> tuple[Any, float]:
    return msg, rx


class MessageReader:
    """Non-blocking reader of one connection: ``read()`` → [(message, rx_t_s)].

    ``wanted_ids``: message ids to decode (None = all). Undecodable frames (bad CRC, bad
    signature, truncated) are counted in ``bad_frames`` and skipped; bytes that are not a
    frame are skipped to the next MAVLink 2 magic byte (``junk_runs`` counts such runs).

    Bounded work: one read (:meth:`read`, :meth:`read_samples`) stops after ``budget_s`` of
    work (checked per datagram, every 16 decodes and every 64 junk resyncs; the rest of a
    datagram cut short, or of one that needs more than 64 decodes, is dropped and counted
    in ``budget_frames_dropped``), so a flood of junk or of
    many-frame datagrams cannot hold the caller; what is left stays in the socket (its
    fileno stays readable) for the next read. ``budget_stops`` counts the reads cut short.
    After such a read, while the backlog lasts (until a read finds the socket empty),
    :meth:`read_samples` decodes only the autopilot's datagrams (the ``direct_src`` of the
    first frame; two header bytes decide) and those of the senders in ``keep_senders``
    (``system << 8 | component``: the link adds a mocap relay once it has given a pose),
    and drops the others unread
    (``shed_datagrams``): a flood fills the socket's FIFO, and the pose behind it would
    otherwise wait for every junk datagram before it to be decoded. Others (a ground
    station's commands) are dropped during a backlog: the command protocol retries.
    """

    def __init__(
        self,
        conn: Any,
        *,
        wanted_ids: Iterable[int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        max_datagrams: int = 512,
        fast_ids: Iterable[int] = (),
        budget_s: float = 0.002,
    ) -> None:
        self.conn = conn
        self.clock = clock
        self.wanted: frozenset[int] | None = None if wanted_ids is None else frozenset(wanted_ids)
        self.max_datagrams = max_datagrams
        self.budget_s = budget_s
        self.budget_stops = 0
        self.budget_frames_dropped = 0
        self.shed_datagrams = 0
        self.keep_senders: set[int] = set()  # besides direct_src: read during a backlog
        self._shed = False
        self.junk_runs = 0
        # every frame received, before the id filter (a .tlog: AutopilotLink.record_frames)
        self.frame_hooks: list[Callable[[bytes], None]] = []
        self.bad_frames = 0
        self.skipped_frames = 0
        self.v1_frames = 0
        self.socket_errors = 0
        port = getattr(conn, "port", None)
        self._sock: socket.socket | None = (
            port if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM else None
        )
        self._udp_server = bool(getattr(conn, "udp_server", False))
        self._fast = _fast_table(mavlink_module().mavlink, fast_ids)
        try:
            from fastcrc import crc16

            self._crc = crc16.mcrf4xx
        except ImportError:  # pure-Python pymavlink CRC: no fast path
            self._fast = {}
        self._poller: Any = None
        try:
            self._poller = select.poll()
            self._poller.register(self.fileno(), select.POLLIN)
        except (OSError, ValueError, TypeError, AttributeError):
            self._poller = None
        self._udp_broadcast = bool(getattr(conn, "broadcast", False))
        self._last_client: Any = None
        self._buf = bytearray(65536)
        self._client_refresh_s = -math.inf

    @property
    def fast_decoding(self) -> bool:
        """Whether frames of the fast-path messages are parsed here directly (fastcrc is
        installed and there are such messages), bypassing pymavlink's parser."""
        return bool(self._fast)

    @property
    def udp_socket(self) -> socket.socket | None:
        """The UDP socket read directly (None for streams: serial, TCP)."""
        return self._sock

    def fileno(self) -> int:
        return int(self.conn.fd) if self._sock is None else self._sock.fileno()

    def wait(self, timeout_s: float) -> bool:
        """Block up to ``timeout_s`` until data may be read (True) or not (False)."""
        if timeout_s <= 0:
            return True
        if self._poller is not None:
            return bool(self._poller.poll(timeout_s * 1000.0))
        try:
            r, _, _ = select.select([self.fileno()], [], [], timeout_s)
        except (OSError, ValueError, TypeError):
            time.sleep(timeout_s)
            return True
        return bool(r)

    def read(self) -> list[tuple[Any, float]]:
        out = self._read_udp() if self._sock is not None else self._read_stream()
        hooks = getattr(self.conn, "message_hooks", None)
        if hooks and out:  # mavutil's hooks (e.g. a tlog writer) see what was decoded
            for m, _ in out:
                for h in hooks:
                    h(self.conn, m)
        return out

    def _read_udp(self) -> list[tuple[Any, float]]:
        """Everything waiting on the UDP socket as (message, rx_t_s): :meth:`read_samples`
        with no direct decoders and a handler that keeps each message as it is."""
        out: list[tuple[Any, float]] = []
        self.read_samples(_keep, {}, None, out)
        return out

    def read_samples(
        self,
        handle: Callable[[Any, float], Any],
        direct: Mapping[int, tuple[Any, ...]],
        direct_src: tuple[int, int] | None,
        out: list[Any],
        until_sample: bool = False,
    ) -> bool:
        """UDP only: read datagrams and append their samples to ``out``, in arrival order.

        Unsigned frames whose id is in ``direct`` and that have a decoder for their sender
        (``direct_src``, the autopilot, or anyone else) go straight from the frame to a
        sample: CRC, one ``struct.unpack_from`` of the fields the decoder needs,
        ``decoder(fields, rx)`` (no message object; a sample from anyone but the autopilot
        adds its sender to ``keep_senders``, as the link's message path does); every other
        frame is
        decoded as by :meth:`read` and given to ``handle(msg, rx)``, whose non-None result is
        appended. With ``until_sample``, returns True right after the first datagram that
        yielded a sample (the rest stays queued in the socket: call again while it is
        readable), else False once the socket is empty (or ``max_datagrams`` were read, or
        ``budget_s`` of work was done: the rest stays queued).
        Requires no ``conn.message_hooks`` (they need message objects: use :meth:`read`).
        """
        sock = self._sock
        assert sock is not None
        recvfrom_into = sock.recvfrom_into
        data = self._buf  # every datagram lands here: no 64 KiB bytes object per read
        clock = self.clock
        mav = self.conn.mav
        wanted = self.wanted
        fast_tbl = self._fast
        crc16 = self._crc
        hooks = self.frame_hooks
        if mav.signing.secret_key is not None and not getattr(
            mav.signing, "delta_accept_unsigned", False
        ):
            fast_tbl = {}  # everything must be signed: let pymavlink check every frame
            direct = {}
        src_sys, src_comp = direct_src if direct_src is not None else (-1, -1)
        shed = self._shed and direct_src is not None
        keep = self.keep_senders
        if shed:
            keep.add(src_sys << 8 | src_comp)
        shed_next = direct_src is not None  # shed after this read if it runs out of budget
        server = self._udp_server
        append = out.append
        stop_s = clock() + self.budget_s
        over = False  # out of budget: finish this datagram, leave the rest queued
        left = 64  # junk resyncs before the next clock check within a datagram
        for _ in range(self.max_datagrams):
            try:
                n, addr = recvfrom_into(data)
            except BlockingIOError:
                self._shed = False  # the socket is empty: no backlog
                return False
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
                    self.socket_errors += 1
                    log.warning("UDP receive failed: %s", e)
                return False
            rx = clock()
            if rx > stop_s:  # this one is read: handle it, then leave the rest queued
                over = True
            if shed and (n < 12 or data[0] != 0xFD or (data[5] << 8 | data[6]) not in keep):
                # a backlog (the last read ran out of budget): only the autopilot's datagrams
                # are worth their decoding until the socket is empty again
                self.shed_datagrams += 1
                if over:
                    self.budget_stops += 1
                    return False
                continue
            if server:  # before the frames: a handler may answer this client at once
                if addr != self._last_client or rx >= self._client_refresh_s:
                    self._client_seen(addr, rx)
            elif self._udp_broadcast:
                self.conn.last_address = addr
            n_out = len(out)
            decodes = 0
            i = 0  # data[n:] is stale: every index below is checked against n
            while i < n:
                if data[i] != 0xFD or (n - i >= 12 and data[i + 2] > 1):
                    if data[i] == 0xFE and n - i >= 8:  # MAVLink 1: skip the frame
                        self.v1_frames += 1
                        i += 8 + data[i + 1]
                        continue
                    # not a frame (or a false magic byte: only the signed incompat flag is
                    # defined): resync at the next magic byte (a search in C, where a stream
                    # parser would walk 64 KiB of junk byte by byte in Python)
                    self.junk_runs += 1
                    left -= 1
                    if not left:  # e.g. 64 KiB of 0xFD bytes: each one a false start
                        left = 64
                        if clock() > stop_s:
                            self.budget_frames_dropped += 1
                            over = True
                            break
                    i = data.find(b"\xfd", i + 1, n)
                    if i < 0:
                        break
                    continue
                if n - i < 12:
                    self.bad_frames += 1  # truncated header
                    break
                plen = data[i + 1]
                iflags = data[i + 2]
                flen = 12 + plen + (13 if iflags & 1 else 0)
                if i + flen > n:
                    self.bad_frames += 1  # truncated
                    break
                msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                if hooks:
                    frame = bytes(data[i : i + flen])
                    for fh in hooks:
                        fh(frame)
                if wanted is not None and msg_id not in wanted:
                    self.skipped_frames += 1
                    i += flen
                    continue
                if not iflags & 1:
                    d = direct.get(msg_id)
                    if d is not None:
                        from_ap = data[i + 5] == src_sys and data[i + 6] == src_comp
                        decoder = d[3] if from_ap else d[4]
                    if d is not None and decoder is not None:
                        crc_extra, core, core_size, _, _, from_wire = d
                        end = i + 10 + plen
                        if crc16(data[i + 1 : end] + crc_extra) != data[end] | (data[end + 1] << 8):
                            self.bad_frames += 1
                        else:
                            if plen >= core_size:
                                t = core.unpack_from(data, i + 10)
                            else:  # MAVLink 2 trims trailing zeros
                                t = core.unpack(data[i + 10 : end] + bytes(core_size - plen))
                            if from_wire is not None:
                                t = from_wire(t)
                            s = decoder(t, rx)
                            if s is not None:
                                append(s)
                                if not from_ap:  # a mocap source: kept in a backlog
                                    keep.add(data[i + 5] << 8 | data[i + 6])
                        i += flen
                        continue
                    fast = fast_tbl.get(msg_id)
                    if fast is not None:
                        decodes += 1
                        m = self._fast_decode(fast, bytes(data[i : i + flen]), 0, plen, msg_id)
                        if m is None:
                            self.bad_frames += 1
                        else:
                            s = handle(m, rx)
                            if s is not None:
                                append(s)
                        i += flen
                        continue
                decodes += 1
                if decodes > _MAX_DECODES_PER_DATAGRAM or (
                    not decodes & 15 and clock() > stop_s
                ):  # no sender packs so many (junk), or out of budget: drop the rest
                    self.budget_frames_dropped += 1
                    over = True
                    break
                try:
                    m = mav.decode(data[i : i + flen])  # a bytearray copy
                except Exception:  # noqa: BLE001 - MAVError, struct.error: a bad frame
                    self.bad_frames += 1
                else:
                    if m.get_type() in ("BAD_DATA", "UNKNOWN"):
                        self.bad_frames += 1
                    else:
                        s = handle(m, rx)
                        if s is not None:
                            append(s)
                i += flen
            if until_sample and len(out) > n_out:
                return True
            if over:  # out of budget: the rest waits for the next read
                self.budget_stops += 1
                self._shed = shed_next
                return False
        return False

    def _client_seen(self, addr: Any, rx: float) -> None:
        # pymavlink's udpin bookkeeping (who to answer, client timeouts in wall-clock s):
        # refreshed at most every 50 ms per address, not on every datagram
        self._last_client = addr
        self._client_refresh_s = rx + 0.05
        self.conn.clients.add(addr)
        self.conn.clients_last_alive[addr] = time.time()

    def _fast_decode(
        self, fast: tuple[Any, ...], data: bytes, i: int, plen: int, msg_id: int
    ) -> FastMessage | None:
        """CRC check (with CRC_EXTRA) and unpack of one unsigned frame, no pymavlink objects."""
        name, crc_extra, unpacker, size, slices = fast
        end = i + 10 + plen
        crc = self._crc(data[i + 1 : end] + crc_extra)
        if crc != data[end] | (data[end + 1] << 8):
            return None
        payload = data[i + 10 : end]
        if plen < size:
            payload = payload + bytes(size - plen)  # MAVLink 2 trims trailing zeros
        elif plen > size:
            payload = payload[:size]
        t = unpacker.unpack(payload)
        fields = {f: (t[a] if k == 1 else list(t[a : a + k])) for f, a, k in slices}
        return FastMessage(msg_id, name, data[i + 5], data[i + 6], fields, data[i : end + 2])

    def _read_stream(self) -> list[tuple[Any, float]]:
        out: list[tuple[Any, float]] = []
        hooks = self.frame_hooks
        for _ in range(self.max_datagrams):
            try:
                data = self.conn.recv(4096)
            except Exception:  # noqa: BLE001 - serial unplugged etc.: report nothing this time
                break
            if not data:
                break
            rx = self.clock()
            if isinstance(data, str):
                data = data.encode("latin-1")
            try:
                msgs = self.conn.mav.parse_buffer(data) or []
            except Exception:  # noqa: BLE001
                self.bad_frames += 1
                continue
            for m in msgs:
                t = m.get_type()
                if hooks and t != "BAD_DATA":
                    frame = bytes(m.get_msgbuf())
                    for fh in hooks:
                        fh(frame)
                if t == "BAD_DATA" or t.startswith("UNKNOWN"):
                    self.bad_frames += 1
                elif _is_v1(m):  # MAVLink 2 only, on streams too
                    self.v1_frames += 1
                elif self.wanted is None or m.get_msgId() in self.wanted:
                    out.append((m, rx))
        return out


def _is_v1(m: Any) -> bool:
    """True for a message that arrived in a MAVLink 1 frame (magic 0xFE)."""
    buf = m.get_msgbuf()
    return bool(buf) and buf[0] == 0xFE
