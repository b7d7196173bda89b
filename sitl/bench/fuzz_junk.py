"""The eight kinds of junk datagram `delta-companion bench fuzz` sends (benchmark code only).

``junk_datagrams(rng, n, target=(sys, comp), autopilot=(sys, comp))`` → [(kind, bytes)], the
kinds in turn:

- ``random``: random bytes, 1 B to 64 KiB (some start with the MAVLink 2 magic 0xFD);
- ``truncated``: a valid MAVLink 2 frame cut short;
- ``bitflip``: a valid frame with a few bits flipped (CRC no longer matches);
- ``bad_crc``: a valid frame whose CRC bytes are wrong;
- ``unknown_id``: a well-formed frame (right CRC) of a message id no dialect knows;
- ``wrong_source``: well-formed pose frames (ATTITUDE_QUATERNION, LOCAL_POSITION_NED) and a
  disarmed HEARTBEAT, valid CRC, from a system/component that is not the autopilot; a
  COMMAND_LONG/PARAM_SET addressed to another component;
- ``bad_length``: frames whose length byte disagrees with the datagram (longer, shorter);
- ``v1_and_packed``: MAVLink 1 frames, and 64 KiB datagrams packed with hundreds of valid,
  small frames from another system.

Every frame with a valid CRC carries values that must never be applied: a 90° roll, a
position 777 m away, a disarmed heartbeat; :data:`MARK_POSITION_M` lets the bench find them
in the poses the service used.
"""

from __future__ import annotations

import os
import random
import struct
from typing import Any

__all__ = ["KINDS", "MARK_POSITION_M", "junk_datagrams"]

KINDS = (
    "random",
    "truncated",
    "bitflip",
    "bad_crc",
    "unknown_id",
    "wrong_source",
    "bad_length",
    "v1_and_packed",
)
MARK_POSITION_M = 777.0
_Q_ROLL_90 = (0.7071067811865476, 0.7071067811865476, 0.0, 0.0)


def _mav(sys_id: int, comp_id: int) -> Any:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as m

    return m, m.MAVLink(None, srcSystem=sys_id, srcComponent=comp_id)


def _crc(buf: bytes, extra: int) -> int:
    from pymavlink.generator.mavcrc import x25crc

    c = x25crc(buf)
    c.accumulate(bytes([extra]))
    return int(c.crc)


def _frame_with_id(msg_id: int, payload: bytes, sys_id: int, comp_id: int, seq: int) -> bytes:
    hdr = bytes([len(payload), 0, 0, seq & 0xFF, sys_id, comp_id]) + msg_id.to_bytes(3, "little")
    crc = _crc(hdr + payload, 0x5A)
    return b"\xfd" + hdr + payload + struct.pack("<H", crc)


def junk_datagrams(
    rng: random.Random,
    n: int,
    *,
    target: tuple[int, int] = (1, 25),
    autopilot: tuple[int, int] = (1, 1),
) -> list[tuple[str, bytes]]:
    """``n`` junk datagrams, the kinds of :data:`KINDS` in turn (see the module docstring)."""
    m, mav_other = _mav(7, 200)
    ap_sys, ap_comp = autopilot
    _, mav_fake_comp = _mav(ap_sys, ap_comp + 10)  # the autopilot's system, another component
    mark = MARK_POSITION_M

    def valid() -> bytes:
        k = rng.randrange(4)
        if k == 0:
            msg = m.MAVLink_attitude_quaternion_message(rng.randrange(1 << 32), *_Q_ROLL_90,
                                                        0.0, 0.0, 0.0)  # fmt: skip
        elif k == 1:
            msg = m.MAVLink_local_position_ned_message(rng.randrange(1 << 32), mark, mark,
                                                       -mark, 0, 0, 0)  # fmt: skip
        elif k == 2:
            msg = m.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)  # disarmed
        else:
            msg = m.MAVLink_odometry_message(rng.randrange(1 << 62), 1, 12, mark, mark, -mark,
                                             list(_Q_ROLL_90), 0, 0, 0, 0, 0, 0,
                                             [float("nan")] * 21, [float("nan")] * 21)  # fmt: skip
        return bytes(msg.pack(mav_other if rng.random() < 0.5 else mav_fake_comp))

    out: list[tuple[str, bytes]] = []
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        if kind == "random":
            size = 1 + int(rng.random() ** 3 * 65507)  # mostly small, some up to 64 KiB
            d = bytearray(rng.randbytes(size))
            if rng.random() < 0.5:
                d[0] = 0xFD
            data = bytes(d)
        elif kind == "truncated":
            f = valid()
            data = f[: rng.randrange(1, len(f))]
        elif kind == "bitflip":
            d = bytearray(valid())
            for _ in range(1 + rng.randrange(3)):
                j = rng.randrange(1, len(d))
                d[j] ^= 1 << rng.randrange(8)
            data = bytes(d)
        elif kind == "bad_crc":
            d = bytearray(valid())
            d[-1] ^= 0xFF
            data = bytes(d)
        elif kind == "unknown_id":
            mid = rng.choice((60000, 0xFFFFFF, 12345, 299999))
            data = _frame_with_id(mid, rng.randbytes(rng.randrange(0, 255)), *autopilot, i)
        elif kind == "wrong_source":
            r = rng.randrange(3)
            if r == 0:
                data = valid()
            elif r == 1:  # a command to a component that is not the arm
                data = bytes(
                    m.MAVLink_command_long_message(target[0], target[1] + 1, 31010, 0,
                                                   3, 0, 0, 0, 0, 0, 0).pack(mav_other)
                )  # fmt: skip
            else:  # a parameter write to another system
                data = bytes(
                    m.MAVLink_param_set_message((target[0] % 250) + 3, target[1],
                                                b"ARM_VMAX_M_S", 9.0, 9).pack(mav_other)
                )  # fmt: skip
        elif kind == "bad_length":
            d = bytearray(valid())
            d[1] = (d[1] + rng.choice((1, 7, 100, 200))) & 0xFF
            data = bytes(d) if rng.random() < 0.5 else bytes(d) + rng.randbytes(300)
        else:  # v1_and_packed
            if rng.random() < 0.5:  # HEARTBEAT (disarmed) in a MAVLink 1 frame, valid CRC
                body = bytes([9, i & 0xFF, ap_sys, ap_comp, 0]) + struct.pack(
                    "<IBBBBB", 0, 2, 12, 0, 4, 3
                )
                data = b"\xfe" + body + struct.pack("<H", _crc(body, 50))
            else:
                hb = bytes(m.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav_other))
                data = hb * (65000 // len(hb))
        out.append((kind, data))
    return out
