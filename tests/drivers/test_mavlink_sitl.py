"""AutopilotLink against the project's simulated flight controller (`sitl autopilot`), both
flavours, as a subprocess on real UDP."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from drivers.mavlink.link import AutopilotLink, open_connection
from drivers.samples import AttitudeSample, ImuSample, OdometrySample, PositionSample
from tests._proc import stop_process

# every test here starts real processes or runs a closed loop for seconds
pytestmark = pytest.mark.slow


def _start_sitl(flavor: str, *extra: str) -> tuple[subprocess.Popen, dict]:
    p = subprocess.Popen(
        [sys.executable, "-m", "companion", "sitl", "autopilot", "--flavor", flavor,
         "--duration", "20", "--airborne", "5", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = p.stdout.readline()
    if not line:
        p.kill()
        pytest.skip(f"sitl autopilot did not start: {p.stderr.read()[-400:]}")
    return p, json.loads(line)


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_link_on_simulated_autopilot(flavor):
    p, urls = _start_sitl(flavor, "--mocap-hz", "30")
    conn = open_connection(urls["companion"], source_system=1, source_component=25)
    try:
        link = AutopilotLink(
            conn,
            rates_hz={"ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 50, "HIGHRES_IMU": 100},
        )
        samples = []
        deadline = time.monotonic() + 6.0
        t_found = None
        while time.monotonic() < deadline:
            samples.extend(link.poll(0.01))
            if link.found and t_found is None:
                t_found = time.monotonic()
            if t_found is not None and time.monotonic() - t_found > 2.5:
                break
        assert link.found and link.autopilot == flavor
        rates = {r.name: r.measured_hz for r in link.rate_status()}
        assert rates["ATTITUDE_QUATERNION"] > 60, rates  # asked 100 Hz; default is 1–4 Hz
        assert rates["HIGHRES_IMU"] > 60, rates
        est = link.timesync.estimate
        assert est is not None and est.uncertainty_ns < 20e6
        att = [s for s in samples if type(s) is AttitudeSample][-50:]
        assert att and all(0 <= s.rx_t_s - s.t_s < 0.05 for s in att)
        assert any(type(s) is PositionSample for s in samples)
        assert any(type(s) is ImuSample and s.frame == "frd" for s in samples)
        mocap = [s for s in samples if type(s) is OdometrySample and s.source == "mocap"]
        assert mocap, "no mocap ODOMETRY decoded"
    finally:
        conn.close()
        stop_process(p)


@pytest.mark.slow
def test_timesync_targets_the_autopilot_and_tracks_a_lockstep_clock():
    """PX4 SITL in lockstep runs at 0.99 × wall clock: the mapped time of the FC's clock is
    within 2 ms of the truth (the minimum-RTT estimator was off by tens of ms within
    seconds), and the link's TIMESYNC requests carry the autopilot as target, so the FC
    does not forward them to the GCS link (PX4 forwarded ~11/s there)."""
    from sitl.bench.timesync import MinRttEstimator

    p, urls = _start_sitl("px4", "--lockstep", "0.99", "--wind", "calm")
    conn = open_connection(urls["companion"], source_system=1, source_component=25)
    gcs = open_connection(urls["gcs"], source_system=255, source_component=190)
    boot_s, rate = urls["boot_monotonic_s"], urls["clock_rate"]
    assert rate == pytest.approx(0.99)
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 4, 3)  # the GCS link learns its peer
        link = AutopilotLink(conn, rates_hz={"HIGHRES_IMU": 50})
        base = MinRttEstimator()
        add = link.timesync.add_exchange
        link.timesync.add_exchange = lambda *a: base.add_exchange(*a) or add(*a)
        ts_at_gcs = 0
        errs, base_errs = [], []
        t_end = time.monotonic() + 5.5
        while time.monotonic() < t_end:
            link.poll(0.01)
            while (m := gcs.recv_msg()) is not None:
                if m.get_type() == "TIMESYNC" and m.get_srcComponent() == 25:
                    ts_at_gcs += 1
            est = link.timesync.estimate
            if est is not None and est.n_samples >= 8:
                t = time.monotonic()
                remote_ns = (t - boot_s) * rate * 1e9
                errs.append(abs(link.timesync.remote_to_local_ns(remote_ns) * 1e-9 - t))
                base_errs.append(abs(base.remote_to_local_ns(remote_ns) * 1e-9 - t))
        assert link.found and len(errs) > 100
        assert ts_at_gcs == 0
        # the goal, or the estimator's own bound when the machine is loaded (long trips)
        bound = max(2e-3, 1.5e-9 * link.timesync.estimate.uncertainty_ns)
        assert max(errs) <= bound, (max(errs), bound)
        assert max(base_errs) > 5 * max(errs)
        assert link.timesync.estimate.skew == pytest.approx(-0.01, abs=1e-3)
    finally:
        conn.close()
        gcs.close()
        stop_process(p)


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_rates_denied_and_quantised_like_the_real_autopilots(flavor):
    """ArduPilot: ODOMETRY DENIED (its alternative LOCAL_POSITION_NED is configured: stop,
    one STATUSTEXT, no REQUEST_DATA_STREAM group fallback), 400 Hz DENIED → 200 Hz. PX4 SIH:
    200 Hz asked arrives at ~125 Hz (its 250 Hz sampling): reported as the achieved rate."""
    p, urls = _start_sitl(flavor, "--wind", "calm")
    conn = open_connection(urls["companion"], source_system=1, source_component=25)
    sent: list = []
    orig_write = conn.write

    def write(buf):
        sent.append(bytes(buf))
        return orig_write(buf)

    conn.write = write
    try:
        imu_hz = 400 if flavor == "ardupilot" else 200
        link = AutopilotLink(
            conn,
            rates_hz={"ATTITUDE_QUATERNION": 100, "LOCAL_POSITION_NED": 50, "ODOMETRY": 100,
                      "HIGHRES_IMU": imu_hz},
        )  # fmt: skip
        samples = []
        t_end = time.monotonic() + 3.5
        while time.monotonic() < t_end:
            samples += link.poll(0.01)
        st = {r.name: r for r in link.rate_status()}
        # the rate on the FC's own stamps (a loaded machine slows the simulated FC's pace and
        # may make it slip a second, not its stamps: gaps over 20 ms are left out);
        # ArduPilot's 4 Hz RAW_IMU/SCALED_IMU add 8 Hz
        t_imu = [s.t_s for s in samples if type(s) is ImuSample][-150:]
        gaps = [b - a for a, b in zip(t_imu, t_imu[1:], strict=False) if b - a < 0.02]
        stamp_hz = len(gaps) / sum(gaps)
        from pymavlink.dialects.v20 import common as mavlink

        parser = mavlink.MAVLink(None)
        msgs = [parser.decode(bytearray(f)) for f in sent]
        assert not [m for m in msgs if m.get_type() == "REQUEST_DATA_STREAM"]
        odo_asks = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.param1 == 331]
        texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
        imu = st["HIGHRES_IMU"]
        if flavor == "ardupilot":
            assert st["ODOMETRY"].state == "denied" and 1 <= len(odo_asks) <= 3
            assert [t for t in texts if "ODOMETRY" in t] == [texts[0]] and len(texts) == 2
            assert imu.asked_hz == 200 and 195 < stamp_hz < 215, (imu, stamp_hz)
        else:
            assert st["ODOMETRY"].state != "denied" and not [t for t in texts if "denied" in t]
            assert imu.asked_hz == 200 and 120 < stamp_hz < 130, (imu, stamp_hz)
            assert imu.measured_hz < 140  # reported as it arrives, not as asked
    finally:
        conn.close()
        stop_process(p)
