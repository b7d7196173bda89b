"""Prediction: the pose of the arm's base at the moment the servos act.

The filters hold the state at the time of their newest measurement, which is already
``pose age`` old when it arrives (age = rx time − t_s, with t_s TIMESYNC-mapped by the
MAVLink driver). A command computed now reaches the servos after the control loop's latency
and takes effect after the servos' response time, so the controller needs::

    target time = now + loop_s + servo_s
    horizon     = target − t(newest pose) = pose age + loop_s + servo_s

``Predictor.base_at(now_s)`` asks its estimator for ``estimate_at(now + loop + servo)``
(the pose age is covered because the estimate is extrapolated from the measurement's own
timestamp) and moves it to the base::

    p_base = p + R(q_ned_from_frd) r_frd_base
    v_base = v + R(q) (ω × r_frd_base)
    q_ned_from_base = q_ned_from_frd ⊗ q_frd_from_base

The servo response can be configured or measured (``set_servo_response_s``, e.g. from
the servo driver's command-to-position timing); ``loop_s`` likewise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from estimators.common import Estimate, Estimator, EstimatorConfigError
from kinematics.transforms import Q_FRD_FROM_BASE_DEFAULT, Quat, Vec3, multiply, normalize, rotate

__all__ = ["LeadTime", "BaseEstimate", "Predictor"]


@dataclass(frozen=True, slots=True)
class LeadTime:
    """How far ahead of 'now' the command takes effect: loop + servo response (s)."""

    loop_s: float = 0.005
    servo_s: float = 0.010

    def __post_init__(self) -> None:
        for name in ("loop_s", "servo_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise EstimatorConfigError(f"{name} must be in [0, 1] s, got {v!r}")

    @property
    def total_s(self) -> float:
        return self.loop_s + self.servo_s


@dataclass(frozen=True, slots=True)
class BaseEstimate:
    """The arm's base at ``t_s`` (= now + lead): origin in NED (m, m/s), attitude
    q_ned_from_base, the horizon from the newest pose (s), and the body estimate used."""

    t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    q_ned_from_base: Quat
    horizon_s: float
    healthy: bool
    stale: bool
    body: Estimate


class Predictor:
    """Wraps any estimator of the package; see the module docstring."""

    def __init__(
        self,
        estimator: Estimator,
        *,
        lead: LeadTime | None = None,
        r_frd_base_m: Sequence[float] = (0.0, 0.0, 0.1),
        q_frd_from_base: Sequence[float] = Q_FRD_FROM_BASE_DEFAULT,
    ) -> None:
        self.estimator = estimator
        self.lead = lead if lead is not None else LeadTime()
        if len(r_frd_base_m) != 3 or not all(math.isfinite(c) for c in r_frd_base_m):
            raise EstimatorConfigError("r_frd_base_m must be 3 finite numbers (m, FRD)")
        self._r: Vec3 = (float(r_frd_base_m[0]), float(r_frd_base_m[1]), float(r_frd_base_m[2]))
        self._q_frd_from_base = normalize(q_frd_from_base)

    def set_servo_response_s(self, servo_s: float) -> None:
        """Use a measured servo response time from now on."""
        self.lead = LeadTime(loop_s=self.lead.loop_s, servo_s=servo_s)

    def base_at(self, now_s: float) -> BaseEstimate:
        """The base pose at now_s + loop_s + servo_s."""
        target = now_s + self.lead.total_s
        est = self.estimator.estimate_at(target)
        q = est.q_ned_from_frd
        r = self._r
        rx, ry, rz = rotate(q, r)
        p = est.position_ned_m
        w = est.rates_frd_rad_s
        # ω × r in FRD, then into NED
        cx = w[1] * r[2] - w[2] * r[1]
        cy = w[2] * r[0] - w[0] * r[2]
        cz = w[0] * r[1] - w[1] * r[0]
        ux, uy, uz = rotate(q, (cx, cy, cz))
        v = est.velocity_ned_m_s
        return BaseEstimate(
            t_s=target,
            position_ned_m=(p[0] + rx, p[1] + ry, p[2] + rz),
            velocity_ned_m_s=(v[0] + ux, v[1] + uy, v[2] + uz),
            q_ned_from_base=multiply(q, self._q_frd_from_base),
            horizon_s=est.age_s,
            healthy=est.healthy,
            stale=est.stale,
            body=est,
        )
