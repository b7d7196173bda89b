"""The servo-lag and load feed-forward terms of ours (``ControllerSettings``' servo_lag_s,
servo_accel_ff_s2, servo_stiffness_nm_rad, friction_nm) from the configured servos: the
service builds its controller with them, and ``servos tune --controller ours`` predicts
ours' goals at each candidate's gains with the same figures."""

from __future__ import annotations

import math
from typing import Any

from companion.config import Config
from companion.control.controller import servo_stiffness_nm_rad

__all__ = ["servo_model_ff"]


def servo_model_ff(cfg: Config) -> dict[str, Any]:
    """Feed-forward terms from the servo model: K = stiffness of the position loop,
    τ₁ = b/K with b = τ_stall/ω_no_load (back-EMF) less what the servos' own FF1 takes up
    (FF1/4 PWM per pulse/ms of the profile's velocity), τ₂ = J/K (rotor inertia)."""
    s, c = cfg.servos, cfg.control
    # the mean joint's stiffness (the model's terms are one for all three)
    k = servo_stiffness_nm_rad(sum(s.position_p_gain) / 3.0, s.stall_torque_nm)
    if k <= 0.0:
        return {
            "servo_lag_s": max(c.servo_lag_s, 0.0),
            "servo_accel_ff_s2": max(c.servo_accel_ff_s2, 0.0),
        }
    b = s.stall_torque_nm / (s.no_load_speed_rpm * 2.0 * math.pi / 60.0)
    if min(s.profile_velocity) > 0:  # FF1 on the profile's velocity takes up part of the lag
        ff1 = sum(s.feedforward_1st_gain) / 3.0
        b = max(0.0, b - (ff1 / 4.0) * (s.stall_torque_nm / 885.0) * 1e-3 * 4096 / (2 * math.pi))
    return {
        "servo_lag_s": c.servo_lag_s if c.servo_lag_s >= 0.0 else b / k,
        "servo_accel_ff_s2": (
            c.servo_accel_ff_s2 if c.servo_accel_ff_s2 >= 0.0 else s.rotor_inertia_kg_m2 / k
        ),
        "servo_stiffness_nm_rad": k if c.load_feedforward else 0.0,
        "friction_nm": s.friction_nm if c.load_feedforward else 0.0,
    }
