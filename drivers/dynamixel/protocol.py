"""Dynamixel Protocol 2.0 as pure functions on bytes (ROBOTIS e-manual, "Protocol 2.0").

Wire format (little endian)::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS ... | CRC_L CRC_H

``LEN`` counts INST + PARAMS + CRC (= len(params) + 3). A status packet has ``INST = 0x55``
and its first parameter is the error byte: bit 7 is the *alert* bit (a hardware error is
latched, read Hardware Error Status(70)), bits 0..6 the error number (``StatusError``).

Byte stuffing: in INST..PARAMS (not the CRC), every ``FF FF FD`` gets an extra ``FD``
(``FF FF FD FD``); LEN and the CRC are computed on the stuffed bytes. The receiver searches
for ``FF FF FD`` not followed by ``FD``, checks the CRC on the raw bytes, then unstuffs.

CRC-16: polynomial 0x8005, initial value 0, no reflection, no final xor (the e-manual's
table, identical to the dynamixel-sdk's ``updateCRC``), over every byte from the header up to
the last parameter.

FAST_SYNC_READ (0x8A) returns ONE status packet with ID 0xFE built by the chain:
``FF FF FD 00 FE LEN 55 | ERR1 ID1 DATA1 CRC1 | ERR2 ID2 DATA2 CRC2 | ... | ERRn IDn DATAn | CRC``
where each inner CRC is the running CRC of the packet so far (checked only by the servos).
Fast status packets are not byte-stuffed.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import IntEnum

try:  # pymavlink's dependency: a compiled CRC-16/UMTS, Protocol 2.0's CRC
    from fastcrc import crc16 as _fastcrc16
except ImportError:  # the table loop below does the same, ~15 × slower
    _fastcrc16 = None

__all__ = [
    "HEADER",
    "BROADCAST_ID",
    "MAX_ID",
    "MAX_PACKET_LEN",
    "STATUS_INSTRUCTION",
    "ALERT_BIT",
    "Instruction",
    "StatusError",
    "Packet",
    "ProtocolError",
    "crc16",
    "stuff",
    "unstuff",
    "encode_packet",
    "encode_instruction",
    "encode_status",
    "decode_packet",
    "StreamParser",
    "CorruptFrame",
    "ping",
    "read",
    "write",
    "reg_write",
    "action",
    "reboot",
    "factory_reset",
    "sync_read",
    "fast_sync_read",
    "sync_write",
    "sync_write_u32",
    "bulk_read",
    "bulk_write",
    "encode_fast_sync_status",
    "decode_fast_sync_status",
    "u8",
    "u16",
    "u32",
    "i16",
    "i32",
]

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC
MAX_PACKET_LEN = 1024  # the SDK's RXPACKET_MAX_LEN; a longer LEN field means garbage
STATUS_INSTRUCTION = 0x55
ALERT_BIT = 0x80


class Instruction(IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


class StatusError(IntEnum):
    """Error number in bits 0..6 of a status packet's error byte."""

    NONE = 0x00
    RESULT_FAIL = 0x01
    INSTRUCTION = 0x02
    CRC = 0x03
    DATA_RANGE = 0x04
    DATA_LENGTH = 0x05
    DATA_LIMIT = 0x06
    ACCESS = 0x07


