"""SimulatedImu → pty → pyserial → XsensImuReader, end to end; noise model; faults."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import serial

from drivers.imu.xsens import XsensImuReader
from sitl.imu import MTI_630_LIKE, NOISELESS, ImuFaults, ImuNoiseModel, SimulatedImu


@pytest.fixture
def sim_and_port():  # type: ignore[no-untyped-def]
    sims: list[SimulatedImu] = []
    ports: list[serial.Serial] = []

    def make(**kw):  # type: ignore[no-untyped-def]
        sim = SimulatedImu(**kw)
        sims.append(sim)
        ser = serial.Serial(sim.port, 921600, timeout=0.02)
        ports.append(ser)
        return sim, ser

    try:
        yield make
    finally:
        for p in ports:
            p.close()
        for s in sims:
            s.close()


def _read_all(reader: XsensImuReader, want: int, timeout_s: float = 2.0):  # type: ignore[no-untyped-def]
    out = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        out += reader.read_samples()
    return out


def test_push_mode_end_to_end_values(sim_and_port) -> None:  # type: ignore[no-untyped-def]
    sim, ser = sim_and_port(noise=NOISELESS)
    reader = XsensImuReader(ser)
    truth = [
        ((0.1 * i, -0.2, -9.8), (0.01, 0.02 * i, -0.03), (1.0, 0.0, 0.0, 0.0)) for i in range(50)
    ]
    for i, (f, w, q) in enumerate(truth):
        sim.feed(i * 0.005, f, w, q)
    got = _read_all(reader, 50)
    assert len(got) == 50
    for s, (f, w, _) in zip(got, truth, strict=True):
        assert s.frame == "imu"
        assert s.accel_m_s2 == pytest.approx(f, abs=1e-5)  # float32 on the wire
        assert s.gyro_rad_s == pytest.approx(w, abs=1e-6)
        # the device's orientation output: near the truth (identity), with its own error
        assert s.q_orientation is not None
        err_deg = math.degrees(2 * math.acos(min(1.0, abs(s.q_orientation[0]))))
        assert 0.0 < err_deg < 8.0
    # device sample times survive: spacing 5 ms on the local clock
    dts = np.diff([s.t_s for s in got])
    # (the min-offset clock map may step once between two reads of the burst)
    assert np.sum(np.abs(dts - 0.005) > 1e-4) <= 2


@pytest.mark.slow
def test_thread_mode_with_faults_resyncs(sim_and_port) -> None:  # type: ignore[no-untyped-def]
    faults = ImuFaults(
        garbage_probability=0.3, corrupt_probability=0.1, dropout_probability=0.01, dropout_s=0.05
    )
    sim, ser = sim_and_port(rate_hz=400.0, faults=faults, seed=3)
    reader = XsensImuReader(ser)
    sim.start(lambda t: ((0.0, 0.0, -9.80665), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    got = []
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        got += reader.read_samples()
    sim.stop()
    assert len(got) > 150  # about 400 sent, minus corrupted and dropped
    assert reader.parser.checksum_errors > 0 or reader.parser.bytes_discarded > 0
    acc = np.array([s.accel_m_s2 for s in got])
    assert np.all(np.isfinite(acc))
    assert abs(np.mean(acc[:, 2]) + 9.80665) < 0.05
    assert sim.frames_dropped > 0


def test_noise_model_densities() -> None:
    rate = 400.0
    m = ImuNoiseModel(
        MTI_630_LIKE.__class__(
            **{**_as_dict(MTI_630_LIKE), "vibration_accel_m_s2": 0.0, "vibration_gyro_rad_s": 0.0}
        ),
        rate_hz=rate,
        seed=1,
    )
    n = 8000
    f = np.zeros((n, 3))
    w = np.zeros((n, 3))
    t = np.arange(n) / rate
    fo, wo, _ = m.apply_batch(t, f, w)
    # white part: std of first differences / √2 ≈ density · √rate
    sg = np.std(np.diff(wo[:, 0])) / math.sqrt(2)
    assert sg == pytest.approx(
        MTI_630_LIKE.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(rate), rel=0.1
    )
    sa = np.std(np.diff(fo[:, 1])) / math.sqrt(2)
    assert sa == pytest.approx(
        MTI_630_LIKE.accel_noise_density_m_s2_sqrt_hz * math.sqrt(rate), rel=0.1
    )
    # the turn-on bias is in the mean
    assert np.mean(wo[:, 2]) == pytest.approx(m.gyro_bias_rad_s()[2], abs=3e-4)


def _as_dict(p):  # type: ignore[no-untyped-def]
    return {k: getattr(p, k) for k in p.__slots__}


def test_open_imu_poll_and_fileno() -> None:
    import select

    from drivers.imu import open_imu

    with SimulatedImu(noise=NOISELESS) as sim:
        reader = open_imu(sim.port, baud=921600)
        try:
            assert reader.poll() == []  # nothing waiting: returns at once
            sim.feed(0.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), None)
            r, _, _ = select.select([reader.fileno()], [], [], 1.0)
            assert r
            time.sleep(0.01)
            got = reader.poll()
            assert len(got) == 1 and got[0].q_orientation is None
        finally:
            reader.close()
