"""A small Xsens Xbus client written from the MT Low Level Communication Protocol document
alone, for the tests: it shares no code with ``drivers.imu`` (nor with ``sitl.imu``), so a
mistake in the driver's framing, acknowledgements or decoding is not repeated here.

(ethz-asl's ``mtdevice.py`` is not on the package index; this stands in for it.)

Message: FA FF MID LEN [LENH LENL if LEN = 0xFF] DATA CS, with CS making the sum of every
byte after FA equal to 0 mod 256. A command MID m is acknowledged by m + 1, or answered by
MID 0x42 with an error code. MTData2 (0x36): packets of (data id u16, size u8, payload).
Data id bits: 0x0003 precision (0 float32, 1 fp12.20, 2 fp16.32, 3 float64), 0x000C
coordinates (0 ENU, 4 NED, 8 NWU).
"""

from __future__ import annotations

import struct
import time


def frame(mid: int, data: bytes = b"") -> bytes:
    if len(data) < 255:
        head = [0xFF, mid, len(data)]
    else:
        head = [0xFF, mid, 0xFF, len(data) >> 8, len(data) & 0xFF]
    body = bytes(head) + data
    return b"\xfa" + body + bytes([(256 - sum(body) % 256) % 256])


class RefError(Exception):
    pass


class RefClient:
    """GoToConfig / SetOutputConfiguration / GoToMeasurement / read MTData2 on a port."""

    def __init__(self, port, *, tries: int = 5, wait_s: float = 0.3) -> None:  # type: ignore[no-untyped-def]
        self.port = port
        self.tries = tries
        self.wait_s = wait_s
        self.buf = bytearray()

    def _messages(self, deadline: float):  # type: ignore[no-untyped-def]
        while time.monotonic() < deadline:
            self.buf += self.port.read(max(1, self.port.in_waiting))
            while True:
                i = self.buf.find(b"\xfa\xff")
                if i < 0:
                    del self.buf[:-1]
                    break
                del self.buf[:i]
                if len(self.buf) < 5:
                    break
                n, start = self.buf[3], 4
                if n == 0xFF:
                    if len(self.buf) < 7:
                        break
                    n, start = (self.buf[4] << 8) | self.buf[5], 6
                end = start + n + 1
                if len(self.buf) < end:
                    break
                msg = bytes(self.buf[:end])
                if sum(msg[1:]) % 256:
                    del self.buf[:1]
                    continue
                del self.buf[:end]
                yield msg[2], msg[start : start + n]

    def command(self, mid: int, data: bytes = b"") -> bytes:
        for _ in range(self.tries):
            self.port.write(frame(mid, data))
            for got, payload in self._messages(time.monotonic() + self.wait_s):
                if got == mid + 1:
                    return payload
                if got == 0x42:
                    raise RefError(f"error {payload[0]:#04x} for MID {mid:#04x}")
        raise RefError(f"no ack for MID {mid:#04x}")

    def configure(self, items: list[tuple[int, int]]) -> list[tuple[int, int]]:
        self.command(0x30)
        echo = self.command(0xC0, b"".join(struct.pack(">HH", d, r) for d, r in items))
        got = [struct.unpack_from(">HH", echo, k) for k in range(0, len(echo), 4)]
        self.command(0x10)
        return got

    def read_mtdata2(self, n: int, timeout_s: float = 3.0) -> list[dict[int, tuple]]:  # type: ignore[type-arg]
        out: list[dict[int, tuple]] = []  # type: ignore[type-arg]
        deadline = time.monotonic() + timeout_s
        for mid, payload in self._messages(deadline):
            if mid == 0x36:
                out.append(parse_mtdata2(payload))
                if len(out) >= n:
                    break
        return out


def _values(payload: bytes, precision: int) -> tuple[float, ...]:
    if precision == 0:
        return struct.unpack(f">{len(payload) // 4}f", payload)
    if precision == 3:
        return struct.unpack(f">{len(payload) // 8}d", payload)
    if precision == 1:
        return tuple(v / 1048576.0 for v in struct.unpack(f">{len(payload) // 4}i", payload))
    vals = []
    for k in range(0, len(payload), 6):
        frac = int.from_bytes(payload[k : k + 4], "big")
        whole = int.from_bytes(payload[k + 4 : k + 6], "big", signed=True)
        vals.append(whole + frac / 4294967296.0)
    return tuple(vals)


def parse_mtdata2(data: bytes) -> dict[int, tuple]:  # type: ignore[type-arg]
    """{data id: values}; floats for the orientation/acceleration/angular-velocity groups
    (0x2000, 0x4000, 0x8000) and temperature (0x0800), integers for the rest."""
    out: dict[int, tuple] = {}  # type: ignore[type-arg]
    i = 0
    while i < len(data):
        did, size = struct.unpack_from(">HB", data, i)
        payload = data[i + 3 : i + 3 + size]
        i += 3 + size
        group = did & 0xF800
        if group in (0x0800, 0x2000, 0x4000, 0x8000):
            out[did] = _values(payload, did & 0x3)
        elif size == 2:
            out[did] = struct.unpack(">H", payload)
        else:
            out[did] = struct.unpack(f">{size // 4}I", payload)
    return out
