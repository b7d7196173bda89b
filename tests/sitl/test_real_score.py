"""sitl.real.score: the real-SITL hold scores, on a synthetic flight whose answer is known."""

from __future__ import annotations

import numpy as np

from kinematics.geometry import THESIS_GEOMETRY
from kinematics.ik import ik_batch
from sitl.real.clock import ClockMap
from sitl.real.score import rotmats, score_hold
from sitl.real.truth import VehicleTruth

MOUNT = (0.0, 0.0, 0.12)
Q_FB = (0.0, 1.0, 0.0, 0.0)


def _yaw_roll_q(t: np.ndarray, roll_bias_rad: float = 0.0) -> np.ndarray:
    roll = 0.03 * np.sin(2 * np.pi * 0.4 * t) + roll_bias_rad * np.sin(2 * np.pi * 0.03 * t)
    yaw = 0.3 + 0.02 * np.sin(2 * np.pi * 0.1 * t)
    q = np.column_stack(
        [np.cos(roll / 2) * np.cos(yaw / 2), np.sin(roll / 2) * np.cos(yaw / 2),
         -np.sin(roll / 2) * np.sin(yaw / 2), np.cos(roll / 2) * np.sin(yaw / 2)]
    )  # fmt: skip
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_a_perfect_hold_on_the_estimate_scores_as_the_estimate() -> None:
    """The arm holds p̂ + R̂·r fixed exactly (IK on the estimate): ours must equal the
    estimate carried to the plate, and be far below off (the drone sways 3 cm, 1.7°)."""
    fc = np.arange(0.0, 30.0, 0.0025)  # FC clock, 400 Hz
    p = np.column_stack([0.03 * np.sin(2 * np.pi * 0.3 * fc), 0.02 * np.cos(2 * np.pi * 0.2 * fc),
                         -5.0 + 0.01 * np.sin(2 * np.pi * 0.5 * fc)])  # fmt: skip
    q = _yaw_roll_q(fc)
    bias = np.column_stack([0.004 * np.sin(2 * np.pi * 0.05 * fc), 0.003 * fc / 30.0,
                            0.003 * np.sin(2 * np.pi * 0.07 * fc)])  # fmt: skip
    p_est = p + bias
    q_est = _yaw_roll_q(fc, roll_bias_rad=0.005)
    truth = VehicleTruth(fc, p, fc, q, "synthetic")
    clock = ClockMap(offset_s=1000.0, rate=1.0 / 0.99, samples=100, used=25,
                     rtt_median_ms=1.0, residual_max_ms=0.1)  # fmt: skip
    # the arm: keep the plate at a world point through the *estimate*
    r_est = rotmats(q_est)
    goal_w = p_est[0] + r_est[0] @ (np.array(MOUNT) + rotmats(np.array([Q_FB]))[0] @ [0, 0, -0.24])
    r_fb = rotmats(np.array([Q_FB]))[0]
    plate_b = np.einsum("ij,nj->ni", r_fb.T, np.einsum("nji,nj->ni", r_est, goal_w - p_est) - MOUNT)
    theta = ik_batch(THESIS_GEOMETRY, plate_b)
    host = clock.to_host(fc)
    s = score_hold(
        truth=truth, clock=clock, theta_t_s=host, theta_rad=theta,
        est_pos=(fc, p_est), est_att=(fc, q_est), t_capture_s=float(host[0]),
        window_s=(float(host[400]), float(host[-400])), mount_frd_m=MOUNT, q_frd_from_base=Q_FB,
    )  # fmt: skip
    ours, est, off = (np.array(s[k]) for k in
                      ("ours_rmse_m", "estimate_carried_rmse_m", "off_rmse_m"))  # fmt: skip
    assert np.all(est > 1e-3)
    np.testing.assert_allclose(ours, est, rtol=0.02, atol=2e-5)
    assert np.all(ours[:2] < 0.3 * off[:2])
    assert 28.2 < s["window_s"] < 28.35  # 28 s of FC time at 0.99 × the host clock
