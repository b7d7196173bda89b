"""The whole path: MAVSDK ground station → simulated autopilot (routing) → the arm component,
which shares one connection with the AutopilotLink, as the service wires them."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from companion.control.arm_api import ArmMode
from companion.mavlink.component import WANTED_IDS, ArmComponent
from companion.mavlink.params import ParamStore, default_param_defs
from drivers.mavlink.link import AutopilotLink, open_connection
from tests._proc import stop_process
from tests._threads import repeating
from tests.companion.test_component_fakes import FakeHandler


@pytest.mark.slow
def test_gcs_commands_routed_through_autopilot(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-m", "companion", "sitl", "autopilot", "--flavor", "px4",
         "--duration", "25", "--wind", "calm"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    conn = None
    try:
        line = p.stdout.readline()
        if not line:
            pytest.skip(f"sitl autopilot did not start: {p.stderr.read()[-400:]}")
        urls = json.loads(line)
        conn = open_connection(urls["companion"], source_system=1, source_component=25)
        h = FakeHandler()
        holder = {}
        link = AutopilotLink(
            conn,
            rates_hz={"ATTITUDE_QUATERNION": 50},
            other_sink=lambda m, rx: holder["arm"].handle_message(m, rx),
            other_ids=WANTED_IDS,
        )
        arm = ArmComponent(
            conn, system_id=1, component_id=25, handler=h, params=ParamStore(default_param_defs())
        )
        holder["arm"] = arm

        def loop():
            link.poll(0.005)
            arm.service()

        env = dict(os.environ, HOME=str(tmp_path))
        base = [sys.executable, "-m", "companion", "gcs", "--url", urls["gcs"], "--timeout", "5"]

        def gcs(*a):
            return subprocess.run([*base, *a], capture_output=True, text=True, env=env, timeout=30)

        with repeating(loop):
            r = gcs("mode", "hold-body")
            assert r.returncode == 0 and r.stdout.startswith("ACCEPTED"), (r.stdout, r.stderr)
            r = gcs("goal", "1000", "0", "0")
            assert r.returncode == 1 and r.stdout.startswith("DENIED") and "workspace" in r.stdout
            r = gcs("--json", "status")
            assert r.returncode == 0 and json.loads(r.stdout)["mode"] == "HOLD_BODY"
        assert h.mode == ArmMode.HOLD_BODY and link.found and link.autopilot == "px4"
    finally:
        if conn is not None:
            conn.close()
        stop_process(p)
