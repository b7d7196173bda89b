"""Protocol 2.0 codec: e-manual golden vectors, the SDK as oracle, properties."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dynamixel import protocol as p


def h(s: str) -> bytes:
    return bytes.fromhex(s)


# (our packet, e-manual bytes) from the Protocol 2.0 page's examples
GOLDEN = [
    (p.ping(1), "FF FF FD 00 01 03 00 01 19 4E"),
    (p.ping(p.BROADCAST_ID), "FF FF FD 00 FE 03 00 01 31 42"),
    (p.encode_status(1, 0, h("06 04 26")), "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"),
    (p.encode_status(2, 0, h("06 04 26")), "FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D"),
    (p.read(1, 132, 4), "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (p.encode_status(1, 0, h("A6 00 00 00")), "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
    (p.write(1, 116, p.u32(512)), "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    (p.encode_status(1, 0), "FF FF FD 00 01 04 00 55 00 A1 0C"),
    (p.reg_write(1, 104, p.u32(200)), "FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E"),
    (p.action(1), "FF FF FD 00 01 03 00 05 02 CE"),
    (p.reboot(1), "FF FF FD 00 01 03 00 08 2F 4E"),
    (p.factory_reset(1, 0x01), "FF FF FD 00 01 04 00 06 01 A1 E6"),
    (p.sync_read(132, 4, [1, 2]), "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    (
        p.sync_write(116, 4, {1: p.u32(150), 2: p.u32(170)}),
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
    ),
    (
        p.bulk_read([(1, 144, 2), (2, 146, 1)]),
        "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05",
    ),
    (
        p.bulk_write([(1, 32, p.u16(160)), (2, 31, p.u8(80))]),
        "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68",
    ),
    (p.fast_sync_read(132, 4, [3, 7, 4]), "FF FF FD 00 FE 0A 00 8A 84 00 04 00 03 07 04 20 F2"),
    (
        p.encode_fast_sync_status([(3, 0, p.u32(166)), (7, 0, p.u32(2079)), (4, 0, p.u32(1023))]),
        "FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 00 07 1F 08 00 00 16 CA "
        "00 04 FF 03 00 00 D1 9E",
    ),
]


@pytest.mark.parametrize("ours,manual", GOLDEN)
def test_golden_vectors(ours: bytes, manual: str) -> None:
    assert ours == h(manual)


def test_golden_decode() -> None:
    pkt = p.decode_packet(h("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"))
    assert (pkt.servo_id, pkt.is_status, pkt.error, pkt.params) == (1, True, 0, h("A6 00 00 00"))
    pkt = p.decode_packet(
        h(
            "FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 "
            "00 07 1F 08 00 00 16 CA 00 04 FF 03 00 00 D1 9E"
        )
    )
    entries = p.decode_fast_sync_status(pkt, 4, 3)
    assert [(i, p.i32(d)) for i, _, d in entries] == [(3, 166), (7, 2079), (4, 1023)]


def test_crc_reference_values() -> None:
    # CRC-16/BUYPASS (poly 0x8005, init 0): check value of "123456789" is 0xFEE8
    assert p.crc16(b"123456789") == 0xFEE8
    assert p.crc16(b"") == 0
    assert p.crc16(b"6789", p.crc16(b"12345")) == 0xFEE8
    assert p.crc16_table(b"123456789") == 0xFEE8 and p.crc16_table(b"") == 0


@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc16_is_the_tables_crc(data: bytes, start: int) -> None:
    assert p.crc16(data, start) == p.crc16_table(data, start)
    assert p.crc16(bytearray(data)) == p.crc16(memoryview(data)) == p.crc16_table(data)


def test_stuffing_cases() -> None:
    assert p.stuff(h("03 FF FF FD 01")) == h("03 FF FF FD FD 01")
    assert p.stuff(h("FF FF FD FF FF FD")) == h("FF FF FD FD FF FF FD FD")
    assert p.stuff(h("FF FD FF FF")) == h("FF FD FF FF")
    assert p.unstuff(h("03 FF FF FD FD 01")) == h("03 FF FF FD 01")
    # a write whose data holds FF FF FD is stuffed, LEN counts the extra byte
    pkt = p.write(1, 0x1234, h("FF FF FD 00"))
    assert pkt[5] == 10 and h("FF FF FD FD 00") in pkt
    assert p.decode_packet(pkt).params == h("34 12 FF FF FD 00")


class _FakePort:
    """Enough of dynamixel_sdk's PortHandler to capture what it transmits."""

    def __init__(self) -> None:
        self.sent = b""
        self.is_using = False

    def clearPort(self) -> None:  # noqa: N802 - SDK name
        pass

    def writePort(self, packet: list[int]) -> int:  # noqa: N802
        self.sent = bytes(packet)
        return len(packet)


