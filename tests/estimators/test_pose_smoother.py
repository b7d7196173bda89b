"""estimators.pose_smoother: the pose at a past instant from the samples around it.

A known flight: a drone turning at a constant body rate from a known attitude (20° about a
tilted axis) while its position follows a drift, a constant acceleration and a 1 Hz, 5 mm
sway (no polynomial over ±0.5 s). The IMU sees the matching specific force and rates."""

import math

import numpy as np
import pytest

from estimators.common import GRAVITY_M_S2, integrate_quat
from estimators.pose_smoother import MAX_IMU_GAP_S, smoothed_pose_at
from kinematics.transforms import conjugate, from_axis_angle, multiply, rotate

Q0 = from_axis_angle((0.3, -0.5, 0.8), math.radians(20.0))  # q_ned_from_frd at t = 0
W_FRD = (0.3, -0.2, 0.1)  # body rates (rad/s)
P0, V0, A0 = (
    np.array([1.0, -2.0, -5.0]),
    np.array([0.03, -0.02, 0.01]),
    np.array([0.1, 0.05, -0.08]),
)
SWAY_M, SWAY_HZ = np.array([0.005, -0.004, 0.003]), 1.0
T_C = 10.0  # the instant asked for


def q_at(t):
    return integrate_quat(Q0, W_FRD, t)  # constant body rate: exact


def p_at(t):
    return P0 + V0 * t + 0.5 * A0 * t * t + SWAY_M * math.sin(2 * math.pi * SWAY_HZ * t + 1.0)


def a_at(t):
    return A0 - SWAY_M * (2 * math.pi * SWAY_HZ) ** 2 * math.sin(2 * math.pi * SWAY_HZ * t + 1.0)


def _angle(qa, qb):
    d = multiply(conjugate(qa), qb)
    return 2.0 * math.asin(min(1.0, math.sqrt(d[1] ** 2 + d[2] ** 2 + d[3] ** 2)))


def _small_rot(q, rv):
    return integrate_quat(q, rv, 1.0)


def flight(
    rng=None,
    *,
    pos_sigma=0.0,
    att_sigma=0.0,
    gyro_bias=(0, 0, 0),
    accel_bias=(0, 0, 0),
    span=(-0.8, 0.8),
    imu_gap=None,
):
    """(attitude, position, imu) rows: a mocap at 100 Hz, an IMU at 200 Hz off its phase."""
    att, pos, imu = [], [], []
    for k in range(int(span[0] * 100), int(span[1] * 100) + 1):
        t = T_C + 0.01 * k
        q, p = q_at(t), p_at(t)
        if rng is not None:
            q = _small_rot(q, rng.normal(0.0, att_sigma, 3))
            p = p + rng.normal(0.0, pos_sigma, 3)
        att.append((t, *q))
        pos.append((t, *p))
    for k in range(int(span[0] * 200) - 2, int(span[1] * 200) + 3):
        t = T_C + 0.005 * k + 0.0013
        if imu_gap is not None and imu_gap[0] < t - T_C < imu_gap[1]:
            continue
        q = q_at(t)
        a = a_at(t) - np.array([0.0, 0.0, GRAVITY_M_S2])
        f = rotate(conjugate(q), a)  # specific force in FRD
        w = np.add(W_FRD, gyro_bias)
        imu.append((t, *np.add(f, accel_bias), *w))
    return np.array(att), np.array(pos), np.array(imu)


def test_noise_free_flight_gives_the_true_pose():
    """A known rotation and motion, no noise: the pose at T_C exactly (frames, quaternion
    order and the double integration all checked at once)."""
    got = smoothed_pose_at(T_C, *flight())
    assert got is not None
    p, q = got
    assert np.allclose(p, p_at(T_C), atol=2e-6), np.subtract(p, p_at(T_C))
    assert _angle(q, q_at(T_C)) < 1e-6
    # and the instant asked for matters: 10 ms later is another pose
    p2, q2 = smoothed_pose_at(T_C + 0.01, *flight())
    assert np.allclose(p2, p_at(T_C + 0.01), atol=2e-6)
    assert _angle(q2, q_at(T_C)) > 0.9 * 0.01 * math.hypot(*W_FRD)


