"""Configuring an MTi: the command sequence, ACKs, retries and timeouts, against the
simulated MTi (``sitl.imu``) on a real pty; and an independent Xbus client
(tests/drivers/_xbus_reference.py, written from the protocol document) configuring and
reading the same simulator, so the simulator is not only checked by the driver it feeds."""

from __future__ import annotations

import math
import os
import struct
import time
import tty

import pytest
import serial

from drivers.imu.mti import (
    MtiCommandError,
    MtiConfigMismatchError,
    MtiDevice,
    MtiNoAnswerError,
    OutputItem,
    decode_output_configuration,
    encode_output_configuration,
    output_configuration,
    start_device,
)
from drivers.imu.xsens import XsensImuReader
from sitl.imu import NOISELESS, SimulatedImu
from tests._threads import streaming_imu
from tests.drivers._xbus_reference import RefClient, RefError

# a device as another tool may have left it: ENU quaternion only, 100 Hz, float64
FACTORY_LIKE = (OutputItem(0x1020, 0xFFFF), OutputItem(0x2013, 100))

F_IMU = (0.25, -0.5, -9.80665)
W_IMU = (0.01, -0.02, 0.3)


@pytest.fixture
def sim_port():  # type: ignore[no-untyped-def]
    made: list[object] = []

    def make(**kw):  # type: ignore[no-untyped-def]
        sim = SimulatedImu(noise=NOISELESS, orientation_sigma_rad=(0.0, 0.0, 0.0), **kw)
        ser = serial.Serial(sim.port, 921600, timeout=0.02)
        made.extend((ser, sim))
        return sim, ser

    try:
        yield make
    finally:
        for m in made:
            m.close()  # type: ignore[attr-defined]


def _read(r: XsensImuReader, n: int, timeout_s: float) -> list:  # type: ignore[type-arg]
    """The reader's samples until there are ``n`` of them or ``timeout_s`` has passed."""
    got: list = []  # type: ignore[type-arg]
    end = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < end:
        got += r.read_samples()
    return got


def test_output_configuration_bytes() -> None:
    items = output_configuration(200)
    data = encode_output_configuration(items)
    # PacketCounter @ every message, …, Quaternion NED float32 @ 200 Hz (0x2014, 0x00C8)
    assert data[:4] == bytes.fromhex("1020ffff") and bytes.fromhex("201400c8") in data
    assert decode_output_configuration(data) == items
    with pytest.raises(ValueError, match="rate_hz"):
        output_configuration(0)


