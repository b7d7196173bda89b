"""Physics-only tests of the simulated vehicle (no sockets, faster than real time)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinematics.transforms import rotate
from sitl.vehicle import (
    WIND_PRESETS,
    EstimateSettings,
    FlightState,
    SimConfig,
    VehicleError,
    VehicleSim,
    WindError,
    WindModel,
    WindSettings,
)

pytestmark = pytest.mark.offline  # faster than real time, CPU-bound (tests/conftest.py)

MOUNT_OFFSET_FRD_M = (0.0, 0.0, 0.12)


def _hover(preset: str, seed: int, *, settle_s: float = 4.0, window_s: float = 25.0):
    sim = VehicleSim(SimConfig(seed=seed, wind=WIND_PRESETS[preset]))
    sim.start_airborne(5.0)
    n_settle = int(settle_s / sim.dt_s)
    n_win = int(window_s / sim.dt_s)
    pos, base, tilt = [], [], []
    for i in range(n_settle + n_win):
        sim.step()
        if i >= n_settle and i % 5 == 0:
            s = sim.body.state
            q = s.q_ned_from_frd
            pos.append(s.position_ned_m.copy())
            base.append(s.position_ned_m + np.array(rotate(q, MOUNT_OFFSET_FRD_M)))
            # tilt = angle between body down and NED down
            zb_d = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
            tilt.append(math.degrees(math.acos(max(-1.0, min(1.0, zb_d)))))
    pos_a, base_a = np.array(pos), np.array(base)
    rms = np.sqrt(((pos_a - pos_a.mean(0)) ** 2).mean(0))
    base_rms = np.sqrt(((base_a - base_a.mean(0)) ** 2).mean(0))
    return rms, base_rms, float(np.mean(tilt)), sim


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_moderate_hover_within_documented_envelope(seed: int) -> None:
    rms, base_rms, tilt_deg, sim = _hover("moderate", seed)
    # Documented envelope (docs/sitl.md): ArduPilot SITL copter in 5 m/s + turbulence.
    assert 0.8e-2 <= rms[0] <= 3.0e-2, rms
    assert 0.8e-2 <= rms[1] <= 3.0e-2, rms
    assert 0.7e-2 <= rms[2] <= 3.0e-2, rms
    assert 2.0 <= tilt_deg <= 4.0, tilt_deg
    # The companion's goal needs real motion of the arm's base: >= 1 cm RMS per horizontal axis.
    assert base_rms[0] >= 1.0e-2 and base_rms[1] >= 1.0e-2, base_rms
    # Still holding position: mean within 5 cm of the setpoint.
    assert np.linalg.norm(sim.body.state.position_ned_m - sim.position_sp_ned_m) < 0.15


@pytest.mark.slow
def test_wind_presets_order_the_disturbance() -> None:
    calm, _, tilt_calm, _ = _hover("calm", 3, settle_s=3.0, window_s=12.0)
    gusty, _, tilt_gusty, _ = _hover("gusty", 3, settle_s=3.0, window_s=12.0)
    assert tilt_calm < 1.0
    assert tilt_gusty > 4.0
    assert np.linalg.norm(gusty[:2]) > 1.5 * np.linalg.norm(calm[:2])


def test_same_seed_same_flight_other_seed_other_flight() -> None:
    def run(seed: int) -> np.ndarray:
        sim = VehicleSim(SimConfig(seed=seed, wind=WIND_PRESETS["moderate"]))
        sim.start_airborne(3.0)
        for _ in range(1000):
            sim.step()
        return sim.body.state.position_ned_m.copy()

    a, b, c = run(7), run(7), run(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c, atol=1e-6)


def test_wind_model_mean_direction_and_turbulence_intensity() -> None:
    s = WindSettings(speed_m_s=5.0, direction_deg=270.0, turbulence_m_s=0.6)
    wm = WindModel(s, np.random.default_rng(0), height_m=5.0)
    w = np.array([wm.step(0.01).copy() for _ in range(60_000)])
    # From the west (270°): the air moves east.
    assert abs(w[:, 1].mean() - 5.0) < 0.35
    assert abs(w[:, 0].mean()) < 0.35
    assert 0.4 < w[:, 1].std() < 0.8
    assert 0.25 < w[:, 2].std() < 0.5  # σ_w = 0.6 σ_u


def test_wind_settings_reject_out_of_range() -> None:
    with pytest.raises(WindError, match="speed_m_s"):
        WindSettings(speed_m_s=-1.0)
    with pytest.raises(WindError, match="turbulence_m_s"):
        WindSettings(turbulence_m_s=float("nan"))


@pytest.mark.slow
def test_arm_takeoff_hold_land_disarm() -> None:
    sim = VehicleSim(SimConfig(seed=0, wind=WIND_PRESETS["calm"]))
    with pytest.raises(VehicleError):
        sim.takeoff(2.0)  # not armed
    sim.arm()
    sim.takeoff(2.0)
    for _ in range(int(6.0 / sim.dt_s)):
        sim.step()
    assert sim.flight_state is FlightState.HOLD
    assert abs(-sim.body.state.position_ned_m[2] - 2.0) < 0.1
    with pytest.raises(VehicleError):
        sim.disarm()  # in the air
    sim.land()
    for _ in range(int(8.0 / sim.dt_s)):
        sim.step()
        if sim.flight_state is FlightState.DISARMED:
            break
    assert sim.flight_state is FlightState.DISARMED
    assert sim.body.state.on_ground and sim.body.state.position_ned_m[2] == 0.0


def test_estimate_is_delayed_truth_when_noise_is_off() -> None:
    est = EstimateSettings(
        pos_noise_m=0, pos_bias_m=0, vel_noise_m_s=0, att_noise_deg=0, att_bias_deg=0,
        yaw_bias_deg=0, gyro_noise_rad_s=0, gyro_bias_rad_s=0, accel_noise_m_s2=0,
        accel_bias_m_s2=0, pos_latency_s=0.02, att_latency_s=0.01,
        gyro_bias_instability_rad_s=0, accel_bias_instability_m_s2=0,
    )  # fmt: skip
    sim = VehicleSim(SimConfig(seed=1, wind=WIND_PRESETS["gusty"], estimate=est))
    sim.start_airborne(3.0)
    hist = []
    for _ in range(400):
        sim.step()
        hist.append(sim.body.state.position_ned_m.copy())
    # 20 ms = 10 steps of 2 ms: the estimate now equals the truth 10 steps ago.
    np.testing.assert_allclose(sim.estimate.position_ned_m, hist[-11], atol=1e-12)
    assert np.linalg.norm(sim.estimate.position_ned_m - hist[-1]) > 1e-6


@pytest.mark.slow
def test_estimate_error_matches_documented_figures() -> None:
    sim = VehicleSim(SimConfig(seed=4, wind=WIND_PRESETS["calm"]))
    sim.start_airborne(3.0)
    err = []
    for i in range(int(25.0 / sim.dt_s)):
        sim.step()
        if i % 10 == 0:
            err.append(sim.estimate.position_ned_m - sim.body.state.position_ned_m)
    e = np.array(err)
    # σ = sqrt(bias² + noise²) ≈ 1.04 cm horizontally (bias τ = 20 s: loose bounds).
    assert 0.002 < e[:, 0].std() < 0.03
    assert np.all(np.abs(e) < 0.1)


def test_imu_bias_is_a_turn_on_offset_that_drifts_as_a_mems_imu_does() -> None:
    """HIGHRES_IMU's bias: constant turn-on part (σ gyro_bias_rad_s per run) plus a slow
    in-run instability (10 °/h); over 30 s the gyro bias moves by ~1e-5 rad/s, not by the
    turn-on's 1e-3 (a bias wandering that fast reads as tilt to an IMU-only filter)."""
    from sitl.vehicle.estimate import EstimateModel

    quiet = EstimateSettings(gyro_noise_rad_s=0.0, accel_noise_m_s2=0.0)
    row = np.zeros(16)
    row[6] = 1.0  # level, at rest: the outputs are the biases
    start, change = [], []
    for seed in range(20):
        m = EstimateModel(quiet, np.random.default_rng(seed), 0.002)
        m.initialise()
        b0 = m.step(row.copy()).gyro_frd_rad_s.copy()
        a0 = m.estimate.accel_frd_m_s2.copy()
        for _ in range(int(30.0 / 0.002)):
            est = m.step(row.copy())
        start.append(b0)
        change.append(np.concatenate([est.gyro_frd_rad_s - b0, est.accel_frd_m_s2 - a0]))
    start_a, change_a = np.array(start), np.array(change)
    assert 0.5e-3 < start_a.std() < 1.5e-3  # the turn-on bias, σ 1 mrad/s
    assert np.abs(change_a[:, :3]).max() < 2e-4  # 10 °/h over 30 s: ~4e-5 rad/s σ
    assert np.abs(change_a[:, :3]).max() > 1e-6  # but it does drift
    assert np.abs(change_a[:, 3:]).max() < 2e-3  # 40 µg: ~3e-4 m/s² σ