def test_imu_biases_are_absorbed():
    """A gyro bias of 0.01 rad/s (10 × the simulated IMU's) turns the carried attitude samples
    by b·τ (a line; the body's turning bends it a little) and an accelerometer bias of 0.05
    m/s² bends the integrated path by a quadratic: both fitted."""
    got = smoothed_pose_at(
        T_C, *flight(gyro_bias=(0.01, -0.01, 0.005), accel_bias=(0.05, -0.05, 0.03))
    )
    assert got is not None
    p, q = got
    assert np.allclose(p, p_at(T_C), atol=2e-5), np.subtract(p, p_at(T_C))
    assert _angle(q, q_at(T_C)) < 1e-4  # 0.03 mm at a 0.26 m lever arm


def test_mocap_noise_averages_down_where_a_polynomial_of_the_samples_cannot():
    """Mocap-grade noise (0.3 mm, 0.05°), 20 flights: the smoothed pose is within a third of
    one sample's noise; a quadratic through the same position samples is off by the sway."""
    rng = np.random.default_rng(3)
    sig_p, sig_a = 0.0003, math.radians(0.05)
    ep, ea, ep_poly = [], [], []
    for _ in range(20):
        att, pos, imu = flight(rng, pos_sigma=sig_p, att_sigma=sig_a)
        p, q = smoothed_pose_at(T_C, att, pos, imu)
        ep.append(np.subtract(p, p_at(T_C)))
        ea.append(_angle(q, q_at(T_C)))
        m = np.abs(pos[:, 0] - T_C) <= 0.5
        tau = (pos[m, 0] - T_C) / 0.5
        coef = np.polynomial.polynomial.polyfit(tau, pos[m, 1:4], 2)
        ep_poly.append(coef[0] - p_at(T_C))
    rms_p = np.sqrt(np.mean(np.square(ep), axis=0))
    rms_a = math.sqrt(np.mean(np.square(ea)))
    rms_poly = np.sqrt(np.mean(np.square(ep_poly), axis=0))
    assert np.all(rms_p < sig_p / 3.0), rms_p
    assert rms_a < sig_a * math.sqrt(3) / 3.0, rms_a  # one sample's angle: σ·√3 RMS
    assert np.all(rms_poly > 3.0 * rms_p), (rms_poly, rms_p)


@pytest.mark.parametrize(
    "case",
    ["few_after", "few_before", "imu_gap", "no_imu", "imu_short", "bad_shape"],
)
def test_without_enough_samples_there_is_no_smoothed_pose(case):
    att, pos, imu = flight()
    if case == "few_after":
        att = att[att[:, 0] <= T_C + 0.035]  # 4 samples from the instant on
    elif case == "few_before":
        pos = pos[pos[:, 0] >= T_C - 0.045]  # 4 before it
    elif case == "imu_gap":
        _, _, imu = flight(imu_gap=(0.1, 0.1 + MAX_IMU_GAP_S + 0.01))
    elif case == "no_imu":
        imu = np.zeros((0, 7))
    elif case == "imu_short":
        imu = imu[imu[:, 0] <= T_C + 0.3]  # the IMU stops before the last pose sample
    elif case == "bad_shape":
        imu = imu[:, :6]
    assert smoothed_pose_at(T_C, att, pos, imu) is None


def test_non_finite_rows_and_any_order_are_tolerated():
    """A NaN row is left out; rows in any order give the same pose."""
    att, pos, imu = flight()
    want = smoothed_pose_at(T_C, att, pos, imu)
    rng = np.random.default_rng(1)
    att2, pos2 = att[rng.permutation(len(att))], pos[rng.permutation(len(pos))]
    att2 = np.vstack([att2, [T_C + 0.003, math.nan, 0, 0, 0]])
    got = smoothed_pose_at(T_C, att2, pos2, imu[rng.permutation(len(imu))])
    assert got is not None and want is not None
    assert np.allclose(got[0], want[0], atol=1e-9)
    assert _angle(got[1], want[1]) < 1e-9


