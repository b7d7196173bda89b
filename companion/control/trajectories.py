"""Trajectories for the track mode (thesis §5 extras, §6.1): pure functions of time.

All positions are the plate centre in the base frame B (m; z up, the arm works at z < 0).
Each trajectory gives position, velocity and acceleration at a time since its start,
so the controller can feed velocity forward.

- :class:`Sinusoid`: the thesis's test (§6.1): x, y 5 cm at 1 Hz, z 8 cm at 2 Hz about
  z = −0.24 m, all offsets from the base origin.
- :class:`MinJerkMove`: a smooth point-to-point move in work space (Flash & Hogan
  minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: zero velocity and acceleration at both ends;
  given three joint angles instead, it is the thesis's "smooth joint-space trajectory").
- :func:`blend`: a min-jerk blend from a start point into any moving target — how every mode
  transition is made smooth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from kinematics.transforms import Vec3

__all__ = [
    "Trajectory",
    "Sample",
    "Sinusoid",
    "THESIS_SINUSOID",
    "MinJerkMove",
    "min_jerk",
    "blend",
    "move_duration_s",
]


@dataclass(frozen=True, slots=True)
class Sample:
    """Position (m), velocity (m/s), acceleration (m/s²), base frame; or rad/rad/s/rad/s²."""

    p: Vec3
    v: Vec3
    a: Vec3


class Trajectory(Protocol):
    @property
    def duration_s(self) -> float: ...  # math.inf for periodic ones

    def at(self, t_s: float) -> Sample: ...


def min_jerk(tau: float) -> tuple[float, float, float]:
    """s, ds/dτ, d²s/dτ² of the minimum-jerk profile at τ ∈ [0, 1] (clamped outside)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - tau) ** 2
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return s, ds, dds


@dataclass(frozen=True, slots=True)
class Sinusoid:
    """p(t) = centre + amplitude ∘ sin(2π f t + φ) per axis (base frame, m, Hz, rad)."""

    amplitude_m: Vec3 = (0.05, 0.05, 0.08)
    frequency_hz: Vec3 = (1.0, 1.0, 2.0)
    phase_rad: Vec3 = (0.0, 0.0, 0.0)
    centre_m: Vec3 = (0.0, 0.0, -0.24)
    duration_s: float = math.inf

    def at(self, t_s: float) -> Sample:
        p, v, a = [0.0] * 3, [0.0] * 3, [0.0] * 3
        for k in range(3):
            w = 2.0 * math.pi * self.frequency_hz[k]
            ph = w * t_s + self.phase_rad[k]
            s, c = math.sin(ph), math.cos(ph)
            amp = self.amplitude_m[k]
            p[k] = self.centre_m[k] + amp * s
            v[k] = amp * w * c
            a[k] = -amp * w * w * s
        return Sample((p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]))


# Thesis §6.1: amplitudes 5/5/8 cm, 1/1/2 Hz, offsets 0/0/−24 cm (phases not stated: 0).
THESIS_SINUSOID = Sinusoid()


@dataclass(frozen=True, slots=True)
class MinJerkMove:
    """Straight-line work-space move from start_m to end_m in duration_s (base frame)."""

    start_m: Vec3
    end_m: Vec3
    duration_s: float

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"duration_s must be > 0 and finite, got {self.duration_s!r}")

    def at(self, t_s: float) -> Sample:
        s, ds, dds = min_jerk(t_s / self.duration_s)
        d = [self.end_m[k] - self.start_m[k] for k in range(3)]
        T = self.duration_s
        p = tuple(self.start_m[k] + s * d[k] for k in range(3))
        v = tuple(ds / T * d[k] for k in range(3))
        a = tuple(dds / (T * T) * d[k] for k in range(3))
        return Sample(p, v, a)  # type: ignore[arg-type]


def move_duration_s(
    start: Sequence[float], end: Sequence[float], speed_m_s: float, minimum_s: float = 0.4
) -> float:
    """Duration of a min-jerk move whose *mean* speed is speed_m_s (peak is 1.875×)."""
    d = math.dist(start, end)
    return max(minimum_s, d / speed_m_s)


def blend(start_m: Sequence[float], target: Sample, t_s: float, duration_s: float) -> Sample:
    """Smoothly hand over from a fixed start point to a (possibly moving) target:
    p = start + s(τ)(target − start), τ = t/duration, with the product-rule velocity and
    acceleration; equals the target from τ = 1 on."""
    if duration_s <= 0.0 or t_s >= duration_s:
        return target
    s, ds, dds = min_jerk(t_s / duration_s)
    T = duration_s
    p, v, a = [0.0] * 3, [0.0] * 3, [0.0] * 3
    for k in range(3):
        d = target.p[k] - start_m[k]
        p[k] = start_m[k] + s * d
        v[k] = ds / T * d + s * target.v[k]
        a[k] = dds / (T * T) * d + 2.0 * ds / T * target.v[k] + s * target.a[k]
    return Sample((p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2]))
