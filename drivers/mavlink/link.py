"""The autopilot link: connection from a URL, rate requests, TIMESYNC, decoding into samples.

Connection
    ``open_connection(url, …)`` wraps pymavlink's ``mavutil.mavlink_connection``: ``udpin:H:P``,
    ``udpout:H:P``, ``tcp:H:P``, ``tcpin:H:P``, or a serial device ``/dev/ttyACM0[,baud]``.
    MAVLink 2 only (``MAVLINK20=1`` is set before pymavlink is imported; MAVLink 1 frames are
    dropped). Optional MAVLink 2 signing (32-byte key).

Reading fast (:class:`MessageReader`)
    For UDP we read the socket ourselves: non-blocking ``recvfrom`` until empty, then walk the
    MAVLink 2 frames of each datagram by their header (magic 0xFD, length, signed flag,
    24-bit message id). Frames nobody wants cost a few header reads, not a decode, so an
    unrelated flood cannot delay the pose. Unsigned pose/IMU frames are decoded here
    (CRC-16/MCRF4XX with the message's CRC_EXTRA via fastcrc, then one ``struct`` unpack into
    a :class:`FastMessage` with pymavlink's field names; ~4x cheaper than ``mav.decode``);
    everything else (commands, signed frames) goes to ``mav.decode`` (CRC, signature and
    replay checks are pymavlink's). Bytes that are not a frame are skipped to the next magic
    byte (``bytearray.find``, not a Python walk: a 64 KiB junk datagram costs microseconds),
    MAVLink 1 frames by their length. Each read stops after ``budget_s`` (2 ms) of work, the
    rest left queued, so no flood holds the caller longer. Streams (serial, TCP) always use
    ``mav.parse_buffer``. Each message gets ``rx_t_s``: the local clock when its datagram
    was read.

The pose path (:meth:`MessageReader.read_samples`, used by ``AutopilotLink.poll`` on UDP)
    Datagrams land in one preallocated buffer (``recvfrom_into``); the autopilot's unsigned
    ATTITUDE_QUATERNION, ATTITUDE, LOCAL_POSITION_NED and HIGHRES_IMU frames go from the
    frame straight to the sample (CRC, one ``struct.unpack_from`` of the fields used, the
    sample built by setting its slots): no message object, no field dict. Everything else
    takes the path above, in arrival order. ``poll(until_sample=True)`` hands the sample
    over as soon as its datagram is decoded, before the rest of the drain.

Autopilot (:class:`AutopilotLink`)
    Latches the first HEARTBEAT whose autopilot field is not MAV_AUTOPILOT_INVALID (ArduPilot
    or PX4 detected from it), asks for the configured rates with MAV_CMD_SET_MESSAGE_INTERVAL
    (REQUEST_DATA_STREAM if that is refused or never acknowledged) and asks again every
    ``reask_s`` for any stream arriving at less than half its rate. TIMESYNC maps the
    autopilot's boot-time stamps onto the local clock (``drivers.mavlink.timesync``); until
    the first exchange, and for sources with no usable stamp, ``t_s = rx_t_s``. Samples are
    never dated after their arrival. Nothing heard from the autopilot (no HEARTBEAT and no
    frame of a requested stream) for ``link_timeout_s`` → ``link_lost``.
"""

from __future__ import annotations

import bisect
import errno
import logging
import math
import os
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from drivers.mavlink.timesync import TimesyncEstimator
from drivers.samples import (
    AttitudeSample,
    HeartbeatSample,
    ImuSample,
    LandedState,
    LandedStateSample,
    OdometrySample,
    PositionSample,
)
from kinematics.transforms import from_euler_zyx, rotate

__all__ = [
    "LinkError",
    "open_connection",
    "enable_signing",
    "load_signing_key",
    "mavlink_module",
    "MessageReader",
    "AutopilotLink",
    "RateStatus",
    "Sample",
    "DEFAULT_RATES_HZ",
    "RATE_MESSAGES",
    "MSG_IDS",
    "SIGNED_ONLY_IDS",
]

log = logging.getLogger(__name__)
_T = TypeVar("_T")

Sample = (
    AttitudeSample
    | PositionSample
    | OdometrySample
    | ImuSample
    | LandedStateSample
    | HeartbeatSample
)

# common.xml message ids (fixed by the standard; repeated so the fast path needs no import).
MSG_IDS: dict[str, int] = {
    "HEARTBEAT": 0,
    "PARAM_REQUEST_READ": 20,
    "PARAM_REQUEST_LIST": 21,
    "PARAM_SET": 23,
    "SCALED_IMU": 26,
    "RAW_IMU": 27,
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "LOCAL_POSITION_NED": 32,
    "COMMAND_INT": 75,
    "COMMAND_LONG": 76,
    "COMMAND_ACK": 77,
    "VISION_POSITION_ESTIMATE": 102,
    "HIGHRES_IMU": 105,
    "TIMESYNC": 111,
    "ATT_POS_MOCAP": 138,
    "EXTENDED_SYS_STATE": 245,
    "ODOMETRY": 331,
}
# Messages that must be signed when signing is on (commands and parameter writes).
SIGNED_ONLY_IDS = frozenset({MSG_IDS["COMMAND_LONG"], MSG_IDS["COMMAND_INT"], MSG_IDS["PARAM_SET"]})

DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE_QUATERNION": 100.0,
    "LOCAL_POSITION_NED": 50.0,
    "HIGHRES_IMU": 100.0,
    "EXTENDED_SYS_STATE": 2.0,
}

# REQUEST_DATA_STREAM fallback: which MAV_DATA_STREAM carries each message (ArduPilot).
_STREAM_OF = {
    "ATTITUDE_QUATERNION": 10,  # EXTRA1
    "ATTITUDE": 10,
    "LOCAL_POSITION_NED": 6,  # POSITION
    "ODOMETRY": 6,
    "HIGHRES_IMU": 1,  # RAW_SENSORS
    "SCALED_IMU": 1,
    "RAW_IMU": 1,
    "EXTENDED_SYS_STATE": 2,  # EXTENDED_STATUS
}
# The messages whose rate the link can ask for ([autopilot.rates_hz] names).
RATE_MESSAGES = frozenset(_STREAM_OF)

# A message's own alternative, asked when the autopilot answers DENIED for it (ArduPilot
# has no ODOMETRY stream; ATTITUDE is ArduPilot's default attitude; SCALED_IMU its IMU).
_ALTERNATIVE = {
    "ODOMETRY": "LOCAL_POSITION_NED",
    "ATTITUDE_QUATERNION": "ATTITUDE",
    "HIGHRES_IMU": "SCALED_IMU",
}

_MAV_AUTOPILOT_INVALID = 8
_MAV_AUTOPILOT_ARDUPILOTMEGA = 3
_MAV_AUTOPILOT_PX4 = 12
_MAV_TYPE_GCS = 6
_MAV_MODE_FLAG_SAFETY_ARMED = 128
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_G_M_S2 = 9.80665
_UDP_RCVBUF = 1 << 20
# pymavlink decodes (~15 µs each) per datagram: a full 1500-byte bundle of small frames is
# ~70 frames, mostly taken by the direct path; beyond this a datagram is junk (e.g. 64 KiB
# packed with one small frame) and its rest is dropped
_MAX_DECODES_PER_DATAGRAM = 64


class LinkError(RuntimeError):
    """The connection cannot be opened or is not MAVLink 2."""