def test_an_imu_stamped_late_is_realigned_to_the_pose_samples():
    """The body's rates wobble (0.1 rad/s at 2 Hz about every axis), and the IMU's stamps are
    10 ms later than its data (as the simulated autopilot's HIGHRES_IMU): carried by a gyro
    10 ms off, each attitude sample would be off by 10 ms × its rate's change since the
    instant, the pose by ≈ 1 mrad (0.25 mm at the plate). The lag is fitted with the attitude
    and taken out."""
    w1, hz = np.array([0.1, -0.1, 0.08]), 2.0

    def rate(t):
        return np.asarray(W_FRD) + w1 * math.sin(2 * math.pi * hz * (t - T_C) + 0.7)

    ts = T_C - 1.0 + 1e-4 * np.arange(20001)  # the truth on a 0.1 ms grid (midpoint rule)
    qs = [Q0]
    for a, b in zip(ts[:-1], ts[1:], strict=True):
        qs.append(integrate_quat(qs[-1], rate(0.5 * (a + b)), b - a))
    qs = np.array(qs)

    def q_true(t):
        k = int(round((t - ts[0]) / 1e-4))
        return integrate_quat(tuple(qs[k]), rate(t), t - ts[k])

    def imu_rows(lag_s):
        rows = []
        for k in range(-162, 163):
            t = T_C + 0.005 * k + 0.0013
            q = q_true(t)
            f = rotate(conjugate(q), a_at(t) - np.array([0.0, 0.0, GRAVITY_M_S2]))
            rows.append((t + lag_s, *f, *rate(t)))
        return np.array(rows)

    att = np.array([(T_C + 0.01 * k, *q_true(T_C + 0.01 * k)) for k in range(-80, 81)])
    pos = np.array([(T_C + 0.01 * k, *p_at(T_C + 0.01 * k)) for k in range(-80, 81)])
    p_ok, q_ok = smoothed_pose_at(T_C, att, pos, imu_rows(0.0))
    p_late, q_late = smoothed_pose_at(T_C, att, pos, imu_rows(0.010))
    # what the lag would cost uncorrected: 10 ms × the rate's change (its constant part turns
    # every sample alike)
    off = 0.010 * float(np.linalg.norm(rate(T_C) - np.asarray(W_FRD)))
    assert off > 0.8e-3
    assert _angle(q_ok, q_true(T_C)) < 2e-5  # the 5 ms steps through a 2 Hz wobble
    assert _angle(q_late, q_true(T_C)) < 0.05 * off, (_angle(q_late, q_true(T_C)), off)
    assert np.allclose(p_late, p_at(T_C), atol=2e-5), np.subtract(p_late, p_at(T_C))


def test_a_glitch_in_the_pose_stream_does_not_pull_the_pose():
    """A position sample 5 cm off and an attitude sample 3° off (a swapped marker, a spoofed
    sample), one of them the sample nearest the instant: left out, the pose as without them."""
    att, pos, imu = flight()
    want = smoothed_pose_at(T_C, att, pos, imu)
    i0 = int(np.argmin(np.abs(att[:, 0] - T_C)))
    att[i0, 1:5] = _small_rot(tuple(att[i0, 1:5]), (math.radians(3.0), 0.0, 0.0))
    pos[i0 + 7, 1:4] += (0.05, 0.0, 0.0)
    got = smoothed_pose_at(T_C, att, pos, imu)
    assert got is not None and want is not None
    assert np.allclose(got[0], want[0], atol=1e-6), np.subtract(got[0], want[0])
    assert _angle(got[1], want[1]) < 1e-6
