"""sitl.real.wall and sitl.real.press: the live truth, the wall beside the chain and the
press's score, on synthetic SIM_STATE messages and a synthetic press whose answer is known."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from kinematics.fk import fk
from kinematics.geometry import THESIS_GEOMETRY
from kinematics.ik import ik
from sitl.real.press import SETTLE_S, score_press
from sitl.real.wall import LOCATION_SCALING_M, LiveTruth, Wall

LAT0, LON0 = -353632610, 1491652300  # ArduPilot SITL's home, 1e-7°


def _sim_state(yaw: float, lat: int = LAT0, lon: int = LON0, alt: float = 590.0,
               vn: float = 0.0) -> SimpleNamespace:  # fmt: skip
    return SimpleNamespace(q1=math.cos(yaw / 2), q2=0.0, q3=0.0, q4=math.sin(yaw / 2), yaw=yaw,
                           vn=vn, ve=0.0, vd=0.0, lat_int=lat, lon_int=lon, alt=alt,
                           lat=0.0, lon=0.0)  # fmt: skip


def test_live_truth_integrates_the_velocity_between_quantised_fixes() -> None:
    """1 m/s north for 3 s at 100 Hz, the fix quantised to 1e-7° (1.1 cm): the position
    follows the true one to well under the quantum, not in 1.1 cm steps."""
    lt = LiveTruth("unused")
    worst = 0.0
    for k in range(301):
        t = k * 0.01
        lat = LAT0 + int(round(t / LOCATION_SCALING_M))
        lt.feed(t, _sim_state(0.0, lat=lat, vn=1.0))
        if k > 0:
            pose = lt.pose(t + 0.005)  # extrapolated half a sample on
            assert pose is not None
            worst = max(worst, abs(pose[0][0] - (t + 0.005)))
    assert worst < 2e-3


def test_wall_ahead_along_the_heading_pushes_the_plate_back_through_the_joints() -> None:
    """A wall placed 5 mm behind the plate (ahead −5 mm) along a 30° heading: the plate is
    5 mm in, the force k·5 mm along −heading; the servos feel it as the torques whose
    virtual work balances the force's (τ·δθ = −F·δP, δP by finite differences of FK)."""
    t = [0.0]
    lt = LiveTruth("unused", clock=lambda: t[0])
    yaw = math.radians(30.0)
    lt.feed(0.0, _sim_state(yaw))
    wall = Wall(lt, clock=lambda: t[0])
    th = ik(THESIS_GEOMETRY, (0.01, -0.02, -0.24))
    placed = wall.place(th, -0.005, stiffness_n_m=3000.0, damping_n_s_m=0.0, friction=0.0)
    d = np.array(placed["direction_ned"])
    assert d == pytest.approx([math.cos(yaw), math.sin(yaw), 0.0])
    servo = [a + math.pi for a in th]
    tau_wall = np.array(wall.load(servo, [0.0] * 3, [0.0] * 3))
    rec = wall.record()
    assert rec is not None and rec[4] == 1.0 and rec[3] == pytest.approx(0.005)
    f = np.array(rec[:3])
    assert f == pytest.approx(-15.0 * d, abs=1e-6)
    wall.remove()
    tau_c = tau_wall - np.array(wall.load(servo, [0.0] * 3, [0.0] * 3))
    pose = lt.pose(0.0)
    assert pose is not None
    for i in range(3):
        h = 1e-6
        th2 = list(th)
        th2[i] += h
        dp = (np.array(wall.plate_ned(th2, pose)) - np.array(wall.plate_ned(th, pose))) / h
        assert tau_c[i] == pytest.approx(-float(f @ dp), rel=1e-3, abs=1e-4)
    assert fk(THESIS_GEOMETRY, th)[2] == pytest.approx(-0.24)


def test_press_score_on_a_known_press() -> None:
    """2 N set; the truth presses 2 + 0.3·sin for 4 s along north with 3 mm of east slip
    (a sine): RMS error 0.3/√2, peak 2.3, slip RMS 3/√2 mm, detected 15 ms after contact."""
    t = np.arange(0.0, 8.0, 0.005)
    on = ((t >= 2.0) & (t < 6.0)).astype(float)
    fp = np.where(on > 0, 2.0 + 0.3 * np.sin(2 * np.pi * 1.0 * (t - 2.0)), 0.0)
    slip = np.where(on > 0, 0.003 * np.sin(2 * np.pi * 0.5 * (t - 2.0)), 0.0)
    zero = np.zeros_like(t)
    c = {"t_s": t, "f_n": -fp, "f_e": zero, "f_d": zero, "in_contact": on,
         "plate_n": zero + 0.1, "plate_e": slip, "plate_d": zero + 5.3}  # fmt: skip
    s = score_press(c, 2.0, [1.0, 0.0, 0.0], [(1.0, "touch: approaching"),
                                               (2.015, "touch: contact after 0.02 m")])  # fmt: skip
    assert s["contacts"] == 1
    assert s["detect_latency_ms"] == pytest.approx(15.0, abs=0.1)
    assert s["press_s"] == pytest.approx(4.0 - SETTLE_S - 0.1, abs=0.01)
    assert s["force_rmse_n"] == pytest.approx(0.3 / math.sqrt(2), rel=0.03)
    assert s["force_peak_n"] == pytest.approx(2.3, abs=1e-3)
    assert s["slip_rmse_m"] == pytest.approx(0.003 / math.sqrt(2), rel=0.05)
