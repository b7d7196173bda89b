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