def test_configure_a_device_left_otherwise_then_read_it(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(rate_hz=200.0, output=FACTORY_LIKE)
    with streaming_imu(sim, W_IMU, F_IMU, 1.0 / sim.rate_hz):
        dev = MtiDevice(ser, timeout_s=0.3, retries=3)
        took = dev.configure(output_configuration(100))
        assert set(took) == set(output_configuration(100))
        assert sim.output == output_configuration(100)  # the device now holds it
        assert sim.commands[:3] == [0x30, 0xC0, 0x10] and sim.state == "measurement"
        r = XsensImuReader(ser)
        got = _read(r, 20, 3.0)
    assert len(got) >= 20
    assert got[-1].accel_m_s2 == pytest.approx(F_IMU, abs=1e-5)
    assert got[-1].gyro_rad_s == pytest.approx(W_IMU, abs=1e-6)
    # 100 Hz from a 200 Hz device: device times 10 ms apart
    dts = [b.t_s - a.t_s for a, b in zip(got[5:], got[6:], strict=False)]
    assert sorted(dts)[len(dts) // 2] == pytest.approx(0.01, abs=1e-3)


def test_info_and_verify(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(output=FACTORY_LIKE, product_code="MTi-630", device_id=0x0123ABCD)
    dev = MtiDevice(ser, timeout_s=0.3)
    info = dev.info()
    assert info.device_id == 0x0123ABCD and info.product_code == "MTi-630"
    assert info.output == FACTORY_LIKE and sim.state == "measurement"
    assert any("Quaternion (0x2013) @ 100 Hz" in line for line in info.lines())
    with pytest.raises(MtiConfigMismatchError, match=r"missing .*Acceleration \(0x4024\) @ 200 Hz"):
        dev.verify(output_configuration(200))


def test_start_device_configures_or_verifies(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(output=FACTORY_LIKE)
    with pytest.raises(MtiConfigMismatchError, match="imu configure --rate 200"):
        start_device(ser, rate_hz=200, configure=False, timeout_s=0.3)
    assert sim.output == FACTORY_LIKE and sim.state == "measurement"  # left as it was
    line = start_device(ser, rate_hz=200, configure=True, timeout_s=0.3)
    assert "MTi-630" in line and "200 Hz" in line
    assert sim.output == output_configuration(200)
    assert "verified" in start_device(ser, rate_hz=200, configure=False, timeout_s=0.3)


def test_a_rate_the_baud_rate_cannot_carry_is_refused_before_sending() -> None:
    from drivers.imu.mti import message_bits

    # 73 bytes a message: header 4 (FA FF 36 LEN) + 6 packets of 3 + 2/4/16/12/12/4 + CS
    assert message_bits(output_configuration(200)) == 730
    sent: list[bytes] = []

    class Port:
        in_waiting = 0

        def read(self, size: int = 1) -> bytes:
            return b""

        def write(self, data: bytes) -> int:
            sent.append(data)
            return len(data)

    with pytest.raises(MtiConfigMismatchError, match="146000 bit/s.*115200 baud"):
        start_device(Port(), rate_hz=200, baud=115200)
    assert sent == []


def test_a_rate_the_device_cannot_give_is_refused_with_its_error_code(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(rate_hz=200.0)
    dev = MtiDevice(ser, timeout_s=0.3)
    dev.go_to_config()
    with pytest.raises(MtiCommandError, match="0x21.*invalid parameter") as e:
        dev.set_output(output_configuration(150))  # 200 / 150 is not whole
    assert e.value.code == 0x21
    assert sim.output == output_configuration(200)  # nothing half-applied


def test_a_silent_port_raises_no_answer_within_the_retries() -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        with serial.Serial(os.ttyname(slave), 921600, timeout=0.02) as ser:
            t0 = time.monotonic()
            with pytest.raises(MtiNoAnswerError, match=r"GoToConfig \(0x30\) after 3 tries"):
                MtiDevice(ser, timeout_s=0.2, retries=3).go_to_config()
            dt = time.monotonic() - t0
        assert 0.55 < dt < 1.5
        # it did try three times: three GoToConfig frames on the wire
        assert os.read(master, 100) == bytes.fromhex("faff3000d1") * 3
    finally:
        os.close(master)
        os.close(slave)


def test_a_device_that_streams_but_ignores_commands_is_no_answer(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(respond=False)
    with streaming_imu(sim, W_IMU, F_IMU, 1.0 / sim.rate_hz):
        with pytest.raises(MtiNoAnswerError):
            MtiDevice(ser, timeout_s=0.2, retries=2).go_to_config()


@pytest.mark.slow
def test_stop_measuring_error_then_recovery_end_to_end(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(rate_hz=200.0)
    with streaming_imu(sim, W_IMU, F_IMU, 1.0 / sim.rate_hz):
        r = XsensImuReader(ser, recover_interval_s=0.2)

        def poll_for(s: float) -> int:
            n = 0
            end = time.monotonic() + s
            while time.monotonic() < end:
                n += len(r.poll())
                time.sleep(0.005)
            return n

        assert poll_for(0.2) > 10
        sim.inject_error(0x1E)  # timer overflow: the device goes to config, stops
        time.sleep(0.05)
        n_fault = 0
        end = time.monotonic() + 2.0
        while r.fault is None and time.monotonic() < end:
            n_fault += len(r.poll())
        assert r.fault is not None and "0x1e" in r.fault and "timer overflow" in r.fault
        # the reader asks for GoToMeasurement; the device acknowledges; samples again
        assert poll_for(1.0) > 20
        assert r.fault is None and r.recover_requests >= 1
        assert 0x10 in sim.commands


# --- the independent client ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("prec_bits", "coords_bits", "tol"),
    [(0x3, 0x0, 1e-9), (0x1, 0x8, 2e-6), (0x2, 0x4, 1e-9)],
    ids=["float64-ENU", "fp1220-NWU", "fp1632-NED"],
)
def test_reference_client_configures_and_reads_the_simulated_mti(
    sim_port, prec_bits: int, coords_bits: int, tol: float
) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port(rate_hz=200.0)
    with streaming_imu(sim, W_IMU, F_IMU, 1.0 / sim.rate_hz):
        ref = RefClient(ser)
        items = [
            (0x1020, 0xFFFF),
            (0x2010 | prec_bits | coords_bits, 100),
            (0x4020 | prec_bits | coords_bits, 100),
            (0x8020 | prec_bits | coords_bits, 100),
        ]
        assert ref.configure(items) == items  # the device echoes what it took
        msgs = ref.read_mtdata2(12)
        # and the driver reads what the reference client configured
        r = XsensImuReader(ser)
        got = _read(r, 5, 2.0)
    assert len(msgs) == 12
    msgs = msgs[2:]  # the first may predate the new configuration
    counters = [m[0x1020][0] for m in msgs]
    assert all((b - a) % 65536 == 2 for a, b in zip(counters, counters[1:], strict=False))
    flip = (1.0, 1.0, 1.0) if coords_bits == 0x4 else (1.0, -1.0, -1.0)  # housing axes
    for m in msgs:
        assert set(m) == {d for d, _ in items}
        acc = m[0x4020 | prec_bits | coords_bits]
        assert acc == pytest.approx([f * s for f, s in zip(F_IMU, flip, strict=True)], abs=tol)
        rot = m[0x8020 | prec_bits | coords_bits]
        assert rot == pytest.approx([f * s for f, s in zip(W_IMU, flip, strict=True)], abs=tol)
        q = m[0x2010 | prec_bits | coords_bits]
        # a level device facing north: q_L_from_housing is identity in NED and NWU, and
        # 90 deg about z in ENU (housing x = north = ENU's y)
        s2 = math.sqrt(0.5)
        want = (s2, 0.0, 0.0, s2) if coords_bits == 0x0 else (1.0, 0.0, 0.0, 0.0)
        dot = abs(sum(a * b for a, b in zip(q, want, strict=True)))  # q and −q: one rotation
        assert dot == pytest.approx(1.0, abs=max(tol, 1e-6) * 4)
    assert got and got[-1].accel_m_s2 == pytest.approx(F_IMU, abs=max(tol, 1e-6) * 4)
    assert got[-1].q_orientation == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-5) or (
        got[-1].q_orientation == pytest.approx((-1.0, 0.0, 0.0, 0.0), abs=1e-5)
    )


def test_reference_client_is_refused_in_measurement_and_for_unknown_data(sim_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_port()
    ref = RefClient(ser, tries=1)
    with pytest.raises(RefError, match="0x04"):
        ref.command(0x00)  # ReqDID while measuring: invalid message
    ref.command(0x30)
    assert struct.unpack(">I", ref.command(0x00))[0] == sim.device_id
    with pytest.raises(RefError, match="0x21"):
        ref.command(0xC0, struct.pack(">HH", 0x7010, 4))  # GNSS PVT: not on this device


@pytest.mark.hardware
@pytest.mark.skipif(not os.environ.get("DELTA_IMU_PORT"), reason="DELTA_IMU_PORT not set")
def test_real_device_info_configure_and_read() -> None:
    """On a real MTi (DELTA_IMU_PORT, DELTA_IMU_BAUD): it answers, takes the driver's output
    and streams samples at that rate. It leaves the device configured at 100 Hz."""
    baud = int(os.environ.get("DELTA_IMU_BAUD", "921600"))
    with serial.Serial(os.environ["DELTA_IMU_PORT"], baud, timeout=0.02) as ser:
        dev = MtiDevice(ser)
        info = dev.info()
        assert info.product_code.startswith("MTi"), info
        assert set(dev.configure(output_configuration(100))) == set(output_configuration(100))
        r = XsensImuReader(ser)
        got = []
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            got += r.read_samples()
    assert 150 < len(got) < 250, len(got)  # 100 Hz for 2 s
    assert r.fault is None and r.unused_data_ids == {} and r.incomplete == 0
    g = math.sqrt(sum(v * v for v in got[-1].accel_m_s2))
    assert 9.0 < g < 10.6  # at rest on the bench
