"""`delta-companion servos tune` against simulated chains (`sitl servos --arm-load --draw
SEED`, real processes over ptys), each servo's figures drawn from its seed.

One module-wide round: a chain drawn from a seed tuned for the thesis's way, tuned again for
ours (the first gains in RAM: a re-run, whose identification must repeat the first), and a
second chain whose second servo stops answering during the identification.
Every tuning moves the arm in real time (approach, 1 s identification, a step and the 1.3 s
sinusoid at two gain sets, about 10 s), one chain at a time, so the suite tunes one seed;
the spread over seeds is the command's, run by hand on three (docs/servos.md).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from tests._proc import stop_process

ROOT = Path(__file__).resolve().parents[2]
SEEDS = (3,)
FAULT_SEED = 5
BAUD = 4_000_000

pytestmark = [pytest.mark.slow, pytest.mark.world]


class _Chain:
    def __init__(self, seed: int) -> None:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "sitl", "servos", "--arm-load"]
            + ["--draw", str(seed), "--draw-truth", "--faults-stdin", "--baud", str(BAUD)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=ROOT,
        )
        assert self.proc.stdout is not None and self.proc.stderr is not None
        self.port = json.loads(self.proc.stdout.readline())["port"]
        self.truth = json.loads(self.proc.stderr.readline())["drawn"]

    def command(self, line: str) -> dict[str, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())  # type: ignore[no-any-return]

    def read(self, servo_id: int, field: str) -> int:
        from drivers.dynamixel.bus import DynamixelBus, open_transport

        bus = DynamixelBus(open_transport(self.port, BAUD), baudrate=BAUD, timeout_s=0.1)
        try:
            return bus.read_field(servo_id, field)
        finally:
            bus.close()


def _clock_rate(port: str, seconds: float = 0.5) -> float:
    """The servos' clock (Realtime Tick) over ours while a client reads every 4 ms, as the
    tuner does: a host too loaded to run the simulated chain in real time shows < 1."""
    import time

    from drivers.dynamixel.bus import DynamixelBus, open_transport

    bus = DynamixelBus(open_transport(port, BAUD), baudrate=BAUD, timeout_s=0.1)
    try:
        k0, t0 = bus.read_field(1, "realtime_tick"), time.monotonic()
        while time.monotonic() - t0 < seconds:
            bus.sync_read(120, 16, (1, 2, 3))
            time.sleep(0.003)
        k1, t1 = bus.read_field(1, "realtime_tick"), time.monotonic()
    finally:
        bus.close()
    return ((k1 - k0) % 32768) * 1e-3 / (t1 - t0)


def _tune(port: str, *extra: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "servos", "tune", "--port", port]
        + ["--baud", str(BAUD), "--timeout", "0.1", "--json", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )


def _finish(proc: subprocess.Popen[str]) -> tuple[int, dict[str, Any], str]:
    out, err = proc.communicate(timeout=120)
    return proc.returncode, json.loads(out), err


@pytest.fixture(scope="module")
def round_(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """One chain at a time: a simulated chain with the arm's load costs about a third of a
    core, and two at once on a busy 2-core host no longer keep real time."""
    tmp = tmp_path_factory.mktemp("tune")
    results: dict[str, Any] = {"config": tmp / "companion.toml", "truth": {}}
    results["config"].write_text("[servos]\nbaud = 4000000\n[control]\nrate_hz = 200\n")
    chains: dict[int, _Chain] = {}

    def start(seed: int) -> _Chain:
        chains[seed] = _Chain(seed)
        results["truth"][seed] = chains[seed].truth
        return chains[seed]

    def fault() -> None:
        c = start(FAULT_SEED)
        p = _tune(c.port, "-v")
        assert p.stderr is not None
        for line in p.stderr:  # mid-tune: as the identification starts
            if "identification" in line:
                c.command("no_reply 2")
                break
        out, err = p.communicate(timeout=120)
        c.command("clear")
        results["fault"] = (p.returncode, json.loads(out), err)
        results["fault_torque"] = [c.read(i, "torque_enable") for i in (1, 2, 3)]
        results["fault_pos"] = [[c.read(i, "present_position") for i in (1, 2, 3)]]
        results["fault_p"] = [c.read(i, "position_p_gain") for i in (1, 3)]
        threading.Event().wait(0.3)
        results["fault_pos"].append([c.read(i, "present_position") for i in (1, 2, 3)])
        stop_process(c.proc)

    try:
        a = start(SEEDS[0])
        rate = _clock_rate(a.port)
        if rate < 0.9:  # the tuner would refuse (a servo's clock never stands), rightly
            pytest.skip(f"host too loaded to run the simulated chains in real time ({rate:.0%})")
        results[SEEDS[0]] = _finish(
            _tune(a.port, "--write-ram", "--write-config", str(results["config"]))
        )
        results["ram_p"] = [a.read(i, "position_p_gain") for i in (1, 2, 3)]
        results["rerun"] = _finish(_tune(a.port, "--no-factory", "--controller", "ours"))
        stop_process(a.proc)
        for seed in SEEDS[1:]:
            c = start(seed)
            results[seed] = _finish(_tune(c.port))
            stop_process(c.proc)
        fault()
        yield results
    finally:
        for ch in chains.values():
            stop_process(ch.proc)


def _norm(v: list[float]) -> float:
    return math.sqrt(sum(x * x for x in v))


@pytest.mark.parametrize("seed", SEEDS)
def test_tuned_gains_track_the_sinusoid_better_than_factory(round_: Any, seed: int) -> None:
    rc, rep, err = round_[seed]
    assert rc == 0 and rep["accepted"], (rep, err)
    sin = rep["verified"]["sinusoid"]
    fac, tun = _norm(sin["factory"]["rmse_m"]), _norm(sin["tuned"]["rmse_m"])
    assert tun <= 0.85 * fac, (fac, tun)
    assert sin["tuned"]["rmse_m"][2] <= 0.8 * sin["factory"]["rmse_m"][2]
    # the model predicted what the servos did (goals as they were sent), within a factor 2
    for block in (sin["factory"], sin["tuned"], rep["verified"]["step"]["tuned"]):
        for meas, pred in zip(block["rmse_m"], block["predicted_rmse_m"], strict=True):
            assert 0.5 * meas - 3e-4 <= pred <= 2.0 * meas + 3e-4, block
    assert all(g["position_p_gain"] != 800 for g in rep["gains"])


@pytest.mark.parametrize("seed", SEEDS)
def test_identified_figures_match_the_drawn_servos(round_: Any, seed: int) -> None:
    """The fit is in PWM units; through the datasheet's 3.0 N·m stall torque a servo
    whose drawn stall torque is τ shows J·3.0/τ."""
    _, rep, _ = round_[seed]
    for f in rep["identified"]:
        m = round_["truth"][seed][str(f["id"])]
        scale = 3.0 / m["stall_torque_nm"]
        assert f["rotor_inertia_kg_m2"] == pytest.approx(m["inertia_kg_m2"] * scale, rel=0.25)
        assert abs(f["friction_nm"] - m["friction_nm"] * scale) <= 0.5 * m["friction_nm"] + 0.006
        assert f["rotor_inertia_std_kg_m2"] < 0.1 * f["rotor_inertia_kg_m2"]


def test_accepted_gains_land_in_the_config_and_ram_and_a_rerun_changes_little(
    round_: Any,
) -> None:
    from companion.config import load_config

    _, first, _ = round_[SEEDS[0]]
    cfg = load_config(round_["config"])
    assert list(cfg.servos.position_p_gain) == [g["position_p_gain"] for g in first["gains"]]
    assert list(cfg.servos.feedforward_1st_gain) == [
        g["feedforward_1st_gain"] for g in first["gains"]
    ]
    assert cfg.control.rate_hz == 200  # the rest of the file kept
    assert round_["ram_p"] == [g["position_p_gain"] for g in first["gains"]]
    rc, again, err = round_["rerun"]
    assert rc == 0 and again["accepted"], (again, err)
    assert [g["position_p_gain"] for g in again["found_gains"]] == round_["ram_p"]
    for a, b in zip(first["identified"], again["identified"], strict=True):
        assert b["inertia_pwm_s2"] == pytest.approx(a["inertia_pwm_s2"], rel=0.15)
        assert b["damping_pwm_s"] == pytest.approx(a["damping_pwm_s"], rel=0.1)


def test_ours_gets_one_gain_set_with_its_lag_term_and_tracks_better(round_: Any) -> None:
    """The re-run tuned for ours: one set for the three servos (its feed-forward is the
    mean servo's) with its own τ₁, verified on the goals ours sends: its sinusoid well
    below the thesis's way at the thesis's own tuned gains, as the model predicted."""
    _, first, _ = round_[SEEDS[0]]
    _, ours, _ = round_["rerun"]
    assert ours["controller"] == "ours"
    assert (
        len({tuple(sorted((k, v) for k, v in g.items() if k != "id")) for g in ours["gains"]}) == 1
    )
    lag = ours["gains"][0]["servo_lag_s"]
    assert 0.0 < lag < 0.2  # the config's range for [control] servo_lag_s
    sin = ours["verified"]["sinusoid"]["tuned"]
    for meas, pred in zip(sin["rmse_m"], sin["predicted_rmse_m"], strict=True):
        assert 0.5 * meas - 3e-4 <= pred <= 2.0 * meas + 3e-4, sin
    thesis = first["verified"]["sinusoid"]["tuned"]["rmse_m"]
    assert _norm(sin["rmse_m"]) <= 0.6 * _norm(thesis), (sin["rmse_m"], thesis)


def test_a_servo_that_stops_answering_mid_tune_stops_it_with_the_arm_held(round_: Any) -> None:
    rc, rep, err = round_["fault"]
    assert rc == 1 and rep["accepted"] is False, (rep, err)
    assert "servo 2" in rep["fault"]
    assert round_["fault_torque"] == [1, 1, 1]  # torque kept on every servo
    before, after = round_["fault_pos"]
    assert all(abs(a - b) <= 3 for a, b in zip(before, after, strict=True))  # standing still
    # near the work point (the identification moves ±0.03 rad), not fallen onto a stop
    from kinematics.geometry import THESIS_GEOMETRY
    from kinematics.ik import ik
    from kinematics.workspace import deepest_axis_point

    work = ik(THESIS_GEOMETRY, deepest_axis_point(THESIS_GEOMETRY))
    for p, th in zip(after, work, strict=True):
        assert abs(p - (2048 + th * 4096 / (2 * math.pi))) < 60
    assert round_["fault_p"] == [800, 800]  # the gains found put back where it could