def test_sdk_is_the_oracle_for_random_writes() -> None:
    from dynamixel_sdk import PacketHandler

    ph = PacketHandler(2.0)
    rng = random.Random(4)
    checked = 0
    for _ in range(300):
        n = rng.randint(1, 20)
        data = bytes(rng.choice([0xFF, 0xFD, 0x00, rng.randrange(256)]) for _ in range(n))
        sid, addr = rng.randint(0, 252), rng.randint(0, 661)
        body = bytes((3,)) + p.u16(addr) + data
        if b"\xff\xff\xfd" in body:
            # dynamixel-sdk 4.1 drops its own stuffing (txPacket ignores addStuffing's new
            # list), so it is no oracle here; the e-manual rule is tested above
            continue
        port = _FakePort()
        ph.writeTxOnly(port, sid, addr, n, list(data))
        assert p.write(sid, addr, data) == port.sent
        checked += 1
    assert checked > 200


settings_fast = settings(max_examples=300, deadline=None)


@settings(max_examples=50, deadline=None)
@given(
    ids=st.lists(st.integers(0, 252), min_size=1, max_size=6),
    values=st.lists(
        st.one_of(st.integers(0, 4095), st.integers(0, 2**32 - 1), st.just(0xFDFFFF00)),
        min_size=6,
        max_size=6,
    ),
    address=st.sampled_from([116, 0xFFFD, 0xFDFF]),
)
def test_sync_write_u32_is_sync_write(ids: list[int], values: list[int], address: int) -> None:
    """The tick's one-pack SYNC_WRITE gives sync_write's bytes (stuffed bodies, repeated ids
    included), and the stream parser reads it back."""
    values = values[: len(ids)]
    want = p.sync_write(address, 4, {sid: p.u32(v) for sid, v in zip(ids, values, strict=True)})
    assert p.sync_write_u32(address, ids, values) == want
    parser = p.StreamParser()
    parser.feed(want)
    assert isinstance(parser.pop(), p.Packet)


@settings_fast
@given(
    sid=st.integers(0, 252),
    instruction=st.integers(0, 255).filter(lambda i: i != 0x55),
    params=st.binary(max_size=60).map(
        lambda b: b.replace(b"\xfd", b"\xfd") + b"\xff\xff\xfd" * (len(b) % 2)
    ),
)
def test_roundtrip_instruction(sid: int, instruction: int, params: bytes) -> None:
    pkt = p.decode_packet(p.encode_instruction(sid, instruction, params))
    assert (pkt.servo_id, pkt.instruction, pkt.params) == (sid, instruction, params)


@settings_fast
@given(sid=st.integers(0, 252), error=st.integers(0, 255), params=st.binary(max_size=60))
def test_roundtrip_status_through_stream(sid: int, error: int, params: bytes) -> None:
    parser = p.StreamParser()
    raw = p.encode_status(sid, error, params)
    for k in range(0, len(raw), 3):  # arrives in pieces
        parser.feed(raw[k : k + 3])
    pkt = parser.pop()
    assert isinstance(pkt, p.Packet)
    assert (pkt.servo_id, pkt.error, pkt.params, pkt.alert) == (
        sid,
        error,
        params,
        bool(error & 0x80),
    )
    assert parser.pop() is None