def mavlink_module() -> Any:
    """pymavlink's ``mavutil`` with the MAVLink 2 common dialect, importing it if needed."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if getattr(mavutil.mavlink, "WIRE_PROTOCOL_VERSION", "1.0") != "2.0":
        # imported earlier without MAVLINK20: switch the dialect explicitly
        mavutil.set_dialect(os.environ.get("MAVLINK_DIALECT", "common"))
        if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
            raise LinkError("pymavlink loaded a MAVLink 1 dialect; set MAVLINK20=1")
    return mavutil


def load_signing_key(spec: str | bytes) -> bytes:
    """32-byte key from 64 hex digits, ``passphrase:TEXT`` (SHA-256 of TEXT, as MAVProxy's
    ``signing setup TEXT`` and Mission Planner derive it), or a file holding 32 raw bytes or
    64 hex digits."""
    if isinstance(spec, bytes):
        if len(spec) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(spec)}")
        return spec
    if spec.startswith("passphrase:"):
        import hashlib

        phrase = spec[len("passphrase:") :]
        if not phrase:
            raise ValueError("signing key: empty passphrase")
        return hashlib.sha256(phrase.encode("utf-8")).digest()
    text = spec.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    p = Path(text).expanduser()
    if p.is_file():
        raw = p.read_bytes()
        if len(raw) == 32:
            return raw
        try:
            key = bytes.fromhex(raw.decode("ascii").strip())
        except (UnicodeDecodeError, ValueError):
            key = b""
        if len(key) == 32:
            return key
        raise ValueError(f"{p}: need 32 raw bytes or 64 hex digits")
    raise ValueError("signing key: 64 hex digits, passphrase:TEXT or a key file path")


def open_connection(
    url: str,
    *,
    source_system: int,
    source_component: int,
    signing_key: bytes | str | None = None,
    signed_only_ids: Iterable[int] = SIGNED_ONLY_IDS,
    accept_unsigned_telemetry: bool = False,
    baud: int = 115200,
    connect_wait_s: float | None = 10.0,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> Any:
    """A pymavlink connection (MAVLink 2) from a URL; with a key, signing on.

    With ``signing_key``: every outgoing message is signed; every incoming frame, from anyone,
    telemetry and heartbeats included, is dropped unless correctly signed (pymavlink also
    rejects replayed timestamps). ``accept_unsigned_telemetry=True`` relaxes that for ids not
    in ``signed_only_ids`` (commands, PARAM_SET stay signed-only): telemetry of an autopilot
    that does not sign; a frame with a signature that fails is always dropped. Rejections
    are logged and counted in ``conn.mav.signing.reject_count``.

    ``tcp:H:P`` to a peer not listening yet (a companion often boots before the autopilot):
    retried with back-off (0.25 s doubling to 5 s), each refusal logged, for up to
    ``connect_wait_s`` (None: until it listens), then :class:`LinkError`.
    """
    if not (1 <= source_system <= 255 and 0 <= source_component <= 255):
        raise LinkError(f"source ids out of range: {source_system}/{source_component}")
    mavutil = mavlink_module()
    device = url
    if not url.startswith(("udp", "tcp")) and "," in url:
        device, b = url.rsplit(",", 1)
        baud = int(b)
    t_give_up = math.inf if connect_wait_s is None else clock() + connect_wait_s
    delay_s = 0.25
    attempt = 0
    while True:
        attempt += 1
        try:
            conn = mavutil.mavlink_connection(
                device,
                baud=baud,
                source_system=source_system,
                source_component=source_component,
                autoreconnect=url.startswith("tcp:"),
                **({"retries": 0} if url.startswith("tcp:") else {}),  # ours: back-off, logged
            )
            break
        except OSError as e:
            if not url.startswith("tcp:") or clock() + delay_s > t_give_up:
                raise LinkError(f"cannot open {url!r}: {e}") from e
            log.warning(
                "%s: %s (attempt %d); the autopilot may not be up yet: retrying in %.2g s",
                url, e.strerror or e, attempt, delay_s,
            )  # fmt: skip
            sleep(delay_s)
            delay_s = min(5.0, 2.0 * delay_s)
        except Exception as e:  # noqa: BLE001 - socket/serial errors of many kinds
            raise LinkError(f"cannot open {url!r}: {e}") from e
    if attempt > 1:
        log.warning("%s: connected after %d attempts", url, attempt)
    port = getattr(conn, "port", None)
    if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
        try:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RCVBUF)
        except OSError:
            pass
    if signing_key is not None:
        enable_signing(
            conn,
            signing_key,
            signed_only_ids=signed_only_ids,
            accept_unsigned_telemetry=accept_unsigned_telemetry,
        )
    return conn


def enable_signing(
    conn: Any,
    key: bytes | str,
    *,
    signed_only_ids: Iterable[int] = SIGNED_ONLY_IDS,
    accept_unsigned_telemetry: bool = False,
    log_every_s: float = 10.0,
) -> None:
    """Sign everything ``conn`` sends; drop every incoming frame that is not correctly signed.

    A frame that carries a signature that does not verify (wrong key, replayed timestamp) is
    always dropped. With ``accept_unsigned_telemetry`` unsigned frames of ids not in
    ``signed_only_ids`` (telemetry of an autopilot that does not sign) are accepted; by
    default everything must be signed (the fast path's direct decoding of unsigned pose
    frames is then off: :meth:`MessageReader.read_samples`). Rejections are logged (one
    WARNING per kind and message id every ``log_every_s``, with the count of those not
    logged) and counted in ``conn.mav.signing.reject_count``.
    """
    secret = load_signing_key(key)
    guarded = frozenset(signed_only_ids)
    badsig_seen = [0]
    last_logged: dict[tuple[bool, int], float] = {}
    not_logged: dict[tuple[bool, int], int] = {}

    def allow_unsigned(mav: Any, msg_id: int) -> bool:
        # pymavlink asks this both for unsigned frames and for frames whose signature failed;
        # the latter have just incremented badsig_count.
        bad_signature = mav.signing.badsig_count != badsig_seen[0]
        badsig_seen[0] = mav.signing.badsig_count
        if bad_signature or msg_id in guarded or not accept_unsigned_telemetry:
            # logged, but one line per kind and id every log_every_s: a peer with the wrong
            # key (or an attacker) must not fill the disk; every rejection is counted in
            # mav.signing.reject_count
            k = (bad_signature, msg_id)
            now = time.monotonic()
            last = last_logged.get(k)
            if last is None or now - last >= log_every_s:
                n = not_logged.pop(k, 0)
                if len(last_logged) > 1024:
                    last_logged.clear()
                last_logged[k] = now
                log.warning(
                    "rejected %s message id %d%s",
                    "wrongly signed" if bad_signature else "unsigned",
                    msg_id,
                    f" (and {n} more in the last {now - last:.0f} s)" if n and last else "",
                )
            else:
                not_logged[k] = not_logged.get(k, 0) + 1
            return False
        return True

    conn.setup_signing(secret, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    conn.mav.signing.delta_accept_unsigned = accept_unsigned_telemetry
    mav = conn.mav
    mav.check_signature = lambda buf, sys_id, comp_id: _check_signature(mav, buf, sys_id, comp_id)


def _check_signature(mav: Any, msgbuf: bytes | bytearray, src_sys: int, src_comp: int) -> bool:
    """pymavlink's ``MAVLink.check_signature`` with the signature checked *before* the
    stream's timestamp is stored. pymavlink stores the timestamp of any frame first, so one
    forged frame (no key) naming the autopilot's link and a timestamp near 2⁴⁸ made every
    later genuine frame of that stream "old": a link loss anyone could cause. The rules are
    otherwise the same: per (link id, system, component) the timestamp must grow; a new
    stream may be at most one minute (6·10⁶ × 10 µs) behind our own timestamp."""
    import hashlib

    sg = mav.signing
    timestamp = int.from_bytes(msgbuf[-12:-6], "little")
    h = hashlib.sha256()
    h.update(sg.secret_key)
    h.update(msgbuf[:-6])
    if h.digest()[:6] != msgbuf[-6:]:
        return False
    key = (msgbuf[-13], src_sys, src_comp)
    last = sg.stream_timestamps.get(key)
    if last is not None:
        if timestamp <= last:
            return False  # a replay
    elif timestamp + 6000 * 1000 < sg.timestamp:
        return False  # a new stream from more than a minute ago
    sg.stream_timestamps[key] = timestamp
    sg.timestamp = max(sg.timestamp, timestamp)
    return True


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


# The leading fields of each directly decoded message (wire order, before any array or
# extension field), as the direct decoders unpack them; checked against pymavlink's
# definition in _direct_table.
_DIRECT_CORE: dict[int, tuple[str, tuple[str, ...]]] = {
    31: ("<I7f", ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed")),
    32: ("<I6f", ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz")),
    30: ("<I6f", ("time_boot_ms", "roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed")),
    105: ("<Q6f", ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")),
}


def _direct_table(
    mavlink: Any, decoders: Mapping[int, Callable[[tuple[Any, ...], float], Any]]
) -> dict[int, tuple[Any, ...]]:
    """Per message id: (crc_extra byte, core Struct, core size, decoder) for
    :meth:`MessageReader.read_samples`; an id whose pymavlink definition does not start
    with the expected fields (another dialect) is left out (it takes the generic path)."""
    table: dict[int, tuple[Any, ...]] = {}
    for mid, dec in decoders.items():
        cls = mavlink.mavlink_map.get(mid)
        fmt, names = _DIRECT_CORE[mid]
        if cls is None or tuple(cls.ordered_fieldnames[: len(names)]) != names:
            continue
        core = struct.Struct(fmt)
        full = struct.Struct(cls.unpacker.format)
        probe = bytes(range(1, full.size + 1))
        if full.unpack(probe)[: len(names)] != core.unpack_from(probe):
            continue
        table[mid] = (bytes([cls.crc_extra]), core, core.size, dec)
    return table


def _direct_decoders(
    link: AutopilotLink,
) -> dict[int, Callable[[tuple[Any, ...], float], Any]]:
    """Frame → sample for the autopilot's high-rate streams: (core fields, rx) → sample.

    Each mirrors ``handle_message`` → ``_from_autopilot`` for its id exactly (the same float
    operations in the same order, so equal samples; tested): the arrival counted for the
    rate tracker, then validated (``dropped_samples``). Finite checks: ``(a + b + …) * 0.0
    == 0.0`` holds iff all are finite (float32 fields cannot overflow a double sum; inf − inf
    and NaN give NaN). Closures over what they need: no attribute look-ups of the link on
    the way (it is the cold path right after a wake-up).
    """
    ts = link.timesync
    sqrt = math.sqrt
    inf = math.inf
    new_att = _builder(AttitudeSample)
    new_pos = _builder(PositionSample)
    new_imu = _builder(ImuSample)

    def arrivals(mid: int) -> Callable[[float], None]:
        r = link._id_to_rate.get(mid)
        return (lambda _rx: None) if r is None else r.arrivals.append

    def drop() -> None:
        link.dropped_samples += 1

    arr31, arr32, arr30, arr105 = arrivals(31), arrivals(32), arrivals(30), arrivals(105)

    def local_s(remote_us: float, rx: float) -> float:
        # AutopilotLink.local_time_s without its look-ups: ts._best is the estimator's
        # current estimate (same package)
        est = ts._best
        if est is None:
            return rx
        t: float = (remote_us * 1000.0 * est.k + est.b_ns) * 1e-9
        return t if t <= rx else rx

    def attitude_q(f: tuple[Any, ...], rx: float) -> AttitudeSample | None:
        tb, w, x, y, z, p, q, r = f
        arr31(rx)
        n = sqrt(w * w + x * x + y * y + z * z)
        if not 1e-6 <= n < inf or (p + q + r) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new_att(t, rx, (w / n, x / n, y / n, z / n), (p, q, r), "autopilot")

    def local_position(f: tuple[Any, ...], rx: float) -> PositionSample | None:
        tb, x, y, z, vx, vy, vz = f
        arr32(rx)
        if (x + y + z + vx + vy + vz) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new_pos(t, rx, (x, y, z), (vx, vy, vz), "autopilot")

    def attitude(f: tuple[Any, ...], rx: float) -> AttitudeSample | None:
        tb, roll, pitch, yaw, p, q, r = f
        arr30(rx)
        if (roll + pitch + yaw + p + q + r) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tb * 1000.0, rx)
        return new_att(t, rx, from_euler_zyx(roll, pitch, yaw), (p, q, r), "autopilot")

    def highres_imu(f: tuple[Any, ...], rx: float) -> ImuSample | None:
        tu, ax, ay, az, gx, gy, gz = f
        arr105(rx)
        if (ax + ay + az + gx + gy + gz) * 0.0 != 0.0:
            drop()
            return None
        t = local_s(tu, rx)
        return new_imu(t, rx, (ax, ay, az), (gx, gy, gz), "frd", "autopilot")

    return {31: attitude_q, 32: local_position, 30: attitude, 105: highres_imu}


def _builder(cls: type[_T]) -> Callable[..., _T]:
    """A constructor of the frozen, slotted dataclass ``cls`` that sets its slots directly
    (about half the cost of the dataclass ``__init__``, which calls ``object.__setattr__``
    per field), positional arguments in field order, defaults as declared: the same object
    (equal, frozen, same repr). ``cls`` itself if that does not apply to it."""
    import dataclasses

    fields = dataclasses.fields(cls)  # type: ignore[arg-type]
    if (
        "__post_init__" in vars(cls)
        or "__slots__" not in vars(cls)
        or any(not f.init or f.default_factory is not dataclasses.MISSING for f in fields)
    ):
        return cls
    ns: dict[str, Any] = {"_new": object.__new__, "_cls": cls}
    params = []
    for k, f in enumerate(fields):
        ns[f"_s{k}"] = getattr(cls, f.name).__set__
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            ns[f"_d{k}"] = f.default
            params.append(f"{f.name}=_d{k}")
    binds = ", ".join(f"_s{k}=_s{k}" for k in range(len(fields)))
    lines = [f"def build({', '.join(params)}, *, _new=_new, _cls=_cls, {binds}):"]
    lines.append("    o = _new(_cls)")
    lines += [f"    _s{k}(o, {f.name})" for k, f in enumerate(fields)]
    lines.append("    return o")
    exec("\n".join(lines), ns)  # noqa: S102 - generated from the class's own field names
    return ns["build"]  # type: ignore[no-any-return]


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

        Unsigned frames from ``direct_src`` (system, component) whose id is in ``direct`` go
        straight from the frame to a sample: CRC, one ``struct.unpack_from`` of the fields the
        decoder needs, ``decoder(fields, rx)`` (no message object); every other frame is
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
                    if d is not None and data[i + 5] == src_sys and data[i + 6] == src_comp:
                        crc_extra, core, core_size, decoder = d
                        end = i + 10 + plen
                        if crc16(data[i + 1 : end] + crc_extra) != data[end] | (data[end + 1] << 8):
                            self.bad_frames += 1
                        else:
                            if plen >= core_size:
                                t = core.unpack_from(data, i + 10)
                            else:  # MAVLink 2 trims trailing zeros
                                t = core.unpack(data[i + 10 : end] + bytes(core_size - plen))
                            s = decoder(t, rx)
                            if s is not None:
                                append(s)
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


def _is_v1(m: Any) -> bool:
    """True for a message that arrived in a MAVLink 1 frame (magic 0xFE)."""
    buf = m.get_msgbuf()
    return bool(buf) and buf[0] == 0xFE


def _finite(*v: float) -> bool:
    return all(math.isfinite(x) for x in v)


def _norm_q(q: Iterable[float]) -> tuple[float, float, float, float] | None:
    w, x, y, z = (float(c) for c in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-6:
        return None
    return (w / n, x / n, y / n, z / n)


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

    _AP_SAMPLE_IDS = frozenset({26, 27, 30, 31, 32, 105, 245})

    def __init__(
        self,
        conn: Any,
        *,
        clock: Callable[[], float] = time.monotonic,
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
        self.rates_hz = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        for name, hz in self.rates_hz.items():
            if name not in _STREAM_OF or not (0 < hz <= 1000):
                raise ValueError(
                    f"rates_hz[{name!r}]={hz}: need one of {sorted(_STREAM_OF)} "
                    "at a rate in (0, 1000] Hz"
                )
        self.link_timeout_s = link_timeout_s
        self.reask_s = reask_s
        self.timesync_period_s = timesync_period_s
        self.other_sink = other_sink
        self.on_link_change = on_link_change
        wanted: set[int] | None = set(self._POSE_IDS)
        if other_sink is not None:
            wanted = None if other_ids is None else set(self._POSE_IDS) | set(other_ids)
        self.reader = MessageReader(
            conn, wanted_ids=wanted, clock=clock, fast_ids=self._AP_SAMPLE_IDS | {331, 138, 102}
        )
        self.timesync = TimesyncEstimator()
        self.system_id: int | None = autopilot_system_id
        self.component_id: int | None = None
        self.autopilot: str | None = None
        self._forced_sysid = autopilot_system_id is not None
        self._last_hb_s: float | None = None
        self._lost = False
        self._rates = {n: _RateTracker(n, hz) for n, hz in self.rates_hz.items()}
        self._id_to_rate = {MSG_IDS[n]: r for n, r in self._rates.items()}
        self.max_requests = 5
        self._asked: deque[tuple[_RateTracker, float]] = deque()  # SET_MESSAGE_INTERVAL sent
        self._ts_pending: deque[int] = deque(maxlen=16)
        self._last_ts_sent_s = -math.inf
        self.dropped_samples = 0
        self._next_service_s = -math.inf
        self.announce = announce
        self._next_announce_s = -math.inf
        self._early_ok = True  # the last poll drained the socket (see poll)
        # frame → sample without a message object, for the autopilot's high-rate streams
        # (MessageReader.read_samples); same results as handle_message (tested)
        self._direct: dict[int, tuple[Any, ...]] = {}
        if self.reader._fast:  # fastcrc present
            self._direct = _direct_table(mavlink_module().mavlink, _direct_decoders(self))

    # ---- public ----------------------------------------------------------------------
    @property
    def link_lost(self) -> bool:
        """True once an autopilot was seen and its heartbeat stopped for link_timeout_s."""
        return self._lost

    @property
    def found(self) -> bool:
        return self.system_id is not None and self.component_id is not None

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
        now = self.clock()
        out = []
        for r in self._rates.values():
            hz = r.measured_hz(now)
            state = "ok" if r.state == "asking" and hz >= 0.5 * r.ask_hz else r.state
            out.append(
                RateStatus(
                    r.name, r.hz, hz, r.total_requests, r.method, r.msg, r.ask_hz, state
                )  # fmt: skip
            )
        return out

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
        if reader._sock is not None and not getattr(self.conn, "message_hooks", None):
            src = None
            if self.system_id is not None and self.component_id is not None:
                src = (self.system_id, self.component_id)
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
        if self._last_hb_s is not None:
            lost = now - self._last_heard_s() > self.link_timeout_s
            if lost != self._lost:
                self._lost = lost
                log.warning("autopilot link %s", "lost" if lost else "regained")
                if not lost:
                    for r in self._rates.values():
                        r.last_request_s = -math.inf  # it may have rebooted: ask again
                        r.requests = 0
                        if r.state == "gave_up":
                            r.state = "asking"
                if self.on_link_change is not None:
                    self.on_link_change(lost)
        if not self.found and self.announce and now >= self._next_announce_s:
            # udpout/tcp peers (SITL, routers) only talk to whom they have heard: say hello,
            # unless a component on this connection (ArmComponent) sends its own HEARTBEAT
            # with these ids: a second one (status 0, mode 0) would contradict it
            self._next_announce_s = now + 1.0
            if getattr(self.conn, "delta_heartbeat_sender", None) is None:
                self._send("heartbeat_send", 18, _MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if not self.found or self._lost:
            return
        self._request_rates(now)
        est = self.timesync.estimate
        period = self.timesync_period_s if est is not None and est.n_samples >= 5 else 0.1
        if now - self._last_ts_sent_s >= period:
            self._last_ts_sent_s = now
            t0 = int(now * 1e9)
            self._ts_pending.append(t0)
            self._send_timesync(0, t0, self.system_id, self.component_id)

    def _last_heard_s(self) -> float:
        """When the autopilot was last heard: its latest HEARTBEAT or the latest frame of a
        requested stream from it (their arrival times are kept for the rate check anyway).
        A 1 Hz heartbeat alone is fragile: when a flood fills the socket and the kernel
        drops most datagrams, two lost heartbeats in a row would be a "link loss" while
        the pose still arrives at 100 Hz."""
        heard = self._last_hb_s
        assert heard is not None
        for r in self._rates.values():
            a = r.arrivals
            if a and a[-1] > heard:
                heard = a[-1]
        return heard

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
        from_ap = src_sys == self.system_id and src_comp == self.component_id
        if mid == 0:
            return self._heartbeat(msg, rx, src_sys, src_comp, from_ap)
        try:
            if mid == 111:
                self._timesync_msg(msg, rx, from_ap)
                return None
            if from_ap:
                r = self._id_to_rate.get(mid)
                if r is not None:
                    r.arrivals.append(rx)
            if mid in (331, 138, 102):
                if from_ap and mid == 331:
                    return self._odometry(
                        msg, rx, "autopilot", self.local_time_s(msg.time_usec, rx)
                    )
                s = self._mocap(mid, msg, rx)
                if s is not None:  # a pose source: kept during a backlog (MessageReader)
                    self.reader.keep_senders.add(src_sys << 8 | src_comp)
                return s
            if from_ap and mid in self._AP_SAMPLE_IDS:
                return self._from_autopilot(mid, msg, rx)
        except (ValueError, TypeError, OverflowError, AttributeError):
            self.dropped_samples += 1
            return None
        if mid == 77 and from_ap and self._ack(msg):
            return None
        if self.other_sink is not None:
            self.other_sink(msg, rx)
        return None

    def _heartbeat(
        self, msg: Any, rx: float, sys_id: int, comp_id: int, from_ap: bool
    ) -> HeartbeatSample | None:
        if not from_ap:
            if self.component_id is not None or msg.autopilot == _MAV_AUTOPILOT_INVALID:
                if self.other_sink is not None:
                    self.other_sink(msg, rx)
                return None
            if msg.type == _MAV_TYPE_GCS or (self._forced_sysid and sys_id != self.system_id):
                if self.other_sink is not None:
                    self.other_sink(msg, rx)
                return None
            self.system_id, self.component_id = sys_id, comp_id
            self.autopilot = {
                _MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
                _MAV_AUTOPILOT_PX4: "px4",
            }.get(msg.autopilot, "other")
            log.info("autopilot %s at %d/%d", self.autopilot, sys_id, comp_id)
        self._last_hb_s = rx
        if self.other_sink is not None:
            self.other_sink(msg, rx)  # the arm component learns the autopilot's flavour
        return HeartbeatSample(
            t_s=rx,
            rx_t_s=rx,
            system_id=sys_id,
            component_id=comp_id,
            autopilot=self.autopilot or "other",
            armed=bool(msg.base_mode & _MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode=int(msg.custom_mode),
            base_mode=int(msg.base_mode),
            system_status=int(msg.system_status),
        )

    def _from_autopilot(self, mid: int, m: Any, rx: float) -> Sample | None:
        if mid == 31:  # ATTITUDE_QUATERNION
            q = _norm_q((m.q1, m.q2, m.q3, m.q4))
            if q is None or not _finite(m.rollspeed, m.pitchspeed, m.yawspeed):
                self.dropped_samples += 1
                return None
            return AttitudeSample(
                self.local_time_s(m.time_boot_ms * 1000.0, rx),
                rx,
                q,
                (m.rollspeed, m.pitchspeed, m.yawspeed),
                "autopilot",
            )
        if mid == 32:  # LOCAL_POSITION_NED
            if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
                self.dropped_samples += 1
                return None
            return PositionSample(
                self.local_time_s(m.time_boot_ms * 1000.0, rx),
                rx,
                (m.x, m.y, m.z),
                (m.vx, m.vy, m.vz),
                "autopilot",
            )
        if mid == 30:  # ATTITUDE (Euler), ArduPilot's default
            if not _finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed):
                self.dropped_samples += 1
                return None
            return AttitudeSample(
                self.local_time_s(m.time_boot_ms * 1000.0, rx),
                rx,
                from_euler_zyx(m.roll, m.pitch, m.yaw),
                (m.rollspeed, m.pitchspeed, m.yawspeed),
                "autopilot",
            )
        if mid == 105:  # HIGHRES_IMU: m/s², rad/s
            a, g = (m.xacc, m.yacc, m.zacc), (m.xgyro, m.ygyro, m.zgyro)
            if not _finite(*a, *g):
                self.dropped_samples += 1
                return None
            return ImuSample(self.local_time_s(m.time_usec, rx), rx, a, g, "frd", "autopilot")
        if mid == 26 or (mid == 27 and self.autopilot == "ardupilot"):
            # SCALED_IMU: mG and mrad/s. ArduPilot fills RAW_IMU with the same units.
            t = m.time_boot_ms * 1000.0 if mid == 26 else m.time_usec
            return ImuSample(
                self.local_time_s(t, rx),
                rx,
                (m.xacc * _G_M_S2e3, m.yacc * _G_M_S2e3, m.zacc * _G_M_S2e3),
                (m.xgyro * 1e-3, m.ygyro * 1e-3, m.zgyro * 1e-3),
                "frd",
                "autopilot",
            )
        if mid == 245:  # EXTENDED_SYS_STATE
            try:
                ls = LandedState(m.landed_state)
            except ValueError:
                ls = LandedState.UNDEFINED
            return LandedStateSample(rx, rx, ls)
        if mid == 331:  # ODOMETRY from the autopilot itself
            return self._odometry(m, rx, "autopilot", self.local_time_s(m.time_usec, rx))
        return None

    def _mocap(self, mid: int, m: Any, rx: float) -> OdometrySample | None:
        t = _epoch_to_local(m.time_usec if mid != 102 else m.usec, rx)
        if mid == 331:
            return self._odometry(m, rx, "mocap", t)
        if mid == 138:  # ATT_POS_MOCAP: q (w,x,y,z) NED←FRD, position NED
            q = _norm_q(m.q)
            if q is None or not _finite(m.x, m.y, m.z):
                self.dropped_samples += 1
                return None
            return OdometrySample(t, rx, (m.x, m.y, m.z), q, None, None, "mocap")
        # VISION_POSITION_ESTIMATE: position NED, Euler
        if not _finite(m.x, m.y, m.z, m.roll, m.pitch, m.yaw):
            self.dropped_samples += 1
            return None
        q = from_euler_zyx(m.roll, m.pitch, m.yaw)
        return OdometrySample(t, rx, (m.x, m.y, m.z), q, None, None, "mocap")

    def _odometry(self, m: Any, rx: float, source: str, t: float) -> OdometrySample | None:
        # frame_id: 1 LOCAL_NED (or 20 LOCAL_FRD, accepted as NED-aligned); child 12 BODY_FRD
        if m.frame_id not in (1, 20):
            self.dropped_samples += 1
            return None
        q = _norm_q(m.q)
        if q is None or not _finite(m.x, m.y, m.z):
            self.dropped_samples += 1
            return None
        vel = None
        v = (m.vx, m.vy, m.vz)
        if _finite(*v):
            vel = rotate(q, v) if m.child_frame_id == 12 else v  # body velocity → NED
        rates = (m.rollspeed, m.pitchspeed, m.yawspeed)
        return OdometrySample(
            t, rx, (m.x, m.y, m.z), q, vel, rates if _finite(*rates) else None, source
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

    def _ack(self, m: Any) -> bool:
        if m.command != _MAV_CMD_SET_MESSAGE_INTERVAL:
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
        if m.result == 0:
            if not r.acked and (r.msg, r.ask_hz) != (r.name, r.hz):
                self._notice(f"{r.name} {r.hz:g} Hz denied; {r.msg} {r.ask_hz:g} Hz")
            r.acked = True
        elif m.result == 2:  # DENIED: a lower rate, then the message's alternative
            self._denied(r)
        elif m.result == 3:  # UNSUPPORTED (the command): the old protocol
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
        alt = _ALTERNATIVE.get(r.msg)
        if alt is not None and r.msg == r.name:
            if alt in self._rates or any(x.msg == alt for x in self._rates.values()):
                r.state = "denied"
                self._notice(f"{r.name} denied by the autopilot; {alt} is used")
                return
            r.msg, r.ask_hz = alt, r.hz
            self._id_to_rate = {MSG_IDS[x.msg]: x for x in self._rates.values()}
            r.arrivals.clear()
            if self._direct:  # the direct decoders count arrivals per message id
                self._direct = _direct_table(mavlink_module().mavlink, _direct_decoders(self))
            return
        r.state = "denied"
        what = r.name if r.msg == r.name else f"{r.name} and {r.msg}"
        self._notice(f"{what} denied by the autopilot")

    def _notice(self, text: str) -> None:
        """A WARNING in the log and one STATUSTEXT (severity WARNING) to the GCS."""
        log.warning("autopilot streams: %s", text)
        self._send("statustext_send", 4, text.encode("ascii", "replace")[:50])

    def _request_rates(self, now: float) -> None:
        for r in self._rates.values():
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
                    _MAV_CMD_SET_MESSAGE_INTERVAL,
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
                    _STREAM_OF.get(r.msg, 0),
                    max(1, int(round(r.ask_hz))),
                    1,
                )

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


_G_M_S2e3 = _G_M_S2 * 1e-3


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


def _epoch_to_local(stamp_us: float, rx: float) -> float:
    """Local time of a mocap stamp: a Unix-epoch µs stamp within 1 s of now is mapped through
    the wall clock; anything else (boot time of an unknown clock) counts as just received."""
    if stamp_us > 1e15:
        lag = time.time() - stamp_us * 1e-6
        if 0.0 <= lag < 1.0:
            return rx - lag
    return rx
