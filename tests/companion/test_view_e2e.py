"""The live view and the MCAP log against a running simulated world, as a user meets them:
`sitl world`, then `delta-companion run` (MCAP tick log, --view on an ephemeral loopback
port), a ground station moving the arm, headless Chromium loading the page; at the end the
companion is killed with SIGKILL and its log must read up to the last complete chunk."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import pytest

from companion.cli import main
from companion.control.arm_api import ArmCommand, ArmMode, GoalFrame
from companion.logs.reader import read_log
from kinematics import transforms as tf
from kinematics.geometry import LEG_ANGLES_RAD
from sitl.harness import GcsClient, read_json_line, start
from tests._proc import stop_process
from tests.companion._run_proc import write_world_config

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
RUN = "import sys; from companion.cli import main; sys.exit(main())"
GOALS_BASE_M = ((0.04, 0.0, -0.22), (-0.03, 0.035, -0.27))

# every test here starts real processes or runs a closed loop for seconds
pytestmark = [pytest.mark.slow, pytest.mark.world]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    folder = tmp_path_factory.mktemp("live")
    env = dict(os.environ, MAVLINK20="1", HOME=str(folder), PYTHONPATH=str(ROOT))
    world = comp = gcs = None
    try:
        world = start(
            ["sitl", "world", "--wind", "light", "--seed", "2", "--airborne", "3",
             "--servo-baud", "4000000", "--mocap-hz", "100", "--duration", "90"],
            folder / "world.err", env,
        )  # fmt: skip
        ready = read_json_line(world, 30.0)
        cfg = write_world_config(
            folder, ready["servo_port"], ready["companion"], start_mode="stowed"
        )
        err = folder / "companion.err"
        comp = subprocess.Popen(
            [sys.executable, "-c", RUN, "run", "--config", str(cfg), "--view", "127.0.0.1:0",
             "--duration", "80"],
            stdout=subprocess.PIPE, stderr=err.open("w"), text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        url = None
        end = time.monotonic() + 30.0
        while url is None and time.monotonic() < end and comp.poll() is None:
            m = re.search(r"view: (http://127\.0\.0\.1:\d+/)", err.read_text())
            url = m.group(1) if m else None
            time.sleep(0.1)
        assert url, f"no view URL; companion said: {err.read_text()[-800:]}"
        gcs = GcsClient(ready["gcs"])
        assert gcs.wait_arm(20.0), err.read_text()[-800:]
        logs = list((folder / "logs").glob("ticks-*.mcap"))
        assert len(logs) == 1
        yield SimpleNamespace(url=url, gcs=gcs, comp=comp, log=logs[0], folder=folder, err=err)
    finally:
        if gcs is not None:
            gcs.close()
        stop_process(comp)
        stop_process(world)


def _dump_dom(url: str, profile: Path) -> dict:
    profile.mkdir()
    # niced: a browser starting up takes both cores for a moment, and the simulated world and
    # servo chain beside it must keep real time (the servos would otherwise answer late)
    r = subprocess.run(
        ["nice", "-n", "19", CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update",
         "--disable-sync", f"--user-data-dir={profile}", "--virtual-time-budget=700",
         "--dump-dom", url],
        capture_output=True, text=True, timeout=90,
    )  # fmt: skip
    m = re.search(r'<pre id="drawn">(.*?)</pre>', r.stdout, re.S)
    assert m, f"no drawn state in the page: {r.stdout[-500:]} {r.stderr[-500:]}"
    return json.loads(m.group(1).replace("&quot;", '"').replace("&amp;", "&"))


def _knees_ned(theta, g, mount, pos, q):
    """Knee points of the legs in NED from the joints, as the page must draw them."""
    out = []
    for a, th in zip(LEG_ANGLES_RAD, theta, strict=True):
        k = g["R_m"] + g["L_m"] * math.cos(th)
        p_b = (k * math.cos(a), k * math.sin(a), -g["L_m"] * math.sin(th))
        p_f = tf.rotate(mount["q_frd_from_base"], p_b)
        p_f = [p_f[i] + mount["base_position_frd_m"][i] for i in range(3)]
        w = tf.rotate(q, p_f)
        out.append([w[i] + pos[i] for i in range(3)])
    return out


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install -y chromium)")
def test_the_page_draws_the_arm_at_the_companions_joints(live, tmp_path):
    c = ArmCommand
    drawn = []
    for k, goal in enumerate(GOALS_BASE_M):
        assert live.gcs.command(c.SET_GOAL, [float(GoalFrame.BASE), 0, 0, 0, *goal]) == 0
        if k == 0:
            assert live.gcs.command(c.SET_MODE, [float(ArmMode.HOLD_BODY)]) == 0
        live.gcs.pump(1.2)  # the move (rate-limited) and a little hold
        drawn.append(_dump_dom(live.url, tmp_path / f"profile{k}"))
    with urllib.request.urlopen(live.url + "state", timeout=5) as resp:
        state = json.loads(resp.read())
    want = {round(d["t"] * 1e9) for d in drawn}
    end = time.monotonic() + 20.0
    while True:  # until the drawn ticks' chunks have closed (~0.5 s at 200 Hz)
        live.gcs.pump(0.5)
        ticks = {round(tk["t"] * 1e9): tk for tk in read_log(live.log).ticks}
        if want <= set(ticks) or time.monotonic() > end:
            break
    for d in drawn:
        assert d["frames"] >= 2 and d["theta_source"] == "measured", d
        tk = ticks[round(d["t"] * 1e9)]  # the very tick the page drew, in the companion's log
        assert d["theta_rad"] == pytest.approx(tk["th_meas"], abs=1e-12)
        knees = _knees_ned(tk["th_meas"], state["geometry"], state["mount"], tk["pos"], tk["q"])
        for got, want in zip(d["knees_ned_m"], knees, strict=True):
            assert got == pytest.approx(want, abs=1e-9)
        assert d["plate_ned_m"] == pytest.approx(tk["ee_w"], abs=1e-9)
    # the arm moved between the two goals, and the page followed it
    assert max(abs(a - b) for a, b in zip(*(d["theta_rad"] for d in drawn), strict=True)) > 0.05
    # read-only: the page's server refuses anything but GET
    req = urllib.request.Request(live.url + "state", data=b"{}", method="POST")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 405


def test_kill_9_leaves_a_log_that_reads_to_its_last_complete_chunk(live, capsys):
    c = ArmCommand
    assert live.gcs.command(c.SET_MODE, [float(ArmMode.HOLD_BODY)]) == 0
    live.gcs.pump(0.5)
    assert live.gcs.command(c.HOLD_CURRENT, []) == 0
    live.gcs.pump(2.5)
    assert live.comp.poll() is None, live.err.read_text()[-800:]
    os.kill(live.comp.pid, signal.SIGKILL)
    t_kill = time.monotonic()  # the companion's tick times are on this same clock
    live.comp.wait(10)
    log = read_log(live.log)
    assert log.truncated  # no summary, no footer: it was killed
    assert all("mode" in tk and "th_cmd" in tk for tk in log.ticks)
    ts = [tk["t"] for tk in log.ticks]
    assert ts == sorted(ts) and ts[-1] - ts[0] > 2.0  # (tick counts vary with the load)
    assert 0.0 < t_kill - ts[-1] < 2.0  # at most a chunk (~0.5 s) and the queue are lost
    assert sum(tk["mode"] == "HOLD_WORLD" for tk in log.ticks) > 20
    assert main(["analyze", str(live.log), "--json", "--skip-s", "0.2"]) == 0
    out, err = capsys.readouterr()
    assert "ends early" in err and len(err.strip().splitlines()) == 1
    assert json.loads(out)["hold_world"]["n"] > 10