@settings(max_examples=500, deadline=None)
@given(noise=st.binary(max_size=200))
def test_random_bytes_never_crash_and_resync(noise: bytes) -> None:
    parser = p.StreamParser()
    parser.feed(noise)
    good = p.encode_status(7, 0, b"\x01\x02")
    for _ in range(100):
        if parser.pop() is None:
            break
    # whatever garbage came before, a following valid packet is found (at most after the
    # parser gave up on a bogus length that swallowed it: feed a few more copies)
    parser.feed(good * 4)
    found = []
    for _ in range(200):
        item = parser.pop()
        if item is None:
            break
        if isinstance(item, p.Packet):
            found.append(item)
    assert any(f.servo_id == 7 and f.params == b"\x01\x02" for f in found)
    with pytest.raises(p.ProtocolError):
        p.decode_packet(noise + b"\x00" * 10)


def test_parser_resyncs_after_corrupt_frame() -> None:
    good1 = p.encode_status(1, 0, p.u32(1000))
    bad = bytearray(p.encode_status(2, 0, p.u32(2000)))
    bad[-3] ^= 0x40
    good3 = p.encode_status(3, 0, p.u32(3000))
    parser = p.StreamParser()
    parser.feed(b"\x00\xff\x12" + good1 + bytes(bad) + b"\xff\xff" + good3)
    items = []
    while (it := parser.pop()) is not None:
        items.append(it)
    assert isinstance(items[0], p.Packet) and p.i32(items[0].params) == 1000
    assert isinstance(items[1], p.CorruptFrame) and items[1].servo_id == 2
    assert isinstance(items[-1], p.Packet) and p.i32(items[-1].params) == 3000


def test_sync_read_replies_in_one_step_are_those_the_stream_parser_gives():
    rng = random.Random(3)
    ids, length = (1, 2, 3), 13
    seen = [0, 0]  # taken in one step, left to the parser
    for _ in range(200):
        params = [bytes(rng.choice((0x00, 0xFD, 0xFF, rng.randrange(256))) for _ in range(length))
                  for _ in ids]  # fmt: skip
        errors = [rng.choice((0x00, 0x80, 0x01)) for _ in ids]
        replies = zip(ids, errors, params, strict=True)
        wire = b"".join(p.encode_status(i, e, d) for i, e, d in replies)
        if rng.random() < 0.3:  # a flipped bit, a reply missing, or one from another id
            k = rng.randrange(len(wire))
            wire = rng.choice(
                (wire[:k] + bytes((wire[k] ^ 0x10,)) + wire[k + 1 :], wire[: 2 * (11 + length)],
                 p.encode_status(9, 0, params[0]) + wire)
            )  # fmt: skip
        quick, slow = p.StreamParser(), p.StreamParser()
        quick.feed(wire)
        slow.feed(wire)
        got = quick.pop_statuses(ids, length)
        pkts = []
        while (item := slow.pop()) is not None:
            pkts.append(item)
        whole = [(k.error, k.params) for k in pkts if isinstance(k, p.Packet)]
        if got is None:
            # not the plain case (a reply stuffed, missing, corrupt or foreign): nothing taken
            assert quick.pending == len(wire)
            clean = all(isinstance(k, p.Packet) for k in pkts) and [k.servo_id for k in pkts]
            assert not (clean == list(ids) and len(wire) == 3 * (11 + length)), wire.hex()
            seen[1] += 1
        else:
            assert got == whole == list(zip(errors, params, strict=True)) and quick.pending == 0
            seen[0] += 1
    assert min(seen) > 20, seen  # both ways taken, stuffed replies among those left