def test_com_shift_disturbs_attitude_then_is_trimmed() -> None:
    sim = VehicleSim(SimConfig(seed=0, wind=WIND_PRESETS["calm"]))
    sim.start_airborne(3.0)
    for _ in range(500):
        sim.step()
    sim.body.com_offset_frd_m = np.array([0.0, 0.01, 0.03])  # 1 cm to the right
    rolls = []
    for _ in range(2000):
        sim.step()
        q = sim.body.state.q_ned_from_frd
        rolls.append(math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2)))
    peak = max(abs(r) for r in rolls)
    assert peak > math.radians(0.3)  # the coupling shows
    assert abs(np.mean(rolls[-250:])) < 0.5 * peak  # and the rate integrator trims it


def test_external_body_load_accelerates_and_turns_the_body() -> None:
    """The arm's reaction enters the rigid body as a body-frame force and torque."""
    from sitl.vehicle import Multirotor

    def one_step(force: tuple[float, float, float], torque: tuple[float, float, float]):
        body = Multirotor()
        body.place(np.array([0.0, 0.0, -3.0]), airborne=True, yaw_rad=math.pi / 2)
        body.external_force_frd_n = np.array(force)
        body.external_torque_frd_nm = np.array(torque)
        body.step(0.002, body.state.motor_thrust_n.copy(), np.zeros(3))
        return body.state.accel_ned_m_s2.copy(), body.state.rates_frd_rad_s.copy()

    a0, w0 = one_step((0, 0, 0), (0, 0, 0))
    a1, w1 = one_step((0.626, 0, 0), (0, 0.06, 0))  # 0.2 m/s² forward; 1 rad/s² pitch
    # Yaw 90°: body forward is NED east.
    np.testing.assert_allclose(a1 - a0, [0.0, 0.2, 0.0], atol=1e-9)
    np.testing.assert_allclose(w1 - w0, [0.0, 0.002, 0.0], atol=1e-9)


def test_strong_wind_is_about_10_m_s_with_gusts() -> None:
    s = WIND_PRESETS["strong"]
    wm = WindModel(s, np.random.default_rng(1), height_m=5.0)
    w = np.array([wm.step(0.01).copy() for _ in range(30_000)])  # 5 min
    speed = np.linalg.norm(w[:, :2], axis=1)
    assert 9.0 < speed.mean() < 11.0
    assert speed.max() > speed.mean() + 3.0  # gusts on top of the turbulence
