"""The servo model against the XM430-W210 datasheet (12 V: 3.0 N·m stall at 2.3 A,
77 rev/min no load) and the behaviour of a real servo (step, sag, profile, alarms)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest

from drivers.dynamixel.control_table import RAD_PER_TICK, HardwareError
from sitl.servos import SimulatedServoChain
from sitl.servos.model import ServoModel
from sitl.servos.step_response import step_response

ROOT = Path(__file__).resolve().parents[2]

DT = 0.0005


def servo(position_ticks: float = 2048, **kw: object) -> ServoModel:
    s = ServoModel(1, initial_position_rad=position_ticks * RAD_PER_TICK, **kw)  # type: ignore[arg-type]
    assert s.write(64, b"\x01") == 0
    return s


def goal(s: ServoModel, ticks: int) -> None:
    assert s.write(116, ticks.to_bytes(4, "little", signed=True)) == 0


def run(s: ServoModel, t_s: float, load_nm: float = 0.0) -> list[tuple[float, float]]:
    out = []
    for k in range(round(t_s / DT)):
        s.step(DT, load_nm)
        out.append(((k + 1) * DT, s.theta_rad / RAD_PER_TICK))
    s.publish()
    return out


def present(s: ServoModel, address: int, size: int) -> int:
    return int.from_bytes(s.table[address : address + size], "little", signed=True)


def test_no_load_speed_matches_datasheet() -> None:
    s = servo(100)
    goal(s, 4000)
    run(s, 0.25)
    rpm = present(s, 128, 4) * 0.229  # Present Velocity, as the driver would read it
    assert rpm == pytest.approx(77.0, rel=0.10), f"no-load speed {rpm:.1f} rev/min"


def _steady_speed(load_nm: float) -> tuple[float, float]:
    s = servo(1000)
    goal(s, 4000)  # far away: the position loop saturates at PWM 885 (100 %)
    run(s, 0.5, load_nm)
    return s.omega_rad_s, present(s, 126, 2) * 2.69e-3


def test_stall_torque_and_current_match_datasheet() -> None:
    lo, hi = 1.0, 5.0  # bisection on the load that stops the shaft
    for _ in range(25):
        mid = 0.5 * (lo + hi)
        w, _ = _steady_speed(mid)
        lo, hi = (mid, hi) if w > 1e-3 else (lo, mid)
    stall = 0.5 * (lo + hi)
    assert stall == pytest.approx(3.0, rel=0.10), f"stall torque {stall:.3f} N·m"
    _, amps = _steady_speed(stall)
    assert amps == pytest.approx(2.3, rel=0.10), f"stall current {amps:.2f} A"
    # and the torque-speed line is straight: half the stall load, about half the speed
    w_half, _ = _steady_speed(stall / 2)
    assert w_half == pytest.approx(77 * 2 * math.pi / 60 / 2, rel=0.10)


def test_step_response_like_a_real_xm430() -> None:
    # 90° step, default gains (P 800, I 0, D 0), no profile: saturated at top speed, then a
    # well-damped landing (the model: ~1 %; figures by `bench servos --step-response`)
    r = step_response(1024)
    bound = 0.8 * (1024 * RAD_PER_TICK) / (77 * 2 * math.pi / 60)  # 10→90 % at top speed
    assert r.top_speed_bound_s == pytest.approx(bound, rel=0.02)
    assert bound <= r.rise_10_90_s < 1.4 * bound, f"rise {r.rise_10_90_s * 1e3:.0f} ms"
    assert r.overshoot_fraction < 0.05, f"overshoot {r.overshoot_fraction:.1%}"
    assert abs(r.final_error_ticks) <= 2
    assert r.peak_speed_rev_min == pytest.approx(77.0, rel=0.10)
    small = step_response(40)  # small step: linear regime
    assert small.rise_10_90_s < 0.05 and small.overshoot_fraction < 0.15, small
    # a link's weight (0.5 N·m) with P only: the servo stops short, by e = τ/(3 N·m·6.25/885)
    loaded = step_response(1024, load_nm=0.5)
    assert -30 < loaded.final_error_ticks < -18, loaded
    assert loaded.settling_2pct_s < 0.5


@pytest.mark.slow
def test_step_response_report_command() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "companion.cli", "bench", "servos", "--step-response", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)["step_response"]
    assert [(r["step_ticks"], r["load_nm"]) for r in rows] == [
        (1024, 0.0),
        (114, 0.0),
        (40, 0.0),
        (1024, 0.5),
    ]
    assert rows[0] == {
        k: (round(v, 4) if isinstance(v, float) else v)
        for k, v in asdict(step_response(1024)).items()
    }


def test_gravity_sag_and_integral_gain() -> None:
    s = servo()
    run(s, 1.5, 0.5)  # 0.5 N·m of arm weight
    sag = s.theta_rad / RAD_PER_TICK - 2048
    # P only: PWM = 800/128 · e → e = 0.5 N·m / (3 N·m · 6.25/885) ≈ 24 ticks (2.1°)
    assert -35 < sag < -15, sag
    s2 = servo()
    assert s2.write(82, (2000).to_bytes(2, "little")) == 0  # Position I Gain
    run(s2, 4.0, 0.5)
    assert abs(s2.theta_rad / RAD_PER_TICK - 2048) < 3


def test_profile_velocity_and_acceleration() -> None:
    s = servo(1000)
    assert s.write(108, (50).to_bytes(4, "little") + (100).to_bytes(4, "little")) == 0
    goal(s, 3000)
    tr = run(s, 2.5)
    v_max = max((b[1] - a[1]) / DT for a, b in zip(tr, tr[1:], strict=False)) * RAD_PER_TICK
    assert v_max == pytest.approx(100 * 0.229 * 2 * math.pi / 60, rel=0.08)
    # trapezoid: 100 × 0.229 rpm at 50 × 214.577 rpm² → 0.128 s to top speed
    t_half = next(t for t, x in tr if x - 1000 > 5)
    assert 0.02 < t_half < 0.2
    assert abs(tr[-1][1] - 3000) <= 2


def test_overload_alarm_cuts_torque() -> None:
    s = servo()
    goal(s, 3000)
    run(s, 1.0, 3.5)  # pushed against more than it can lift: PWM saturated, shaft stalled
    assert s.hardware_error == 0
    run(s, 1.5, 3.5)
    assert s.hardware_error & HardwareError.OVERLOAD
    assert not s.torque_enabled and s.error_byte == 0x80
    assert s.write(64, b"\x01") != 0  # only a reboot clears it
    s.reboot()
    assert s.hardware_error == 0 and s.write(64, b"\x01") == 0


def test_quantisation_and_eeprom_lock() -> None:
    s = servo(2048.4)
    s.publish()
    assert present(s, 132, 4) == 2048
    assert s.write(11, b"\x01") == 7  # Operating Mode while torque on: Access Error
    assert s.write(64, b"\x00") == 0 and s.write(11, b"\x01") == 0


def test_chain_step_with_arm_load_and_watchdog(fake_clock) -> None:  # type: ignore[no-untyped-def]
    calls = []

    def load(pos, vel, acc):  # type: ignore[no-untyped-def]
        calls.append(len(pos))
        return [0.4 * math.cos(p - math.pi) for p in pos]  # a hanging link's weight

    chain = SimulatedServoChain([1, 2, 3], clock=fake_clock, load_torque_fn=load)
    for s in chain.servos.values():
        assert s.write(98, b"\x02") == 0  # Bus Watchdog 40 ms
        assert s.write(64, b"\x01") == 0
    chain._last_rx_s = 0.0
    for _ in range(30):  # 30 ms of silence: still driving
        fake_clock.advance(0.001)
        chain.step(0.001)
    sag = [x / RAD_PER_TICK - 2048 for x in chain.true_positions_rad()]
    assert all(-30 < d < -5 for d in sag) and calls and calls[0] == 3
    for _ in range(20):
        fake_clock.advance(0.001)
        chain.step(0.001)
    s1 = chain.servos[1]
    assert chain.field(1, "bus_watchdog") == -1
    assert s1.write(116, (2100).to_bytes(4, "little")) == 4  # goals refused: Data Range Error
    assert s1.write(98, b"\x00") == 0 and s1.write(116, (2100).to_bytes(4, "little")) == 0


def test_arm_load_with_torque_off_falls_onto_the_stops_and_recovers() -> None:
    # `sitl servos --arm-load` starts torque off: the links fall. They used to fall through the
    # stretched pose, where the explicit coupling blew up and a held "last load" spun the
    # shafts for ever (Present Position wrapped at 2³¹); now they rest on the mechanical stop.
    from sitl.servos.arm_load import THETA_STOP_RAD, make_arm_load

    chain = SimulatedServoChain([1, 2, 3], load_torque_fn=make_arm_load())
    for _ in range(1500):
        chain.step(0.001)
    theta = [x - math.pi for x in chain.true_positions_rad()]
    assert all(0.5 < t < THETA_STOP_RAD[1] + 0.05 for t in theta), theta
    assert all(abs(w) < 0.05 for w in chain.true_velocities_rad_s())
    for s in chain.servos.values():
        assert s.write(64, b"\x01") == 0
        assert s.write(116, (2048).to_bytes(4, "little")) == 0  # lift back to horizontal
    for _ in range(1000):
        chain.step(0.001)
    assert all(abs(t - 2048) < 30 for t in chain.present_ticks()), chain.present_ticks()