class ProtocolError(ValueError):
    """Bytes that are not a valid Protocol 2.0 packet (bad header, length or CRC)."""


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16_table(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16 (poly 0x8005, MSB first, no reflection: CRC-16/UMTS) of ``data``, continuing
    from ``crc``, by the e-manual's table."""
    t = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) ^ t[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """:func:`crc16_table`'s CRC, by fastcrc's compiled CRC-16/UMTS where it is installed
    (every tick checks four packets: 30 µs of the table loop on a slow core)."""
    if _fastcrc16 is None:
        return crc16_table(data, crc)
    return _fastcrc16.umts(bytes(data), crc)  # type: ignore[no-any-return]


_HEADER_TAIL = b"\xff\xff\xfd"  # the header's FF FF FD, stuffed where it recurs in a body


def stuff(body: bytes) -> bytes:
    """Insert an FD after every FF FF FD in INST..PARAMS (the header bytes precede them)."""
    return bytes(body).replace(_HEADER_TAIL, _HEADER_TAIL + b"\xfd")


def unstuff(body: bytes) -> bytes:
    """Remove the FD that follows every FF FF FD (inverse of ``stuff``)."""
    return bytes(body).replace(_HEADER_TAIL + b"\xfd", _HEADER_TAIL)


@dataclass(frozen=True, slots=True)
class Packet:
    """A decoded packet. For a status packet ``instruction`` is 0x55 and ``error`` is set;
    ``params`` never includes the error byte (unstuffed, except fast status packets)."""

    servo_id: int
    instruction: int
    params: bytes
    error: int = 0

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS_INSTRUCTION

    @property
    def alert(self) -> bool:
        return bool(self.error & ALERT_BIT)

    @property
    def error_number(self) -> int:
        return self.error & 0x7F


def encode_packet(
    servo_id: int, instruction: int, params: bytes = b"", *, stuffing: bool = True
) -> bytes:
    """Header + id + length + stuffed (instruction, params) + CRC."""
    if not 0 <= servo_id <= 0xFE or servo_id == 0xFD:
        raise ValueError(f"servo_id {servo_id} out of range 0..252 or 254 (broadcast)")
    body = bytes((instruction,)) + bytes(params)
    if stuffing:
        body = stuff(body)
    length = len(body) + 2
    if length + 7 > MAX_PACKET_LEN:
        raise ValueError(f"packet length {length + 7} exceeds {MAX_PACKET_LEN} bytes")
    head = HEADER + bytes((servo_id, length & 0xFF, length >> 8))
    crc = crc16(body, crc16(head))
    return head + body + bytes((crc & 0xFF, crc >> 8))


def encode_instruction(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    return encode_packet(servo_id, instruction, params)


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    return encode_packet(servo_id, STATUS_INSTRUCTION, bytes((error & 0xFF,)) + bytes(params))


def _finish(servo_id: int, body: bytes) -> Packet:
    """Turn a CRC-checked raw body (INST..PARAMS) into a Packet."""
    instruction = body[0]
    fast_status = instruction == STATUS_INSTRUCTION and servo_id == BROADCAST_ID
    if not fast_status:
        body = unstuff(body)
    if instruction == STATUS_INSTRUCTION:
        if len(body) < 2:
            raise ProtocolError("status packet without an error byte")
        return Packet(servo_id, instruction, bytes(body[2:]), body[1])
    return Packet(servo_id, instruction, bytes(body[1:]))


def decode_packet(data: bytes) -> Packet:
    """Decode exactly one packet (no leading or trailing bytes)."""
    if len(data) < 10 or data[:4] != HEADER:
        raise ProtocolError("missing header FF FF FD 00 or packet shorter than 10 bytes")
    length = data[5] | (data[6] << 8)
    if length < 3 or length + 7 != len(data):
        raise ProtocolError(f"length field {length} does not match {len(data)} bytes")
    crc = data[-2] | (data[-1] << 8)
    if crc16(data[:-2]) != crc:
        raise ProtocolError("CRC mismatch")
    return _finish(data[4], data[7:-2])


@dataclass(frozen=True, slots=True)
class CorruptFrame:
    """A header was found but the frame after it was bad (CRC or length); ``servo_id`` is
    the id byte after the header (may itself be corrupt)."""

    servo_id: int
    reason: str


class StreamParser:
    """Incremental parser over a byte stream. ``feed`` bytes, then ``pop`` returns the next
    ``Packet`` or ``CorruptFrame``, or None when more bytes are needed. After garbage or a
    bad CRC it resynchronises on the next header; it never raises on input bytes."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray()

    def feed(self, data: bytes) -> None:
        self._buf += data

    def clear(self) -> None:
        self._buf.clear()

    @property
    def pending(self) -> int:
        return len(self._buf)

    def pop(self) -> Packet | CorruptFrame | None:
        buf = self._buf
        while True:
            i = buf.find(b"\xff\xff\xfd")
            if i < 0:
                # keep a possible partial header at the end
                keep = 2 if buf.endswith(b"\xff\xff") else (1 if buf.endswith(b"\xff") else 0)
                del buf[: len(buf) - keep]
                return None
            if i:
                del buf[:i]
            if len(buf) < 7:
                return None
            if buf[3] != 0x00:  # FF FF FD FD is stuffing, anything else is not a header
                del buf[:3]
                continue
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length + 7 > MAX_PACKET_LEN or buf[4] == 0xFD or buf[4] == 0xFF:
                sid = buf[4]
                del buf[:3]
                return CorruptFrame(sid, f"bad length {length} or id {sid}")
            total = length + 7
            if len(buf) < total:
                return None
            frame = bytes(buf[:total])
            crc = frame[-2] | (frame[-1] << 8)
            if crc16(frame[:-2]) != crc:
                del buf[:3]
                return CorruptFrame(frame[4], "CRC mismatch")
            del buf[:total]
            try:
                return _finish(frame[4], frame[7:-2])
            except ProtocolError as e:
                return CorruptFrame(frame[4], str(e))

    def pop_statuses(self, ids: Sequence[int], length: int) -> list[tuple[int, bytes]] | None:
        """The status packets of ``ids``, in that order, each with ``length`` parameter bytes
        (a SYNC_READ's replies), when the buffer starts with exactly them, CRCs right and
        nothing stuffed: [(error byte, params)], consumed. Else None and nothing consumed
        (:meth:`pop` then sorts out what is there)."""
        buf = self._buf
        size = 11 + length
        if len(buf) < size * len(ids):
            return None
        out = []
        off = 0
        n_field = length + 4
        for sid in ids:
            if (
                buf[off : off + 4] != HEADER
                or buf[off + 4] != sid
                or buf[off + 5] | (buf[off + 6] << 8) != n_field
                or buf[off + 7] != STATUS_INSTRUCTION
            ):
                return None
            frame = bytes(buf[off : off + size])
            if crc16(frame[:-2]) != frame[-2] | (frame[-1] << 8) or b"\xff\xff\xfd" in frame[7:-2]:
                return None
            out.append((frame[8], frame[9:-2]))
            off += size
        del buf[:off]
        return out


# ---- little-endian helpers -------------------------------------------------------------


def u8(v: int) -> bytes:
    return bytes((v & 0xFF,))


def u16(v: int) -> bytes:
    return (v & 0xFFFF).to_bytes(2, "little")


def u32(v: int) -> bytes:
    return (v & 0xFFFFFFFF).to_bytes(4, "little")


def i16(b: bytes, offset: int = 0) -> int:
    return int.from_bytes(b[offset : offset + 2], "little", signed=True)


def i32(b: bytes, offset: int = 0) -> int:
    return int.from_bytes(b[offset : offset + 4], "little", signed=True)


# ---- instruction builders (whole packets) ------------------------------------------------


def ping(servo_id: int) -> bytes:
    return encode_instruction(servo_id, Instruction.PING)


def read(servo_id: int, address: int, length: int) -> bytes:
    return encode_instruction(servo_id, Instruction.READ, u16(address) + u16(length))


def write(servo_id: int, address: int, data: bytes) -> bytes:
    return encode_instruction(servo_id, Instruction.WRITE, u16(address) + bytes(data))


def reg_write(servo_id: int, address: int, data: bytes) -> bytes:
    return encode_instruction(servo_id, Instruction.REG_WRITE, u16(address) + bytes(data))


def action(servo_id: int = BROADCAST_ID) -> bytes:
    return encode_instruction(servo_id, Instruction.ACTION)


def reboot(servo_id: int) -> bytes:
    return encode_instruction(servo_id, Instruction.REBOOT)


def factory_reset(servo_id: int, option: int = 0x02) -> bytes:
    return encode_instruction(servo_id, Instruction.FACTORY_RESET, u8(option))


def sync_read(address: int, length: int, ids: Sequence[int]) -> bytes:
    return encode_instruction(
        BROADCAST_ID, Instruction.SYNC_READ, u16(address) + u16(length) + bytes(ids)
    )


def fast_sync_read(address: int, length: int, ids: Sequence[int]) -> bytes:
    return encode_instruction(
        BROADCAST_ID, Instruction.FAST_SYNC_READ, u16(address) + u16(length) + bytes(ids)
    )


def sync_write(address: int, length: int, data: Mapping[int, bytes]) -> bytes:
    params = bytearray(u16(address) + u16(length))
    for sid, d in data.items():
        if len(d) != length:
            raise ValueError(f"sync_write: id {sid} has {len(d)} bytes, expected {length}")
        params.append(sid)
        params += d
    return encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


_U32_BODIES: dict[int, struct.Struct] = {}  # SYNC_WRITE bodies of n four-byte values, by n


def sync_write_u32(address: int, ids: Sequence[int], values: Sequence[int]) -> bytes:
    """``sync_write(address, 4, {id: u32(value)})``, the same bytes, by one ``struct`` pack
    of the body (a control tick's goals; stuffed bodies take ``sync_write``'s way)."""
    n = len(ids)
    body_st = _U32_BODIES.get(n)
    if body_st is None:
        body_st = _U32_BODIES[n] = struct.Struct("<BHH" + "BI" * n)
    args: list[int] = [Instruction.SYNC_WRITE, address, 4]
    for sid, v in zip(ids, values, strict=True):
        args.append(sid)
        args.append(v & 0xFFFFFFFF)
    try:
        body = body_st.pack(*args)
    except struct.error:  # an id or address out of range: sync_write says which
        body = _HEADER_TAIL
    if _HEADER_TAIL in body or len(set(ids)) != n:
        return sync_write(address, 4, {sid: u32(v) for sid, v in zip(ids, values, strict=True)})
    length = n * 5 + 7  # INST + address + length + n (id, value) + CRC
    pkt = HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8)) + body
    crc = crc16(pkt)
    return pkt + bytes((crc & 0xFF, crc >> 8))


def bulk_read(items: Iterable[tuple[int, int, int]]) -> bytes:
    """items: (servo_id, address, length)."""
    params = bytearray()
    for sid, addr, n in items:
        params.append(sid)
        params += u16(addr) + u16(n)
    return encode_instruction(BROADCAST_ID, Instruction.BULK_READ, bytes(params))


def bulk_write(items: Iterable[tuple[int, int, bytes]]) -> bytes:
    """items: (servo_id, address, data)."""
    params = bytearray()
    for sid, addr, d in items:
        params.append(sid)
        params += u16(addr) + u16(len(d)) + bytes(d)
    return encode_instruction(BROADCAST_ID, Instruction.BULK_WRITE, bytes(params))


def encode_fast_sync_status(entries: Sequence[tuple[int, int, bytes]]) -> bytes:
    """The chain's combined FAST_SYNC_READ reply; entries are (servo_id, error, data)."""
    if not entries:
        raise ValueError("fast sync status needs at least one entry")
    length = 1 + sum(2 + len(d) for _, _, d in entries) + 2 * (len(entries) - 1) + 2
    out = bytearray(HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, 0x55)))
    for k, (sid, err, data) in enumerate(entries):
        out += bytes((err & 0xFF, sid)) + bytes(data)
        crc = crc16(out)
        if k < len(entries) - 1:
            out += bytes((crc & 0xFF, crc >> 8))
    out += bytes((crc & 0xFF, crc >> 8))
    return bytes(out)


def decode_fast_sync_status(
    packet: Packet, length: int, count: int
) -> list[tuple[int, int, bytes]]:
    """Split a decoded FAST_SYNC_READ status (``packet.error`` is the first servo's error,
    ``packet.params`` the rest) into (servo_id, error, data) for ``count`` servos."""
    raw = bytes((packet.error,)) + packet.params
    step = length + 4
    if len(raw) != step * count - 2:
        raise ProtocolError(f"fast sync status has {len(raw)} bytes, expected {step * count - 2}")
    out = []
    for k in range(count):
        o = k * step
        out.append((raw[o + 1], raw[o], raw[o + 2 : o + 2 + length]))
    return out
